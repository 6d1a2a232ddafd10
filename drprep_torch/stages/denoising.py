"""Multi-view denoising (the paper's step 5): a geometry-weighted fit over all cameras.

A direct-lit point's neighbourhood (:mod:`drprep_torch.stages.neighbourhoods`) holds the pixels
around it in every camera that sees it. Weights fall exponentially with the world distance to
the point, with the angle between the neighbour's normal and its view direction (grazing views
are least reliable) and with the angle between the neighbour's and the point's normals (so
creases stay sharp), as the paper's average does.

Where the paper takes the weighted mean, this takes the weighted least-squares line of the
neighbours' radiance against their direct irradiance relative to the point's,
``L = a + b E_q / E_n``, at ``E_q = E_n``. A diffuse surface reflects
``rho / pi (E_direct + E_indirect)``: where the albedo and the indirect light vary slowly, the
radiance is a straight line in the direct irradiance, which the lighting stage computes without
image noise. The line follows light fall-off and penumbrae that a mean blurs, so a wider
neighbourhood can be averaged without bias. The slope is kept physical, between a radiance
that ignores the direct light and one proportional to it. The fitted value is a linear
combination of the neighbours' radiance with coefficients that depend on geometry and
irradiance only, the same for the three channels, so the mean colour is kept. An observation
whose pixel a hard shadow's edge crosses reads the line at its pixel's irradiance
(:mod:`drprep_torch.stages.shadow_edges`). Radiance is unbounded: nothing is clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from .. import spill
from ..colour import luminance
from ..engine import joined, map_ranges
from ..errors import is_real, require
from ..numerics import TINY, TINY_F64
from ..points import DRPoints
from ..scene import Scene
from ..tracing.config import TracingConfig
from .neighbour_kernels import FitScales, FitValues, irradiance_fit_shard
from .neighbourhoods import NeighbourhoodConfig, NeighbourTables, SharedTables, gather
from .shadow_edges import pixel_irradiance

#: The denoiser's neighbourhood: the fit has two unknowns and follows the lighting, so it
#: averages a disc of 6 footprints (~110 pixels a camera) where the paper's mean took 2.5,
#: from the two best views (200 neighbours; 320 gain 3 % of relMSE for 60 % more time).
DENOISE_NEIGHBOURHOOD = NeighbourhoodConfig(window=7, radius_footprints=6.0, max_neighbours=200)


@dataclass(frozen=True)
class DenoiseConfig:
    """Weights of the multi-view fit.

    Attributes:
        neighbourhood: which pixels are averaged.
        distance_scale: weight ``exp(-d / (distance_scale * radius))`` in the distance ``d``
            from the point.
        view_angle_scale: weight ``exp(-theta_view / scale)``, radians; theta_view is the angle
            between a neighbour's normal and the direction to its camera.
        normal_angle_scale: weight ``exp(-theta_normal / scale)``, radians, between the
            neighbour's and the point's normals.
        irradiance_scale: weight ``exp(-|log(E_q / E_n)| / scale)`` in the ratio of the direct
            irradiance of the neighbour's point to the point's own. The line follows the
            irradiance, so this only keeps the fit where the line is short: a neighbour
            lit e^2 times more (or less) than the point counts 1/e.
        irradiance_ridge: added to the variance of the relative irradiance in the slope
            ``cov / (var + ridge)``: a neighbourhood whose irradiance spreads by less than
            ~3 % gets its mean, not a line fitted to noise.
        noisy_weight: factor on the weight of a pixel whose observation was flagged noisy
            (:mod:`drprep_torch.stages.noise`). 1 keeps the average unbiased for Monte-Carlo noise,
            whose fireflies carry energy (0.1 darkens the Cornell box's walls by about 1 %);
            lower it for measured images with true outliers. A highlight observation's pixel
            always gets weight 0.
    """

    neighbourhood: NeighbourhoodConfig = field(default_factory=lambda: DENOISE_NEIGHBOURHOOD)
    distance_scale: float = 1.0
    view_angle_scale: float = math.radians(30.0)
    normal_angle_scale: float = math.radians(10.0)
    irradiance_scale: float = 2.0
    irradiance_ridge: float = 1e-3
    noisy_weight: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "distance_scale",
            "view_angle_scale",
            "normal_angle_scale",
            "irradiance_scale",
        ):
            value = getattr(self, name)
            require(is_real(value) and value > 0, name, "> 0", value)
        for name in ("irradiance_ridge", "noisy_weight"):
            value = getattr(self, name)
            require(is_real(value) and value >= 0, name, ">= 0", value)


def denoise(
    points: DRPoints,
    config: DenoiseConfig | None = None,
    tables: SharedTables | None = None,
    pixel_irradiance: torch.Tensor | None = None,
) -> DRPoints:
    """Fill ``obs_denoised`` with the multi-view fit of each point.

    Args:
        points: DRPoints with their camera views, ``obs_mixed`` set (mixed observations'
            pixels are left out of every fit) and, optionally, the noise flags.
        config: weights (defaults documented on :class:`DenoiseConfig`).
        tables: the neighbourhood tables, shared with the other stages.
        pixel_irradiance: ``(M,) float32`` the direct irradiance each observation's pixel
            receives, over its point's (:func:`drprep_torch.stages.shadow_edges.pixel_irradiance`:
            other than 1 where a hard shadow's edge crosses the pixel). None: 1 everywhere.

    Returns:
        A copy of ``points`` with ``obs_denoised: (M, 3) float32``, no channel below 0. A
        highlight observation keeps its observed radiance, and so does one whose point has no
        neighbour of positive weight. A mixed observation gets its point's value, the pure surface
        (on a hard shadow's edge, read at the light of its pixel's part on that surface);
        :func:`drprep_torch.stages.mixed_reconstruction.reconstruct_mixed` then blends it with the
        other surfaces its pixel covers, as a clean render of that pixel does.
    """
    config = config or DenoiseConfig()
    neighbour_tables = (tables or SharedTables())(points)
    # Grazing views count less, noisy observations as configured, highlights not at all.
    weight = view_weight(points, config)
    weight[points.obs_noisy] *= config.noisy_weight
    weight[points.obs_highlight > 0] = 0.0
    # Direct irradiance (luminance of the sum over lights) of each point: the regressor.
    irradiance = luminance(points.irradiance.sum(dim=1)).clamp(min=TINY)
    if pixel_irradiance is None:
        pixel_irradiance = torch.ones(points.num_observations, device=points.device)
    value, slope, total = irradiance_fit(
        points, neighbour_tables, config, weight, irradiance, pixel_irradiance
    )
    point = points.obs_point
    fitted = spill.index_rows(value, point)
    # Moved along the line to the irradiance the observation's pixel receives (a few).
    moved = torch.nonzero(pixel_irradiance != 1.0).squeeze(1)
    shift = (pixel_irradiance[moved] - 1.0)[:, None]
    fitted[moved] += slope[point[moved]] * shift
    # The bounds keep the luminance's line physical, but each channel follows its own
    # covariance: a dim channel whose line falls toward the point (a colour changing with
    # the light, or noise) can cross zero there. Radiance is never negative.
    fitted.clamp_(min=0.0)
    kept = ~((total > 0)[point] & (points.obs_highlight == 0))  # no fit, or a highlight
    fitted[kept] = points.obs_radiance[kept]
    return points.replace(obs_denoised=fitted)


#: Observations handled at once where a stage builds per-observation temporaries.
_CHUNK = 1 << 20


def view_weight(points: DRPoints, config: DenoiseConfig) -> torch.Tensor:
    """``(M,) float32`` ``exp(-theta_view / view_angle_scale)`` of each observation as a
    neighbour: theta_view between its point's normal and the direction to its camera (a
    neighbour pixel lies in the window of its own camera)."""
    out = torch.empty(points.num_observations, device=points.device)
    centres = points.camera_to_world[:, :3, 3]
    for start in range(0, points.num_observations, _CHUNK):  # bounds the (M, 3) temporaries
        span = slice(start, start + _CHUNK)
        point = points.obs_point[span]
        centre = centres[points.obs_camera[span].long()]
        to_camera = torch.nn.functional.normalize(centre - points.position[point], dim=1)
        cos_view = (points.normal[point] * to_camera).sum(dim=1)
        out[span] = torch.exp(-torch.arccos(cos_view.clamp(-1, 1)) / config.view_angle_scale)
    return out


def irradiance_fit(
    points: DRPoints,
    tables: NeighbourTables,
    config: DenoiseConfig,
    weight: torch.Tensor,
    irradiance: torch.Tensor,
    pixel_irradiance: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The fit of :func:`denoise`: compiled on the CPU
    (:func:`.neighbour_kernels.irradiance_fit_kernel`, per shard of points on the active
    engine), :func:`irradiance_fit_torch` elsewhere; the arguments and results are
    :func:`irradiance_fit_torch`'s."""
    if points.device.type != "cpu":
        return irradiance_fit_torch(points, tables, config, weight, irradiance, pixel_irradiance)
    parts = map_ranges(
        irradiance_fit_shard,
        points.num_points,
        *fit_inputs(points, tables, config, weight, irradiance, pixel_irradiance),
        name="denoise",
    )
    empty = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), np.zeros(0))
    value, slope, total = (
        tables.in_point_order(joined(part, e))
        for part, e in zip(parts or [[]] * 3, empty, strict=True)
    )
    return torch.from_numpy(value), torch.from_numpy(slope), torch.from_numpy(total)


