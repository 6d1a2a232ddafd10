"""Closed-form irradiance from uniformly emitting convex polygons (Lambert's formula).

For a receiver at ``p`` with unit normal ``n`` and a polygon with vertices ``v_k``, the
unoccluded irradiance from radiance ``L`` is ``E = L / 2 * |sum_k theta_k n . g_k|``, with
``theta_k`` the angle subtended by edge ``k`` and ``g_k`` the unit normal of the plane through
``p`` and that edge. Only the part of the polygon above the receiver's tangent plane counts, so
a polygon that straddles that plane is clipped by it first (a convex polygon of V vertices
clipped by a plane keeps at most V + 1).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..numerics import TINY, TINY_F64


@numba.njit(nogil=True, cache=True)
def _edge_term(ax, ay, az, bx, by, bz, nx, ny, nz):
    """``theta * n . g`` of the edge from unit vector ``a`` to unit vector ``b`` (Lambert)."""
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    sin = math.sqrt(cx * cx + cy * cy + cz * cz)
    along = cx * nx + cy * ny + cz * nz
    if sin <= TINY:  # theta / sin(theta) -> 1 as the edge shrinks to a point
        return along
    return math.atan2(sin, ax * bx + ay * by + az * bz) / sin * along


@numba.njit(nogil=True, cache=True)
def polygon_irradiance_kernel(points, normals, polygons, polygon_normals, two_sided):
    """:func:`polygon_irradiance` in one compiled loop (float64 inside, float32 out)."""
    n, faces, corners = points.shape[0], polygons.shape[0], polygons.shape[1]
    out = np.zeros((n, faces), np.float32)
    # A convex polygon clipped by one plane keeps at most one vertex more.
    clipped = np.empty((corners + 1, 3), np.float64)
    rel = np.empty((corners, 3), np.float64)
    height = np.empty(corners, np.float64)
    for i in range(n):
        px, py, pz = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
        nx, ny, nz = float(normals[i, 0]), float(normals[i, 1]), float(normals[i, 2])
        for f in range(faces):
            above = 0
            for k in range(corners):
                rel[k, 0] = polygons[f, k, 0] - px
                rel[k, 1] = polygons[f, k, 1] - py
                rel[k, 2] = polygons[f, k, 2] - pz
                height[k] = rel[k, 0] * nx + rel[k, 1] * ny + rel[k, 2] * nz
                above += height[k] > 0.0
            if above == 0:
                continue
            if not two_sided:
                facing = -(
                    rel[0, 0] * polygon_normals[f, 0]
                    + rel[0, 1] * polygon_normals[f, 1]
                    + rel[0, 2] * polygon_normals[f, 2]
                )
                if facing <= 0.0:
                    continue
            # Sutherland-Hodgman against the receiver's tangent plane: keep height > 0.
            m = 0
            for k in range(corners):
                j = (k + 1) % corners
                if height[k] > 0.0:
                    clipped[m, :] = rel[k, :]
                    m += 1
                if (height[k] > 0.0) != (height[j] > 0.0):
                    t = height[k] / (height[k] - height[j])
                    clipped[m, :] = rel[k, :] + t * (rel[j, :] - rel[k, :])
                    m += 1
            for k in range(m):
                length = math.sqrt(clipped[k, 0] ** 2 + clipped[k, 1] ** 2 + clipped[k, 2] ** 2)
                clipped[k, :] /= max(length, TINY_F64)
            total = 0.0
            for k in range(m):
                j = (k + 1) % m
                total += _edge_term(
                    clipped[k, 0], clipped[k, 1], clipped[k, 2],
                    clipped[j, 0], clipped[j, 1], clipped[j, 2],
                    nx, ny, nz,
                )  # fmt: skip
            out[i, f] = 0.5 * abs(total)
    return out


def polygon_irradiance(
    points: np.ndarray,
    normals: np.ndarray,
    polygons: np.ndarray,
    polygon_normals: np.ndarray,
    two_sided: bool = False,
) -> np.ndarray:
    """Unoccluded irradiance per unit radiance from each polygon (its projected solid angle).

    Args:
        points: ``(N, 3)`` receiver positions.
        normals: ``(N, 3)`` unit receiver normals.
        polygons: ``(F, V, 3)`` convex planar emitters (triangles: V = 3), vertices in order.
        polygon_normals: ``(F, 3)`` their unit normals (the emitting side).
        two_sided: the polygons emit on both sides.

    Returns:
        ``(N, F) float32``; multiply by the radiance for irradiance. Zero where the receiver
        is behind a one-sided polygon.
    """
    return polygon_irradiance_kernel(
        np.ascontiguousarray(points, np.float64),
        np.ascontiguousarray(normals, np.float64),
        np.ascontiguousarray(polygons, np.float64),
        np.ascontiguousarray(polygon_normals, np.float64),
        bool(two_sided),
    )
