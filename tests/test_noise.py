"""Noise and highlight detection on tiny scenes with known answers."""

from __future__ import annotations

import math

import numpy as np
import torch

from drprep_torch import form_points, load_scene
from drprep_torch.imageio import write_exr
from drprep_torch.points import HIGHLIGHT_MIRROR, HIGHLIGHT_NONE, HIGHLIGHT_PHONG
from drprep_torch.stages.noise import NoiseConfig, detect_noise, highlight_codes

from .scenes import look_at, quad, write_scene

LIGHT_POSITION = np.array([0.0, 1.0, 0.0])
TARGET = np.array([0.5, 0.0, 0.0])


def _camera_at(angle_degrees: float, name: str) -> dict:
    """A camera 1.5 away from TARGET, ``angle`` off the mirror direction of the light."""
    to_light = (LIGHT_POSITION - TARGET) / np.linalg.norm(LIGHT_POSITION - TARGET)
    mirror = np.array([-to_light[0], to_light[1], -to_light[2]])  # reflected about +y
    a = math.radians(angle_degrees)
    rotation = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    direction = rotation @ mirror
    return {"name": name, "to_world": look_at(TARGET + 1.5 * direction, TARGET), "fov_y": 20.0}


def test_mirror_configuration_codes(tmp_path):
    cameras = [_camera_at(0.0, "mirror"), _camera_at(10.0, "ten"), _camera_at(-40.0, "forty")]
    path = write_scene(
        tmp_path,
        {"floor": quad([0, 0, 0], [0, 1, 0], 3.0, up=(0, 0, 1))},
        [
            {
                "name": "bulb",
                "type": "point",
                "position": LIGHT_POSITION.tolist(),
                "intensity": [1, 1, 1],
            }
        ],
        cameras,
        size=(41, 41),
    )
    scene = load_scene(path)
    points = form_points(scene, progress=False)
    codes = highlight_codes(points, scene.lights, NoiseConfig())
    for c, expected in enumerate([HIGHLIGHT_MIRROR, HIGHLIGHT_PHONG, HIGHLIGHT_NONE]):
        mine = torch.nonzero(points.obs_camera == c).squeeze(1)
        centre = torch.linalg.norm(points.obs_pixel[mine] - 20.5, dim=1).argmin()
        assert codes[mine[centre]] == expected, scene.cameras[c].name


def test_fireflies_are_flagged_and_clean_pixels_are_not(tmp_path, rng):
    cameras = [
        {"name": n, "to_world": look_at(o, [0, 0, 0]), "fov_y": 50.0}
        for n, o in (("a", [0, 2.0, 1.2]), ("b", [1.2, 2.0, -0.6]), ("c", [-1.2, 2.0, -0.4]))
    ]
    path = write_scene(
        tmp_path,
        {"floor": quad([0, 0, 0], [0, 1, 0], 4.0, up=(0, 0, 1))},
        [{"name": "bulb", "type": "point", "position": [0, 3.0, 0], "intensity": [5, 5, 5]}],
        cameras,
        size=(64, 48),
    )
    fireflies = {}
    for cam in cameras:
        image = (1.0 + 0.05 * rng.standard_normal((48, 64, 3))).astype(np.float32)
        rows, cols = rng.integers(8, 40, 20), rng.integers(8, 56, 20)
        image[rows, cols] *= 20.0
        fireflies[cam["name"]] = set(zip(rows.tolist(), cols.tolist(), strict=True))
        write_exr(tmp_path / "images" / f"{cam['name']}.exr", image)
    scene = load_scene(path)
    points = detect_noise(form_points(scene, progress=False), scene.lights)
    xy = points.obs_pixel.floor().long()
    is_firefly = torch.tensor(
        [
            (int(y), int(x)) in fireflies[scene.cameras[int(c)].name]
            for (x, y), c in zip(xy.tolist(), points.obs_camera.tolist(), strict=True)
        ]
    )
    flagged = points.obs_noisy | (points.obs_highlight > 0)
    assert is_firefly.sum() >= 30
    assert flagged[is_firefly].float().mean() > 0.95
    assert flagged[~is_firefly].float().mean() < 0.02
