"""A texture fitted as a pyramid: the sum of images at halving resolutions.

A selection of a tenth of the rays reads a tenth of a texture's texels; the others are known
only through their neighbours. Adam moves each fitted value by about its rate a step, so a
smoothness prior on the texels spreads what the rays see by about one texel a step, and a
texture 256 texels wide takes hundreds of steps to fill. Fitted as a pyramid instead (the
texels are the sum of levels, level ``l`` of ``ceil(H / 2^l) x ceil(W / 2^l)``, upsampled),
every ray's gradient reaches the coarse levels, each of whose values covers ``4^l`` texels:
the texture's mean and its broad variation settle within a few steps, and the finer levels
add the detail where rays see it. This is the preconditioning of coarse-to-fine texture
fitting without a schedule: every level is fitted from the first step. The sum is built
coarse to fine, as a Laplacian pyramid is rebuilt: each partial sum upsampled to the next
level's size and that level added.

The texels are what the renderer reads; the levels are what Adam steps. Bounds apply to the
texels: a step that takes one out of them moves the finest level by the difference, so the
sum stays the clipped texture.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .parameters import texture_smoothness


def level_shapes(height: int, width: int, levels: int) -> list[tuple[int, int]]:
    """``(h, w)`` of each level, finest first: ``ceil`` halvings, never under one texel."""
    shapes = []
    for level in range(levels):
        step = 2**level
        shapes.append((max(-(-height // step), 1), max(-(-width // step), 1)))
    return shapes


def most_levels(height: int, width: int) -> int:
    """Levels down to one texel along the texture's longer side."""
    return (max(height, width, 1) - 1).bit_length() + 1


def upsampled(level: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``level: (h, w, C)`` bilinearly resized to ``(height, width, C)`` (texel centres
    aligned as a resize aligns them, so a constant level stays constant)."""
    if level.shape[:2] == (height, width):
        return level
    image = level.permute(2, 0, 1).unsqueeze(0)
    resized = F.interpolate(image, size=(height, width), mode="bilinear", align_corners=False)
    return resized.squeeze(0).permute(1, 2, 0)


class TexturePyramid:
    """One texture's pyramid and its Adam.

    Args:
        texels: ``(H, W, C) float32`` the start; it becomes the finest level, the coarser ones
            start at zero, so the sum starts at ``texels``.
        levels: how many (1: the texels alone, as a plain fit); at most down to one texel
            (:func:`most_levels`), more count as that many.
        rate: Adam's learning rate, shared by the levels, so a texel may move by up to
            ``levels * rate`` in a step where every level's gradient agrees.
        bounds: ``(low, high)`` the texels are kept inside.
    """

    def __init__(
        self, texels: torch.Tensor, levels: int, rate: float, bounds: tuple[float, float]
    ) -> None:
        if texels.dim() != 3:
            raise ValueError(f"a texture's texels are (H, W, C), got shape {tuple(texels.shape)}")
        height, width, channels = texels.shape
        self.size, self.bounds = (height, width), bounds
        shapes = level_shapes(height, width, min(levels, most_levels(height, width)))
        finest = texels.detach().to(torch.float32).clone()
        self.levels = [finest.requires_grad_(True)]
        self.levels += [
            finest.new_zeros(h, w, channels).requires_grad_(True) for h, w in shapes[1:]
        ]
        self.optimizer = torch.optim.Adam(self.levels, lr=rate, foreach=True)

    def texels(self) -> torch.Tensor:
        """``(H, W, C)`` the sum of the levels (differentiable with respect to them), each
        coarser sum upsampled to the next level's size: the cost of a few full-size images."""
        total = self.levels[-1]
        for level in reversed(self.levels[:-1]):
            total = upsampled(total, *level.shape[:2]) + level
        return total

    def step(self, gradient: torch.Tensor, rate: float, smoothness: float = 0.0) -> torch.Tensor:
        """One Adam step of the levels from ``gradient: (H, W, C)``, the loss's with respect
        to the texels, plus ``smoothness`` times the prior's (:func:`texture_smoothness`).
        Returns the new texels, inside the bounds."""
        for group in self.optimizer.param_groups:
            group["lr"] = rate
        self.optimizer.zero_grad(set_to_none=True)
        texels = self.texels()
        surrogate = (texels * gradient.reshape(texels.shape)).sum()
        if smoothness > 0:
            surrogate = surrogate + smoothness * texture_smoothness(texels)
        surrogate.backward()
        self.optimizer.step()
        with torch.no_grad():
            texels = self.texels()
            clipped = texels.clamp(*self.bounds)
            self.levels[0] += clipped - texels
        return clipped
