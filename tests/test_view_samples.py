"""The other views' samples at the spot an observation's pixel sees, and the masked image
filters of the per-view stage, on the Cornell box and on images with known answers."""

from __future__ import annotations

import numba
import numpy as np
import pytest
import torch

from drprep_torch.colour import luminance
from drprep_torch.stages.image_filters import (
    effective_pixels,
    epanechnikov_window,
    local_guided_fit,
    local_guided_fit_torch,
    local_linear_fit,
    local_linear_fit_torch,
    nonlocal_means,
    nonlocal_means_torch,
)
from drprep_torch.stages.neighbourhoods import NeighbourTables, footprints
from drprep_torch.stages.view_samples import (
    _project,
    aligned_estimate,
    multi_view_estimate,
    multi_view_estimate_torch,
    other_view_pairs,
    other_view_taps,
    pixel_spots,
    tap_luminance,
    tap_means,
)


def test_a_pixel_spot_lies_on_its_points_plane_and_projects_to_the_pixel_centre(cornell_points):
    points = cornell_points
    observations = torch.arange(0, points.num_observations, 7)
    spots = pixel_spots(points, observations)
    point = points.obs_point[observations]
    off_plane = ((spots - points.position[point].double()) * points.normal[point].double()).sum(1)
    assert off_plane.abs().max() < 1e-5
    back = _project(points, points.obs_camera[observations].long(), spots)
    centre = points.obs_pixel[observations].double().floor() + 0.5
    assert (back - centre).abs().max() < 1e-3
    # About half a pixel from the point in the views that were offered the point (where the
    # point lands anywhere in the pixel), none in the camera that made it (at the centre).
    ratio = (spots - points.position[point].double()).norm(dim=1)
    ratio /= footprints(points, observations).double()
    first = points.obs_pixel[observations].frac().sub(0.5).abs().max(dim=1).values < 1e-4
    assert ratio[first].max() < 1e-3
    assert 0.2 < ratio[~first].median() < 0.5
    assert torch.quantile(ratio, 0.99) < 1.0  # beyond: views more grazing than the 4x cap


def test_other_views_are_the_finest_other_cameras_of_the_point(cornell_points):
    points = cornell_points
    tables = NeighbourTables.of(points)
    observations = torch.arange(points.num_observations)
    owner, other = other_view_pairs(points, tables, observations, max_views=2)
    assert (points.obs_point[other] == points.obs_point[observations[owner]]).all()
    assert (other != observations[owner]).all()
    per_owner = torch.bincount(owner, minlength=len(observations))
    expected = (points.obs_count[points.obs_point] - 1).clamp(max=2)
    assert torch.equal(per_owner, expected)


def test_taps_read_other_cameras_same_object_unmixed_pixels_around_the_spot(cornell_points):
    points = cornell_points
    tables = NeighbourTables.of(points)
    observations = torch.arange(0, points.num_observations, 3)
    taps = other_view_taps(points, tables, observations)
    owner = observations[taps.owner]
    assert len(taps.owner) > len(observations)
    assert (points.obs_camera[taps.observation] != points.obs_camera[owner]).all()
    obj = points.object_id[points.obs_point]
    assert (obj[taps.observation] == obj[owner]).all()
    assert not points.obs_mixed[taps.observation].any()
    # Bilinear weights: at most 1 per (owner, camera); every tap within a pixel of the spot.
    key = taps.owner * points.num_cameras + points.obs_camera[taps.observation].long()
    per_view = torch.zeros(int(key.max()) + 1).index_add_(0, key, taps.weight)
    assert per_view.max() <= 1 + 1e-5
    spots = pixel_spots(points, observations)[taps.owner]
    uv = _project(points, points.obs_camera[taps.observation].long(), spots)
    tap_centre = points.obs_pixel[taps.observation].double().floor() + 0.5
    assert (uv - tap_centre).abs().max() <= 1.0 + 1e-6


def test_the_aligned_estimate_of_a_constant_image_is_the_constant(cornell_points):
    points = cornell_points.replace(obs_radiance=torch.full_like(cornell_points.obs_radiance, 2.5))
    tables = NeighbourTables.of(points)
    observations = torch.arange(0, points.num_observations, 5)
    taps = other_view_taps(points, tables, observations)
    noise = torch.full((len(observations),), 0.05, dtype=torch.float64)
    estimate, total = aligned_estimate(points, observations, taps, noise)
    torch.testing.assert_close(estimate, torch.full_like(estimate, 2.5))
    assert (total > 0).float().mean() > 0.5