def fit_inputs(points, tables, config, weight, irradiance, pixel_irradiance) -> tuple:
    """What every shard of the compiled fit reads (:func:`.neighbour_kernels.irradiance_fit_shard`
    after its shard): the tables, the values, the neighbourhood's bounds and the weights'
    scales; the arguments are :func:`irradiance_fit`'s."""

    def array(t: torch.Tensor, dtype=np.float32) -> np.ndarray:
        return np.ascontiguousarray(t.numpy(), dtype=dtype)

    values = FitValues(
        normal=array(points.normal),
        irradiance=array(irradiance, np.float64),
        log_irradiance=array(torch.log(irradiance.double()), np.float64),
        obs_irradiance=array(pixel_irradiance),
        radiance=array(points.obs_radiance),
        luminance=array(luminance(points.obs_radiance)),
        obs_factor=array(weight),
    )
    scales = FitScales(
        inv_distance=1.0 / config.distance_scale,
        inv_normal_angle=1.0 / config.normal_angle_scale,
        inv_irradiance=1.0 / config.irradiance_scale,
        ridge=float(config.irradiance_ridge),
    )
    return tables.arrays(), values, config.neighbourhood.kernel_bounds(), scales


def irradiance_fit_torch(points, tables, config, weight, irradiance, pixel_irradiance):
    """The fit of :func:`denoise` in plain torch (any device), a block of points at a time.

    Args:
        weight: ``(M,)`` the per-observation factor (:func:`view_weight` times the noise
            flags' weight). irradiance: ``(N,)`` each point's direct irradiance (luminance).
        pixel_irradiance: ``(M,)`` each observation's pixel irradiance over its point's.

    Returns:
        ``value: (N, 3) float32`` (NaN without neighbours), ``slope: (N, 3) float32`` (the
        change of the value per unit of relative irradiance, shrunk toward proportional) and
        ``total: (N,) float64``, the sum of the weights.
    """
    n, device = points.num_points, points.device
    value = torch.full((n, 3), float("nan"), device=device)
    slope = torch.zeros(n, 3, device=device)
    total = torch.zeros(n, dtype=torch.float64, device=device)
    y_obs = luminance(points.obs_radiance)
    step = config.neighbourhood.chunk_points
    for first in range(0, n, step):
        stop = min(first + step, n)
        nb = gather(tables, config.neighbourhood, first, stop)
        their = points.obs_point[nb.observation]
        cos_normal = (points.normal[their] * points.normal[nb.point]).sum(-1)
        x = irradiance[their].double() * pixel_irradiance[nb.observation].double()
        x = x / irradiance[nb.point].double()
        exponent = nb.distance.double() / config.distance_scale
        exponent += torch.arccos(cos_normal.clamp(-1, 1)).double() / config.normal_angle_scale
        exponent += torch.log(x).abs() / config.irradiance_scale
        w = torch.exp(-exponent) * weight[nb.observation].double()
        row = nb.point - first
        rgb = points.obs_radiance[nb.observation].double()
        y = y_obs[nb.observation].double()

        def per_point(values: torch.Tensor, row=row, stop=stop, first=first) -> torch.Tensor:
            out = torch.zeros(stop - first, *values.shape[1:], dtype=torch.float64, device=device)
            return out.index_add_(0, row, values)

        sw = per_point(w)
        safe = sw.clamp(min=TINY_F64)
        mean_x, mean_y = per_point(w * x) / safe, per_point(w * y) / safe
        ridge = config.irradiance_ridge
        spread = (per_point(w * x * x) / safe - mean_x**2).clamp(min=0) + ridge
        cov_y = per_point(w * x * y) / safe - mean_x * mean_y
        fit = _within(cov_y / spread, mean_y / mean_x)
        at_one = mean_y + fit * cov_y / spread * (1 - mean_x)
        shrunk = _within((cov_y + ridge * mean_y) / spread, at_one)
        mean_rgb = per_point(w[:, None] * rgb) / safe[:, None]
        cov = per_point((w * x)[:, None] * rgb) / safe[:, None] - mean_x[:, None] * mean_rgb
        fitted = mean_rgb + (fit * (1 - mean_x) / spread)[:, None] * cov
        value[first:stop] = torch.where((sw > 0)[:, None], fitted, math.nan).float()
        slope[first:stop] = ((shrunk / spread)[:, None] * (cov + ridge * mean_rgb)).float()
        total[first:stop] = sw
    return value, slope, total


