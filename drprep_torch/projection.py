"""Pinhole projection and pixel footprints, the one place they are written.

Cameras are stored as OpenCV camera-to-world matrices ``to_world: (4, 4)`` (columns x right,
y down, z forward; the last column the centre) and intrinsics ``(fx, fy, cx, cy)`` in pixels.
Two forms of each formula live here:

- torch (:func:`project`, :func:`pixel_footprints`), batched over any device;
- scalar compiled helpers (:func:`camera_coordinates`, :func:`pixel_coordinates`,
  :func:`pixel_footprint`) that the numba kernels call per item. They are generic over the
  dtype of what they are given, so a kernel fed float32 tables computes in float32 as the
  torch form does, and one fed float64 in float64.

The tests hold the two forms equal.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
import torch

from .compiled import NUMBA_OPTIONS

#: Oblique views widen a pixel's footprint by 1 / cos(view angle), capped at this factor.
MAX_FOOTPRINT_STRETCH = 4.0

#: Depth below which a projected point is taken at this depth (behind the camera, the
#: projection is meaningless; this only keeps the division finite).
MIN_DEPTH = 1e-12


class CameraArrays(NamedTuple):
    """The cameras as the compiled kernels read them."""

    to_world: np.ndarray  # (C, 4, 4) camera-to-world, OpenCV axes
    intrinsics: np.ndarray  # (C, 4) fx, fy, cx, cy

    @classmethod
    def of(cls, to_world: torch.Tensor, intrinsics: torch.Tensor, dtype=None) -> CameraArrays:
        """From ``(C, 4, 4)`` and ``(C, 4)`` CPU tensors, in ``dtype`` (default: theirs)."""
        return cls(
            np.ascontiguousarray(to_world.numpy(), dtype=dtype),
            np.ascontiguousarray(intrinsics.numpy(), dtype=dtype),
        )


def project(
    to_world: torch.Tensor, intrinsics: torch.Tensor, world: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Continuous pixel coordinates of world points, each in its own camera.

    Args:
        to_world: ``(k, 4, 4)`` camera-to-world (OpenCV axes). intrinsics: ``(k, 4)``
            ``fx, fy, cx, cy``. world: ``(k, 3)``.

    Returns:
        ``pixels: (k, 2)`` ``(x, y)`` and ``depth: (k,)`` along the optical axis; where
        ``depth <= 0`` (behind the camera) ``pixels`` is meaningless.
    """
    local = torch.einsum("kji,kj->ki", to_world[:, :3, :3], world - to_world[:, :3, 3])
    depth = local[:, 2]
    safe = depth.clamp(min=MIN_DEPTH)
    fx, fy, cx, cy = intrinsics.unbind(1)
    return torch.stack([fx * local[:, 0] / safe + cx, fy * local[:, 1] / safe + cy], 1), depth


def pixel_footprints(
    position: torch.Tensor,
    normal: torch.Tensor,
    to_world: torch.Tensor,
    focal: torch.Tensor,
    max_stretch: float = MAX_FOOTPRINT_STRETCH,
) -> torch.Tensor:
    """``(k,)`` world size of a pixel at surface points: ``depth / focal``, widened by
    ``1 / cos`` of the view angle up to ``max_stretch`` times.

    Args:
        position, normal: ``(k, 3)`` the points and their unit normals. to_world:
            ``(k, 4, 4)`` the camera each is seen from. focal: ``(k,)`` its ``fx``.
    """
    to_camera = to_world[:, :3, 3] - position
    depth = (-to_camera * to_world[:, :3, 2]).sum(dim=1)
    distance = torch.linalg.norm(to_camera, dim=1)
    cos_view = ((normal * to_camera).sum(dim=1) / distance).clamp(min=1.0 / max_stretch)
    return depth / focal / cos_view


# The helpers take the whole camera table and an index rather than one camera's rows: a
# kernel calls them per observation, and indexing in place is cheaper than a view per call.


@numba.njit(**NUMBA_OPTIONS)
def camera_coordinates(to_world, c, x, y, z):
    """The world point ``(x, y, z)`` in the axes of camera ``c`` of ``to_world: (C, 4, 4)``:
    ``(right, down, depth)``."""
    ex, ey, ez = x - to_world[c, 0, 3], y - to_world[c, 1, 3], z - to_world[c, 2, 3]
    right = ex * to_world[c, 0, 0] + ey * to_world[c, 1, 0] + ez * to_world[c, 2, 0]
    down = ex * to_world[c, 0, 1] + ey * to_world[c, 1, 1] + ez * to_world[c, 2, 1]
    depth = ex * to_world[c, 0, 2] + ey * to_world[c, 1, 2] + ez * to_world[c, 2, 2]
    return right, down, depth


@numba.njit(**NUMBA_OPTIONS)
def pixel_coordinates(intrinsics, c, right, down, depth):
    """Continuous pixel ``(x, y)`` of camera ``c``'s coordinates, ``intrinsics: (C, 4)``
    ``fx, fy, cx, cy``; ``depth`` must be positive."""
    return (
        intrinsics[c, 0] * right / depth + intrinsics[c, 2],
        intrinsics[c, 1] * down / depth + intrinsics[c, 3],
    )


@numba.njit(**NUMBA_OPTIONS)
def pixel_footprint(to_world, c, focal, px, py, pz, nx, ny, nz, max_stretch):
    """:func:`pixel_footprints` of one point ``p`` with normal ``n`` in camera ``c`` of
    ``to_world: (C, 4, 4)``, of focal length ``focal``."""
    tx, ty, tz = to_world[c, 0, 3] - px, to_world[c, 1, 3] - py, to_world[c, 2, 3] - pz
    depth = -(tx * to_world[c, 0, 2] + ty * to_world[c, 1, 2] + tz * to_world[c, 2, 2])
    distance = math.sqrt(tx * tx + ty * ty + tz * tz)
    cos_view = (nx * tx + ny * ty + nz * tz) / distance
    return depth / focal / max(cos_view, 1.0 / max_stretch)
