"""Direct illumination: irradiance against closed forms, shadows, cut-off and emission side."""

from __future__ import annotations

import numpy as np
import pytest

from drprep_torch.scene import DirectionalLight
from drprep_torch.tracing.config import LightSamplingConfig, TracingConfig
from drprep_torch.tracing.light_geometry import sample_area_light
from drprep_torch.tracing.lighting import direct_illumination
from drprep_torch.tracing.raytracing import RayTracer

from .scenes import area_light, memory_scene, point_light, quad

UP = np.array([0.0, 1.0, 0.0])


def _rectangle_irradiance(points, half, height, radiance):
    """Closed form: irradiance at points of the plane y = 0 (normal +y) from a Lambertian
    rectangle [-half, half]^2 in x-z at y = height facing down, by corner decomposition."""

    def corner(a, b):
        # pi * L * form factor of an a x b rectangle with a corner above the point (odd in a, b).
        ra, rb = np.sqrt(a * a + height**2), np.sqrt(b * b + height**2)
        return 0.5 * (a / ra * np.arctan(b / ra) + b / rb * np.arctan(a / rb))

    x, z = points[:, 0], points[:, 2]
    e = corner(half - x, half - z) - corner(-half - x, half - z)
    e += -corner(half - x, -half - z) + corner(-half - x, -half - z)
    return e[:, None] * np.asarray(radiance)


def _floor_points(rng, n=400, extent=1.5):
    xz = rng.uniform(-extent, extent, size=(n, 2))
    return np.stack([xz[:, 0], np.zeros(n), xz[:, 1]], axis=1)


def test_point_light_irradiance_is_analytic(rng):
    light = point_light([0.2, 1.0, 0.1], [2.0, 1.0, 0.5])
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 4.0, up=(0, 0, 1))}, [light])
    points = _floor_points(rng)
    with RayTracer(scene) as tracer:
        vis, irr = direct_illumination(
            tracer, points, np.tile(UP, (len(points), 1)), scene.lights, LightSamplingConfig()
        )
    to_light = light.position - points
    r2 = np.sum(to_light**2, axis=1)
    expected = (to_light[:, 1] / np.sqrt(r2) / r2)[:, None] * light.intensity
    np.testing.assert_array_equal(vis[:, 0], 1.0)
    np.testing.assert_allclose(irr[:, 0], expected, rtol=1e-5)


def test_area_light_irradiance_within_one_percent_at_default_samples(rng):
    """Unshadowed, the ratio estimator is exact (1 % is the accuracy asked of direct light)."""
    half, height, radiance = 0.5, 1.0, [3.0, 2.0, 1.0]
    panel = area_light(quad([0, height, 0], -UP, 2 * half, up=(0, 0, 1)), radiance)
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 6.0, up=(0, 0, 1))}, [panel])
    points = _floor_points(rng, extent=1.5)
    config = LightSamplingConfig()
    assert config.area_samples == 16
    with RayTracer(scene) as tracer:
        vis, irr = direct_illumination(
            tracer, points, np.tile(UP, (len(points), 1)), scene.lights, config
        )
    expected = _rectangle_irradiance(points, half, height, radiance)
    rel = np.abs(irr[:, 0] - expected) / expected
    assert rel.max() < 0.01, f"worst relative error {rel.max():.4f}"
    np.testing.assert_array_equal(vis[:, 0], 1.0)


