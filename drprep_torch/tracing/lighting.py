"""Direct illumination at surface points: shadow rays to every light and the irradiance.

Point lights: ``E = I cos(theta) / r^2`` when unoccluded; directional lights (at infinity):
``E = E_perp cos(theta)`` when a shadow ray against their direction escapes the scene.

Area lights: ``S`` stratified samples uniform in area (one per stratum, randomly shifted),
each weighted by the integrand ``w = L cos(theta) cos(theta') / r^2``. The plain estimate
``A / S * sum(w V)`` needs hundreds of samples for 1% where the integrand varies over the
light, so the irradiance is the closed-form unoccluded irradiance
(:mod:`drprep_torch.tracing.form_factors`) times the sampled, integrand-weighted unoccluded fraction
``sum(w V) / sum(w)``: exact wherever the light is fully visible, and the samples only decide
the shadows (the "analytic direct illumination with stochastic shadows" ratio estimator of
Heitz et al., 2018).

Point formation samples three kinds of points again. Unlit points next to lit ones get extra
samples along the light's outline (``outline_samples``), where a sliver of visible light always
lies; for those points the weighted fraction mixes area and outline samples, a slight bias
accepted on the edge of a shadow. Partly shadowed points get a finer grid
(``partial_samples``): 16 samples give their irradiance in steps of 1/16, noise that the
denoiser, which fits radiance against irradiance, would otherwise carry into every penumbra.
Those that see under half a light get a finer one still (``faint_samples``): there the same
error in the visible share is a larger part of the irradiance. A point that a finer grid finds
unlit was lit through a sliver, and the outline's share overstates it: it keeps no more than
``1 / (samples + 2)`` of the light.

A sample counts only where it passes the paper's rules: the cosine between the receiver's normal
(turned toward its camera) and the light direction exceeds ``cos_min`` (grazing light excluded,
light on the camera's side) and the emitter faces the receiver.
"""

from __future__ import annotations

import math

import numpy as np

from ..scene import AreaLight, DirectionalLight, Light, PointLight
from .config import LightSamplingConfig
from .form_factors import polygon_irradiance
from .light_geometry import LightGeometry
from .light_kernels import parallelogram_shadow_rays, shadow_sums
from .raytracing import RayTracer

#: Shadow segments stop this fraction short of their end (which is already lifted a few ulps
#: off the light), so the surface at the end is never reported as the occluder.
SHADOW_SHORTEN = 1e-5


#: Shadow rays per block of light sampling (65536: the arrays stay in cache). Each block of
#: points has its own random stream, so results do not depend on thread count or chunk size,
#: and runs on one thread.
LIGHT_BLOCK_RAYS = 1 << 16
#: Calls with few points are still cut into this many blocks.
MIN_BLOCKS = 4


def light_geometries(lights: list[Light]) -> dict[int, LightGeometry]:
    """The sampling layout of every area light, by light index."""
    return {i: LightGeometry.of(x) for i, x in enumerate(lights) if isinstance(x, AreaLight)}