def test_a_local_plane_reproduces_a_linear_ramp_up_to_the_mask_edge():
    rows, cols = torch.meshgrid(torch.arange(20.0), torch.arange(30.0), indexing="ij")
    ramp = (1.0 + 0.3 * cols - 0.2 * rows).double()[None]
    mask = torch.ones(20, 30, dtype=torch.float64)
    mask[:, 18:] = 0  # another surface: never read
    values = ramp.clone()
    values[:, :, 18:] = 1e6
    fitted, count = local_linear_fit(values, mask, 9, ridge=0.0)
    inside = mask.bool()
    torch.testing.assert_close(fitted[0][inside], ramp[0][inside], atol=1e-6, rtol=1e-6)
    assert count[0, 0] == 25 and count[10, 10] == 81


def test_non_local_means_averages_each_side_of_an_edge_alone(rng):
    height, width = 24, 24
    truth = torch.where(torch.arange(width) < 12, 0.0, 2.0).double().expand(height, width)
    noise = torch.from_numpy(rng.normal(0, 0.1, (3, height, width)))
    values = truth[None] + noise
    mask = torch.ones(height, width, dtype=torch.bool)
    objects = torch.zeros(height, width, dtype=torch.int64)
    objects[:4] = 1  # another object: its pixels are never read by the rest
    values[:, :4] += 10.0
    variance = torch.full((height, width), 0.01, dtype=torch.float64)
    mean, weight = nonlocal_means(values, variance, mask, objects)
    rest = objects == 0
    error = (mean - truth[None])[:, rest]
    assert error.abs().max() < 0.25  # across the edge is a jump of 2: never averaged over it
    assert error.pow(2).mean() < 0.2 * noise[:, rest].pow(2).mean()
    assert (mean[:, 4:] < 5).all()
    assert (weight[mask] > 0).all()


