"""Closed-form irradiance from uniformly emitting convex polygons (Lambert's formula).

For a receiver at ``p`` with unit normal ``n`` and a polygon with vertices ``v_k``, the
unoccluded irradiance from radiance ``L`` is ``E = L / 2 * |sum_k theta_k n . g_k|``, with
``theta_k`` the angle subtended by edge ``k`` and ``g_k`` the unit normal of the plane through
``p`` and that edge. Only the part of the polygon above the receiver's tangent plane counts, so
a polygon that straddles that plane is clipped by it first (a convex polygon of V vertices
clipped by a plane keeps at most V + 1).
"""

from __future__ import annotations

import numpy as np

from ..numerics import TINY, TINY_F64


def _clip_below_plane(corners: np.ndarray, heights: np.ndarray):
    """Clip convex polygons to the half-space ``height > 0`` (Sutherland-Hodgman, one plane).

    Args:
        corners: ``(M, V, 3)`` polygon vertices relative to the receiver, in order.
        heights: ``(M, V)`` signed height of each vertex above the receiver's plane.

    Returns:
        ``vertices: (M, V + 1, 3)`` and ``count: (M,)``, the valid vertices, in order.
    """
    m, v = heights.shape
    out = np.zeros((m, 2 * v, 3))
    valid = np.zeros((m, 2 * v), bool)
    for k in range(v):
        a, b = corners[:, k], corners[:, (k + 1) % v]
        ha, hb = heights[:, k], heights[:, (k + 1) % v]
        inside_a = ha > 0
        out[:, 2 * k] = a
        valid[:, 2 * k] = inside_a
        crosses = inside_a != (hb > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(crosses, ha / (ha - hb), 0.0)
        out[:, 2 * k + 1] = a + t[:, None] * (b - a)
        valid[:, 2 * k + 1] = crosses
    # Stable compaction of the valid slots to the front, keeping their order.
    order = np.argsort(~valid, axis=-1, kind="stable")[:, : v + 1]
    return np.take_along_axis(out, order[..., None], axis=1), valid.sum(axis=-1)


def _edge_term(a, b, n) -> np.ndarray:
    """``theta * n . g`` of the edge from unit vector ``a`` to unit vector ``b`` (Lambert).

    ``a``, ``b`` and ``n`` are ``(x, y, z)`` tuples of broadcastable arrays: component arrays
    are contiguous, where slicing an ``(..., 3)`` axis would stride through memory.
    """
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    sin = np.sqrt(cx * cx + cy * cy + cz * cz)
    cos = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    along = cx * n[0] + cy * n[1] + cz * n[2]
    # theta / sin(theta) -> 1 as the edge shrinks to a point.
    ratio = np.divide(np.arctan2(sin, cos), sin, out=np.ones_like(sin), where=sin > TINY)
    return ratio * along


def _components(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return v[..., 0], v[..., 1], v[..., 2]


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
    # float32 keeps the closed form within ~1e-6 relative, and halves the memory traffic.
    points = np.asarray(points, np.float32)
    normals = np.asarray(normals, np.float32)
    polygons = np.asarray(polygons, np.float32)
    v = polygons.shape[1]
    # Per-axis (N, F, V) arrays: polygon corner minus receiver.
    rel = [polygons[None, :, :, a] - points[:, a, None, None] for a in range(3)]
    n = [normals[:, a, None] for a in range(3)]
    heights = rel[0] * n[0][..., None] + rel[1] * n[1][..., None] + rel[2] * n[2][..., None]
    above = heights > 0
    whole = above.all(axis=-1)
    # Most polygons lie wholly above the receiver's plane: no clipping needed.
    inv = 1.0 / np.sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2])
    unit = [r * inv for r in rel]
    corner = [[u[..., k] for u in unit] for k in range(v)]
    dense = sum(_edge_term(corner[k], corner[(k + 1) % v], n) for k in range(v))
    total = np.where(whole, dense, 0.0)
    i, f = np.nonzero(above.any(axis=-1) & ~whole)
    if i.size:
        corners = np.stack([r[i, f] for r in rel], -1).astype(np.float64)
        vertices, count = _clip_below_plane(corners, heights[i, f].astype(np.float64))
        unit = vertices / np.linalg.norm(vertices, axis=-1, keepdims=True).clip(TINY_F64)
        n_part = _components(normals[i])
        part = np.zeros(i.size, np.float32)
        for k in range(v + 1):
            # Edge k runs to vertex k + 1, or back to vertex 0 from the polygon's last vertex.
            nxt = np.where(count == k + 1, 0, min(k + 1, v))
            a, b = _components(unit[:, k]), _components(unit[np.arange(i.size), nxt])
            part += np.where(k < count, _edge_term(a, b, n_part), 0.0)
        total[i, f] = part
    result = 0.5 * np.abs(total)
    if not two_sided:
        to_receiver = [-r[..., 0] for r in rel]
        facing = sum(to_receiver[a] * polygon_normals[None, :, a] for a in range(3))
        result = np.where(facing > 0, result, 0.0)
    return result
