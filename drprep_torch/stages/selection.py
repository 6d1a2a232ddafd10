"""Selection (the paper's step 6): the brightest, best-seen p% of each object's points.

A point's score is the mean luminance of its observations (the denoised radiance, or any
per-observation values such as a render's) times ``(cameras seeing it / cameras)`` raised to
``camera_weight``, so a point every camera sees ranks highest. Mixed-pixel observations do not
count (their pixel blends surfaces, so they are no training target): a point seen only through
mixed pixels scores 0, as otherwise an object's brightest edge could fill its whole share.
Per object the top ``ceil(fraction * points)`` points are kept; ties go to the lower point
index, so a selection is reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..colour import luminance
from ..errors import is_real, require
from ..points import DRPoints


@dataclass(frozen=True)
class SelectionConfig:
    """Attributes:
    fraction: share of each object's points kept, in ``(0, 1]`` (the paper uses 0.01, 0.1,
        0.2 and 0.3).
    camera_weight: exponent of the camera-coverage factor ``(n_cameras / C)``; 0 ranks by
        luminance alone, 1 (default) scales linearly with how many cameras see the point.
    luminance_scale: factor from ``Y`` to the scene's luminance unit (ranking ignores it).
    count_mixed: let mixed-pixel observations count towards the score (the paper's rule
        has no mixed pixels; off by default).
    """

    fraction: float = 0.1
    camera_weight: float = 1.0
    luminance_scale: float = 1.0
    count_mixed: bool = False

    def __post_init__(self) -> None:
        require(
            is_real(self.fraction) and 0.0 < self.fraction <= 1.0,
            "fraction",
            "in (0, 1]",
            self.fraction,
        )
        weight = self.camera_weight
        require(is_real(weight) and weight >= 0.0, "camera_weight", ">= 0", weight)
        scale = self.luminance_scale
        require(is_real(scale) and scale > 0, "luminance_scale", "> 0", scale)


def camera_weighted_scores(
    observation_values: torch.Tensor,
    obs_point: torch.Tensor,
    num_points: int,
    num_cameras: int,
    camera_weight: float = 1.0,
    counted: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(N,) float32``: per point the mean of its counted observations' values times
    ``(counted observations / num_cameras) ** camera_weight``.

    Args:
        observation_values: ``(M,)`` values; NaN and Inf count as 0.
        obs_point: ``(M,) int64`` the point of each observation.
        num_points: N. num_cameras: C. camera_weight: the coverage exponent.
        counted: ``(M,) bool`` the observations that count (default: all).
    """
    values = torch.nan_to_num(observation_values.to(torch.float64), 0.0, 0.0, 0.0)
    if counted is None:
        counted = torch.ones_like(obs_point, dtype=torch.bool)
    values = torch.where(counted, values, 0.0)
    total = torch.zeros(num_points, dtype=torch.float64, device=values.device)
    total.index_add_(0, obs_point, values)
    count = torch.bincount(obs_point, counted.to(torch.float64), minlength=num_points)
    mean = total / count.clamp(min=1)
    coverage = count / max(num_cameras, 1)
    return (mean * coverage.pow(camera_weight)).to(torch.float32)


def selection_scores(
    points: DRPoints,
    config: SelectionConfig | None = None,
    observation_values: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(N,) float32`` scores: mean over the point's observations, times camera coverage.

    Args:
        points: DRPoints (``obs_denoised`` is used when no values are given).
        config: the camera weighting.
        observation_values: ``(M,)`` per-observation values to rank by, e.g. the luminance
            of a render at each observed pixel, or a render's error against the target.
    """
    config = config or SelectionConfig()
    if observation_values is None:
        observation_values = luminance(points.obs_denoised, config.luminance_scale)
    if observation_values.shape != (points.num_observations,):
        raise ValueError(
            f"observation_values must have shape ({points.num_observations},), "
            f"got {tuple(observation_values.shape)}"
        )
    return camera_weighted_scores(
        observation_values,
        points.obs_point,
        points.num_points,
        len(points.views),
        config.camera_weight,
        None if config.count_mixed else ~points.obs_mixed,
    )


def top_fraction_per_object(
    scores: torch.Tensor, object_id: torch.Tensor, fraction: float
) -> torch.Tensor:
    """``(N,) bool``: per object the ``ceil(fraction * n)`` highest scores, ties to the lower
    index. ``scores: (N,) float32``, ``object_id: (N,) int``."""
    n = scores.numel()
    if n == 0:
        return torch.zeros(0, dtype=torch.bool, device=scores.device)
    # Two stable sorts give (object ascending, score descending, index ascending).
    by_score = torch.sort(-scores.to(torch.float64), stable=True).indices
    order = by_score[torch.sort(object_id[by_score].long(), stable=True).indices]
    objects = object_id[order].long()
    counts = torch.bincount(objects)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(n, device=scores.device) - starts[objects]
    # The tolerance keeps 0.3 * 10 (3.0000000000000004 in floats) at 3.
    keep = torch.ceil(counts.to(torch.float64) * fraction - 1e-9).long()
    selected = torch.zeros(n, dtype=torch.bool, device=scores.device)
    selected[order] = rank < keep[objects]
    return selected


def select(
    points: DRPoints,
    config: SelectionConfig | None = None,
    observation_values: torch.Tensor | None = None,
) -> DRPoints:
    """Fill ``score`` and ``selected``: the top ``config.fraction`` of each object's points."""
    config = config or SelectionConfig()
    scores = selection_scores(points, config, observation_values)
    selected = top_fraction_per_object(scores, points.object_id, config.fraction)
    return points.replace(score=scores, selected=selected)


def selected_counts(points: DRPoints) -> dict[str, dict[str, int]]:
    """Per object name: its points, selected points and selected observations (objects with
    no direct-lit point report zeros)."""
    objects = points.object_id.long()
    k = len(points.object_names)
    total = torch.bincount(objects, minlength=k)
    chosen = torch.bincount(objects[points.selected], minlength=k)
    obs_selected = points.selected[points.obs_point]
    obs = torch.bincount(objects[points.obs_point][obs_selected], minlength=k)
    return {
        name: {
            "points": int(total[i]),
            "selected_points": int(chosen[i]),
            "selected_observations": int(obs[i]),
        }
        for i, name in enumerate(points.object_names)
    }


def selected_mask(points: DRPoints, camera: int) -> torch.Tensor:
    """``(H, W) bool`` pixels of one camera that hold an observation of a selected point (the
    paper's Figs. 10-12)."""
    index, pixel = points.pixels_of(camera)
    mask = torch.zeros(points.views[camera].shape, dtype=torch.bool, device=index.device)
    mask.view(-1)[pixel] = points.selected[points.obs_point[index]]
    return mask.cpu()


class Select:
    """Transform: :func:`select` with a fixed configuration."""

    def __init__(self, config: SelectionConfig | None = None) -> None:
        self.config = config or SelectionConfig()

    def __call__(self, points: DRPoints) -> DRPoints:
        return select(points, self.config)

    def __repr__(self) -> str:
        return f"Select({self.config})"
