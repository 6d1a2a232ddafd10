"""Hard shadow edges: found where a point light's shadow crosses a pixel, their pixel's
irradiance measured, and their denoised value kept partly lit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from drprep_torch import form_points, load_scene
from drprep_torch.colour import luminance
from drprep_torch.imageio import read_exr, write_exr
from drprep_torch.region_stats import region_statistics
from drprep_torch.stages.denoising import denoise
from drprep_torch.stages.mixed_pixels import detect_mixed
from drprep_torch.stages.shadow_edges import hard_lights, pixel_irradiance, shadow_edge_mask
from drprep_torch.tracing.config import LightSamplingConfig
from drprep_torch.tracing.lighting import direct_illumination
from drprep_torch.tracing.raytracing import RayTracer

from .scenes import look_at, quad, write_scene

ALBEDO = 0.6
SIZE = (96, 72)
FINE = 12  # brute-force sub-pixel rays per axis


def _blocker_scene(folder):
    """A floor under a bulb, a small square card between them casting a hard shadow."""
    objects = {
        "floor": quad([0, 0, 0], [0, 1, 0], 3.0, up=(0, 0, 1)),
        "card": quad([0.1, 0.6, 0.0], [0, 1, 0], 0.7, up=(1, 0, 0.5)),
    }
    lights = [{"name": "bulb", "type": "point", "position": [0, 2.0, 0], "intensity": [3] * 3}]
    cameras = [
        {"name": "a", "to_world": look_at([0.3, 2.2, 1.6], [0, 0, 0]), "fov_y": 50.0},
        {"name": "b", "to_world": look_at([-1.4, 2.0, 0.6], [0, 0, 0]), "fov_y": 50.0},
        {"name": "c", "to_world": look_at([1.2, 1.8, -1.3], [0, 0, 0]), "fov_y": 50.0},
    ]
    return write_scene(folder, objects, lights, cameras, SIZE)


def _box_filtered(scene, camera, tracer):
    """``(H, W)`` the floor's share of each pixel, its lit share, and the clean radiance of the
    pixel (Lambertian floor, direct light only), from FINE x FINE rays per pixel."""
    width, height = SIZE
    fine = (np.arange(FINE) + 0.5) / FINE
    sub = np.stack(np.meshgrid(fine, fine, indexing="xy"), -1).reshape(-1, 2)
    ys, xs = np.mgrid[0:height, 0:width]
    pixels = np.stack([xs, ys], -1).reshape(-1, 1, 2) + sub[None]
    origins, directions = camera.rays(pixels.reshape(-1, 2))
    hits = tracer.intersect(origins, directions)
    on_floor = hits.object_id == 0
    normal = np.where((hits.normal @ [0, 1, 0] > 0)[:, None], hits.normal, -hits.normal)
    _, irradiance = direct_illumination(
        tracer, hits.position[on_floor], normal[on_floor], scene.lights, LightSamplingConfig()
    )
    e = np.zeros(len(on_floor))
    e[on_floor] = irradiance[:, 0, 0]
    shape = (height, width, len(sub))
    floor = on_floor.reshape(shape).mean(axis=2)
    lit = (e > 0).reshape(shape).mean(axis=2)
    radiance = ALBEDO / np.pi * e.reshape(shape).mean(axis=2)
    return floor, lit, radiance


@pytest.fixture(scope="module")
def blocker(tmp_path_factory):
    """The scene with clean, box-filtered images, its formed points and the pixels' shares."""
    folder = tmp_path_factory.mktemp("blocker")
    scene = load_scene(_blocker_scene(folder))
    shares = []
    with RayTracer(scene) as tracer:
        for camera in scene.cameras:
            floor, lit, radiance = _box_filtered(scene, camera, tracer)
            image = np.repeat(radiance[..., None], 3, axis=2).astype(np.float32)
            write_exr(folder / "images" / f"{camera.name}.exr", image)
            shares.append((floor, lit, radiance))
    scene = load_scene(folder / "scene.yaml")
    points = detect_mixed(form_points(scene, progress=False))
    return scene, points, shares


def test_the_edge_mask_holds_the_pixels_a_hard_shadow_crosses(blocker):
    scene, points, shares = blocker
    for c, (floor, lit, _) in enumerate(shares):
        edge = shadow_edge_mask(points, c, hard_lights(scene)).numpy()
        on_floor = (floor == 1) & (points.views[c].object_id.numpy() == 0)
        crossed = on_floor & (lit > 0.1) & (lit < 0.9) & (points.views[c].point.numpy() >= 0)
        assert crossed.sum() > 20
        assert edge[crossed].mean() > 0.95, f"camera {c}: {edge[crossed].mean():.3f} found"
        # A flagged pixel is crossed, or next to one: the 8-neighbour test flags both sides.
        touched = on_floor & (lit > 0) & (lit < 1)
        assert not (edge & on_floor & ~_dilate(touched)).any()
        assert edge.sum() <= 4 * touched.sum()


