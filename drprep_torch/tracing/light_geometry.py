"""Where shadow rays go on an area light: stratified samples in its area and on its outline.

:class:`LightGeometry` holds one light's triangles in the layout sampling reads (one float32
row per triangle; a parallelogram, the usual rectangular light, sampled directly), its outline
(the edges that bound it) and its convex pieces for the closed-form irradiance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene import AreaLight

#: Outline samples sit this fraction of the way from the outline toward the light's centroid,
#: so a shadow ray to them never grazes the light's own edge.
OUTLINE_INSET = 1e-4
#: Shadow rays end this many float32 ulps (of the light's largest coordinate) off the light.
LIFT_ULPS = 256

# Columns of LightGeometry.table (the first of each 3-vector) and of its outline.
_V0, _EDGE1, _EDGE2, _NORMAL, _CDF_START, _INV_CDF_WIDTH = 0, 3, 6, 9, 12, 13
_START, _DIRECTION, _LENGTH_FRACTION = 0, 3, 6

#: Relative tolerance (of the light's largest coordinate) on two triangles' opposite corners
#: summing to their shared edge's ends: within it, the light is one parallelogram.
_PARALLELOGRAM_TOLERANCE = 1e-9

#: Up to this many triangles, an area light's triangle is picked by comparisons; beyond, by
#: binary search.
_LINEAR_PICK_FACES = 8


@dataclass(frozen=True)
class LightGeometry:
    """An area light's triangles as one float32 table, so a sample gathers one row.

    Columns: ``v0`` (0:3), ``v1 - v0`` (3:6), ``v2 - v0`` (6:9), unit normal (9:12), the
    triangle's start in the area CDF (12) and one over its CDF width (13).
    """

    table: np.ndarray  # (F, 14) float32
    cdf: np.ndarray  # (F,) float32, cumulative area fraction
    #: ``(origin, edge_a, edge_b, normal)`` when the light is one parallelogram (two
    #: triangles), sampled directly: no per-sample triangle lookup, exact stratification.
    parallelogram: tuple[np.ndarray, ...] | None = None
    #: ``(E, 7)`` float32 outline edges: start (0:3), end - start (3:6), cumulative length
    #: fraction at the edge's end (6); and ``(E, 3)`` the normal of the face each bounds.
    outline: np.ndarray | None = None
    outline_normal: np.ndarray | None = None
    #: How far off the light, along its normal, shadow rays end (world units).
    lift: float = 0.0

    @classmethod
    def of(cls, light: AreaLight) -> LightGeometry:
        tri = light.mesh.triangles
        areas = light.mesh.face_areas
        cdf = np.cumsum(areas) / areas.sum()
        lo = np.concatenate([[0.0], cdf[:-1]])
        table = np.concatenate(
            [
                tri[:, 0],
                tri[:, 1] - tri[:, 0],
                tri[:, 2] - tri[:, 0],
                light.mesh.face_normals,
                lo[:, None],
                1.0 / (cdf - lo)[:, None],
            ],
            axis=1,
        )
        outline, outline_normal = _outline(light)
        return cls(
            table.astype(np.float32),
            cdf.astype(np.float32),
            _parallelogram(light),
            outline,
            outline_normal,
            float(LIFT_ULPS * np.spacing(np.float32(np.abs(light.mesh.vertices).max()))),
        )

    @property
    def polygons(self) -> np.ndarray:
        """``(F, V, 3) float64`` the light as convex polygons: one quad for a parallelogram."""
        if self.parallelogram is not None:
            o, a, b, _ = (x.astype(np.float64) for x in self.parallelogram)
            return np.stack([o, o + a, o + a + b, o + b])[None]
        v0, e1, e2 = (self.table[:, i : i + 3].astype(np.float64) for i in (_V0, _EDGE1, _EDGE2))
        return np.stack([v0, v0 + e1, v0 + e2], axis=1)

    @property
    def polygon_normals(self) -> np.ndarray:
        """``(F, 3) float64`` the polygons' unit normals."""
        if self.parallelogram is not None:
            return self.parallelogram[3].astype(np.float64)[None]
        return self.table[:, _NORMAL : _NORMAL + 3].astype(np.float64)

    def sample_outline(self, t: np.ndarray) -> tuple[list, list]:
        """Per-axis points on the light's outline at arc-length fractions ``t`` in [0, 1)."""
        if self.outline is None or self.outline_normal is None:
            raise ValueError("this light has no outline to sample")
        cdf = self.outline[:, _LENGTH_FRACTION]
        edge = np.minimum(np.searchsorted(cdf, t, side="right"), len(cdf) - 1)
        row = np.take(self.outline, edge, axis=0)
        lo = np.where(edge > 0, cdf[np.maximum(edge - 1, 0)], 0.0)
        f = (t - lo) / (row[..., _LENGTH_FRACTION] - lo)
        positions = [row[..., _START + a] + f * row[..., _DIRECTION + a] for a in range(3)]
        normal = np.take(self.outline_normal, edge, axis=0)
        return positions, [normal[..., a] for a in range(3)]

    def rows(self, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The table row of the triangle each sample falls in, and ``u0`` rescaled to [0, 1]."""
        faces = len(self.cdf)
        if faces == 1:
            return self.table[0], u0
        if faces <= _LINEAR_PICK_FACES:
            face = np.zeros(u0.shape, np.intp)
            for bound in self.cdf[:-1]:
                face += u0 >= bound
        else:
            face = np.minimum(np.searchsorted(self.cdf, u0, side="right"), faces - 1)
        row = np.take(self.table, face, axis=0)
        return row, np.clip((u0 - row[..., _CDF_START]) * row[..., _INV_CDF_WIDTH], 0.0, 1.0)

    def sample(self, u0: np.ndarray, u1: np.ndarray) -> tuple[list, list]:
        """Per-axis sample positions and light normals for unit-square samples ``u0, u1``."""
        if self.parallelogram is not None:
            origin, edge_a, edge_b, normal = self.parallelogram
            positions = [origin[a] + u0 * edge_a[a] + u1 * edge_b[a] for a in range(3)]
            return positions, [normal[a] for a in range(3)]
        row, u0 = self.rows(u0)
        # Shirley's square-to-triangle map keeps the density uniform.
        su = np.sqrt(u0)
        b1, b2 = su * (1.0 - u1), su * u1
        positions = [
            row[..., _V0 + a] + b1 * row[..., _EDGE1 + a] + b2 * row[..., _EDGE2 + a]
            for a in range(3)
        ]
        normals = [row[..., _NORMAL + a] for a in range(3)]
        return positions, normals


def _parallelogram(light: AreaLight) -> tuple[np.ndarray, ...] | None:
    """``(origin, edge_a, edge_b, normal)`` if the light's two triangles form a parallelogram."""
    mesh = light.mesh
    if len(mesh.faces) != 2:
        return None
    t0, t1 = (set(face.tolist()) for face in mesh.faces)
    shared = sorted(t0 & t1)
    normals = mesh.face_normals
    if len(shared) != 2 or not np.allclose(normals[0], normals[1], atol=1e-6):
        return None
    (p,), (q,) = t0 - set(shared), t1 - set(shared)
    v = mesh.vertices
    s1, s2 = v[shared[0]], v[shared[1]]
    if not np.allclose(v[p] + v[q], s1 + s2, atol=_PARALLELOGRAM_TOLERANCE * (1 + np.abs(v).max())):
        return None
    corners = (v[p], s1 - v[p], s2 - v[p], normals[0])
    return tuple(c.astype(np.float32) for c in corners)


def _outline(light: AreaLight) -> tuple[np.ndarray, np.ndarray]:
    """The light's boundary edges (used by one face only), inset toward its centroid."""
    mesh = light.mesh
    edges = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    face = np.tile(np.arange(len(mesh.faces)), 3)
    key = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = counts[inverse.ravel()] == 1
    if not boundary.any():  # a closed emitter: every edge is shared, sample them all
        boundary[:] = True
    centroid = mesh.vertices.mean(axis=0)
    a, b = mesh.vertices[edges[boundary, 0]], mesh.vertices[edges[boundary, 1]]
    a, b = a + OUTLINE_INSET * (centroid - a), b + OUTLINE_INSET * (centroid - b)
    length = np.linalg.norm(b - a, axis=1)
    cdf = np.cumsum(length) / length.sum()
    table = np.concatenate([a, b - a, cdf[:, None]], axis=1).astype(np.float32)
    return table, mesh.face_normals[face[boundary]].astype(np.float32)


def sample_area_light(light: AreaLight, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map unit-square samples to points uniform in the light's area.

    Args:
        light: the area light.
        u: ``(..., 2)`` samples in ``[0, 1)^2``; the first coordinate picks the triangle by
            area, so stratification in ``u`` carries over to the mesh.

    Returns:
        ``positions: (..., 3) float32`` and ``normals: (..., 3) float32`` (the face normals).
    """
    u = np.asarray(u, dtype=np.float32)
    positions, normals = LightGeometry.of(light).sample(u[..., 0], u[..., 1])
    normals = [np.broadcast_to(c, u.shape[:-1]) for c in normals]
    return np.stack(positions, axis=-1), np.stack(normals, axis=-1)
