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

import numba
import numpy as np

_NUMBA = {"nogil": True, "cache": True, "fastmath": False}

#: numba's ``float()`` keeps a float32 a float32; every product here is taken in float64.
_f64 = np.float64

#: Below this |cos| between a pixel's ray and the tangent plane, the spot is the point itself.
_GRAZING = 1e-12


@numba.njit(**_NUMBA)
def _footprint(px, py, pz, nx, ny, nz, to_world, camera, focal, max_stretch):
    """World size of a pixel of ``camera`` (``to_world: (C, 4, 4)``) at the point ``p`` with
    normal ``n`` (depth / focal, widened by 1 / cos of the view angle up to
    ``max_stretch``), as :func:`.neighbourhoods.footprints` computes it."""
    tx = to_world[camera, 0, 3] - px
    ty = to_world[camera, 1, 3] - py
    tz = to_world[camera, 2, 3] - pz
    depth = -(
        tx * to_world[camera, 0, 2] + ty * to_world[camera, 1, 2] + tz * to_world[camera, 2, 2]
    )
    distance = math.sqrt(tx * tx + ty * ty + tz * tz)
    cos_view = (nx * tx + ny * ty + nz * tz) / distance
    return depth / focal / max(cos_view, 1.0 / max_stretch)


@numba.njit(parallel=True, **_NUMBA)
def multi_view_estimate_kernel(
    observations,
    relative_var,
    offsets,
    visit,
    obs_camera,
    obs_pixel,
    obs_point,
    obs_usable,
    obs_map,
    cam_offset,
    cam_width,
    cam_height,
    object_id,
    position,
    normal,
    to_world,
    intrinsics,
    radiance,
    luminance_weights,
    max_views,
    footprint_ratio,
    robust_scale,
    tap_weight,
    max_stretch,
):
    """:func:`.view_samples.multi_view_estimate_torch` per observation: returns the estimate
    ``(k, 3) float64`` and the taps' total weight ``(k,) float64``."""
    count = observations.shape[0]
    estimate = np.zeros((count, 3), np.float64)
    total = np.zeros(count, np.float64)
    wr, wg, wb = luminance_weights[0], luminance_weights[1], luminance_weights[2]
    for i in numba.prange(count):
        o = observations[i]
        n = obs_point[o]
        camera = obs_camera[o]
        own_r, own_g, own_b = _f64(radiance[o, 0]), _f64(radiance[o, 1]), _f64(radiance[o, 2])
        own_y = max(own_r * wr + own_g * wg + own_b * wb, 1e-30)
        px, py, pz = _f64(position[n, 0]), _f64(position[n, 1]), _f64(position[n, 2])
        nx, ny, nz = _f64(normal[n, 0]), _f64(normal[n, 1]), _f64(normal[n, 2])
        fx, fy = _f64(intrinsics[camera, 0]), _f64(intrinsics[camera, 1])
        cx, cy = _f64(intrinsics[camera, 2]), _f64(intrinsics[camera, 3])
        own_footprint = _footprint(px, py, pz, nx, ny, nz, to_world, camera, fx, max_stretch)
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
        if abs(along) > _GRAZING:
            t = ((px - ox) * nx + (py - oy) * ny + (pz - oz) * nz) / along
            sx, sy, sz = ox + t * dx_, oy + t * dy_, oz + t * dz_
        spread_scale = relative_var[i] * robust_scale * robust_scale
        sum_r, sum_g, sum_b, weight_sum = own_r, own_g, own_b, 0.0
        obj = object_id[n]
        asked = 0
        for j in range(offsets[n], offsets[n + 1]):
            q = visit[j]
            if q == o:
                continue
            if asked == max_views:
                break
            asked += 1
            other = obs_camera[q]
            focal = _f64(intrinsics[other, 0])
            footprint = _footprint(px, py, pz, nx, ny, nz, to_world, other, focal, max_stretch)
            if footprint > footprint_ratio * own_footprint:
                continue
            v = to_world[other]
            ex = sx - _f64(v[0, 3])
            ey = sy - _f64(v[1, 3])
            ez = sz - _f64(v[2, 3])
            local_x = _f64(v[0, 0]) * ex + _f64(v[1, 0]) * ey + _f64(v[2, 0]) * ez
            local_y = _f64(v[0, 1]) * ex + _f64(v[1, 1]) * ey + _f64(v[2, 1]) * ez
            local_z = _f64(v[0, 2]) * ex + _f64(v[1, 2]) * ey + _f64(v[2, 2]) * ez
            depth = max(local_z, 1e-12)
            u = focal * local_x / depth + _f64(intrinsics[other, 2]) - 0.5
            w_ = _f64(intrinsics[other, 1]) * local_y / depth + _f64(intrinsics[other, 3]) - 0.5
            u0, v0 = math.floor(u), math.floor(w_)
            # Bilinear weights in float32, as the torch form rounds them.
            fu, fv = np.float32(u - u0), np.float32(w_ - v0)
            width, height = cam_width[other], cam_height[other]
            for corner in range(4):
                cdx, cdy = corner % 2, corner // 2
                x, y = int(u0) + cdx, int(v0) + cdy
                if x < 0 or x >= width or y < 0 or y >= height:
                    continue
                held = obs_map[cam_offset[other] + y * width + x]
                if held < 0 or not obs_usable[held] or object_id[obs_point[held]] != obj:
                    continue
                wx = fu if cdx else np.float32(1.0) - fu
                wy = fv if cdy else np.float32(1.0) - fv
                tr = _f64(radiance[held, 0])
                tg = _f64(radiance[held, 1])
                tb = _f64(radiance[held, 2])
                tap_y = tr * wr + tg * wg + tb * wb
                spread = max(spread_scale * (own_y * own_y + tap_y * tap_y), 1e-300)
                difference = tap_y - own_y
                w = (
                    np.float64(wx * wy)
                    * tap_weight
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
