"""Noise and highlight detection (the paper's steps 3-4) from the multi-view statistics of a point.

For every point, the luminance of its neighbourhood in every camera that sees it
(:mod:`drprep_torch.stages.neighbourhoods`) is summarised robustly: the interquartile range (IQR)
gives fences ``[Q1 - k IQR, Q3 + k IQR]``, the values inside are the "good" ones, and their
median and mean give the centre. An observation is an outlier when its luminance lies farther
from the median than ``k IQR_good + |mean_good - median_good|`` (a skewed neighbourhood widens
the band). The point's variation across cameras is its observations' standard deviation over
the median.

An outlier of a point that varies across cameras, or an observation much brighter than its
point's neighbourhood, is either noise or a camera that sees a specular highlight. The view
direction reflected about the normal is tested against each light enlarged by 5° (code 2: a
bright highlight, the light seen in the mirror direction) and 20° (code 1: an ordinary
Phong-like highlight); a point light is a sphere of that angular size. A highlight lights a
patch of the image, so the pixels around the observation in its camera must be bright too: a
single bright pixel in a mirror cone is a firefly. A highlight observation is flagged, not
called noise, and denoising leaves it as observed.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import torch

from ..colour import luminance
from ..engine import joined, map_ranges
from ..errors import is_count, is_real, require
from ..numerics import TINY
from ..points import HIGHLIGHT_MIRROR, HIGHLIGHT_NONE, HIGHLIGHT_PHONG, DRPoints
from ..scene import AreaLight, DirectionalLight, Light, PointLight, Scene
from ..tracing.light_geometry import LightGeometry
from ..tracing.raytracing import rays_cross_mesh
from .neighbour_kernels import luminance_summary_shard
from .neighbourhoods import NeighbourhoodConfig, NeighbourTables, SharedTables, gather

#: Points along a light's outline against which a reflected ray's angular distance is taken.
OUTLINE_POINTS = 64
#: Observations whose highlight code is computed at once (bounds the per-outline temporaries).
CODES_CHUNK = 1 << 16
#: Radians a ray must miss an area light's bounding cone by, beyond the widest highlight
#: angle, to skip its outline test: float32 directions are off by ~1e-6.
CONE_MARGIN = 1e-3


#: Neighbours whose luminance a point's statistics are taken from: about 100 estimate the
#: quartiles as well as the ~1,200 pixels that 25 cameras' windows hold, and sorting them is
#: what noise detection spends its time on.
NOISE_NEIGHBOURS = 100


@dataclass(frozen=True)
class NoiseConfig:
    """Parameters of noise and highlight detection, with the paper's choices as defaults.

    Attributes:
        neighbourhood: the pixels whose luminance is summarised (at most
            :data:`NOISE_NEIGHBOURS` a point).
        fence: ``k`` of the IQR fences (1.5, Tukey's).
        threshold: ``k`` of the outlier band around the median of the good values; 3 IQRs
            are about 4 standard deviations of Gaussian noise, so clean pixels are rarely
            flagged while fireflies always are.
        variation: cross-camera variation (std over median of the point's observations)
            above which an outlier is tested for a highlight.
        mirror_angle: the light's enlargement for a bright highlight (5°, in radians).
        phong_angle: the enlargement for an ordinary highlight (20°, in radians).
        min_neighbours: fewer good values than this and the point is not judged.
        highlight_ratio: an observation this many times brighter than its point's
            neighbourhood median is also tested for a highlight (a highlight seen by several
            cameras need not be an outlier of a neighbourhood that holds it).
        view_ratio: so is one whose 3x3 patch (box-filtered luminance) is this many times
            the dimmest patch among its point's views: a highlight seen against the view
            that does not see it, measured on patches rather than on single noisy pixels.
        patch_ratio: a highlight lights a patch: the mean luminance of the 8 pixels around
            the observation in its camera must be this many times the dimmest such
            surroundings among its point's views, or the observation is a firefly that
            happens to lie in a light's mirror cone (it is then noise, and denoised).
    """

    neighbourhood: NeighbourhoodConfig = field(
        default_factory=lambda: NeighbourhoodConfig(max_neighbours=NOISE_NEIGHBOURS)
    )
    fence: float = 1.5
    threshold: float = 3.0
    variation: float = 0.1
    mirror_angle: float = math.radians(5.0)
    phong_angle: float = math.radians(20.0)
    min_neighbours: int = 8
    highlight_ratio: float = 1.25
    view_ratio: float = 2.0
    patch_ratio: float = 1.75

    def __post_init__(self) -> None:
        for name in ("highlight_ratio", "view_ratio", "patch_ratio"):
            value = getattr(self, name)
            require(is_real(value) and value >= 1, name, ">= 1", value)
        for name in ("fence", "threshold"):
            require(
                is_real(getattr(self, name)) and getattr(self, name) > 0,
                name,
                "> 0",
                getattr(self, name),
            )
        require(
            is_real(self.variation) and self.variation >= 0, "variation", ">= 0", self.variation
        )
        for name in ("mirror_angle", "phong_angle"):
            angle = getattr(self, name)
            require(is_real(angle) and 0 <= angle <= math.pi, name, "in [0, pi] radians", angle)
        count = self.min_neighbours
        require(is_count(count) and count >= 0, "min_neighbours", "an integer >= 0", count)


def luminance_summary(
    points: DRPoints, tables: NeighbourTables, config: NoiseConfig, y_obs: torch.Tensor
) -> tuple[torch.Tensor, ...]:
    """Per point, the robust summary of its neighbourhood's luminance: median, mean and IQR of
    the values inside the IQR fences, and their count, each ``(N,)``. Compiled on the CPU,
    plain torch elsewhere (:func:`luminance_summary_torch`, the reference)."""
    if points.device.type != "cpu":
        return luminance_summary_torch(points, tables, config, y_obs)
    parts = map_ranges(
        luminance_summary_shard,
        points.num_points,
        tables.arrays(),
        np.ascontiguousarray(y_obs.numpy(), dtype=np.float32),
        config.neighbourhood.kernel_bounds(),
        float(config.fence),
        name="noise",
    )
    empty = (np.float32, np.float32, np.float32, np.int32)
    return tuple(
        torch.from_numpy(tables.in_point_order(joined(part, np.zeros(0, dtype))))
        for part, dtype in zip(parts or [[]] * 4, empty, strict=True)
    )


def luminance_summary_torch(
    points: DRPoints, tables: NeighbourTables, config: NoiseConfig, y_obs: torch.Tensor
) -> tuple[torch.Tensor, ...]:
    """:func:`luminance_summary` in plain torch, a block of points at a time."""
    n, device = points.num_points, points.device
    out = [torch.full((n,), float("nan"), device=device) for _ in range(3)]
    good = torch.zeros(n, dtype=torch.int64, device=device)
    step = config.neighbourhood.chunk_points
    width = config.neighbourhood.max_neighbours + (2 * config.neighbourhood.window + 1) ** 2
    for first in range(0, n, step):
        stop = min(first + step, n)
        nb = gather(tables, config.neighbourhood, first, stop)
        values = torch.full((stop - first, width), float("nan"), device=device)
        values[nb.point - first, nb.rank] = y_obs[nb.observation]
        summary = _robust_summary(values, config.fence)
        for target, value in zip(out, summary[:3], strict=True):
            target[first:stop] = value
        good[first:stop] = summary[3]
    return (*out, good)


def detect_noise(
    points: DRPoints,
    lights: list[Light],
    config: NoiseConfig | None = None,
    tables: SharedTables | None = None,
) -> DRPoints:
    """Fill ``obs_noisy`` and ``obs_highlight``.

    Args:
        points: DRPoints with ``obs_mixed`` set (:func:`~.mixed_pixels.detect_mixed`):
            mixed observations are left out of the neighbourhoods.
        lights: the scene's lights, in the order of ``points.light_names``.
        config: thresholds (defaults: the paper's).
        tables: the neighbourhood tables, shared with the stages that follow.
    """
    points.require_views("noise and highlight detection")  # the highlight patches
    config = config or NoiseConfig()
    neighbour_tables = (tables or SharedTables())(points)
    y_obs = luminance(points.obs_radiance)
    median, mean, good_iqr, good_count = luminance_summary(points, neighbour_tables, config, y_obs)
    band = config.threshold * good_iqr + (mean - median).abs()
    judged = good_count >= config.min_neighbours

    point = points.obs_point
    outlier = judged[point] & ((y_obs - median[point]).abs() > band[point])
    # Variation of the point's luminance across its cameras.
    count = points.obs_count.clamp(min=1).float()
    zeros = torch.zeros(points.num_points, device=points.device)
    mean_obs = zeros.index_add(0, point, y_obs) / count
    var_obs = zeros.index_add(0, point, (y_obs - mean_obs[point]) ** 2)
    variation = torch.sqrt(var_obs / count) / median.clamp(min=TINY)
    varies = (variation > config.variation)[point]

    seen_twice = (points.obs_count >= 2)[point]
    brighter = seen_twice & judged[point] & (y_obs >= config.highlight_ratio * median[point])
    candidates = (outlier & varies) | brighter
    if points.views:
        dim_patch = torch.full((points.num_points,), math.inf, device=points.device)
        dim_surround = dim_patch.clone()
        # Two passes over the cameras, the box filter run again in the second: holding the
        # (M,) patches between them would cost more memory than the filter costs time.
        for index, patch, surround in _patches(points, neighbour_tables):
            dim_patch.scatter_reduce_(0, point[index], patch, "amin")
            dim_surround.scatter_reduce_(0, point[index], surround, "amin")
        for index, patch, surround in _patches(points, neighbour_tables):
            owner = point[index]
            seen = candidates[index] | (
                seen_twice[index] & (patch >= config.view_ratio * dim_patch[owner])
            )
            # A highlight lights a patch; a lone bright pixel leaves its surroundings as dim
            # as the point's other views': a firefly, even in a light's mirror cone.
            candidates[index] = seen & (surround >= config.patch_ratio * dim_surround[owner])
    suspects = torch.nonzero(candidates).squeeze(1)  # only these can be highlights
    highlight = torch.zeros(points.num_observations, dtype=torch.uint8, device=points.device)
    highlight[suspects] = highlight_codes(points, lights, config, suspects).to(points.device)
    noisy = outlier & (highlight == HIGHLIGHT_NONE)
    return points.replace(obs_noisy=noisy, obs_highlight=highlight)


def _quantile(sorted_values: torch.Tensor, lo: torch.Tensor, n: torch.Tensor, q: float):
    """Linear-interpolation quantile ``q`` of each row's slice ``[lo, lo + n)`` of sorted
    values (rows with ``n == 0`` give NaN)."""
    position = lo.double() + q * (n - 1).clamp(min=0).double()
    below = position.floor().long().clamp(max=sorted_values.shape[1] - 1)
    # The slice's last value bounds the interpolation (past it lies padding or other values).
    last = (lo + n - 1).clamp(min=0, max=sorted_values.shape[1] - 1)
    above = torch.minimum(below + 1, last)
    frac = (position - below.double()).float()
    a = sorted_values.gather(1, below[:, None])[:, 0]
    b = sorted_values.gather(1, above[:, None])[:, 0]
    value = a + frac * (torch.where(above > below, b, a) - a)
    return torch.where(n > 0, value, float("nan"))


def _robust_summary(values: torch.Tensor, fence: float):
    """Per row of NaN-padded values: median, mean and IQR of the values inside the IQR
    fences, and how many there are. One sort per row; the fenced values are a contiguous
    slice of it, so their statistics come from indices and a prefix sum."""
    sorted_values = torch.sort(values, dim=1).values  # NaN sort last
    count = (~torch.isnan(values)).sum(dim=1)
    zero = torch.zeros_like(count)
    q1, q3 = (
        _quantile(sorted_values, zero, count, 0.25),
        _quantile(sorted_values, zero, count, 0.75),
    )
    iqr = q3 - q1
    low, high = q1 - fence * iqr, q3 + fence * iqr
    finite = torch.nan_to_num(sorted_values, nan=float("inf"))
    first = torch.searchsorted(finite, low[:, None].contiguous(), side="left")[:, 0]
    last = torch.searchsorted(finite, high[:, None].contiguous(), side="right")[:, 0]
    good = (last - first).clamp(min=0)
    prefix = torch.nn.functional.pad(torch.nan_to_num(sorted_values).double().cumsum(dim=1), (1, 0))
    total = prefix.gather(1, last[:, None])[:, 0] - prefix.gather(1, first[:, None])[:, 0]
    mean = (total / good.clamp(min=1)).float()
    median = _quantile(sorted_values, first, good, 0.5)
    good_iqr = _quantile(sorted_values, first, good, 0.75) - _quantile(
        sorted_values, first, good, 0.25
    )
    return median, torch.where(good > 0, mean, float("nan")), good_iqr, good


def _patches(
    points: DRPoints, tables: NeighbourTables
) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Per camera: its observations ``(k,)`` (from the tables' pixel-to-observation map), the
    mean luminance of the 3x3 pixels around each (a box filter: the view of a patch, not of
    one noisy pixel) and of the 8 around it without its own (what a firefly there does not
    light), each ``(k,)``."""
    counts: dict[tuple[int, int], torch.Tensor] = {}  # pixels in each window: by image size
    for c, view in enumerate(points.views):
        held = tables.obs_map[tables.cam_offset[c] : tables.cam_offset[c + 1]]
        pixel = torch.nonzero(held >= 0).squeeze(1)
        index = held[pixel].long()
        y = luminance(view.radiance).reshape(1, 1, *view.shape)
        total = torch.nn.functional.avg_pool2d(y, 3, 1, 1, divisor_override=1).reshape(-1)
        if view.shape not in counts:
            ones = torch.ones_like(y)
            counts[view.shape] = torch.nn.functional.avg_pool2d(
                ones, 3, 1, 1, divisor_override=1
            ).reshape(-1)
        own, total, count = y.reshape(-1)[pixel], total[pixel], counts[view.shape][pixel]
        yield index, total / count, (total - own) / (count - 1)


def highlight_codes(
    points: DRPoints,
    lights: list[Light],
    config: NoiseConfig,
    observations: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(M,) uint8`` the highlight code each observation (or each of ``observations``) would
    have: 2 when its reflected view ray passes within ``mirror_angle`` of a light, 1 within
    ``phong_angle``, else 0."""
    if observations is None:
        observations = torch.arange(points.num_observations, device=points.device)
    if len(observations) > CODES_CHUNK:  # the angle to an area light is (n, outline) per chunk
        parts = observations.split(CODES_CHUNK)
        return torch.cat([highlight_codes(points, lights, config, part) for part in parts])
    point = points.obs_point[observations]
    position, normal = points.position[point], points.normal[point]
    centres = points.camera_to_world[points.obs_camera[observations].long(), :3, 3]
    view = torch.nn.functional.normalize(centres - position, dim=1)
    reflected = 2.0 * (normal * view).sum(dim=1, keepdim=True) * normal - view
    angle = torch.full((len(observations),), math.pi, device=points.device)
    for light in lights:
        if not isinstance(light, AreaLight):
            angle = torch.minimum(angle, _angle_to_light(position, reflected, light))
            continue
        # The outline test costs a ray OUTLINE_POINTS directions; a ray that misses the cone
        # of the light's bounding sphere by more than the widest angle gets no code from it.
        widest = max(config.phong_angle, config.mirror_angle)
        near = torch.nonzero(~_beyond(position, reflected, light, widest))[:, 0]
        if len(near):
            to_light = _angle_to_light(position[near], reflected[near], light)
            angle[near] = torch.minimum(angle[near], to_light)
    codes = torch.full(
        (len(observations),), HIGHLIGHT_NONE, dtype=torch.uint8, device=points.device
    )
    codes[angle <= config.phong_angle] = HIGHLIGHT_PHONG
    codes[angle <= config.mirror_angle] = HIGHLIGHT_MIRROR
    return codes


def _angle_to_light(origin: torch.Tensor, direction: torch.Tensor, light: Light) -> torch.Tensor:
    """``(M,)`` angle between each ray and the nearest direction toward the light (0 when the
    ray hits it)."""
    if isinstance(light, PointLight):
        to_light = (
            torch.as_tensor(light.position, dtype=origin.dtype, device=origin.device) - origin
        )
        cos = (torch.nn.functional.normalize(to_light, dim=1) * direction).sum(dim=1)
        return torch.arccos(cos.clamp(-1, 1))
    if isinstance(light, DirectionalLight):
        to_light = -torch.as_tensor(light.direction, dtype=direction.dtype, device=origin.device)
        return torch.arccos((direction * to_light).sum(dim=1).clamp(-1, 1))
    assert isinstance(light, AreaLight)
    geometry = LightGeometry.of(light)
    t = (torch.arange(OUTLINE_POINTS, dtype=torch.float32) + 0.5) / OUTLINE_POINTS
    outline, _ = geometry.sample_outline(t.numpy())
    boundary = torch.stack([torch.as_tensor(c) for c in outline], dim=-1).to(origin.device)
    to_boundary = torch.nn.functional.normalize(boundary[None] - origin[:, None], dim=-1)
    cos = (to_boundary * direction[:, None]).sum(dim=-1).amax(dim=1)
    angle = torch.arccos(cos.clamp(-1, 1))
    return torch.where(_hits(origin, direction, light), 0.0, angle)


def _beyond(
    origin: torch.Tensor, direction: torch.Tensor, light: AreaLight, angle: float
) -> torch.Tensor:
    """``(M,) bool`` the unit rays that pass more than ``angle`` from every point of the
    light: outside the cone its bounding sphere fills seen from the origin, by more than
    ``angle`` (and :data:`CONE_MARGIN`). Rays from inside the sphere are never beyond."""
    vertices = torch.as_tensor(light.mesh.vertices, dtype=torch.float64)
    centre = (vertices.amax(dim=0) + vertices.amin(dim=0)) / 2
    radius = float((vertices - centre).norm(dim=1).max())
    to_centre = centre.to(origin) - origin
    distance = to_centre.norm(dim=1)
    cos = (to_centre * direction).sum(dim=1) / distance.clamp(min=TINY)
    cone = torch.arcsin((radius / distance.clamp(min=TINY)).clamp(max=1.0))
    outside = distance > radius
    return outside & (torch.arccos(cos.clamp(-1, 1)) > cone + (angle + CONE_MARGIN))


def _hits(origin: torch.Tensor, direction: torch.Tensor, light: AreaLight) -> torch.Tensor:
    """``(M,) bool`` the ray (either side of the light) crosses one of its triangles."""
    mesh = light.mesh
    crossed = rays_cross_mesh(
        mesh.vertices, mesh.faces, origin.cpu().numpy(), direction.cpu().numpy()
    )
    return torch.from_numpy(crossed).to(origin.device)


class DetectNoise:
    """Transform: :func:`detect_noise` against a scene's lights (without a scene no
    observation is a highlight: the reflected-ray test has no light to meet)."""

    def __init__(
        self,
        config: NoiseConfig | None = None,
        *,
        scene: Scene | None = None,
        tables: SharedTables | None = None,
    ) -> None:
        self.config = config or NoiseConfig()
        self.lights: list[Light] = [] if scene is None else list(scene.lights)
        self.tables = tables

    def __call__(self, points: DRPoints) -> DRPoints:
        return detect_noise(points, self.lights, self.config, self.tables)

    def __repr__(self) -> str:
        return f"DetectNoise({len(self.lights)} lights, {self.config})"