@pytest.mark.parametrize("two_sided", [False, True])
def test_polygon_irradiance_equals_the_integral_over_the_part_above_the_receivers_plane(
    rng, two_sided
):
    """Receivers tilted at random, many with their tangent plane cutting the light (the
    closed form clips the polygon there), against a midpoint sum over a fine grid."""
    from drprep_torch.tracing.form_factors import polygon_irradiance

    corners = np.array([[-0.5, 1, -0.5], [-0.5, 1, 0.5], [0.5, 1, 0.5], [0.5, 1, -0.5]])
    facing = -UP  # the light faces down
    points = rng.uniform([-1.0, 0.2, -1.0], [1.0, 0.9, 1.0], size=(300, 3))
    normals = rng.normal(size=(300, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    closed = polygon_irradiance(points, normals, corners[None], facing[None], two_sided)[:, 0]
    cells = 400
    u = (np.arange(cells) + 0.5) / cells - 0.5
    grid = np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    light = np.stack([grid[:, 0], np.ones(len(grid)), grid[:, 1]], axis=1)
    summed = np.empty(len(points))
    for start in range(0, len(points), 25):  # 25 receivers' samples at a time: 100 MB
        p, n = points[start : start + 25], normals[start : start + 25]
        to_light = light[None] - p[:, None]
        distance = np.linalg.norm(to_light, axis=2)
        cos_receiver = np.einsum("nsk,nk->ns", to_light, n) / distance
        cos_light = np.einsum("nsk,k->ns", -to_light, facing) / distance  # > 0: below it
        integrand = np.clip(cos_receiver, 0, None) * cos_light / distance**2
        summed[start : start + 25] = integrand.sum(axis=1) / cells**2  # the light's area is 1
    heights = np.einsum("nvk,nk->nv", corners[None] - points[:, None], normals)
    straddles = (heights > 0).any(axis=1) & (heights <= 0).any(axis=1)
    assert straddles.mean() > 0.3
    significant = summed > 0.01
    assert (significant & straddles).sum() > 50
    np.testing.assert_allclose(closed[significant], summed[significant], rtol=2e-3)
    np.testing.assert_allclose(closed[~significant], summed[~significant], atol=2e-4)


def test_area_light_samples_are_uniform_on_the_light(rng):
    panel = area_light(quad([0, 1, 0], -UP, 2.0, up=(0, 0, 1)), [1, 1, 1])
    positions, normals = sample_area_light(panel, rng.random((20000, 2)))
    np.testing.assert_allclose(positions[:, 1], 1.0, atol=1e-6)
    np.testing.assert_allclose(normals, np.tile(-UP, (20000, 1)), atol=1e-6)
    counts, _, _ = np.histogram2d(positions[:, 0], positions[:, 2], bins=4, range=[[-1, 1]] * 2)
    assert counts.min() > 0.85 * counts.mean() and counts.max() < 1.15 * counts.mean()


def test_blocker_casts_shadow_and_half_blocker_halves_visibility():
    panel = area_light(quad([0, 1, 0], -UP, 1.0, up=(0, 0, 1)), [1, 1, 1])
    # A blocker just under the light, covering its x > 0 half.
    blocker = quad([0.5, 0.99, 0], UP, 1.0, up=(0, 0, 1))
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 4.0, up=(0, 0, 1)), "b": blocker}, [panel])
    points = np.array([[0.0, 0.0, 0.0]])
    with RayTracer(scene) as tracer:
        vis, irr = direct_illumination(
            tracer, points, UP[None], scene.lights, LightSamplingConfig(area_samples=64)
        )
    assert vis[0, 0] == pytest.approx(0.5, abs=1e-6)  # strata split exactly at x = 0
    full = _rectangle_irradiance(points, 0.5, 1.0, [1, 1, 1])[0]
    # The samples decide the shadow: 64 jittered samples put it within a few percent.
    np.testing.assert_allclose(irr[0, 0], full / 2, rtol=0.05)

    light = point_light([0.5, 2.0, 0.0], [1, 1, 1])
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 4.0, up=(0, 0, 1)), "b": blocker}, [light])
    with RayTracer(scene) as tracer:
        vis, irr = direct_illumination(
            tracer, np.array([[0.5, 0, 0]]), UP[None], scene.lights, LightSamplingConfig()
        )
    assert vis[0, 0] == 0 and np.all(irr == 0)


@pytest.mark.parametrize("cos, lit", [(0.005, False), (0.02, True)])
def test_grazing_light_is_excluded_below_cos_min(cos, lit):
    light = point_light([np.sqrt(1 - cos**2), cos, 0.0], [1, 1, 1])
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 0.5, up=(0, 0, 1))}, [light])
    with RayTracer(scene) as tracer:
        vis, _ = direct_illumination(
            tracer, np.zeros((1, 3)), UP[None], scene.lights, LightSamplingConfig(cos_min=0.01)
        )
    assert bool(vis[0, 0]) is lit


@pytest.mark.parametrize("two_sided", [False, True])
def test_light_emits_only_on_its_normal_side_unless_two_sided(two_sided):
    # The panel faces up (+y); the receiver is below it, facing up: it sees the back side.
    panel = area_light(quad([0, 1, 0], UP, 1.0, up=(0, 0, 1)), [1, 1, 1], two_sided=two_sided)
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 4.0, up=(0, 0, 1))}, [panel])
    with RayTracer(scene) as tracer:
        vis, irr = direct_illumination(
            tracer, np.zeros((1, 3)), UP[None], scene.lights, LightSamplingConfig()
        )
    if two_sided:
        expected = _rectangle_irradiance(np.zeros((1, 3)), 0.5, 1.0, [1, 1, 1])[0]
        np.testing.assert_allclose(irr[0, 0], expected, rtol=0.01)
    else:
        assert vis[0, 0] == 0 and np.all(irr == 0)


