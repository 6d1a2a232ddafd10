"""Mixed pixels: pixels whose footprint straddles two surfaces.

Such a pixel's radiance blends an object with another (or with the background), or two faces
across a crease; averaged with one side's neighbours it biases them, and it is a poor training
target. It is found from the hit buffers alone: a pixel is mixed when one of its 8 neighbours
hits another object (a light or nothing counts as another object), or when the normal turns
by more than ``crease_angle`` between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import is_real, require
from ..points import CameraView, DRPoints
from .neighbourhoods import observation_pixels
from .pixel_kernels import mixed_pixel_mask_kernel


@dataclass(frozen=True)
class MixedPixelConfig:
    """Attributes:
    crease_angle: radians; normals of neighbouring pixels that differ by more mark a crease.
    """

    crease_angle: float = math.radians(30.0)

    def __post_init__(self) -> None:
        angle = self.crease_angle
        require(
            is_real(angle) and 0 < angle <= math.pi, "crease_angle", "in (0, pi] radians", angle
        )

    @property
    def cos_crease(self) -> float:
        """Normals whose cosine exceeds this are on one face (no crease between them)."""
        return math.cos(self.crease_angle)


def mixed_pixel_mask(view: CameraView, config: MixedPixelConfig | None = None) -> torch.Tensor:
    """``(H, W) bool``: the pixel's 3x3 neighbourhood holds another object or a crease
    (compiled on the CPU; :func:`mixed_pixel_mask_torch` elsewhere)."""
    config = config or MixedPixelConfig()
    if view.object_id.device.type != "cpu":
        return mixed_pixel_mask_torch(view, config)
    mask = mixed_pixel_mask_kernel(
        view.object_id.numpy(),
        np.ascontiguousarray(view.normal.numpy(), np.float32),
        config.cos_crease,
    )
    return torch.from_numpy(mask)


def mixed_pixel_mask_torch(view: CameraView, config: MixedPixelConfig) -> torch.Tensor:
    """:func:`mixed_pixel_mask` in plain torch (any device)."""
    objects = view.object_id.long()
    normals = view.normal
    h, w = objects.shape
    padded_objects = torch.nn.functional.pad(
        objects[None, None].float(), (1, 1, 1, 1), mode="replicate"
    )[0, 0]
    padded_normals = torch.nn.functional.pad(
        normals.permute(2, 0, 1)[None], (1, 1, 1, 1), mode="replicate"
    )[0]
    mixed = torch.zeros(h, w, dtype=torch.bool, device=objects.device)
    cos_crease = config.cos_crease
    for dy in range(3):
        for dx in range(3):
            if dy == dx == 1:
                continue
            other = padded_objects[dy : dy + h, dx : dx + w]
            mixed |= other != objects
            cos = (padded_normals[:, dy : dy + h, dx : dx + w] * normals.permute(2, 0, 1)).sum(0)
            mixed |= cos < cos_crease
    return mixed & (objects >= 0)


def detect_mixed(points: DRPoints, config: MixedPixelConfig | None = None) -> DRPoints:
    """Flag ``obs_mixed``: the observation's pixel is mixed."""
    points.require_views("mixed-pixel detection")
    masks = torch.cat([mixed_pixel_mask(view, config).reshape(-1) for view in points.views])
    offset = torch.zeros(len(points.views) + 1, dtype=torch.int64)
    offset[1:] = torch.cumsum(points.image_sizes[:, 0] * points.image_sizes[:, 1], 0)
    return points.replace(obs_mixed=masks[observation_pixels(points, offset)])


class DetectMixedPixels:
    """Transform: :func:`detect_mixed` with a fixed configuration."""

    def __init__(self, config: MixedPixelConfig | None = None) -> None:
        self.config = config or MixedPixelConfig()

    def __call__(self, points: DRPoints) -> DRPoints:
        return detect_mixed(points, self.config)

    def __repr__(self) -> str:
        return f"DetectMixedPixels({self.config})"