def light_block_points(
    n_points: int, lights: list[Light], config: LightSamplingConfig, outline_samples: int = 0
) -> int:
    """Points per block of light sampling in a call over ``n_points`` points: each block draws
    its own jitter, so a call's result is the same however its blocks are shared out."""
    has_area = any(isinstance(light, AreaLight) for light in lights)
    per_point = config.area_samples + outline_samples if has_area else 1
    # Small calls still split into a few blocks, so every thread gets work; the split depends
    # on the number of points only, never on the machine.
    return max(1, min(LIGHT_BLOCK_RAYS // per_point, -(-n_points // MIN_BLOCKS)))


def direct_illumination(
    tracer: RayTracer,
    positions: np.ndarray,
    normals: np.ndarray,
    lights: list[Light],
    config: LightSamplingConfig,
    stream: int = 0,
    outline_samples: int = 0,
    geometry: dict[int, LightGeometry] | None = None,
    blocks: tuple[int, int] | None = None,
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
        outline_samples: extra samples per area light spread along its outline, counted with
            the area samples (for shadow boundaries, where a sliver of light hides).
        geometry: :func:`light_geometries` of ``lights``, when the caller makes many calls.
        blocks: ``(block_points, first_block)`` when ``positions`` are rows
            ``first_block * block_points`` on of a larger call (one shard of it), whose
            :func:`light_block_points` is ``block_points``: the shard draws that call's jitter.

    Returns:
        ``visibility: (N, L) float32``, the fraction of a light's samples that illuminate the
        point unoccluded, and ``irradiance: (N, L, 3) float32``.
    """
    n_points = len(positions)
    visibility = np.zeros((n_points, len(lights)), np.float32)
    irradiance = np.zeros((n_points, len(lights), 3), np.float32)
    tables = geometry if geometry is not None else light_geometries(lights)
    if blocks is None:
        blocks = (light_block_points(n_points, lights, config, outline_samples), 0)
    block_points, first_block = blocks

    def block(start: int) -> None:
        end = min(start + block_points, n_points)
        p, n = positions[start:end], normals[start:end]
        for index, light in enumerate(lights):
            if isinstance(light, AreaLight):
                key = [config.seed, stream, index, first_block + start // block_points]
                rng = np.random.default_rng(key)
                geometry_i = tables[index]
                if geometry_i.parallelogram is not None and not outline_samples:
                    vis, irr = _parallelogram_light(tracer, p, n, light, geometry_i, config, rng)
                else:
                    vis, irr = _area_light(
                        tracer, p, n, light, geometry_i, config, rng, outline_samples
                    )
            elif isinstance(light, PointLight):
                vis, irr = _point_light(tracer, p, n, light, config)
            else:
                vis, irr = _directional_light(tracer, p, n, light, config)
            visibility[start:end, index] = vis
            irradiance[start:end, index] = irr

    tracer.map(block, range(0, n_points, block_points))
    return visibility, irradiance


def _point_light(tracer, positions, normals, light: PointLight, config):
    to_light = light.position - positions
    dist2 = np.einsum("ij,ij->i", to_light, to_light)
    cos_r = np.einsum("ij,ij->i", normals, to_light) / np.sqrt(dist2)
    vis = np.zeros(len(positions), bool)
    idx = np.flatnonzero(cos_r > config.cos_min)
    if idx.size:
        origins = tracer.offset(positions[idx], normals[idx]).astype(np.float64)
        seg = light.position - origins
        length = np.sqrt(np.einsum("ij,ij->i", seg, seg))
        blocked = tracer.occluded(
            origins, seg / length[:, None], length * (1.0 - SHADOW_SHORTEN), kind="shadow"
        )
        vis[idx] = ~blocked
    irr = np.where(vis, cos_r / dist2, 0.0)[:, None] * light.intensity
    return vis.astype(np.float32), irr


def _directional_light(tracer, positions, normals, light: DirectionalLight, config):
    to_light = -np.asarray(light.direction, np.float64)
    cos_r = normals @ to_light
    vis = np.zeros(len(positions), bool)
    idx = np.flatnonzero(cos_r > config.cos_min)
    if idx.size:
        origins = tracer.offset(positions[idx], normals[idx]).astype(np.float64)
        directions = np.broadcast_to(to_light, origins.shape)
        blocked = tracer.occluded(origins, directions, np.full(idx.size, np.inf), kind="shadow")
        vis[idx] = ~blocked
    irr = np.where(vis, cos_r, 0.0)[:, None] * light.irradiance
    return vis.astype(np.float32), irr


def _area_light(
    tracer, positions, normals, light: AreaLight, tris: LightGeometry, config, rng, outline=0
):
    """Area-light visibility by stratified samples, irradiance by the ratio estimator.

    Per-sample arrays are ``(n, S)`` float32, one per axis, because numpy reductions over a
    length-3 axis cost more than the ray queries. Shadow rays go from the offset origin to the
    sample with unnormalised directions and ``tmax`` just under 1; masked samples get a
    negative ``tmax``, which Embree skips, so no compaction pass is needed.
    """
    n, count = len(positions), config.area_samples
    k = math.isqrt(count)
    # A k x k grid of strata shifted by one random offset per point (a Cranley-Patterson
    # rotation): one sample in every stratum, unbiased, two random numbers per point.
    cells = np.arange(count)
    grid = np.stack([cells // k, cells % k]).astype(np.float32) * np.float32(1 / k)
    shift = rng.random((2, n, 1), dtype=np.float32) * np.float32(1 / k)
    u0, u1 = grid[0] + shift[0], grid[1] + shift[1]
    samples, light_normals = tris.sample(u0, u1)
    if outline:
        # Shadow-boundary pass: a sliver of visible light touches the light's outline, so
        # samples along it find light that area samples miss.
        t = (np.arange(outline, dtype=np.float32) + rng.random((n, 1), np.float32)) / outline
        edge_points, edge_normals = tris.sample_outline(t)
        samples = [
            np.concatenate([a, b], axis=1) for a, b in zip(samples, edge_points, strict=True)
        ]
        light_normals = [
            np.concatenate([np.broadcast_to(a, (n, count)), b], axis=1)
            for a, b in zip(light_normals, edge_normals, strict=True)
        ]
        count += outline
    nrm = normals.astype(np.float32)
    origins = tracer.offset(positions, nrm)
    seg = [samples[a] - origins[:, a : a + 1] for a in range(3)]
    dot_r = seg[0] * nrm[:, :1] + seg[1] * nrm[:, 1:2] + seg[2] * nrm[:, 2:]
    dot_e = -(seg[0] * light_normals[0] + seg[1] * light_normals[1] + seg[2] * light_normals[2])
    inv_dist = 1.0 / np.sqrt(seg[0] * seg[0] + seg[1] * seg[1] + seg[2] * seg[2])
    cos_r = dot_r * inv_dist
    cos_e = dot_e * inv_dist
    if light.two_sided:
        np.abs(cos_e, out=cos_e)
    ok = (cos_r > config.cos_min) & (cos_e > 0)
    blocked = np.zeros(ok.size, bool)
    if ok.any():
        # End each segment a few ulps off the light, on the receiver's side: at grazing angles
        # a segment that ends on the light plane would hit the light it is aimed at.
        side = np.sign(dot_e) if light.two_sided else np.float32(1)
        ray = [seg[a] + (tris.lift * side) * light_normals[a] for a in range(3)]
        tmax = np.where(ok, np.float32(1.0 - SHADOW_SHORTEN), np.float32(-1.0)).reshape(-1)
        blocked = tracer.occluded(
            np.repeat(origins, count, axis=0), np.stack(ray, axis=-1).reshape(-1, 3), tmax, "shadow"
        )
    weight = cos_r * cos_e * inv_dist * inv_dist
    return _ratio_estimate(positions, normals, light, tris, ok, blocked, weight)


def _parallelogram_light(tracer, positions, normals, light: AreaLight, tris, config, rng):
    """:func:`_area_light` for a light that is one parallelogram, without outline samples:
    the rays and their integrand weights come from one compiled loop
    (:func:`.light_kernels.parallelogram_shadow_rays`)."""
    n, count = len(positions), config.area_samples
    shift = rng.random((2, n), dtype=np.float32)
    nrm = np.ascontiguousarray(normals, dtype=np.float32)
    corner, edge_a, edge_b, light_normal = tris.parallelogram
    origins, directions, tmax, counts, weight = parallelogram_shadow_rays(
        tracer.offset(positions, nrm),
        nrm,
        shift,
        corner,
        edge_a,
        edge_b,
        light_normal,
        math.isqrt(count),
        float(tris.lift),
        bool(light.two_sided),
        float(config.cos_min),
        np.float32(1.0 - SHADOW_SHORTEN),
    )
    blocked = np.zeros(counts.size, bool)
    if counts.any():
        blocked = tracer.occluded(origins, directions, tmax, "shadow")
    return _ratio_estimate(positions, normals, light, tris, counts, blocked, weight)


def _ratio_estimate(positions, normals, light, tris, counts, blocked, weight):
    """Visibility fraction and irradiance: the closed form shadowed by ``sum(w V) / sum(w)``.

    Args:
        counts: ``(n, S) bool`` samples that pass the cosine rules.
        blocked: ``(n S,) bool`` their shadow rays that hit something.
        weight: ``(n, S) float32`` the integrand ``cos cos' / r^2`` of each sample.
    """
    n, count = counts.shape
    total, seen, visible = shadow_sums(counts, blocked, weight)
    irr = np.zeros((n, 3))
    lit = np.flatnonzero(seen > 0)  # the closed form only where some light arrives
    if lit.size:
        exact = polygon_irradiance(
            positions[lit], normals[lit], tris.polygons, tris.polygon_normals, light.two_sided
        ).sum(axis=1)
        irr[lit] = (exact * (seen[lit] / total[lit]))[:, None] * light.radiance
    return visible.astype(np.float32) / np.float32(count), irr
