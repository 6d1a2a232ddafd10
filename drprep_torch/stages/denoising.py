"""Multi-view denoising (the paper's step 5): a geometry-weighted average over all cameras.

A direct-lit point's denoised radiance is the weighted mean of the radiance of its
neighbourhood (:mod:`drprep_torch.stages.neighbourhoods`) in every camera that sees it. Weights fall
exponentially with the world distance to the point, with the angle between the neighbour's
normal and its view direction (grazing views are least reliable) and with the angle between
the neighbour's and the point's normals (so creases stay sharp). The weights depend on geometry
only, and each colour channel is averaged with the same weights, so the mean colour is kept.
Radiance is unbounded: nothing is clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ..colour import luminance
from ..errors import is_real, require
from ..points import DRPoints
from . import neighbour_kernels
from .neighbourhoods import NeighbourhoodConfig, SharedTables, gather


@dataclass(frozen=True)
class DenoiseConfig:
    """Weights of the multi-view average.

    Attributes:
        neighbourhood: which pixels are averaged.
        distance_scale: weight ``exp(-d / (distance_scale * radius))`` in the distance ``d``
            from the point.
        view_angle_scale: weight ``exp(-theta_view / scale)``, radians; theta_view is the angle
            between a neighbour's normal and the direction to its camera.
        normal_angle_scale: weight ``exp(-theta_normal / scale)``, radians, between the
            neighbour's and the point's normals.
        irradiance_scale: weight ``exp(-|log(E_q / E_n)| / scale)`` in the ratio of the direct
            irradiance of the neighbour's point to the point's own, so a penumbra or a light
            fall-off is not averaged across.
        noisy_weight: factor on the weight of a pixel whose observation was flagged noisy
            (:mod:`drprep_torch.stages.noise`). 1 keeps the average unbiased for Monte-Carlo noise,
            whose fireflies carry energy (0.1 darkens the Cornell box's walls by about 1 %);
            lower it for measured images with true outliers. A highlight observation's pixel
            always gets weight 0.
    """

    neighbourhood: NeighbourhoodConfig = field(default_factory=NeighbourhoodConfig)
    distance_scale: float = 1.0
    view_angle_scale: float = math.radians(30.0)
    normal_angle_scale: float = math.radians(10.0)
    irradiance_scale: float = 0.1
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
        weight = self.noisy_weight
        require(is_real(weight) and weight >= 0, "noisy_weight", ">= 0", weight)


def denoise(
    points: DRPoints, config: DenoiseConfig | None = None, tables: SharedTables | None = None
) -> DRPoints:
    """Fill ``obs_denoised`` with the multi-view weighted average of each point.

    Args:
        points: DRPoints with their camera views, ``obs_mixed`` set (mixed observations'
            pixels are left out of every average) and, optionally, the noise flags.
        config: weights (defaults documented on :class:`DenoiseConfig`).

    Returns:
        A copy of ``points`` with ``obs_denoised: (M, 3) float32``. A highlight observation
        keeps its observed radiance, and so does one whose point has no neighbour of positive
        weight. A mixed observation gets its point's value, the pure surface;
        :func:`drprep_torch.stages.mixed_reconstruction.reconstruct_mixed` then blends it with the
        other surfaces its pixel covers, as a clean render of that pixel does.
    """
    config = config or DenoiseConfig()
    tables = (tables or SharedTables())(points, config.neighbourhood)
    # Noisy observations count less, highlights not at all, as neighbours.
    weight = torch.ones(points.num_observations, device=points.device)
    weight[points.obs_noisy] = config.noisy_weight
    weight[points.obs_highlight > 0] = 0.0
    # Direct irradiance (luminance of the sum over lights) of each point: the edge-stopping key.
    log_irradiance = torch.log(luminance(points.irradiance.sum(dim=1)).clamp(min=1e-30))
    if points.device.type == "cpu":
        numerator, denominator = _weighted_average_kernel(
            points, tables, config, weight, log_irradiance
        )
    else:
        numerator, denominator = weighted_average_torch(
            points, tables, config, weight, log_irradiance
        )
    value = (numerator / denominator.clamp(min=1e-300)[:, None]).float()
    averaged = (denominator > 0)[points.obs_point] & (points.obs_highlight == 0)
    denoised = torch.where(averaged[:, None], value[points.obs_point], points.obs_radiance)
    return points.replace(obs_denoised=denoised)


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


def _weighted_average_kernel(points, tables, config, weight, log_irradiance):
    def array(t: torch.Tensor, dtype=np.float32) -> np.ndarray:
        return np.ascontiguousarray(t.numpy(), dtype=dtype)

    numerator, denominator = neighbour_kernels.weighted_average(
        *tables.kernel_arguments(),
        array(points.normal),
        array(log_irradiance),
        array(points.obs_radiance),
        array(weight),
        config.neighbourhood.window,
        config.neighbourhood.max_neighbours,
        1.0 / config.distance_scale,
        1.0 / config.normal_angle_scale,
        1.0 / config.irradiance_scale,
    )
    return torch.from_numpy(numerator), torch.from_numpy(denominator)


def weighted_average_torch(points, tables, config, weight, log_irradiance):
    """The weighted sums of :func:`denoise` in plain torch (any device), a block of points at
    a time: ``numerator (N, 3) float64`` and ``denominator (N,) float64``; ``weight`` is the
    per-observation factor (:func:`view_weight` times the noise flags' weight)."""
    n, device = points.num_points, points.device
    numerator = torch.zeros(n, 3, dtype=torch.float64, device=device)
    denominator = torch.zeros(n, dtype=torch.float64, device=device)
    step = config.neighbourhood.chunk_points
    for first in range(0, n, step):
        nb = gather(tables, config.neighbourhood, first, min(first + step, n))
        their = points.obs_point[nb.observation]
        cos_normal = (points.normal[their] * points.normal[nb.point]).sum(-1)
        exponent = nb.distance / config.distance_scale
        exponent = exponent + torch.arccos(cos_normal.clamp(-1, 1)) / config.normal_angle_scale
        change = (log_irradiance[their] - log_irradiance[nb.point]).abs()
        exponent = exponent + change / config.irradiance_scale
        w = (torch.exp(-exponent.double()) * weight[nb.observation]).double()
        numerator.index_add_(0, nb.point, points.obs_radiance[nb.observation].double() * w[:, None])
        denominator.index_add_(0, nb.point, w)
    return numerator, denominator


def denoised_images(points: DRPoints) -> list[torch.Tensor]:
    """``(H, W, 3) float32`` per camera: a pixel holding an observation shows its denoised
    radiance, every other pixel its observed radiance."""
    return [
        points.paint(c, points.obs_denoised, view.radiance.clone())
        for c, view in enumerate(points.views)
    ]


def observation_masks(points: DRPoints, camera: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(H, W) bool`` masks of one camera: pixels whose observation is noisy, and pixels whose
    observation is a highlight (either code)."""
    return points.paint(camera, points.obs_noisy), points.paint(camera, points.obs_highlight) > 0


class Denoise:
    """Transform: :func:`denoise` with a fixed configuration."""

    def __init__(
        self, config: DenoiseConfig | None = None, tables: SharedTables | None = None
    ) -> None:
        self.config = config or DenoiseConfig()
        self.tables = tables

    def __call__(self, points: DRPoints) -> DRPoints:
        return denoise(points, self.config, self.tables)

    def __repr__(self) -> str:
        return f"Denoise({self.config})"
