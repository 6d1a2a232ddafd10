"""Compiled loops of point formation (numba): where new points land in a camera, and the
observations grouped by point at the end.

Each parallel loop writes only its own item's outputs, so results do not depend on the number
of threads.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..compiled import NUMBA_OPTIONS
from ..projection import camera_coordinates, pixel_coordinates


class NewPoints(NamedTuple):
    """The points a camera just formed, gathered once for every camera they are offered to."""

    ids: np.ndarray  # (n,) int64
    position: np.ndarray  # (n, 3) float32
    normal: np.ndarray  # (n, 3) float32, toward the lit side
    object_id: np.ndarray  # (n,) int32
    origin: np.ndarray  # (n, 3) float32, offset off the surface for visibility rays
    normal_dot_position: np.ndarray  # (n,) float32, so facing a camera is one mat-vec


class PixelBuffers(NamedTuple):
    """One camera's flat (H*W) hit buffers while points are being formed."""

    object_id: np.ndarray  # (P,) int32, what the pixel's centre ray hits (< 0: no object)
    primitive_id: np.ndarray  # (P,) int32
    position: np.ndarray  # (P, 3) float32
    normal: np.ndarray  # (P, 3) float32, toward the camera
    owner: np.ndarray  # (P,) int32, the point the pixel holds, -1 none
    radiance: np.ndarray  # (P, 3) float32
    valid: np.ndarray  # (P,) bool, a finite, non-negative radiance


class CameraGeometry(NamedTuple):
    """One camera as :func:`free_pixels_kernel` reads it."""

    to_world: np.ndarray  # (1, 4, 4) float64 camera-to-world, OpenCV axes
    intrinsics: np.ndarray  # (1, 4) float64 fx, fy, cx, cy
    width: int
    height: int


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def free_pixels_kernel(new, camera, buffers):
    """Where each new point would land in one camera: ``xy (n, 2) float64`` and the flat pixel
    ``q (n,) int64``, -1 unless the point is in front of the camera and inside its image, its
    normal faces the camera, and the pixel is free, valid and sees the point's object.

    Args:
        new: :class:`NewPoints`. camera: :class:`CameraGeometry`. buffers: the camera's
            :class:`PixelBuffers`.
    """
    n = new.position.shape[0]
    xy = np.zeros((n, 2), np.float64)
    q = np.full(n, -1, np.int64)
    to_world, width, height = camera.to_world, camera.width, camera.height
    # The facing test in float32, as the points' normal and normal . position are.
    cx32, cy32 = np.float32(to_world[0, 0, 3]), np.float32(to_world[0, 1, 3])
    cz32 = np.float32(to_world[0, 2, 3])
    position, normal = new.position, new.normal
    for i in numba.prange(n):
        facing = normal[i, 0] * cx32 + normal[i, 1] * cy32 + normal[i, 2] * cz32
        if not facing > new.normal_dot_position[i]:
            continue
        right, down, depth = camera_coordinates(
            to_world,
            0,
            np.float64(position[i, 0]),
            np.float64(position[i, 1]),
            np.float64(position[i, 2]),
        )
        if depth <= 0.0:
            continue
        x, y = pixel_coordinates(camera.intrinsics, 0, right, down, depth)
        if not (0.0 <= x < width and 0.0 <= y < height):
            continue
        flat = math.floor(y) * width + math.floor(x)
        if (
            buffers.owner[flat] >= 0
            or not buffers.valid[flat]
            or buffers.object_id[flat] != new.object_id[i]
        ):
            continue
        xy[i, 0], xy[i, 1] = x, y
        q[i] = flat
    return xy, q


@numba.njit(**NUMBA_OPTIONS)
def order_by_point_kernel(point, camera, n_points):
    """The observations grouped by point, each point's in camera order: what a stable argsort
    of ``point * C + camera`` gives (a point has at most one observation per camera), in O(M).

    Args:
        point: ``(M,) int64``; camera: ``(M,) int32``.

    Returns:
        ``order: (M,) int64`` and ``offsets: (n_points + 1,) int64``.
    """
    offsets = np.zeros(n_points + 1, np.int64)
    for i in range(point.shape[0]):
        offsets[point[i] + 1] += 1
    for n in range(n_points):
        offsets[n + 1] += offsets[n]
    fill = offsets[:-1].copy()
    order = np.empty(point.shape[0], np.int64)
    for i in range(point.shape[0]):  # a counting sort: serial, stable
        order[fill[point[i]]] = i
        fill[point[i]] += 1
    for n in numba.prange(n_points):
        for i in range(offsets[n] + 1, offsets[n + 1]):  # insertion sort: few per point
            o = order[i]
            key = camera[o]
            j = i - 1
            while j >= offsets[n] and camera[order[j]] > key:
                order[j + 1] = order[j]
                j -= 1
            order[j + 1] = o
    return order, offsets
