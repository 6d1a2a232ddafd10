"""What the other cameras saw at the exact spot an observation's pixel sees.

An observation belongs to a point, but its pixel's centre sees the surface up to half a pixel
away from that point, and on a textured surface half a pixel is a different texel. So the
spot is recomputed: the ray through the pixel centre meets the point's tangent plane at
:func:`pixel_spots`. Projected into another camera that sees the point, the spot falls between
four pixel centres; those four pixels, where they hold an observation of the same object that
is not mixed, are its *taps*, weighted bilinearly (:func:`other_view_taps`). A bilinear sample
of four noisy pixels has on average 4/9 of one pixel's variance, so a tap group counts about
twice as much as the observation's own pixel in :func:`aligned_estimate`.

Only cameras whose pixel footprint at the point is at most ``footprint_ratio`` times the
observation's own are asked: a coarser view blurs the texel. Everything reads the observation
and point tables and the pixel-to-observation map of :class:`.neighbourhoods.NeighbourTables`,
in plain torch, on any device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from ..colour import LUMINANCE_WEIGHTS, luminance
from ..numerics import PARALLEL, TINY
from ..points import DRPoints
from ..projection import MAX_FOOTPRINT_STRETCH, CameraArrays, project
from .neighbour_kernels import NeighbourArrays
from .neighbourhoods import NeighbourTables, footprints
from .view_sample_kernels import EstimateSettings, multi_view_estimate_kernel

#: Pairs (observation, other view) handled at once: bounds the (pairs, 4) temporaries.
_CHUNK_PAIRS = 1 << 18
#: A tap group's weight relative to the observation's own pixel (inverse variance, above).
TAP_WEIGHT = 2.0


@dataclass
class Taps:
    """Flat list of taps: tap ``t`` of observation ``owner[t]`` is the observation
    ``observation[t]`` (in another camera) with bilinear weight ``weight[t]``.

    Attributes:
        owner: ``(T,) int64`` index into the observations the taps were asked for.
        observation: ``(T,) int64`` the observation holding the tap's pixel.
        weight: ``(T,) float32`` bilinear weight (the four taps of one view sum to at most 1).
    """

    owner: torch.Tensor
    observation: torch.Tensor
    weight: torch.Tensor


def pixel_spots(points: DRPoints, observations: torch.Tensor) -> torch.Tensor:
    """``(k, 3) float64`` where the ray through each observation's pixel centre meets its
    point's tangent plane (the point itself when the ray runs along the plane)."""
    camera = points.obs_camera[observations].long()
    point = points.obs_point[observations]
    to_world = points.camera_to_world[camera].double()
    fx, fy, cx, cy = points.intrinsics[camera].double().unbind(1)
    centre_xy = points.obs_pixel[observations].double().floor() + 0.5
    local = torch.stack(
        [(centre_xy[:, 0] - cx) / fx, (centre_xy[:, 1] - cy) / fy, torch.ones_like(fx)], 1
    )
    direction = torch.einsum("kij,kj->ki", to_world[:, :3, :3], local)
    origin = to_world[:, :3, 3]
    position = points.position[point].double()
    normal = points.normal[point].double()
    along = (direction * normal).sum(1)
    t = ((position - origin) * normal).sum(1) / along.where(along.abs() > PARALLEL, 1.0)
    spot = origin + t[:, None] * direction
    return torch.where((along.abs() > PARALLEL)[:, None], spot, position)


def _project(points: DRPoints, cameras: torch.Tensor, world: torch.Tensor) -> torch.Tensor:
    """``(k, 2) float64`` continuous pixel coordinates of ``world: (k, 3)`` in ``cameras``."""
    pixels, _ = project(
        points.camera_to_world[cameras].double(), points.intrinsics[cameras].double(), world
    )
    return pixels


