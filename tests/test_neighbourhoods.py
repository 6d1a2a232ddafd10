"""Neighbourhoods: the compiled kernels agree with the plain-torch reference, and the work per
point is bounded."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from drprep_torch.colour import luminance
from drprep_torch.stages.denoising import (
    DenoiseConfig,
    irradiance_fit,
    irradiance_fit_torch,
    view_weight,
)
from drprep_torch.stages.formation_kernels import order_by_point_kernel
from drprep_torch.stages.neighbourhoods import (
    NeighbourhoodConfig,
    NeighbourTables,
    gather,
    z_order,
)
from drprep_torch.stages.noise import NoiseConfig, luminance_summary, luminance_summary_torch


def test_luminance_summary_kernel_equals_the_torch_reference(cornell_points):
    config = NoiseConfig()
    tables = NeighbourTables.of(cornell_points)
    y = luminance(cornell_points.obs_radiance)
    fast = luminance_summary(cornell_points, tables, config, y)
    slow = luminance_summary_torch(cornell_points, tables, config, y)
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a.double(), b.double(), rtol=1e-5, atol=1e-6, equal_nan=True)


def test_irradiance_fit_kernel_equals_the_torch_reference(cornell_points):
    config = DenoiseConfig()
    tables = NeighbourTables.of(cornell_points)
    weight = view_weight(cornell_points, config) * torch.where(cornell_points.obs_noisy, 0.5, 1.0)
    irradiance = luminance(cornell_points.irradiance.sum(dim=1)).clamp(min=1e-30)
    ratio = torch.ones(cornell_points.num_observations)
    ratio[::7] = torch.linspace(0.2, 3.0, len(ratio[::7]))  # as on hard shadow edges
    fast = irradiance_fit(cornell_points, tables, config, weight, irradiance, ratio)
    slow = irradiance_fit_torch(cornell_points, tables, config, weight, irradiance, ratio)
    assert torch.isfinite(fast[0]).all(dim=1).float().mean() > 0.99
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, equal_nan=True)


def test_gathering_stops_after_the_window_that_reaches_max_neighbours(cornell_points):
    full = NeighbourhoodConfig()
    bounded = dataclasses.replace(full, max_neighbours=20)
    n = cornell_points.num_points
    for config in (full, bounded):
        tables = NeighbourTables.of(cornell_points)
        nb = gather(tables, config, 0, n)
        counts = torch.bincount(nb.point, minlength=n)
        assert int(counts.max()) < config.max_neighbours + (2 * config.window + 1) ** 2
        if config is full:
            full_counts = counts
    # Points whose first window already has 20 neighbours keep only that window.
    assert (counts <= full_counts).all() and (counts < full_counts).any()
    seen_by_many = cornell_points.obs_count >= 2
    assert (
        counts[seen_by_many] >= torch.minimum(full_counts[seen_by_many], torch.tensor(20))
    ).all()


def test_points_are_visited_best_view_first(cornell_points):
    from drprep_torch.stages.neighbourhoods import footprints

    tables = NeighbourTables.of(cornell_points)
    point = cornell_points.obs_point[tables.visit]
    assert torch.equal(point, torch.sort(point).values)  # grouped by point, in CSR order
    footprint = footprints(cornell_points)[tables.visit]
    same_point = point[1:] == point[:-1]
    assert (footprint[1:][same_point] >= footprint[:-1][same_point]).all()


def test_z_order_is_a_permutation_that_steps_to_a_nearby_point():
    side = 64
    grid = torch.stack(torch.meshgrid(*[torch.arange(side)] * 2, indexing="ij"), -1)
    plane = torch.cat([grid.reshape(-1, 2).float(), torch.zeros(side * side, 1)], dim=1)
    position = plane[torch.randperm(len(plane), generator=torch.Generator().manual_seed(0))]
    order = z_order(position)
    assert torch.equal(torch.sort(order).values, torch.arange(len(position)))
    steps = torch.linalg.norm(position[order][1:] - position[order][:-1], dim=1)
    # A Z-order curve over a grid mostly steps to an adjacent cell and seldom jumps far.
    assert float(steps.median()) == 1.0 and float(steps.mean()) < 2.0
    assert float(torch.linalg.norm(position[1:] - position[:-1], dim=1).mean()) > 10.0
    # Points at one position are ties, left in index order.
    twice = z_order(torch.cat([position, position]))
    assert (twice.view(-1, 2)[:, 0] < twice.view(-1, 2)[:, 1]).all()


def test_the_kernels_results_do_not_depend_on_the_visiting_order(cornell_points):
    tables = NeighbourTables.of(cornell_points)
    assert not torch.equal(tables.order, torch.arange(cornell_points.num_points))
    shuffle = torch.randperm(cornell_points.num_points, generator=torch.Generator().manual_seed(1))
    shuffled = dataclasses.replace(tables, order=shuffle)
    noise, y = NoiseConfig(), luminance(cornell_points.obs_radiance)
    fit = DenoiseConfig()
    weight = view_weight(cornell_points, fit)
    irradiance = luminance(cornell_points.irradiance.sum(dim=1)).clamp(min=1e-30)
    ratio = torch.ones(cornell_points.num_observations)
    results = [
        (
            *luminance_summary(cornell_points, t, noise, y),
            *irradiance_fit(cornell_points, t, fit, weight, irradiance, ratio),
        )
        for t in (tables, shuffled)
    ]
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)


def test_mixed_pixel_kernel_equals_the_torch_reference(cornell_points):
    from drprep_torch.stages.mixed_pixels import (
        MixedPixelConfig,
        mixed_pixel_mask,
        mixed_pixel_mask_torch,
    )

    for view in cornell_points.views:
        fast = mixed_pixel_mask(view)
        assert torch.equal(fast, mixed_pixel_mask_torch(view, MixedPixelConfig()))
        assert 0 < int(fast.sum()) < fast.numel()


def test_observations_grouped_by_point_as_a_stable_sort_on_point_then_camera():
    rng = np.random.default_rng(3)
    points, cameras = 5_000, 40
    pairs = rng.choice(points * cameras, 60_000, replace=False)  # one observation per camera
    rng.shuffle(pairs)
    point, camera = (pairs // cameras).astype(np.int64), (pairs % cameras).astype(np.int32)
    order, offsets = order_by_point_kernel(point, camera, points + 3)  # three points with none
    np.testing.assert_array_equal(order, np.argsort(point * cameras + camera, kind="stable"))
    counts = np.bincount(point, minlength=points + 3)
    np.testing.assert_array_equal(offsets, np.concatenate([[0], np.cumsum(counts)]))


def test_painting_puts_each_observation_at_its_own_pixel(cornell_points):
    for c in range(len(cornell_points.camera_names)):
        index, row, column = cornell_points.observations_in(c)
        painted = cornell_points.paint(c, torch.arange(cornell_points.num_observations))
        assert (cornell_points.obs_camera[index] == c).all()
        xy = cornell_points.obs_pixel[index].floor().long()
        assert torch.equal(row, xy[:, 1]) and torch.equal(column, xy[:, 0])
        assert torch.equal(painted[row, column], index)
        assert int((cornell_points.views[c].point >= 0).sum()) >= index.numel()
