"""Compiled loop (numba) of :mod:`drprep_torch.stages.view_samples`: the aligned multi-view
estimate of every observation of a textured object, parallel over observations, each writing
only its own row.

The torch form lists every tap (up to 16 per observation, with its owner, observation and
weight) before it combines them: about 400 bytes an observation at once. Here each
observation walks its point's other views, projects its spot and reads the four pixels
around it in place, so the memory is the output's.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..compiled import NUMBA_OPTIONS
from ..numerics import PARALLEL, TINY, TINY_F64
from ..projection import MIN_DEPTH, camera_coordinates, pixel_coordinates, pixel_footprint

#: numba's ``float()`` keeps a float32 a float32; every product here is taken in float64.
_f64 = np.float64


class EstimateSettings(NamedTuple):
    """The aligned estimate's constants (:func:`.view_samples.aligned_estimate`)."""

    luminance_weights: np.ndarray  # (3,) float64
    max_views: int  # other views asked per observation, finest first
    footprint_ratio: float  # a view counts up to this many times the own footprint
    robust_scale: float  # of the tap weight's Gaussian in units of the expected spread
    tap_weight: float  # one tap's weight against the observation's own value (1)
    max_stretch: float  # of a footprint on an oblique view


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def multi_view_estimate_kernel(
    observations, relative_var, t, obs_pixel, normal, cameras, radiance, settings
):
    """:func:`.view_samples.multi_view_estimate_torch` per observation.

    Args:
        observations: ``(k,) int64``. relative_var: ``(k,) float64`` each one's expected
            relative noise variance. t: :class:`.neighbour_kernels.NeighbourArrays`.
        obs_pixel: ``(M, 2) float32``. normal: ``(N, 3) float32``. cameras:
            :class:`drprep_torch.projection.CameraArrays` (float32). radiance: ``(M, 3)
            float32``. settings: :class:`EstimateSettings`.

    Returns the estimate ``(k, 3) float64`` and the taps' total weight ``(k,) float64``.
    """
    count = observations.shape[0]
    estimate = np.zeros((count, 3), np.float64)
    total = np.zeros(count, np.float64)
    wr, wg, wb = (
        settings.luminance_weights[0],
        settings.luminance_weights[1],
        settings.luminance_weights[2],
    )
    to_world, intrinsics, position = cameras.to_world, cameras.intrinsics, t.position
    max_stretch, max_views = settings.max_stretch, settings.max_views
    for i in numba.prange(count):
        o = observations[i]
        n = t.obs_point[o]
        camera = t.obs_camera[o]
        own_r, own_g, own_b = _f64(radiance[o, 0]), _f64(radiance[o, 1]), _f64(radiance[o, 2])
        own_y = max(own_r * wr + own_g * wg + own_b * wb, TINY)
        px, py, pz = _f64(position[n, 0]), _f64(position[n, 1]), _f64(position[n, 2])
        nx, ny, nz = _f64(normal[n, 0]), _f64(normal[n, 1]), _f64(normal[n, 2])
        fx, fy = _f64(intrinsics[camera, 0]), _f64(intrinsics[camera, 1])
        cx, cy = _f64(intrinsics[camera, 2]), _f64(intrinsics[camera, 3])
        own_footprint = pixel_footprint(to_world, camera, fx, px, py, pz, nx, ny, nz, max_stretch)
        # The spot: the ray through the pixel's centre meets the point's tangent plane.
        lx = (math.floor(obs_pixel[o, 0]) + 0.5 - cx) / fx
        ly = (math.floor(obs_pixel[o, 1]) + 0.5 - cy) / fy
        r = to_world[camera]
        dx_ = _f64(r[0, 0]) * lx + _f64(r[0, 1]) * ly + _f64(r[0, 2])
        dy_ = _f64(r[1, 0]) * lx + _f64(r[1, 1]) * ly + _f64(r[1, 2])
        dz_ = _f64(r[2, 0]) * lx + _f64(r[2, 1]) * ly + _f64(r[2, 2])
        ox, oy, oz = _f64(r[0, 3]), _f64(r[1, 3]), _f64(r[2, 3])
        along = dx_ * nx + dy_ * ny + dz_ * nz
        sx, sy, sz = px, py, pz
        if abs(along) > PARALLEL:
            d = ((px - ox) * nx + (py - oy) * ny + (pz - oz) * nz) / along
            sx, sy, sz = ox + d * dx_, oy + d * dy_, oz + d * dz_
        spread_scale = relative_var[i] * settings.robust_scale * settings.robust_scale
        sum_r, sum_g, sum_b, weight_sum = own_r, own_g, own_b, 0.0
        obj = t.object_id[n]
        asked = 0
        for j in range(t.offsets[n], t.offsets[n + 1]):
            q = t.visit[j]
            if q == o:
                continue
            if asked == max_views:
                break
            asked += 1
            other = t.obs_camera[q]
            focal = _f64(intrinsics[other, 0])
            footprint = pixel_footprint(to_world, other, focal, px, py, pz, nx, ny, nz, max_stretch)
            if footprint > settings.footprint_ratio * own_footprint:
                continue
            right, down, local_z = camera_coordinates(to_world, other, sx, sy, sz)
            u, w_ = pixel_coordinates(intrinsics, other, right, down, max(local_z, MIN_DEPTH))
            u, w_ = u - 0.5, w_ - 0.5  # pixel centres at integers, as the bilinear taps read
            u0, v0 = math.floor(u), math.floor(w_)
            # Bilinear weights in float32, as the torch form rounds them.
            fu, fv = np.float32(u - u0), np.float32(w_ - v0)
            width, height = t.cam_width[other], t.cam_height[other]
            for corner in range(4):
                cdx, cdy = corner % 2, corner // 2
                x, y = int(u0) + cdx, int(v0) + cdy
                if x < 0 or x >= width or y < 0 or y >= height:
                    continue
                held = t.obs_map[t.cam_offset[other] + y * width + x]
                if held < 0 or not t.obs_usable[held] or t.object_id[t.obs_point[held]] != obj:
                    continue
                wx = fu if cdx else np.float32(1.0) - fu
                wy = fv if cdy else np.float32(1.0) - fv
                tr = _f64(radiance[held, 0])
                tg = _f64(radiance[held, 1])
                tb = _f64(radiance[held, 2])
                tap_y = tr * wr + tg * wg + tb * wb
                spread = max(spread_scale * (own_y * own_y + tap_y * tap_y), TINY_F64)
                difference = tap_y - own_y
                w = (
                    np.float64(wx * wy)
                    * settings.tap_weight
                    * math.exp(-0.5 * difference * difference / spread)
                )
                sum_r += w * tr
                sum_g += w * tg
                sum_b += w * tb
                weight_sum += w
        estimate[i, 0] = sum_r / (1.0 + weight_sum)
        estimate[i, 1] = sum_g / (1.0 + weight_sum)
        estimate[i, 2] = sum_b / (1.0 + weight_sum)
        total[i] = weight_sum
    return estimate, total