def test_a_guided_pass_averages_what_its_less_noisy_guide_finds_alike(rng):
    """Stripes six pixels wide under noise of 0.5 (the contrast is 1). Compared on the noisy
    values, few patches look like their like; compared on a guide with a tenth of the noise,
    each stripe averages its own pixels and no column is pulled toward the next stripe."""
    height, width = 40, 48
    truth = ((torch.arange(width) // 6) % 2).double().expand(height, width)[None].repeat(3, 1, 1)
    values = truth + torch.from_numpy(rng.normal(0, 0.5, (1, height, width))).expand(3, -1, -1)
    guide = truth + torch.from_numpy(rng.normal(0, 0.05, (1, height, width))).expand(3, -1, -1)
    mask = torch.ones(height, width, dtype=torch.bool)
    objects = torch.zeros(height, width, dtype=torch.int64)
    noisy = torch.full((height, width), 0.25, dtype=torch.float64)
    plain, _ = nonlocal_means(values, noisy, mask, objects)
    clean = torch.full((height, width), 0.0025, dtype=torch.float64)
    guided, weight = nonlocal_means(values, clean, mask, objects, 3, 7, 1.0, guide)
    inner = (slice(None), slice(4, -4), slice(4, -4))
    error = (guided - truth)[inner]
    assert error.pow(2).mean() < 0.1 * (values - truth)[inner].pow(2).mean()
    assert error.pow(2).mean() < 0.45 * (plain - truth)[inner].pow(2).mean()
    # Per column: averaging across an edge would pull the columns beside it by up to 0.5.
    assert error.mean(dim=(0, 1)).abs().max() < 0.25
    assert weight[4:-4, 4:-4].mean() > 15


def test_a_reprojected_guided_pass_averages_more_of_each_tile_and_keeps_its_lines(rng):
    """Slanted grout lines one pixel wide between tiles, each pixel the mean of its coverage
    (as a box filter renders them), under noise of 0.15 in the log. Reprojected, a pixel is
    averaged wherever a patch that holds it finds its like, not only where its own does: the
    tiles' pixels come closer to the truth, and those the lines cross no farther."""
    size, supersample = 48, 8
    rows, cols = (np.mgrid[0 : size * supersample, 0 : size * supersample] + 0.5) / supersample
    u = cols * np.cos(0.3) + rows * np.sin(0.3)
    v = -cols * np.sin(0.3) + rows * np.cos(0.3)
    reflectance = np.where(((u % 12) < 1.0) | ((v % 12) < 1.0), 0.15, 0.8)
    pixels = reflectance.reshape(size, supersample, size, supersample).mean(axis=(1, 3))
    truth = torch.from_numpy(np.log(pixels))
    crossed = torch.from_numpy((pixels > 0.16) & (pixels < 0.79))
    mask = torch.ones(size, size, dtype=torch.bool)
    objects = torch.zeros(size, size, dtype=torch.int64)
    variance = torch.full((size, size), 0.15**2, dtype=torch.float64)
    errors = {False: [], True: []}
    for _ in range(3):
        values = (truth + torch.from_numpy(rng.normal(0, 0.15, (size, size))))[None].repeat(3, 1, 1)
        pilot, first = nonlocal_means(values, variance, mask, objects)
        guided = (values, variance / first.clamp(min=1.0), mask, objects, 3, 7, 1.0, pilot)
        for reproject in (False, True):
            mean, _ = nonlocal_means(*guided, reproject)
            errors[reproject].append((mean[0] - truth).pow(2))
    plain, reprojected = (torch.stack(errors[r]) for r in (False, True))
    assert reprojected[:, ~crossed].mean() < 0.85 * plain[:, ~crossed].mean()
    assert reprojected[:, crossed].mean() < 1.05 * plain[:, crossed].mean()
    assert reprojected.mean() < 0.92 * plain.mean()


def test_the_compiled_multi_view_estimate_is_the_torch_one(textured_points):
    points = textured_points
    tables = NeighbourTables.of(points)
    observations = torch.arange(0, points.num_observations, 2)
    noise = torch.linspace(0.005, 0.2, len(observations), dtype=torch.float64)
    estimate, total = multi_view_estimate(points, tables, observations, noise, 3, 1.2, 1.5)
    expected, expected_total = multi_view_estimate_torch(
        points, tables, observations, noise, 3, 1.2, 1.5
    )
    assert (expected_total > 0).float().mean() > 0.5
    torch.testing.assert_close(estimate, expected, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(total, expected_total, rtol=1e-12, atol=1e-12)


def test_the_compiled_taps_luminance_is_the_listed_taps_mean(textured_points):
    points = textured_points
    tables = NeighbourTables.of(points)
    observations = torch.arange(1, points.num_observations, 3)
    mean, weight = tap_luminance(points, tables, observations, 3, 1.2)
    taps = other_view_taps(points, tables, observations, 3, 1.2)
    expected, expected_weight = tap_means(taps, luminance(points.obs_radiance), len(observations))
    assert (expected_weight > 0.5).float().mean() > 0.5
    torch.testing.assert_close(weight, expected_weight, rtol=1e-9, atol=1e-9)
    # The listed form takes the luminance in float32, the compiled one in float64.
    torch.testing.assert_close(mean, expected, rtol=1e-6, atol=1e-9)
    assert bool((mean[expected_weight == 0] == 0).all())


def _random_image(rng, height, width):
    """Log-like values with an edge, three objects, a ragged mask, varying noise."""
    values = torch.from_numpy(rng.normal(0, 0.2, (3, height, width)))
    values[:, :, width // 2 :] += 1.5
    objects = torch.from_numpy(rng.integers(0, 3, (height, width)) // 2)
    mask = torch.from_numpy(rng.random((height, width)) > 0.15)
    variance = torch.from_numpy(rng.uniform(0.0, 0.05, (height, width)))
    return values, variance, mask, objects


@pytest.mark.parametrize("guided, reproject", [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize(
    "height, width, patch, search",
    [(41, 37, 3, 7), (23, 50, 5, 9), (5, 6, 3, 11), (1, 9, 1, 3), (9, 2, 3, 11), (40, 9, 3, 5)],
)
def test_the_compiled_non_local_means_is_the_torch_one(
    rng, height, width, patch, search, guided, reproject
):
    values, variance, mask, objects = _random_image(rng, height, width)
    guide = values + torch.from_numpy(rng.normal(0, 0.3, values.shape)) if guided else None
    window = (patch, search, 0.5, guide, reproject)
    mean, weight = nonlocal_means(values, variance, mask, objects, *window)
    expected, expected_weight = nonlocal_means_torch(values, variance, mask, objects, *window)
    torch.testing.assert_close(mean, expected, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(weight, expected_weight, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("reproject", [False, True])
def test_the_compiled_non_local_means_does_not_depend_on_the_thread_count(rng, reproject):
    values, variance, mask, objects = _random_image(rng, 70, 40)
    threads = numba.get_num_threads()
    results = []
    for count in sorted({1, threads}):
        numba.set_num_threads(count)
        try:
            window = (3, 7, 0.35, None, reproject)
            results.append(nonlocal_means(values, variance, mask, objects, *window))
        finally:
            numba.set_num_threads(threads)
    for mean, weight in results[1:]:
        assert torch.equal(mean, results[0][0]) and torch.equal(weight, results[0][1])


@pytest.mark.parametrize("height, width, window, ridge", [(30, 41, 9, 1e-2), (7, 5, 9, 0.5)])
def test_the_compiled_local_plane_is_the_torch_one(rng, height, width, window, ridge):
    values, _, mask, _ = _random_image(rng, height, width)
    fitted, count = local_linear_fit(values, mask.double(), window, ridge)
    expected, expected_count = local_linear_fit_torch(values, mask.double(), window, ridge)
    torch.testing.assert_close(fitted, expected, rtol=1e-9, atol=1e-9)
    assert torch.equal(count, expected_count)


def test_a_guided_fit_reproduces_a_lobe_on_a_ramp_that_a_plane_flattens():
    """A field that is ``a + b guide + plane`` is read back exactly by the guided fit (no
    ridge), up to the mask's edge; a plane over the same window misses the lobe's peak."""
    rows, cols = torch.meshgrid(torch.arange(24.0), torch.arange(32.0), indexing="ij")
    lobe = torch.exp(-((cols - 12) ** 2 + (rows - 11) ** 2) / 8.0).double()
    field = (0.5 + 0.02 * cols - 0.01 * rows + 3.0 * lobe).double()[None].repeat(3, 1, 1)
    mask = torch.ones(24, 32, dtype=torch.float64)
    mask[:, 26:] = 0
    values = field.clone()
    values[:, :, 26:] = 1e6
    fitted, count = local_guided_fit(values, lobe, mask, 13, ridge=0.0)
    inside = mask.bool()
    torch.testing.assert_close(fitted[:, inside], field[:, inside], atol=1e-5, rtol=1e-5)
    assert count[12, 12] == 169 and count[0, 0] == 49
    plane, _ = local_linear_fit(values, mask, 13, ridge=0.0)
    assert float(field[0, 11, 12] - plane[0, 11, 12]) > 1.0


def test_the_epanechnikov_window_averages_more_pixels_than_a_box_of_its_core():
    """13 x 13 Epanechnikov weights: zero at the corners, 1 at the centre, and worth about 115
    equal pixels, more than a 9 x 9 box's 81."""
    weights = epanechnikov_window(13)
    assert weights[6, 6] == 1 and weights[0, 0] == 0
    assert 110 < effective_pixels(weights) < 120
    assert effective_pixels(torch.ones(9, 9)) == pytest.approx(81)


@pytest.mark.parametrize("height, width, ridge, guide_ridge", [(30, 41, 1e-2, 0.1), (7, 5, 0.5, 0)])
def test_the_compiled_guided_fit_is_the_torch_one(rng, height, width, ridge, guide_ridge):
    values, _, mask, _ = _random_image(rng, height, width)
    guide = torch.from_numpy(rng.random((height, width)))
    fitted, count = local_guided_fit(values, guide, mask.double(), 13, ridge, guide_ridge)
    expected, expected_count = local_guided_fit_torch(
        values, guide, mask.double(), 13, ridge, guide_ridge
    )
    torch.testing.assert_close(fitted, expected, rtol=1e-9, atol=1e-9)
    assert torch.equal(count, expected_count)