def test_same_seed_same_bits_and_independent_of_threads(rng):
    panel = area_light(quad([0, 1, 0], -UP, 1.0, up=(0, 0, 1)), [1, 1, 1])
    blocker = quad([0.3, 0.5, 0.2], UP, 0.4, up=(0, 0, 1))
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 4.0, up=(0, 0, 1)), "b": blocker}, [panel])
    points = _floor_points(rng, n=9000)
    normals = np.tile(UP, (len(points), 1))
    results = []
    for threads, seed in [(1, 0), (2, 0), (2, 1)]:
        with RayTracer(scene, TracingConfig(chunk_rays=5000, threads=threads)) as tracer:
            results.append(
                direct_illumination(
                    tracer, points, normals, scene.lights, LightSamplingConfig(seed=seed)
                )
            )
    np.testing.assert_array_equal(results[0][1], results[1][1])
    np.testing.assert_array_equal(results[0][0], results[1][0])
    assert not np.array_equal(results[0][1], results[2][1])


def test_parallelogram_fast_path_matches_the_general_triangle_path(rng):
    """Rectangular lights take a fast path; the general one (any triangle mesh) is its reference."""
    import dataclasses

    from drprep_torch.tracing.light_geometry import LightGeometry

    panel = area_light(quad([0, 1, 0], -UP, 1.0, up=(0, 0, 1)), [2.0, 1.0, 0.5])
    blocker = quad([0.4, 0.6, 0.1], UP, 0.5, up=(0, 0, 1))
    scene = memory_scene({"floor": quad([0, 0, 0], UP, 6.0, up=(0, 0, 1)), "b": blocker}, [panel])
    points = _floor_points(rng, n=3000, extent=1.5)
    normals = np.tile(UP, (len(points), 1))
    fast = LightGeometry.of(panel)
    assert fast.parallelogram is not None
    general = dataclasses.replace(fast, parallelogram=None)
    config = LightSamplingConfig(area_samples=64)
    with RayTracer(scene) as tracer:
        results = [
            direct_illumination(tracer, points, normals, scene.lights, config, geometry={0: g})
            for g in (fast, general)
        ]
    (vis_fast, irr_fast), (vis_general, irr_general) = results
    full = (vis_fast[:, 0] == 1) & (vis_general[:, 0] == 1)
    assert full.mean() > 0.3
    # Unshadowed, both are the closed form.
    np.testing.assert_allclose(irr_fast[full, 0], irr_general[full, 0], rtol=1e-5)
    # In the blocker's shadow both estimate one visible fraction from different samples:
    # per point they differ by sampling noise, on average not at all.
    difference = vis_fast[:, 0] - vis_general[:, 0]
    assert abs(difference.mean()) < 0.005 and np.abs(difference).mean() < 0.05
    assert abs(irr_fast.sum() / irr_general.sum() - 1) < 0.01
    assert ((vis_fast[:, 0] > 0) == (vis_general[:, 0] > 0)).mean() > 0.99


def test_a_directional_light_lights_by_the_cosine_and_is_shadowed(tmp_path):
    """E = E_perp cos(theta) where a shadow ray escapes; an occluder above blocks it."""
    floor = quad([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 4.0)
    roof = quad([1.0, 2.0, 0.0], [0.0, -1.0, 0.0], 1.0)  # over x in [0.5, 1.5]
    direction = np.array([0.0, -1.0, -0.5]) / np.sqrt(1.25)
    sun = DirectionalLight("sun", direction, np.array([2.0, 1.0, 0.5]))
    scene = memory_scene({"floor": floor, "roof": roof}, [sun])
    tracer = RayTracer(scene)
    positions = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, -1.0], [0.0, 0.0, 1.5]])
    normals = np.tile([0.0, 1.0, 0.0], (3, 1))
    visibility, irradiance = direct_illumination(
        tracer, positions, normals, scene.lights, LightSamplingConfig()
    )
    cos = 1 / np.sqrt(1.25)
    # The second point's ray toward the light (+y, +z/2) meets the roof at y = 2, z = 0.
    np.testing.assert_array_equal(visibility[:, 0], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(irradiance[0, 0], cos * sun.irradiance, rtol=1e-6)
    np.testing.assert_allclose(irradiance[1, 0], 0.0)
