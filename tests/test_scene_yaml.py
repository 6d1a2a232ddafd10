"""Loading scenes: the shipped Cornell box, lights, intrinsics and the content hash."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from drprep_torch import AreaLight, InputError, load_scene
from drprep_torch.imageio import write_exr

from .scenes import floor_under_point_light, look_at, quad


def test_cornell_box_fixture_loads(cornell_scene):
    assert cornell_scene.object_names == [
        "floor",
        "ceiling",
        "back_wall",
        "green_wall",
        "red_wall",
        "short_box",
        "tall_box",
    ]
    (light,) = cornell_scene.lights
    assert isinstance(light, AreaLight) and light.occluder and not light.two_sided
    np.testing.assert_allclose(light.mesh.face_normals, [[0, -1, 0]] * 2, atol=1e-6)
    assert [c.name for c in cornell_scene.cameras] == ["cam0", "cam1", "cam2"]
    assert all((c.width, c.height) == (256, 256) for c in cornell_scene.cameras)
    assert all(c.reference is not None and c.reference.is_file() for c in cornell_scene.cameras)
    # Mitsuba's camera sits at z = 3.9 looking down -z: in OpenCV axes, +z forward is -z world.
    cam0 = cornell_scene.cameras[0]
    np.testing.assert_allclose(cam0.center, [0, 0, 3.9], atol=1e-6)
    np.testing.assert_allclose(cam0.rotation[:, 2], [0, 0, -1], atol=1e-6)


def test_intrinsics_are_used_as_given(tmp_path):
    path = floor_under_point_light(tmp_path)
    data = yaml.safe_load(path.read_text())
    cam = data["cameras"]["list"][0]
    cam.pop("fov_y")
    cam["intrinsics"] = {"fx": 50.0, "fy": 55.0, "cx": 20.0, "cy": 21.0, "width": 48, "height": 40}
    path.write_text(yaml.safe_dump(data))
    camera = load_scene(path).cameras[0]
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (50.0, 55.0, 20.0, 21.0)
    _, directions = camera.rays(np.array([[20.0, 21.0]]))
    np.testing.assert_allclose(directions[0], camera.rotation[:, 2], atol=1e-12)


def test_content_hash_changes_with_pixels_not_paths(tmp_path):
    path = floor_under_point_light(tmp_path / "a")
    first = load_scene(path).content_hash
    moved = tmp_path / "b"
    (tmp_path / "a").rename(moved)
    assert load_scene(moved / "scene.yaml").content_hash == first
    from drprep_torch.imageio import read_exr, write_exr

    image = read_exr(moved / "images" / "a.exr")
    image[0, 0, 0] += 1.0
    write_exr(moved / "images" / "a.exr", image)
    assert load_scene(moved / "scene.yaml").content_hash != first


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda d: d.update(luminance_scale=-1), "luminance_scale"),
        (lambda d: d["lights"][0].update(type="spot"), "lights[0].type"),
        (lambda d: d["lights"][0].update(intensity=[1, 2]), "lights[0].intensity"),
        (lambda d: d["cameras"].update(convention="directx"), "cameras.convention"),
        (lambda d: d["cameras"]["list"][0].update(intrinsics={"fx": 1}), "cameras.list[0]"),
        (lambda d: d["cameras"]["list"][1].update(name="a"), "cameras.list[1].name"),
    ],
)
def test_bad_fields_are_named(tmp_path, change, field):
    path = floor_under_point_light(tmp_path)
    data = yaml.safe_load(path.read_text())
    change(data)
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError) as info:
        load_scene(path)
    assert f"{path}: {field}" in str(info.value)


def _frames_scene(tmp_path, frame_file: str, image_name: str, **top) -> Path:
    """A scene whose one camera comes from a transforms.json naming ``frame_file``, and an
    image file ``image_name`` beside it (an sRGB ramp for PNGs, an EXR otherwise)."""
    from PIL import Image

    quad_mesh = quad([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 2.0)
    quad_mesh.export(tmp_path / "floor.ply")
    ramp = np.tile(np.linspace(0, 255, 32, dtype=np.uint8), (24, 1))
    rgb = np.stack([ramp, ramp, ramp], axis=-1)
    if image_name.endswith(".png"):
        Image.fromarray(rgb).save(tmp_path / image_name)
    else:
        write_exr(tmp_path / image_name, rgb.astype(np.float32) / 255)
    frame = {"file_path": frame_file, "transform_matrix": look_at([0, 0, 3], [0, 0, 0]).tolist()}
    transforms = {"camera_angle_x": 0.8, "frames": [frame], **top}
    (tmp_path / "transforms.json").write_text(json.dumps(transforms))
    config = {
        "objects": [{"name": "floor", "mesh": "floor.ply"}],
        "lights": [{"name": "bulb", "type": "point", "position": [0, 0, 2], "intensity": [1] * 3}],
        "cameras": {"transforms": "transforms.json"},
    }
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(config))
    return tmp_path / "scene.yaml"


def test_a_frame_without_suffix_names_the_image_beside_it(tmp_path):
    scene = load_scene(_frames_scene(tmp_path, "frame0", "frame0.exr"))
    assert scene.cameras[0].image.name == "frame0.exr"


@pytest.mark.parametrize("frame_file", ["frame0", "frame0.png"])
def test_ldr_frames_are_refused_unless_declared_srgb(tmp_path, frame_file):
    with pytest.raises(InputError, match="display values, not the linear radiance"):
        load_scene(_frames_scene(tmp_path, frame_file, "frame0.png"))


def test_declared_srgb_frames_are_decoded_to_linear(tmp_path):
    scene = load_scene(_frames_scene(tmp_path, "frame0.png", "frame0.png", encoding="srgb"))
    row = scene.images[0][0, :, 0]
    encoded = np.linspace(0, 255, 32, dtype=np.uint8) / 255.0
    linear = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(row, linear, atol=1e-6)


@pytest.mark.parametrize(
    "top, field",
    [({"camera_model": "OPENCV_FISHEYE"}, "camera_model"), ({"k1": 0.02}, "k1")],
    ids=["fisheye model", "radial distortion"],
)
def test_distorting_camera_models_are_refused(tmp_path, top, field):
    with pytest.raises(InputError, match=field):
        load_scene(_frames_scene(tmp_path, "frame0.exr", "frame0.exr", **top))
