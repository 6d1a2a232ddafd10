"""Compiled per-pixel loops (numba): mixed-pixel masks, where new points land in a camera,
and the values a mixed pixel's sub-samples take from its window and from other cameras.

Like :mod:`drprep_torch.stages.neighbour_kernels`, each loops in parallel over independent items and
writes only its own outputs.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_NUMBA = {"nogil": True, "cache": True, "fastmath": False}


@numba.njit(parallel=True, **_NUMBA)
def other_camera_values(
    position,
    hit_object,
    hit_normal,
    sample_row,
    candidates,
    own_camera,
    rotation,
    centre,
    intrinsics,
    cam_width,
    cam_height,
    cam_offset,
    obs_map,
    obs_point,
    object_id,
    point_position,
    point_normal,
    obs_value,
    same_face_cos,
    max_stretch,
):
    """Per surface sample, the view-cosine-weighted sum of the values of the observations that
    other cameras hold where they see the sample's spot.

    A candidate camera (``candidates[sample_row[r]]``, -1 padded) counts when the spot projects
    inside its image onto a pixel that holds an observation of a point on the same object and
    face (normals within ``same_face_cos``), within two of that camera's pixel footprints of
    the spot (stretched by the view's obliquity, at most ``max_stretch`` times), seen from the
    front.

    Returns ``total: (R, 3) float64`` and ``weight: (R,) float64``.
    """
    samples = position.shape[0]
    total = np.zeros((samples, 3), np.float64)
    weight = np.zeros(samples, np.float64)
    for r in numba.prange(samples):
        if hit_object[r] < 0:
            continue
        sx, sy, sz = position[r, 0], position[r, 1], position[r, 2]
        hx, hy, hz = hit_normal[r, 0], hit_normal[r, 1], hit_normal[r, 2]
        row = sample_row[r]
        for j in range(candidates.shape[1]):
            k = candidates[row, j]
            if k < 0:
                break
            if k == own_camera:
                continue
            ex, ey, ez = sx - centre[k, 0], sy - centre[k, 1], sz - centre[k, 2]
            lx = ex * rotation[k, 0, 0] + ey * rotation[k, 1, 0] + ez * rotation[k, 2, 0]
            ly = ex * rotation[k, 0, 1] + ey * rotation[k, 1, 1] + ez * rotation[k, 2, 1]
            depth = ex * rotation[k, 0, 2] + ey * rotation[k, 1, 2] + ez * rotation[k, 2, 2]
            if depth <= 0.0:
                continue
            x = intrinsics[k, 0] * lx / depth + intrinsics[k, 2]
            y = intrinsics[k, 1] * ly / depth + intrinsics[k, 3]
            if not (0.0 <= x < cam_width[k] and 0.0 <= y < cam_height[k]):
                continue
            q = obs_map[cam_offset[k] + int(y) * cam_width[k] + int(x)]
            if q < 0:
                continue
            p = obs_point[q]
            if object_id[p] != hit_object[r]:
                continue
            nx, ny, nz = point_normal[p, 0], point_normal[p, 1], point_normal[p, 2]
            if abs(nx * hx + ny * hy + nz * hz) <= same_face_cos:
                continue
            distance = math.sqrt(ex * ex + ey * ey + ez * ez)
            cos = -(nx * ex + ny * ey + nz * ez) / distance
            if cos <= 0.0:
                continue
            # The held point lies somewhere in the pixel's footprint, which an oblique view
            # stretches by 1 / cos (capped as for the neighbourhoods' footprints).
            reach = 2.0 * depth / intrinsics[k, 0] / max(cos, 1.0 / max_stretch)
            dx = point_position[p, 0] - sx
            dy = point_position[p, 1] - sy
            dz = point_position[p, 2] - sz
            if math.sqrt(dx * dx + dy * dy + dz * dz) >= reach:
                continue
            total[r, 0] += cos * obs_value[q, 0]
            total[r, 1] += cos * obs_value[q, 1]
            total[r, 2] += cos * obs_value[q, 2]
            weight[r] += cos
    return total, weight


@numba.njit(parallel=True, **_NUMBA)
def free_pixels(
    position, normal, normal_dot_position, object_id, rotation, centre, fx, fy, cx, cy,
    width, height, owner, valid, pixel_object,
):  # fmt: skip
    """Where each point would land in one camera: ``xy (n, 2) float64`` and the flat pixel
    ``q (n,) int64``, -1 unless the point is in front of the camera and inside its image, its
    normal faces the camera, and the pixel is free, valid and sees the point's object."""
    n = position.shape[0]
    xy = np.zeros((n, 2), np.float64)
    q = np.full(n, -1, np.int64)
    cx32, cy32, cz32 = np.float32(centre[0]), np.float32(centre[1]), np.float32(centre[2])
    for i in numba.prange(n):
        facing = normal[i, 0] * cx32 + normal[i, 1] * cy32 + normal[i, 2] * cz32
        if not facing > normal_dot_position[i]:
            continue
        ex = np.float64(position[i, 0]) - centre[0]
        ey = np.float64(position[i, 1]) - centre[1]
        ez = np.float64(position[i, 2]) - centre[2]
        depth = ex * rotation[0, 2] + ey * rotation[1, 2] + ez * rotation[2, 2]
        if depth <= 0.0:
            continue
        x = fx * (ex * rotation[0, 0] + ey * rotation[1, 0] + ez * rotation[2, 0]) / depth + cx
        y = fy * (ex * rotation[0, 1] + ey * rotation[1, 1] + ez * rotation[2, 1]) / depth + cy
        if not (0.0 <= x < width and 0.0 <= y < height):
            continue
        flat = math.floor(y) * width + math.floor(x)
        if owner[flat] >= 0 or not valid[flat] or pixel_object[flat] != object_id[i]:
            continue
        xy[i, 0], xy[i, 1] = x, y
        q[i] = flat
    return xy, q


@numba.njit(parallel=True, **_NUMBA)
def window_values(
    pixel, sub, hit_object, hit_light, hit_normal, directions, observed, view_object,
    view_valid, view_normal, image, mixed_image, light_radiance, light_two_sided,
    same_face_cos, mixed_penalty,
):  # fmt: skip
    """The value each sub-sample of a mixed pixel takes from its own camera's 3x3 window.

    Sub-sample ``s`` of pixel ``i`` (ray ``i * S + s``) takes the window pixel nearest to it
    that sees the same object and face (normals within ``same_face_cos``) with a valid
    radiance, a mixed one only where no unmixed one does (``mixed_penalty`` pixels of distance
    added). Failing that: the pixel's observed radiance on an object, the light's radiance on
    an area light seen from its emitting side (``light_radiance[l]``), zero on nothing.

    Returns ``(n * S, 3) float64``.
    """
    n, samples = pixel.shape[0], sub.shape[0]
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
                        if mixed_image[row, col]:
                            score += mixed_penalty
                        if score < best:
                            best, best_row, best_col = score, row, col
            if best_row >= 0:
                for k in range(3):
                    out[r, k] = image[best_row, best_col, k]
            elif obj >= 0:
                for k in range(3):
                    out[r, k] = observed[i, k]
            elif hit_light[r] >= 0:
                light = hit_light[r]
                facing = (hit_normal[r, 0] * directions[r, 0] + hit_normal[r, 1] * directions[r, 1]
                          + hit_normal[r, 2] * directions[r, 2]) < 0  # fmt: skip
                if facing or light_two_sided[light]:
                    for k in range(3):
                        out[r, k] = light_radiance[light, k]
    return out


@numba.njit(parallel=True, **_NUMBA)
def mixed_mask(object_id, normal, cos_crease):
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
