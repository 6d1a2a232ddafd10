"""Luminance and CIE 1931 chromaticity of linear Rec.709 RGB radiance.

``Y = 0.2126 R + 0.7152 G + 0.0722 B`` times the scene's ``luminance_scale``; chromaticity is
``(x, y) = (X, Y) / (X + Y + Z)`` of kornia's linear-RGB-to-XYZ conversion.
"""

from __future__ import annotations

import kornia
import torch

#: Rec.709 / sRGB luminance weights of linear RGB.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)


def luminance(rgb: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """``(..., 3)`` linear RGB -> ``(...)`` luminance, times ``scale``.

    Written as elementwise products and sums in a fixed order rather than a matrix product:
    each element is then rounded the same way on every machine and whatever the tensor's
    shape (a BLAS product picks its kernel, and so its rounding, by CPU and by size), which
    is what makes a ranking by luminance reproducible.
    """
    wr, wg, wb = LUMINANCE_WEIGHTS
    y = rgb[..., 0] * wr + rgb[..., 1] * wg + rgb[..., 2] * wb
    return y if scale == 1.0 else y * scale  # the stages' (M,) calls keep one pass fewer


def chromaticity(rgb: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` linear RGB -> ``(..., 2)`` CIE 1931 xy; NaN where the colour is black."""
    shape = rgb.shape[:-1]
    channels_first = rgb.reshape(-1, 3).T.reshape(1, 3, -1, 1)
    xyz = kornia.color.rgb_to_xyz(channels_first).reshape(3, -1).T
    total = xyz.sum(dim=-1, keepdim=True)
    return (xyz[:, :2] / total).reshape(*shape, 2)
