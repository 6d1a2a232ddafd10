"""Neighbourhoods: the compiled kernels agree with the plain-torch reference, and the work per
point is bounded."""

from __future__ import annotations

import dataclasses

import torch

from drprep_torch.colour import luminance
from drprep_torch.denoising import DenoiseConfig, _weighted_average_kernel, weighted_average_torch
from drprep_torch.neighbourhoods import NeighbourhoodConfig, NeighbourTables, gather
from drprep_torch.noise import NoiseConfig, luminance_summary, luminance_summary_torch


def test_luminance_summary_kernel_equals_the_torch_reference(cornell_points):
    config = NoiseConfig()
    tables = NeighbourTables.of(cornell_points, config.neighbourhood)
    y = luminance(cornell_points.obs_radiance)
    fast = luminance_summary(cornell_points, tables, config, y)
    slow = luminance_summary_torch(cornell_points, tables, config, y)
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a.double(), b.double(), rtol=1e-5, atol=1e-6, equal_nan=True)


def test_weighted_average_kernel_equals_the_torch_reference(cornell_points):
    config = DenoiseConfig()
    tables = NeighbourTables.of(cornell_points, config.neighbourhood)
    weight = torch.where(cornell_points.obs_noisy, 0.5, 1.0)
    log_e = torch.log(luminance(cornell_points.irradiance.sum(dim=1)).clamp(min=1e-30))
    fast = _weighted_average_kernel(cornell_points, tables, config, weight, log_e)
    slow = weighted_average_torch(cornell_points, tables, config, weight, log_e)
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-9)


def test_gathering_stops_after_the_window_that_reaches_max_neighbours(cornell_points):
    full = NeighbourhoodConfig()
    bounded = dataclasses.replace(full, max_neighbours=20)
    n = cornell_points.num_points
    for config in (full, bounded):
        tables = NeighbourTables.of(cornell_points, config)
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
    from drprep_torch.neighbourhoods import footprints

    tables = NeighbourTables.of(cornell_points, NeighbourhoodConfig())
    point = cornell_points.obs_point[tables.visit]
    assert torch.equal(point, torch.sort(point).values)  # grouped by point, in CSR order
    footprint = footprints(cornell_points)[tables.visit]
    same_point = point[1:] == point[:-1]
    assert (footprint[1:][same_point] >= footprint[:-1][same_point]).all()


def test_mixed_pixel_kernel_equals_the_torch_reference(cornell_points):
    from drprep_torch.mixed_pixels import MixedPixelConfig, mixed_pixel_mask, mixed_pixel_mask_torch

    for view in cornell_points.views:
        fast = mixed_pixel_mask(view)
        assert torch.equal(fast, mixed_pixel_mask_torch(view, MixedPixelConfig()))
        assert 0 < int(fast.sum()) < fast.numel()