def _dilate(mask: np.ndarray) -> np.ndarray:
    t = torch.from_numpy(mask.astype(np.float32))[None, None]
    return torch.nn.functional.max_pool2d(t, 3, 1, 1)[0, 0].numpy() > 0


def test_pixel_irradiance_is_the_lit_share_of_the_pixel(blocker):
    """Under one point light the pixel's irradiance over its point's is the pixel's lit share
    (the fall-off across a pixel is small), counted here with 144 rays a pixel."""
    scene, points, shares = blocker
    ratio = pixel_irradiance(points, scene)
    errors = []
    for c, (floor, lit, _) in enumerate(shares):
        index, rows, cols = points.observations_in(c)
        moved = ratio[index] != 1
        assert moved.sum() > 20
        index, rows, cols = index[moved], rows[moved].numpy(), cols[moved].numpy()
        whole = floor[rows, cols] == 1
        # With one light every point is lit by it, so the ratio is the pixel's lit share.
        assert (points.light_visibility[points.obs_point[index], 0] > 0).all()
        errors.append((ratio[index].numpy() - lit[rows, cols])[whole])
    errors = np.concatenate(errors)
    assert np.abs(errors).mean() < 0.04 and np.abs(errors).max() < 0.2, np.abs(errors).max()


def test_denoised_edge_pixels_keep_their_partial_light(blocker):
    scene, points, shares = blocker
    ratio = pixel_irradiance(points, scene)
    kept, point_value = denoise(points, pixel_irradiance=ratio), denoise(points)
    for c, (_, _, radiance) in enumerate(shares):
        index, rows, cols = points.observations_in(c)
        edge = (ratio[index] != 1) & ~points.obs_mixed[index]
        index, rows, cols = index[edge], rows[edge].numpy(), cols[edge].numpy()
        truth = torch.from_numpy(radiance[rows, cols]).float()
        error = (kept.obs_denoised[index, 0] - truth).abs() / truth
        before = (point_value.obs_denoised[index, 0] - truth).abs() / truth
        assert error.median() < 0.03, f"camera {c}: median error {error.median():.3f}"
        assert before.median() > 3 * error.median()


def test_hard_shadow_edges_of_a_mitsuba_render_are_denoised_to_its_reference(
    still_life_scene, still_life_points
):
    """The still life: a point light's shadows on the floor, 8 spp against 1024 spp."""
    scene, points = still_life_scene, still_life_points
    for c, camera in enumerate(scene.cameras):
        reference = torch.from_numpy(read_exr(camera.reference))
        noisy = torch.from_numpy(scene.images[c])
        edge = shadow_edge_mask(points, c, hard_lights(scene))
        edge &= ~points.paint(c, points.obs_mixed)
        denoised = points.paint(c, points.obs_denoised, noisy.clone())
        ours = region_statistics(denoised[edge], reference[edge])
        before = region_statistics(noisy[edge], reference[edge])
        assert edge.sum() > 200
        assert ours["relmse"] < before["relmse"] / 5, (ours["relmse"], before["relmse"])
        bias = luminance(denoised[edge]).mean() / luminance(reference[edge]).mean() - 1
        assert abs(bias) < 0.02


def test_mixed_pixels_that_a_hard_shadow_crosses_are_denoised_to_the_reference(
    still_life_scene, still_life_points
):
    """The still life's mixed pixels on a point light's shadow edge (150-253 a camera), after
    the blend: a tenth of the noisy input's relMSE or less and the mean within 1.5 % on every
    camera (measured: 0.05-0.08 of it, within 0.9 %). Read at its point's light, a mixed floor
    pixel beside the ball gave its lit point's value to sub-samples in the shadow: half the
    noisy input's relMSE on camera 1."""
    scene, points = still_life_scene, still_life_points
    for c, camera in enumerate(scene.cameras):
        reference = torch.from_numpy(read_exr(camera.reference))
        noisy = torch.from_numpy(scene.images[c])
        edge = shadow_edge_mask(points, c, hard_lights(scene))
        edge &= points.paint(c, points.obs_mixed)
        denoised = points.paint(c, points.obs_denoised, noisy.clone())
        ours = region_statistics(denoised[edge], reference[edge])
        before = region_statistics(noisy[edge], reference[edge])
        assert edge.sum() > 100
        assert ours["relmse"] < before["relmse"] / 10, (c, ours["relmse"], before["relmse"])
        bias = luminance(denoised[edge]).mean() / luminance(reference[edge]).mean() - 1
        assert abs(bias) < 0.015, (c, float(bias))
