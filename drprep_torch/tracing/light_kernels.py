"""Compiled loops (numba) of area-light sampling: the shadow rays of a parallelogram light, and
the sums of the ratio estimator (:mod:`drprep_torch.tracing.lighting`).

numpy builds each ``(n, S)`` per-sample quantity in its own pass and holds the GIL between
them; these loops take each sample once and release the GIL, so the light-sampling thread
overlaps with the other threads' Embree queries.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(nogil=True, cache=True)
def parallelogram_shadow_rays(
    origins, normals, shift, corner, edge_a, edge_b, light_normal, k, lift, two_sided, cos_min, end
):
    """Shadow rays from every origin to a ``k x k`` grid of strata over a parallelogram light,
    the grid shifted by each point's own offset (a Cranley-Patterson rotation).

    Sample ``s`` of point ``i`` is ``corner + (s // k + shift[0, i]) / k * edge_a + (s % k +
    shift[1, i]) / k * edge_b`` (``shift`` in ``[0, 1)``). A sample counts where the cosine at
    the receiver exceeds ``cos_min`` and the emitter faces the receiver (either side of a
    two-sided light); its ray ends ``lift`` off the light's plane on the receiver's side, at
    ``t = end``, and a sample that does not count gets ``tmax = -1`` (not cast).

    Args:
        origins: ``(n, 3) float32`` ray origins, off their surface. normals: ``(n, 3)
            float32`` the receivers' unit normals. shift: ``(2, n) float32``.
        corner, edge_a, edge_b, light_normal: ``(3,) float32`` the parallelogram and its
            emitting side.

    Returns:
        ``ray_origins, directions: (n S, 3) float32`` (unnormalised: the segment is ``t`` in
        ``[0, tmax)``), ``tmax: (n S,) float32``, ``counts: (n, S) bool`` and ``weight: (n,
        S) float32``, the integrand ``cos cos' / r^2`` of each sample.
    """
    n, count = origins.shape[0], k * k
    ray_origins = np.empty((n * count, 3), np.float32)
    directions = np.empty((n * count, 3), np.float32)
    tmax = np.empty(n * count, np.float32)
    counts = np.empty((n, count), np.bool_)
    weight = np.empty((n, count), np.float32)
    step = 1.0 / k
    lx, ly, lz = float(light_normal[0]), float(light_normal[1]), float(light_normal[2])
    for i in range(n):
        ox, oy, oz = float(origins[i, 0]), float(origins[i, 1]), float(origins[i, 2])
        nx, ny, nz = float(normals[i, 0]), float(normals[i, 1]), float(normals[i, 2])
        sa, sb = float(shift[0, i]) * step, float(shift[1, i]) * step
        bx = corner[0] + sa * edge_a[0] + sb * edge_b[0] - ox
        by = corner[1] + sa * edge_a[1] + sb * edge_b[1] - oy
        bz = corner[2] + sa * edge_a[2] + sb * edge_b[2] - oz
        height = -(bx * lx + by * ly + bz * lz)  # the receiver's side of the light's plane
        lifted = lift
        if two_sided:
            lifted = -lift if height < 0.0 else lift
            height = abs(height)
        for s in range(count):
            ga, gb = (s // k) * step, (s % k) * step
            dx = bx + ga * edge_a[0] + gb * edge_b[0]
            dy = by + ga * edge_a[1] + gb * edge_b[1]
            dz = bz + ga * edge_a[2] + gb * edge_b[2]
            inv_dist = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
            cos_r = (nx * dx + ny * dy + nz * dz) * inv_dist
            cos_e = height * inv_dist
            good = cos_r > cos_min and cos_e > 0.0
            row = i * count + s
            ray_origins[row, 0], ray_origins[row, 1], ray_origins[row, 2] = ox, oy, oz
            directions[row, 0] = dx + lifted * lx
            directions[row, 1] = dy + lifted * ly
            directions[row, 2] = dz + lifted * lz
            tmax[row] = end if good else -1.0
            counts[i, s] = good
            weight[i, s] = cos_r * cos_e * inv_dist * inv_dist
    return ray_origins, directions, tmax, counts, weight


@numba.njit(nogil=True, cache=True)
def shadow_sums(counts, blocked, weight):
    """The ratio estimator's sums per point: ``sum(w)`` over the samples that count,
    ``sum(w)`` over those also unoccluded, and how many those are.

    Args:
        counts: ``(n, S) bool``. blocked: ``(n S,) bool`` each sample's shadow ray.
        weight: ``(n, S) float32``.

    Returns ``total, seen: (n,) float64`` and ``visible: (n,) int64``.
    """
    n, count = counts.shape
    total = np.zeros(n, np.float64)
    seen = np.zeros(n, np.float64)
    visible = np.zeros(n, np.int64)
    for i in range(n):
        for s in range(count):
            if counts[i, s]:
                w = float(weight[i, s])
                total[i] += w
                if not blocked[i * count + s]:
                    seen[i] += w
                    visible[i] += 1
    return total, seen, visible
