"""Compiled per-pixel loops of the mixed pixels (numba): the mixed-pixel mask, and the values a
mixed pixel's sub-samples take from its window and from other cameras.

Like :mod:`drprep_torch.stages.neighbour_kernels`, each loops in parallel over independent items and
writes only its own outputs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..compiled import NUMBA_OPTIONS
from ..projection import camera_coordinates, pixel_coordinates, pixel_footprint


class SubSampleHits(NamedTuple):
    """Where a camera's sub-pixel rays land (``R = n * S`` rays, pixel after pixel)."""

    position: np.ndarray  # (R, 3) float64
    object_id: np.ndarray  # (R,) int32, < 0 off every object
    light_id: np.ndarray  # (R,) int32, the area light hit, < 0 none
    normal: np.ndarray  # (R, 3) float32, the face's geometric normal
    direction: np.ndarray  # (R, 3) float64, the ray's
    row: np.ndarray  # (R,) int64, the mixed pixel the ray belongs to


class HeldObservations(NamedTuple):
    """What every camera's pixels hold: the observation map and the tables it points into."""

    obs_map: np.ndarray  # (P,) int32, all cameras' pixels to the observation held, -1 none
    cam_offset: np.ndarray  # (C + 1,) int64
    cam_width: np.ndarray  # (C,) int64
    cam_height: np.ndarray  # (C,) int64
    obs_point: np.ndarray  # (M,) int64
    obs_value: np.ndarray  # (M, 3) float32, the value a pixel gives (denoised)
    object_id: np.ndarray  # (N,) int32
    position: np.ndarray  # (N, 3) float32
    normal: np.ndarray  # (N, 3) float32


class OwnView(NamedTuple):
    """One camera's per-pixel images, ``(H, W, ...)``."""

    object_id: np.ndarray  # int32
    valid: np.ndarray  # bool
    normal: np.ndarray  # (H, W, 3) float32, of the point the pixel shows
    image: np.ndarray  # (H, W, 3) float32, the values a sub-sample may take
    mixed: np.ndarray  # bool


