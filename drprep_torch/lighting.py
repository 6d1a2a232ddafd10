"""Direct illumination at surface points: shadow rays to every light and the irradiance.

Point lights: ``E = I cos(theta) / r^2`` when unoccluded.

Area lights: ``S`` stratified, jittered samples uniform in area, each weighted by the
integrand ``w = L cos(theta) cos(theta') / r^2``. The plain estimate ``A / S * sum(w V)`` needs
hundreds of samples for 1% where the integrand varies over the light, so the irradiance is the
closed-form unoccluded irradiance (:mod:`drprep_torch.form_factors`) times the sampled,
integrand-weighted unoccluded fraction ``sum(w V) / sum(w)``: exact wherever the light is fully
visible, and the samples only decide the shadows (the "analytic direct illumination with
stochastic shadows" ratio estimator of Heitz et al., 2018).

A sample counts only where it passes the paper's rules: the cosine between the receiver's normal
(turned toward its camera) and the light direction exceeds ``cos_min`` (grazing light excluded,
light on the camera's side) and the emitter faces the receiver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .form_factors import polygon_irradiance
from .raytracing import RayTracer, offset_ray_origin
from .scene import AreaLight, Light, PointLight

#: Shadow segments stop this fraction short of the light, so the light's own surface (or the
#: light sample's offset point) is never reported as the occluder.
SHADOW_SHORTEN = 1e-5


@dataclass(frozen=True)
class LightSamplingConfig:
    """How direct light is estimated.

    Attributes:
        area_samples: shadow rays per area light and point, a perfect square (stratified
            ``k x k`` over the light's area, jittered per point). They decide visibility and
            shadowing only (unshadowed irradiance is exact); raise it for smoother penumbrae.
        cos_min: the paper's grazing cut-off: a light direction counts only where
            ``cos(normal, light) > cos_min`` (0.01 in the paper).
        seed: seed of the jitter, so two runs give the same bits.
    """

    area_samples: int = 16
    cos_min: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        k = math.isqrt(self.area_samples) if self.area_samples > 0 else 0
        if k < 1 or k * k != self.area_samples:
            raise ValueError(f"area_samples must be a perfect square >= 1, got {self.area_samples}")
        if not -1.0 <= self.cos_min < 1.0:
            raise ValueError(f"cos_min must be in [-1, 1), got {self.cos_min}")


#: Up to this many triangles, an area light's triangle is picked by comparisons; beyond, by
#: binary search.
_LINEAR_PICK_FACES = 8


@dataclass(frozen=True)
class _LightTriangles:
    """An area light's triangles as one float32 table, so a sample gathers one row.

    Columns: ``v0`` (0:3), ``v1 - v0`` (3:6), ``v2 - v0`` (6:9), unit normal (9:12), the
    triangle's start in the area CDF (12) and one over its CDF width (13).
    """

    table: np.ndarray  # (F, 14) float32
    cdf: np.ndarray  # (F,) float32, cumulative area fraction
    #: ``(origin, edge_a, edge_b, normal)`` when the light is one parallelogram (two
    #: triangles), sampled directly: no per-sample triangle lookup, exact stratification.
    parallelogram: tuple[np.ndarray, ...] | None = None

    @classmethod
    def of(cls, light: AreaLight) -> _LightTriangles:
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
        return cls(table.astype(np.float32), cdf.astype(np.float32), _parallelogram(light))

    @property
    def polygons(self) -> np.ndarray:
        """``(F, V, 3) float64`` the light as convex polygons: one quad for a parallelogram."""
        if self.parallelogram is not None:
            o, a, b, _ = (x.astype(np.float64) for x in self.parallelogram)
            return np.stack([o, o + a, o + a + b, o + b])[None]
        v0, e1, e2 = (self.table[:, i : i + 3].astype(np.float64) for i in (0, 3, 6))
        return np.stack([v0, v0 + e1, v0 + e2], axis=1)

    @property
    def polygon_normals(self) -> np.ndarray:
        """``(F, 3) float64`` the polygons' unit normals."""
        if self.parallelogram is not None:
            return self.parallelogram[3].astype(np.float64)[None]
        return self.table[:, 9:12].astype(np.float64)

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
        return row, np.clip((u0 - row[..., 12]) * row[..., 13], 0.0, 1.0)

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
        positions = [row[..., a] + b1 * row[..., 3 + a] + b2 * row[..., 6 + a] for a in range(3)]
        normals = [row[..., 9 + a] for a in range(3)]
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
    if not np.allclose(v[p] + v[q], s1 + s2, atol=1e-9 * (1 + np.abs(v).max())):
        return None
    corners = (v[p], s1 - v[p], s2 - v[p], normals[0])
    return tuple(c.astype(np.float32) for c in corners)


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
    positions, normals = _LightTriangles.of(light).sample(u[..., 0], u[..., 1])
    normals = [np.broadcast_to(c, u.shape[:-1]) for c in normals]
    return np.stack(positions, axis=-1), np.stack(normals, axis=-1)


#: Points per block of light sampling: each block has its own random stream (so results do
#: not depend on thread count or chunk size) and runs on one thread.
LIGHT_BLOCK_POINTS = 4096


def direct_illumination(
    tracer: RayTracer,
    positions: np.ndarray,
    normals: np.ndarray,
    lights: list[Light],
    config: LightSamplingConfig,
    stream: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Visibility and irradiance of every light at every point.

    Args:
        tracer: the scene's ray tracer.
        positions: ``(N, 3)`` float surface points.
        normals: ``(N, 3)`` unit geometric normals, turned toward the observing camera.
        lights: the scene's lights (L).
        config: sampling parameters.
        stream: distinguishes independent calls (the camera being visited), so each draws its
            own jitter from ``config.seed``.

    Returns:
        ``visibility: (N, L) float32``, the fraction of a light's samples that illuminate the
        point unoccluded, and ``irradiance: (N, L, 3) float32``.
    """
    n_points = len(positions)
    visibility = np.zeros((n_points, len(lights)), np.float32)
    irradiance = np.zeros((n_points, len(lights), 3), np.float32)
    tables = {i: _LightTriangles.of(x) for i, x in enumerate(lights) if isinstance(x, AreaLight)}

    def block(start: int) -> None:
        end = min(start + LIGHT_BLOCK_POINTS, n_points)
        p, n = positions[start:end], normals[start:end]
        for index, light in enumerate(lights):
            if isinstance(light, AreaLight):
                key = [config.seed, stream, index, start // LIGHT_BLOCK_POINTS]
                rng = np.random.default_rng(key)
                vis, irr = _area_light(tracer, p, n, light, tables[index], config, rng)
            else:
                vis, irr = _point_light(tracer, p, n, light, config)
            visibility[start:end, index] = vis
            irradiance[start:end, index] = irr

    tracer.map(block, range(0, n_points, LIGHT_BLOCK_POINTS))
    return visibility, irradiance


def _point_light(tracer, positions, normals, light: PointLight, config):
    to_light = light.position - positions
    dist2 = np.einsum("ij,ij->i", to_light, to_light)
    cos_r = np.einsum("ij,ij->i", normals, to_light) / np.sqrt(dist2)
    vis = np.zeros(len(positions), bool)
    idx = np.flatnonzero(cos_r > config.cos_min)
    if idx.size:
        origins = offset_ray_origin(positions[idx], normals[idx]).astype(np.float64)
        seg = light.position - origins
        length = np.sqrt(np.einsum("ij,ij->i", seg, seg))
        blocked = tracer.occluded(
            origins, seg / length[:, None], length * (1.0 - SHADOW_SHORTEN), kind="shadow"
        )
        vis[idx] = ~blocked
    irr = np.where(vis, cos_r / dist2, 0.0)[:, None] * light.intensity
    return vis.astype(np.float32), irr


def _area_light(tracer, positions, normals, light: AreaLight, tris: _LightTriangles, config, rng):
    """Area-light visibility by stratified samples, irradiance by the ratio estimator.

    Per-sample arrays are ``(n, S)`` float32, one per axis, because numpy reductions over a
    length-3 axis cost more than the ray queries. Shadow rays go from the offset origin to the
    sample with unnormalised directions and ``tmax`` just under 1; masked samples get a
    negative ``tmax``, which Embree skips, so no compaction pass is needed.
    """
    n, count = len(positions), config.area_samples
    k = math.isqrt(count)
    cells = np.arange(count)
    row, col = (cells // k).astype(np.float32), (cells % k).astype(np.float32)
    u0 = (row + rng.random((n, count), dtype=np.float32)) * np.float32(1 / k)
    u1 = (col + rng.random((n, count), dtype=np.float32)) * np.float32(1 / k)
    samples, light_normals = tris.sample(u0, u1)
    nrm = normals.astype(np.float32)
    origins = offset_ray_origin(positions, nrm)
    seg = [samples[a] - origins[:, a : a + 1] for a in range(3)]
    dot_r = seg[0] * nrm[:, :1] + seg[1] * nrm[:, 1:2] + seg[2] * nrm[:, 2:]
    dot_e = -(seg[0] * light_normals[0] + seg[1] * light_normals[1] + seg[2] * light_normals[2])
    inv_dist = 1.0 / np.sqrt(seg[0] * seg[0] + seg[1] * seg[1] + seg[2] * seg[2])
    cos_r = dot_r * inv_dist
    cos_e = dot_e * inv_dist
    if light.two_sided:
        np.abs(cos_e, out=cos_e)
    ok = (cos_r > config.cos_min) & (cos_e > 0)
    vis = ok
    if ok.any():
        tmax = np.where(ok, np.float32(1.0 - SHADOW_SHORTEN), np.float32(-1.0)).reshape(-1)
        blocked = tracer.occluded(
            np.repeat(origins, count, axis=0), np.stack(seg, axis=-1).reshape(-1, 3), tmax, "shadow"
        )
        vis = ok & ~blocked.reshape(n, count)
    weight = np.where(ok, cos_r * cos_e * (inv_dist * inv_dist), np.float32(0))
    total = weight.sum(axis=1, dtype=np.float64)
    seen = np.where(vis, weight, np.float32(0)).sum(axis=1, dtype=np.float64)
    unshadowed = np.divide(seen, total, out=np.zeros(n), where=total > 0)
    exact = polygon_irradiance(
        positions, normals, tris.polygons, tris.polygon_normals, light.two_sided
    ).sum(axis=1)
    irr = (exact * unshadowed)[:, None] * light.radiance
    return vis.mean(axis=1, dtype=np.float32), irr
