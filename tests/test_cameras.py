"""Cameras: the three conventions and transforms.json agree, and rays match Mitsuba's."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from drprep_torch import load_scene
from drprep_torch.cameras import check_rigid, focal_from_fov
from drprep_torch.errors import InputError

from .scenes import look_at, quad, write_scene

FLIP = {
    "opencv": np.diag([1, 1, 1, 1.0]),
    "opengl": np.diag([1, -1, -1, 1.0]),
    "mitsuba": np.diag([-1, -1, 1, 1.0]),
}


def _scene_with(folder, convention, to_world_cv, fov_y=40.0, size=(40, 30)):
    return write_scene(
        folder,
        {"floor": quad([0, 0, 0], [0, 1, 0], 2.0, up=(0, 0, 1))},
        [{"name": "bulb", "type": "point", "position": [0, 1, 0], "intensity": [1, 1, 1]}],
        [{"name": "cam", "to_world": to_world_cv @ FLIP[convention], "fov_y": fov_y}],
        size=size,
        extra=None,
    )


def test_same_camera_in_every_convention_and_transforms_json_gives_identical_rays(tmp_path):
    to_world = look_at([0.3, 1.5, 2.0], [0, 0, 0])
    width, height, fov_y = 40, 30, 40.0
    rays = {}
    for convention in FLIP:
        path = _scene_with(tmp_path / convention, convention, to_world, fov_y, (width, height))
        data = yaml.safe_load(path.read_text())
        data["cameras"]["convention"] = convention
        path.write_text(yaml.safe_dump(data))
        cam = load_scene(path).cameras[0]
        rays[convention] = cam.rays(cam.pixel_centers())
    # transforms.json: OpenGL axes, horizontal field of view in radians.
    folder = tmp_path / "nerf"
    path = _scene_with(folder, "opencv", to_world, fov_y, (width, height))
    fx = focal_from_fov(fov_y, height)
    transforms = {
        "camera_angle_x": 2 * math.atan(0.5 * width / fx),
        "frames": [
            {"file_path": "images/cam", "transform_matrix": (to_world @ FLIP["opengl"]).tolist()}
        ],
    }
    (folder / "transforms.json").write_text(json.dumps(transforms))
    data = yaml.safe_load(path.read_text())
    data["cameras"] = {"transforms": "transforms.json"}
    path.write_text(yaml.safe_dump(data))
    cam = load_scene(path).cameras[0]
    rays["transforms.json"] = cam.rays(cam.pixel_centers())

    origins, directions = rays["opencv"]
    assert directions.shape == (width * height, 3)
    for name, (o, d) in rays.items():
        np.testing.assert_allclose(o, origins, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(d, directions, atol=1e-12, err_msg=name)
    # The optical axis goes through the principal point: the centre ray looks at the target.
    cam_center = np.array([0.3, 1.5, 2.0])
    axis = -cam_center / np.linalg.norm(cam_center)
    centre = (
        load_scene(tmp_path / "opencv" / "scene.yaml").cameras[0].rays(np.array([[20.0, 15.0]]))
    )
    np.testing.assert_allclose(centre[1][0], axis, atol=1e-12)


def test_project_inverts_rays(cornell_scene, rng):
    cam = cornell_scene.cameras[1]
    pixels = rng.uniform([0, 0], [cam.width, cam.height], size=(500, 2))
    origins, directions = cam.rays(pixels)
    depth = rng.uniform(0.5, 5.0, size=(500, 1))
    projected, z = cam.project(origins + depth * directions)
    np.testing.assert_allclose(projected, pixels, atol=1e-9)
    assert (z > 0).all()


@pytest.mark.mitsuba
def test_rays_match_mitsuba_sensor(mi, cornell_scene):
    """Our pixel-centre rays equal Mitsuba's ``sample_ray`` through the same film position."""
    data = yaml.safe_load(cornell_scene.path.read_text())
    for entry, cam in zip(data["cameras"]["list"], cornell_scene.cameras, strict=True):
        sensor = mi.load_dict(
            {
                "type": "perspective",
                "fov": entry["fov_y"],
                "fov_axis": "y",
                "to_world": mi.ScalarTransform4f(entry["to_world"]),
                "film": {
                    "type": "hdrfilm",
                    "width": cam.width,
                    "height": cam.height,
                    "rfilter": {"type": "box"},
                },
            }
        )
        pixels = cam.pixel_centers()
        sample = mi.Point2f(pixels[:, 0] / cam.width, pixels[:, 1] / cam.height)
        ray, _ = sensor.sample_ray(0.0, 0.5, sample, mi.Point2f(0.5, 0.5))
        theirs = np.array(ray.d).reshape(3, -1).T
        origin = np.array(ray.o).reshape(3, -1).T
        ours_o, ours_d = cam.rays(pixels)
        np.testing.assert_allclose(ours_d, theirs, atol=2e-6)
        # Mitsuba starts its rays on the near-clip plane: that point must lie on our ray.
        along = np.sum((origin - ours_o) * ours_d, axis=1, keepdims=True)
        np.testing.assert_allclose(ours_o + along * ours_d, origin, atol=1e-5)


@pytest.mark.parametrize(
    "matrix, message",
    [
        (np.diag([2.0, 1, 1, 1]), "not a rigid transform"),
        (np.diag([-1.0, 1, 1, 1]), "not a rigid transform"),
        (np.eye(3), "4x4"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
    ],
)
def test_check_rigid_rejects(matrix, message):
    with pytest.raises(InputError, match=message) as info:
        check_rigid(matrix, "scene.yaml", "cameras.list[0].to_world")
    assert "scene.yaml: cameras.list[0].to_world" in str(info.value)
