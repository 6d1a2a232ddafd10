"""Noise and highlight detection: tiny scenes with known answers, and references."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from drprep_torch import form_points, load_scene, preprocess
from drprep_torch.imageio import write_exr
from drprep_torch.points import HIGHLIGHT_MIRROR, HIGHLIGHT_NONE, HIGHLIGHT_PHONG
from drprep_torch.scene import AreaLight
from drprep_torch.stages.noise import (
    NoiseConfig,
    _angle_to_light,
    _beyond,
    detect_noise,
    highlight_codes,
)

from .conftest import ROOT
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


def _real_highlights(points, scene):
    """The observations that are highlights by the references: of a point seen by two or more
    cameras, inside the 5-degree mirror cone of a light, and at least twice as bright (in the
    clean reference) as the point's dimmest view."""
    from drprep_torch.colour import luminance
    from drprep_torch.imageio import read_exr

    reference = torch.zeros(points.num_observations)
    xy = points.obs_pixel.floor().long()
    for c, camera in enumerate(scene.cameras):
        image = torch.from_numpy(read_exr(camera.reference))
        mine = points.obs_camera == c
        reference[mine] = luminance(image[xy[mine, 1], xy[mine, 0]])
    point = points.obs_point
    dimmest = torch.full((points.num_points,), math.inf).scatter_reduce(0, point, reference, "amin")
    cone = highlight_codes(points, scene.lights, NoiseConfig()) == 2
    seen_twice = (points.obs_count >= 2)[point]
    return seen_twice & cone & (reference >= 2 * dimmest[point]) & ~points.obs_mixed


@pytest.mark.slow
def test_nine_in_ten_real_highlights_of_a_glossy_sphere_are_flagged():
    scene = load_scene(ROOT / "configs" / "glossy_sphere.yaml")
    points = preprocess(scene, progress=False)
    real = _real_highlights(points, scene)
    flagged = points.obs_highlight > 0
    assert real.sum() > 100
    assert (flagged & real).sum() / real.sum() >= 0.9
    floor = points.object_id[points.obs_point] == scene.object_names.index("floor")
    assert not (flagged & floor).any()  # the diffuse floor has none


def test_rays_the_cone_test_skips_pass_farther_than_the_angle_from_an_area_light(
    cornell_scene, rng
):
    """The bounding-cone test only skips rays whose full outline test gives no code: every
    skipped ray passes farther than the angle from the light, some of them just farther."""
    light = next(light for light in cornell_scene.lights if isinstance(light, AreaLight))
    centre = light.mesh.vertices.mean(axis=0)
    origins = centre + rng.uniform(-1.5, 1.5, (20_000, 3))
    directions = centre + rng.normal(0.0, 0.6, (20_000, 3)) - origins
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origins, directions = (torch.from_numpy(a).float() for a in (origins, directions))
    angle = NoiseConfig().phong_angle
    skipped = _beyond(origins, directions, light, angle)
    full = _angle_to_light(origins, directions, light)
    assert skipped.float().mean() > 0.2
    assert (full[skipped] > angle).all()
    assert (full[skipped] < angle + math.radians(5.0)).any()


@pytest.mark.parametrize("fixture", ["cornell_points", "still_life_points"])
def test_an_all_diffuse_scene_has_almost_no_highlights(request, fixture):
    points = request.getfixturevalue(fixture)
    flagged = (points.obs_highlight > 0).sum()
    assert flagged / points.num_observations <= 2e-4


def test_a_firefly_in_a_mirror_cone_is_noise_not_a_highlight(cornell_scene, cornell_points):
    """A lone bright pixel whose reflected view meets the light is denoised like any noise."""
    codes = highlight_codes(cornell_points, cornell_scene.lights, NoiseConfig())
    clean = torch.nonzero(
        (codes == 2) & ~cornell_points.obs_mixed & (cornell_points.obs_highlight == 0)
    ).squeeze(1)
    chosen = clean[len(clean) // 2]
    radiance = cornell_points.obs_radiance.clone()
    radiance[chosen] *= 30.0
    view = cornell_points.views[int(cornell_points.obs_camera[chosen])]
    x, y = cornell_points.obs_pixel[chosen].floor().long().tolist()
    views = list(cornell_points.views)
    bright = view.radiance.clone()
    bright[y, x] *= 30.0
    views[int(cornell_points.obs_camera[chosen])] = dataclasses.replace(view, radiance=bright)
    spiked = cornell_points.replace(obs_radiance=radiance, views=views)
    flagged = detect_noise(spiked, cornell_scene.lights)
    assert flagged.obs_highlight[chosen] == 0 and flagged.obs_noisy[chosen]
