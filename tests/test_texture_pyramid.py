"""A texture fitted as the sum of its pyramid's levels."""

from __future__ import annotations

import pytest
import torch

from drprep_torch.training.texture_pyramid import (
    TexturePyramid,
    level_shapes,
    most_levels,
    upsampled,
)


def test_levels_halve_rounding_up_down_to_one_texel():
    assert level_shapes(256, 192, 3) == [(256, 192), (128, 96), (64, 48)]
    assert level_shapes(5, 3, 4) == [(5, 3), (3, 2), (2, 1), (1, 1)]
    assert most_levels(256, 256) == 9  # 256, 128, ..., 1
    assert most_levels(5, 3) == 4  # 5, 3, 2, 1 along the longer side
    assert level_shapes(5, 3, most_levels(5, 3))[-1] == (1, 1)
    assert most_levels(1, 1) == 1


def test_levels_past_one_texel_count_as_down_to_one_texel():
    pyramid = TexturePyramid(torch.rand(8, 8, 3), 10, 0.05, (0.0, 1.0))
    assert [tuple(level.shape[:2]) for level in pyramid.levels] == level_shapes(8, 8, 4)


def test_an_upsampled_constant_level_is_the_same_constant():
    level = torch.full((3, 2, 3), 0.25)
    assert torch.equal(upsampled(level, 9, 5), torch.full((9, 5, 3), 0.25))


def test_the_pyramid_starts_at_its_texels():
    texels = torch.rand(16, 12, 3)
    pyramid = TexturePyramid(texels, 4, 0.05, (0.0, 1.0))
    assert torch.equal(pyramid.texels().detach(), texels)


def test_one_level_steps_as_adam_on_the_texels():
    torch.manual_seed(0)
    texels = torch.rand(8, 8, 3) * 0.5 + 0.25
    gradients = [torch.randn(8, 8, 3) for _ in range(5)]
    pyramid = TexturePyramid(texels, 1, 0.01, (0.0, 1.0))
    plain = texels.clone().requires_grad_(True)
    adam = torch.optim.Adam([plain], lr=0.01)
    for gradient in gradients:
        stepped = pyramid.step(gradient, 0.01)
        plain.grad = gradient.clone()
        adam.step()
    torch.testing.assert_close(stepped, plain.detach())


def test_a_gradient_on_one_texel_moves_the_whole_texture_through_the_coarse_levels():
    texels = torch.full((32, 32, 3), 0.5)
    gradient = torch.zeros(32, 32, 3)
    gradient[3, 4] = 1.0  # the loss falls as this texel darkens
    plain = TexturePyramid(texels, 1, 0.05, (0.0, 1.0)).step(gradient, 0.05)
    assert int((plain != 0.5).any(-1).sum()) == 1
    pyramid = TexturePyramid(texels, most_levels(32, 32), 0.05, (0.0, 1.0))
    stepped = pyramid.step(gradient, 0.05)
    assert bool((stepped < 0.5).all())  # the far corner too
    assert float(stepped[3, 4, 0]) < float(stepped[31, 31, 0])  # most where it was read


def test_a_step_out_of_the_bounds_keeps_the_sum_at_the_clipped_texels():
    texels = torch.full((8, 8, 1), 0.02)
    pyramid = TexturePyramid(texels, 3, 0.05, (0.0, 1.0))
    stepped = pyramid.step(torch.ones(8, 8, 1), 0.05)  # pushes every texel below 0
    assert bool((stepped == 0.0).all())
    torch.testing.assert_close(pyramid.texels().detach(), stepped, atol=1e-7, rtol=0)


def test_the_smoothness_prior_is_stepped_with_the_levels():
    texels = torch.zeros(8, 8, 1)
    texels[4, 4] = 1.0
    smooth = TexturePyramid(texels, 1, 0.05, (0.0, 1.0)).step(torch.zeros(8, 8, 1), 0.05, 1.0)
    assert float(smooth[4, 4, 0]) < 1.0 and float(smooth[4, 5, 0]) > 0.0


def test_texels_that_are_not_a_texture_are_refused():
    with pytest.raises(ValueError, match=r"\(H, W, C\)"):
        TexturePyramid(torch.zeros(8, 8), 2, 0.05, (0.0, 1.0))