def held_at(
    tables: NeighbourTables,
    camera: torch.Tensor,
    x: torch.Tensor,
    y: torch.Tensor,
    obj: torch.Tensor,
    usable: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The observation held by pixel ``(x, y)`` of ``camera`` (all ``(k,) int64``) and
    ``(k,) bool`` where there is one that is ``usable`` (``(M,) bool``) and of object ``obj``
    (the index is 0 elsewhere)."""
    width, height = tables.cam_width[camera], tables.cam_height[camera]
    inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    pixel = tables.cam_offset[camera] + y.clamp(min=0) * width + x.clamp(min=0)
    held = tables.obs_map[torch.where(inside, pixel, 0)].long()
    ok = inside & (held >= 0)
    held = held.clamp(min=0)
    ok &= usable[held] & (tables.object_id[tables.obs_point[held]] == obj)
    return held, ok


def own_view_neighbours(
    tables: NeighbourTables, observations: torch.Tensor, usable: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``usable`` same-object observations held by the 8 pixels around each of
    ``observations: (k,) int64`` in its own camera: ``(owner, neighbour)``, both ``(P,)
    int64``, ``owner`` indexing ``observations``."""
    camera = tables.obs_camera[observations].long()
    x0, y0 = tables.obs_x[observations].long(), tables.obs_y[observations].long()
    obj = tables.object_id[tables.obs_point[observations]]
    owners, neighbours = [], []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                held, ok = held_at(tables, camera, x0 + dx, y0 + dy, obj, usable)
                owners.append(torch.nonzero(ok).squeeze(1))
                neighbours.append(held[ok])
    return torch.cat(owners), torch.cat(neighbours)


def other_view_pairs(
    points: DRPoints, tables: NeighbourTables, observations: torch.Tensor, max_views: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each observation paired with up to ``max_views`` other observations of its point, best
    view first (smallest footprint): ``(owner, other)``, both ``(P,) int64``, ``owner``
    indexing ``observations``."""
    point = points.obs_point[observations]
    first = tables.offsets[point]
    count = tables.offsets[point + 1] - first
    # The first max_views + 1 of the point's visit order hold max_views others at least.
    take = count.clamp(max=max_views + 1)
    owner = torch.repeat_interleave(torch.arange(len(observations), device=point.device), take)
    rank = torch.arange(len(owner), device=point.device)
    rank -= torch.repeat_interleave(torch.cumsum(take, 0) - take, take)
    other = tables.visit[first[owner] + rank]
    keep = other != observations[owner]
    owner, other = owner[keep], other[keep]
    # Where the observation itself was not among the first max_views + 1, one extra remains.
    extra = torch.ones_like(owner, dtype=torch.bool)
    if len(owner):
        start = torch.ones_like(owner, dtype=torch.bool)
        start[1:] = owner[1:] != owner[:-1]
        index = torch.arange(len(owner), device=owner.device)
        run_start = torch.cummax(torch.where(start, index, 0), 0).values
        extra = (index - run_start) < max_views
    return owner[extra], other[extra]


def other_view_taps(
    points: DRPoints,
    tables: NeighbourTables,
    observations: torch.Tensor,
    max_views: int = 4,
    footprint_ratio: float = 1.5,
) -> Taps:
    """The taps of ``observations: (k,) int64`` in up to ``max_views`` other cameras that see
    their points (module docstring)."""
    owner, other = other_view_pairs(points, tables, observations, max_views)
    own_footprint = footprints(points, observations)
    fine = footprints(points, other) <= footprint_ratio * own_footprint[owner]
    owner, other = owner[fine], other[fine]
    spots = pixel_spots(points, observations)
    out_owner, out_obs, out_weight = [], [], []
    for start in range(0, len(owner), _CHUNK_PAIRS):
        o, q = owner[start : start + _CHUNK_PAIRS], other[start : start + _CHUNK_PAIRS]
        camera = points.obs_camera[q].long()
        uv = _project(points, camera, spots[o]) - 0.5
        corner = uv.floor()
        frac = (uv - corner).float()
        obj = tables.object_id[points.obs_point[observations[o]]]
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            x, y = corner[:, 0].long() + dx, corner[:, 1].long() + dy
            tap, ok = held_at(tables, camera, x, y, obj, tables.obs_usable)
            wx = frac[:, 0] if dx else 1 - frac[:, 0]
            wy = frac[:, 1] if dy else 1 - frac[:, 1]
            out_owner.append(o[ok])
            out_obs.append(tap[ok])
            out_weight.append((wx * wy)[ok])
    if not out_owner:
        empty = torch.zeros(0, dtype=torch.int64, device=observations.device)
        return Taps(empty, empty, torch.zeros(0, device=observations.device))
    return Taps(torch.cat(out_owner), torch.cat(out_obs), torch.cat(out_weight))


def tap_means(taps: Taps, values: torch.Tensor, count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per owner, the weighted mean of ``values: (M, ...)`` over its taps, and the sum of the
    weights: ``(count, ...)`` (0 where no tap) and ``(count,) float64``."""
    w = taps.weight.double()
    total = torch.zeros(count, dtype=torch.float64, device=w.device).index_add_(0, taps.owner, w)
    v = values[taps.observation].double()
    shape = (count, *values.shape[1:])
    weighted = w.view(-1, *([1] * (values.dim() - 1))) * v
    summed = torch.zeros(shape, dtype=torch.float64, device=w.device).index_add_(
        0, taps.owner, weighted
    )
    safe = total.clamp(min=TINY).view(-1, *([1] * (values.dim() - 1)))
    return torch.where(total.view_as(safe) > 0, summed / safe, 0.0), total


def tap_luminance(
    points: DRPoints,
    tables: NeighbourTables,
    observations: torch.Tensor,
    max_views: int = 4,
    footprint_ratio: float = 1.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`tap_means` of the luminance over the :func:`other_view_taps` of ``observations:
    (k,) int64``: their weighted mean and total bilinear weight, ``(k,) float64`` each (0
    where no tap).

    On the CPU no tap is listed: it is the compiled aligned estimate with the robust test
    off, every tap at its bilinear weight (:func:`multi_view_estimate`), less the own pixel.
    """
    if points.device.type != "cpu":
        taps = other_view_taps(points, tables, observations, max_views, footprint_ratio)
        return tap_means(taps, luminance(points.obs_radiance), len(observations))
    unit = torch.ones(len(observations), dtype=torch.float64)
    estimate, total = multi_view_estimate(
        points, tables, observations, unit, max_views, footprint_ratio, robust_scale=math.inf
    )
    own = luminance(points.obs_radiance[observations].double())
    summed = luminance(estimate) * (1.0 + total) - own
    mean = torch.where(total > 0, summed / total.clamp(min=TINY), 0.0)
    return mean, total / TAP_WEIGHT


def aligned_estimate(
    points: DRPoints,
    observations: torch.Tensor,
    taps: Taps,
    relative_var: torch.Tensor,
    robust_scale: float = 2.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The observation's pixel averaged with the other views' taps at its spot.

    A tap whose luminance differs from the observation's own by more than ``robust_scale``
    deviations of their two noises is down-weighted (``exp(-z^2 / 2)``). The own pixel is the
    one unbiased measurement of its footprint: a tap interpolates another camera's pixels, so a
    feature narrower than about two pixels (a dark mark, a grout line) reaches it blurred, and
    a bright tap on a dark texel costs more relative error than all the noise it would average
    away. (Against the first average instead, which such taps have already brightened, the
    dark marks of ``data/tiles`` kept 2.4x the noisy input's relMSE.)

    Args:
        observations: ``(k,) int64``; taps: their :func:`other_view_taps`.
        relative_var: ``(k,) float64`` the noise variance of one pixel over its value squared.

    Returns:
        ``(k, 3) float64`` the estimate and ``(k,) float64`` the taps' total weight, in units
        of the observation's own pixel (0: no other view).
    """
    k = len(observations)
    own = points.obs_radiance[observations].double()
    tap_rgb = points.obs_radiance[taps.observation].double()
    tap_y = luminance(tap_rgb)
    weight = taps.weight.double() * TAP_WEIGHT

    def combine(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        total = torch.zeros(k, dtype=torch.float64, device=w.device).index_add_(0, taps.owner, w)
        summed = own.clone().index_add_(0, taps.owner, w[:, None] * tap_rgb)
        return summed / (1.0 + total)[:, None], total

    own_y = luminance(own).clamp(min=TINY)[taps.owner]
    spread = relative_var[taps.owner] * (own_y**2 + tap_y**2) * robust_scale**2
    return combine(weight * torch.exp(-0.5 * (tap_y - own_y) ** 2 / spread))


def multi_view_estimate(
    points: DRPoints,
    tables: NeighbourTables,
    observations: torch.Tensor,
    relative_var: torch.Tensor,
    max_views: int = 4,
    footprint_ratio: float = 1.5,
    robust_scale: float = 2.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`aligned_estimate` of ``observations: (k,) int64`` over their
    :func:`other_view_taps`, without listing the taps on the CPU (compiled, memory ``O(k)``).

    Returns:
        ``(k, 3) float64`` the estimate and ``(k,) float64`` the taps' total weight.
    """
    if points.device.type != "cpu":
        return multi_view_estimate_torch(
            points, tables, observations, relative_var, max_views, footprint_ratio, robust_scale
        )
    inputs = EstimateInputs.of(
        points, tables, observations, relative_var, max_views, footprint_ratio, robust_scale
    )
    estimate, total = multi_view_estimate_shard((0, len(observations)), inputs)
    return torch.from_numpy(estimate), torch.from_numpy(total)


class EstimateInputs(NamedTuple):
    """What :func:`multi_view_estimate_shard` reads: arrays, shared once with an engine's
    workers, and the observations to estimate with their relative noise variance."""

    observations: np.ndarray  # (k,) int64
    relative_var: np.ndarray  # (k,) float64
    tables: NeighbourArrays
    obs_pixel: np.ndarray  # (M, 2) float32
    normal: np.ndarray  # (N, 3) float32
    cameras: CameraArrays
    obs_radiance: np.ndarray  # (M, 3) float32
    settings: EstimateSettings

    @classmethod
    def of(
        cls,
        points: DRPoints,
        tables: NeighbourTables,
        observations: torch.Tensor,
        relative_var: torch.Tensor,
        max_views: int = 4,
        footprint_ratio: float = 1.5,
        robust_scale: float = 2.0,
    ) -> EstimateInputs:
        def array(t: torch.Tensor, dtype=None) -> np.ndarray:
            return np.ascontiguousarray(t.numpy(), dtype=dtype)

        return cls(
            observations=array(observations, np.int64),
            relative_var=array(relative_var, np.float64),
            tables=tables.arrays(),
            obs_pixel=array(points.obs_pixel),
            normal=array(points.normal),
            cameras=CameraArrays.of(points.camera_to_world, points.intrinsics),
            obs_radiance=array(points.obs_radiance),
            settings=EstimateSettings(
                luminance_weights=np.array(LUMINANCE_WEIGHTS, np.float64),
                max_views=int(max_views),
                footprint_ratio=float(footprint_ratio),
                robust_scale=float(robust_scale),
                tap_weight=float(TAP_WEIGHT),
                max_stretch=float(MAX_FOOTPRINT_STRETCH),
            ),
        )


def multi_view_estimate_shard(
    span: tuple[int, int], inputs: EstimateInputs
) -> tuple[np.ndarray, np.ndarray]:
    """The estimates of ``inputs.observations[first:stop]`` (an engine's task): each
    observation's is its own, so shards join into the whole call's.

    Returns:
        ``(n, 3) float64`` the estimates and ``(n,) float64`` the taps' total weight.
    """
    first, stop = span
    return multi_view_estimate_kernel(
        inputs.observations[first:stop],
        inputs.relative_var[first:stop],
        inputs.tables,
        inputs.obs_pixel,
        inputs.normal,
        inputs.cameras,
        inputs.obs_radiance,
        inputs.settings,
    )


def multi_view_estimate_torch(
    points, tables, observations, relative_var, max_views=4, footprint_ratio=1.5, robust_scale=2.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`multi_view_estimate` as :func:`other_view_taps` then :func:`aligned_estimate`
    (any device)."""
    taps = other_view_taps(points, tables, observations, max_views, footprint_ratio)
    return aligned_estimate(points, observations, taps, relative_var, robust_scale)
