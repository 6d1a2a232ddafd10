"""The texture filter's per-camera steps: compiled on the CPU, the same values as their torch
forms, on the textured fixture's cameras."""

from __future__ import annotations

import torch

from drprep_torch.colour import luminance
from drprep_torch.stages.neighbourhoods import NeighbourTables
from drprep_torch.stages.texture_filter import (
    TextureInputs,
    camera_images,
    camera_images_torch,
    camera_values,
    camera_values_torch,
)
from drprep_torch.stages.view_filters import held_by


def _inputs(points, rng) -> TextureInputs:
    """The fixture's tables, with made-up estimates, taps, noise and floors."""
    tables = NeighbourTables.of(points)
    m, n, objects = points.num_observations, points.num_points, len(points.object_names)
    scale = torch.from_numpy(rng.uniform(0.5, 1.5, (m, 1))).float()
    return TextureInputs(
        obs_map=tables.obs_map,
        cam_offset=tables.cam_offset,
        image_sizes=points.image_sizes,
        on_target=torch.from_numpy(rng.random(m) < 0.7),
        aligned=points.obs_radiance * scale,
        tap_total=torch.from_numpy(rng.uniform(0.0, 4.0, m)).float(),
        obs_point=points.obs_point,
        obs_pixel=points.obs_pixel,
        obs_mixed=points.obs_mixed,
        obs_radiance=points.obs_radiance,
        object_id=points.object_id,
        irradiance=luminance(points.irradiance.sum(dim=1)).double(),
        noise=torch.from_numpy(rng.uniform(1e-3, 0.1, n)),
        floor=torch.from_numpy(rng.uniform(1e-3, 1e-2, objects)),
    )


def test_the_compiled_images_and_values_of_a_camera_are_the_torch_ones(textured_points, rng):
    inputs = _inputs(textured_points, rng)
    for c in range(textured_points.num_cameras):
        index = held_by(inputs.obs_map, inputs.cam_offset, c)
        mine = index[inputs.on_target[index]]
        images = camera_images(inputs, c, mine, 4)
        expected = camera_images_torch(inputs, c, mine, 4)
        for got, want in zip(images, expected, strict=True):
            assert got.dtype == want.dtype and got.shape == want.shape
            torch.testing.assert_close(got, want, rtol=1e-12, atol=0)
        values, _, _, mask, row, col = expected
        assert int(mask.sum()) == len(mine) > 1000
        # A filtered image a little off the input, and some targets with no weight.
        mean = values + torch.from_numpy(rng.normal(0.0, 0.3, values.shape))
        weight = mask.double() * torch.from_numpy(rng.uniform(1.0, 9.0, mask.shape))
        weight[row[::7], col[::7]] = 0.0
        got = camera_values(inputs, mine, row, col, mean, weight, 2.0)
        want = camera_values_torch(inputs, mine, row, col, mean, weight, 2.0)
        assert got.dtype == torch.float32 and bool((got >= 0).all())
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-9)
        # The targets with no weight keep their aligned estimate.
        torch.testing.assert_close(got[::7], inputs.aligned[mine[::7]].clamp(min=0))