def _within(slope: torch.Tensor, most: torch.Tensor) -> torch.Tensor:
    """The factor that brings ``slope`` into ``[0, most]`` (elementwise)."""
    inside = (most / slope.where(slope > 0, 1.0)).clamp(max=1.0)
    return torch.where((slope > 0) & (most > 0), inside, 0.0)


def denoised_images(points: DRPoints) -> list[torch.Tensor]:
    """``(H, W, 3) float32`` per camera: a pixel holding an observation shows its denoised
    radiance, every other pixel its observed radiance."""
    points.require_views("denoised_images (the pixels without an observation)")
    return [
        points.paint(c, points.obs_denoised, view.radiance.clone())
        for c, view in enumerate(points.views)
    ]


class Denoise:
    """Transform: :func:`denoise` with a fixed configuration; given the scene, observations on
    a hard shadow's edge are moved to their pixel's irradiance
    (:func:`drprep_torch.stages.shadow_edges.pixel_irradiance`, traced with ``tracing``)."""

    def __init__(
        self,
        config: DenoiseConfig | None = None,
        *,
        scene: Scene | None = None,
        tables: SharedTables | None = None,
        tracing: TracingConfig | None = None,
    ) -> None:
        self.config = config or DenoiseConfig()
        self.scene = scene
        self.tables = tables
        self.tracing = tracing

    def __call__(self, points: DRPoints) -> DRPoints:
        ratio = None
        if self.scene is not None:
            ratio = pixel_irradiance(points, self.scene, tracing=self.tracing)
        return denoise(points, self.config, self.tables, ratio)

    def __repr__(self) -> str:
        return f"Denoise({self.config})"