class AreaLightValues(NamedTuple):
    """What a sub-sample that hits a light sees of it."""

    radiance: np.ndarray  # (L, 3) float64, 0 for lights other than area lights
    two_sided: np.ndarray  # (L,) bool


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def copy_rows_kernel(target, target_rows, source, source_rows):
    """``target[target_rows] = source[source_rows]`` for ``(n, K)`` arrays and distinct
    ``target_rows``: numpy's fancy assignment of whole rows, several times faster (a camera's
    pixels from its ~10^5-10^6 observations)."""
    for i in numba.prange(target_rows.shape[0]):
        t, s = target_rows[i], source_rows[i]
        for k in range(source.shape[1]):
            target[t, k] = source[s, k]


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def camera_values_kernel(hits, candidates, own_camera, cameras, held, same_face_cos, max_stretch):
    """Per sub-sample, the weighted sum of the values of the observations that the cameras hold
    where they see the sample's spot, the sub-sample's own camera first, and the sum of the
    weights.

    A camera (``own_camera``, then ``candidates[hits.row[r]]``, -1 padded, ``own_camera``
    not twice) counts when the spot projects inside its image onto a pixel that holds an
    observation of a point on the same object and face (normals within ``same_face_cos``),
    within two of that camera's pixel footprints ``f`` of the spot (stretched by the view's
    obliquity, at most ``max_stretch`` times), seen from the front. Its weight is its view
    cosine times ``1 - (d / 2 f)^2`` for the point's distance ``d`` from the spot: the
    nearer a point, the nearer its light is to the spot's (beside a shadow's edge a footprint
    is light of another level), and the own camera's point, the pixel's own, is nearest to
    the spots inside its pixel.

    Args:
        hits: :class:`SubSampleHits`. candidates: ``(n, K) int32``. cameras:
            :class:`drprep_torch.projection.CameraArrays` (float64). held:
            :class:`HeldObservations`.

    Returns ``total: (R, 3) float64`` and ``weight: (R,) float64``.
    """
    samples = hits.position.shape[0]
    total = np.zeros((samples, 3), np.float64)
    weight = np.zeros(samples, np.float64)
    to_world, intrinsics = cameras.to_world, cameras.intrinsics
    for r in numba.prange(samples):
        if hits.object_id[r] < 0:
            continue
        sx, sy, sz = hits.position[r, 0], hits.position[r, 1], hits.position[r, 2]
        hx, hy, hz = hits.normal[r, 0], hits.normal[r, 1], hits.normal[r, 2]
        row = hits.row[r]
        for j in range(-1, candidates.shape[1]):
            k = own_camera if j < 0 else candidates[row, j]
            if k < 0:
                break
            if j >= 0 and k == own_camera:
                continue
            right, down, depth = camera_coordinates(to_world, k, sx, sy, sz)
            if depth <= 0.0:
                continue
            x, y = pixel_coordinates(intrinsics, k, right, down, depth)
            width, height = held.cam_width[k], held.cam_height[k]
            if not (0.0 <= x < width and 0.0 <= y < height):
                continue
            q = held.obs_map[held.cam_offset[k] + int(y) * width + int(x)]
            if q < 0:
                continue
            p = held.obs_point[q]
            if held.object_id[p] != hits.object_id[r]:
                continue
            nx, ny, nz = held.normal[p, 0], held.normal[p, 1], held.normal[p, 2]
            if abs(nx * hx + ny * hy + nz * hz) <= same_face_cos:
                continue
            ex, ey, ez = sx - to_world[k, 0, 3], sy - to_world[k, 1, 3], sz - to_world[k, 2, 3]
            cos = -(nx * ex + ny * ey + nz * ez) / math.sqrt(ex * ex + ey * ey + ez * ez)
            if cos <= 0.0:
                continue
            # The held point lies somewhere in the pixel's footprint, which an oblique view
            # stretches by 1 / cos (capped as for the neighbourhoods' footprints).
            footprint = pixel_footprint(
                to_world, k, intrinsics[k, 0], sx, sy, sz, nx, ny, nz, max_stretch
            )
            dx = held.position[p, 0] - sx
            dy = held.position[p, 1] - sy
            dz = held.position[p, 2] - sz
            near = math.sqrt(dx * dx + dy * dy + dz * dz) / (2.0 * footprint)
            if near >= 1.0:
                continue
            w = cos * (1.0 - near * near)
            total[r, 0] += w * held.obs_value[q, 0]
            total[r, 1] += w * held.obs_value[q, 1]
            total[r, 2] += w * held.obs_value[q, 2]
            weight[r] += w
    return total, weight


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def window_values_kernel(pixel, sub, hits, observed, view, lights, same_face_cos, mixed_penalty):
    """The value each sub-sample of a mixed pixel takes from its own camera's 3x3 window.

    Sub-sample ``s`` of pixel ``i`` (ray ``i * S + s``) takes the window pixel nearest to it
    that sees the same object and face (normals within ``same_face_cos``) with a valid
    radiance, a mixed neighbour only where no unmixed one does (``mixed_penalty`` pixels of
    distance added; the pixel itself holds its point's denoised value, the pure surface, and
    pays none). Failing that: the pixel's observed radiance on an object, the light's radiance
    on an area light seen from its emitting side, zero on nothing. It is the fallback of
    :func:`camera_values_kernel`, for the spots that no camera's point lies near.

    Args:
        pixel: ``(n, 2) int64`` the mixed pixels' columns and rows. sub: ``(S, 2) float64``
            the sub-sample offsets in a pixel. hits: :class:`SubSampleHits`. observed:
            ``(n, 3) float32`` each pixel's observed radiance. view: :class:`OwnView`.
            lights: :class:`AreaLightValues`.

    Returns ``(n * S, 3) float64``.
    """
    n, samples = pixel.shape[0], sub.shape[0]
    view_object, view_valid, view_normal = view.object_id, view.valid, view.normal
    hit_object, hit_normal = hits.object_id, hits.normal
    h, w = view_object.shape
    out = np.zeros((n * samples, 3), np.float64)
    for i in numba.prange(n):
        for s in range(samples):
            r = i * samples + s
            obj = hit_object[r]
            best, best_row, best_col = np.inf, -1, -1
            if obj >= 0:
                for dy in range(-1, 2):
                    row = min(max(pixel[i, 1] + dy, 0), h - 1)
                    for dx in range(-1, 2):
                        col = min(max(pixel[i, 0] + dx, 0), w - 1)
                        if view_object[row, col] != obj or not view_valid[row, col]:
                            continue
                        cos = (hit_normal[r, 0] * view_normal[row, col, 0]
                               + hit_normal[r, 1] * view_normal[row, col, 1]
                               + hit_normal[r, 2] * view_normal[row, col, 2])  # fmt: skip
                        if abs(cos) <= same_face_cos:
                            continue
                        ex, ey = sub[s, 0] - 0.5 - dx, sub[s, 1] - 0.5 - dy
                        score = math.sqrt(ex * ex + ey * ey)
                        own = row == pixel[i, 1] and col == pixel[i, 0]
                        if view.mixed[row, col] and not own:
                            score += mixed_penalty
                        if score < best:
                            best, best_row, best_col = score, row, col
            if best_row >= 0:
                for k in range(3):
                    out[r, k] = view.image[best_row, best_col, k]
            elif obj >= 0:
                for k in range(3):
                    out[r, k] = observed[i, k]
            elif hits.light_id[r] >= 0:
                light = hits.light_id[r]
                d = hits.direction
                facing = (hit_normal[r, 0] * d[r, 0] + hit_normal[r, 1] * d[r, 1]
                          + hit_normal[r, 2] * d[r, 2]) < 0  # fmt: skip
                if facing or lights.two_sided[light]:
                    for k in range(3):
                        out[r, k] = lights.radiance[light, k]
    return out


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def mixed_pixel_mask_kernel(object_id, normal, cos_crease):
    """``(H, W) bool``: a pixel that hits an object and one of whose 8 neighbours (the image
    edge repeated) hits another object, or turns its normal by more than the crease angle."""
    h, w = object_id.shape
    out = np.zeros((h, w), np.bool_)
    for y in numba.prange(h):
        for x in range(w):
            obj = object_id[y, x]
            if obj < 0:
                continue
            for dy in range(-1, 2):
                yy = min(max(y + dy, 0), h - 1)
                for dx in range(-1, 2):
                    xx = min(max(x + dx, 0), w - 1)
                    if object_id[yy, xx] != obj:
                        out[y, x] = True
                        break
                    cos = (normal[yy, xx, 0] * normal[y, x, 0] + normal[yy, xx, 1] * normal[y, x, 1]
                           + normal[yy, xx, 2] * normal[y, x, 2])  # fmt: skip
                    if cos < cos_crease:
                        out[y, x] = True
                        break
                if out[y, x]:
                    break
    return out
