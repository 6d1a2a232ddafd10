"""Selection (the paper's step 6): the brightest, best-seen p% of each object's points.

A point's score is the mean luminance of its observations (the denoised radiance, or any
per-observation values such as a render's) times ``(cameras seeing it / cameras)`` raised to
``camera_weight``, so a point every camera sees ranks highest. Mixed-pixel observations do not
count (their pixel blends surfaces, so they are no training target): a point seen only through
mixed pixels scores 0, as otherwise an object's brightest edge could fill its whole share.
Per object the top ``ceil(fraction * points)`` points are kept. Equal scores are ranked by
point index, the lower first, so a selection is the same on every machine and every run.

What ranks a point is the config's ``rank_by`` (:data:`RANK_BY`):

- ``luminance``: the paper's rule above. Right for plain objects; on a textured one it keeps
  the light texels under the most light and leaves the dark ones without samples.
- ``irradiance``: the point's stored direct irradiance (free of image noise and of its
  reflectance) in place of its luminance, so light and dark texels under the same light
  rank alike: the paper's own criterion, a high level of direct illumination.
- ``coverage``: the ``irradiance`` score, ranked within each cell of a world-space grid over
  each object instead of within the whole object, so every part of a texture keeps its
  share of samples (each non-empty cell at least one point). A cell's edge is a length
  (``cell_size``), a number of the object's texels (``cell_texels``: a Mitsuba scene's
  bitmaps record their texel's length on the mesh, ``texel_size``), or by default what
  keeps about ``cell_samples`` points a cell.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from ..colour import luminance
from ..errors import is_count, is_real, require
from ..numerics import TINY
from ..points import DRPoints

#: Taken off ``count * fraction`` before rounding up, so 0.3 * 10 (3.0000000000000004 in
#: floats) keeps 3 points, not 4.
_COUNT_ROUNDING = 1e-9


#: What ranks a point (module docstring).
RANK_BY = ("luminance", "irradiance", "coverage")


@dataclass(frozen=True)
class SelectionConfig:
    """Attributes:
    fraction: share of each object's points kept, in ``(0, 1]`` (the paper uses 0.01, 0.1,
        0.2 and 0.3).
    rank_by: ``"luminance"`` (the paper's rule, default), ``"irradiance"`` or ``"coverage"``
        (module docstring).
    cell_size: ``coverage``'s cell edge in world units; default (None) per object, cells
        that keep about ``cell_samples`` points each (:func:`selection_groups`).
    cell_texels: ``coverage``'s cell edge in texels of each object's finest bitmap (its
        material record's ``texel_size``); an object without one takes the default cells.
        Give this or ``cell_size``, not both.
    cell_samples: points each default cell keeps, about.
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
    rank_by: str = "luminance"
    cell_size: float | None = None
    cell_samples: int = 8
    cell_texels: float | None = None

    def __post_init__(self) -> None:
        require(self.rank_by in RANK_BY, "rank_by", f"one of {', '.join(RANK_BY)}", self.rank_by)
        cell = self.cell_size
        require(cell is None or (is_real(cell) and cell > 0), "cell_size", "> 0 or None", cell)
        texels = self.cell_texels
        ok = texels is None or (is_real(texels) and texels > 0)
        require(ok, "cell_texels", "> 0 or None", texels)
        if cell is not None and texels is not None:
            raise ValueError("give cell_size or cell_texels, not both")
        samples = self.cell_samples
        require(is_count(samples) and samples >= 1, "cell_samples", "an integer >= 1", samples)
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


def selection_of(points: DRPoints) -> SelectionConfig:
    """The selection settings ``points`` were selected with (``info.selection``, which a
    points file keeps), or the defaults for points never selected."""
    recorded = points.info.selection
    if recorded is None:
        return SelectionConfig()
    names = {f.name for f in dataclasses.fields(SelectionConfig)}
    return SelectionConfig(**{k: v for k, v in recorded.items() if k in names})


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

    Sums are float64 and accumulate in observation order (``index_add_`` on the CPU), so a
    score is the same on every machine for the same values.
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


def radiance_scores(
    radiance: torch.Tensor,
    obs_point: torch.Tensor,
    obs_mixed: torch.Tensor,
    num_points: int,
    num_cameras: int,
    config: SelectionConfig | None = None,
) -> torch.Tensor:
    """``(N,) float32`` selection scores from per-observation RGB: the luminance of
    ``radiance: (M, 3)`` (denoised targets, or a render read at every observation's pixel),
    weighted by camera coverage (:func:`camera_weighted_scores`).

    The selection stage and the reselection hook both score through this function, so the
    same radiance gives the same selection whichever of them ranks it.

    Args:
        obs_point: ``(M,) int64``. obs_mixed: ``(M,) bool``, left out of the score unless
            ``config.count_mixed``. num_points: N. num_cameras: C.
    """
    config = config or SelectionConfig()
    return camera_weighted_scores(
        luminance(radiance.to(torch.float32), config.luminance_scale),
        obs_point,
        num_points,
        num_cameras,
        config.camera_weight,
        None if config.count_mixed else ~obs_mixed,
    )


def selection_scores(
    points: DRPoints,
    config: SelectionConfig | None = None,
    observation_values: torch.Tensor | None = None,
    radiance: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(N,) float32`` scores: mean over the point's observations, times camera coverage.

    Args:
        points: DRPoints (their ``obs_denoised`` is ranked unless other values are given, or
            under ``irradiance`` and ``coverage`` their stored irradiance:
            :func:`irradiance_scores`).
        config: the camera weighting and what ranks.
        observation_values: ``(M,)`` per-observation values to rank by, e.g. a render's error
            against the target.
        radiance: ``(M, 3)`` per-observation RGB to rank by its luminance instead of
            ``obs_denoised``, e.g. a render read at every observed pixel.
    """
    config = config or SelectionConfig()
    m = points.num_observations
    if observation_values is not None and radiance is not None:
        raise ValueError("give observation_values or radiance, not both")
    if observation_values is not None and observation_values.shape != (m,):
        raise ValueError(
            f"observation_values must have shape ({m},), got {tuple(observation_values.shape)}"
        )
    if radiance is not None and radiance.shape != (m, 3):
        raise ValueError(f"radiance must have shape ({m}, 3), got {tuple(radiance.shape)}")
    if observation_values is None and radiance is None and config.rank_by != "luminance":
        return irradiance_scores(points, config)
    if observation_values is None:
        return radiance_scores(
            points.obs_denoised if radiance is None else radiance,
            points.obs_point,
            points.obs_mixed,
            points.num_points,
            points.num_cameras,
            config,
        )
    return camera_weighted_scores(
        observation_values,
        points.obs_point,
        points.num_points,
        points.num_cameras,
        config.camera_weight,
        None if config.count_mixed else ~points.obs_mixed,
    )


def irradiance_scores(points: DRPoints, config: SelectionConfig | None = None) -> torch.Tensor:
    """``(N,) float32``: each point's stored direct irradiance (luminance, summed over the
    lights) times its camera coverage, counted as :func:`radiance_scores` counts."""
    config = config or SelectionConfig()
    irradiance = luminance(points.irradiance.sum(dim=1).to(torch.float32))
    return camera_weighted_scores(
        irradiance[points.obs_point.long()],
        points.obs_point,
        points.num_points,
        points.num_cameras,
        config.camera_weight,
        None if config.count_mixed else ~points.obs_mixed,
    )


def texel_sizes(
    materials: Mapping[str, dict] | None, object_names: Sequence[str]
) -> list[float | None]:
    """Per object (in ``object_names``' order) the world length of its finest bitmap's texel,
    from its material record's textures (``texel_size``), or None where it has none."""
    sizes: list[float | None] = []
    for name in object_names:
        textures = ((materials or {}).get(name) or {}).get("textures", {})
        found = [t["texel_size"] for t in textures.values() if t.get("texel_size")]
        sizes.append(min(found) if found else None)
    return sizes


def selection_groups(
    position: torch.Tensor,
    object_id: torch.Tensor,
    config: SelectionConfig | None = None,
    texel_size: Sequence[float | None] | None = None,
) -> torch.Tensor:
    """``(N,) int64`` the group each point is ranked within: its object, or under
    ``coverage`` its object's grid cell, numbered in sorted order of (object, cell) so the
    same points give the same groups on every run.

    The cell edge is ``config.cell_size``; or ``config.cell_texels`` times the object's
    ``texel_size`` (by object id, :func:`texel_sizes`) where it has one; or per object the
    smallest of its bounding-box diagonal halved again and again whose occupied cells hold on
    average at least
    ``cell_samples / fraction`` points, so each cell keeps about ``cell_samples`` of them. (A
    fixed share of the diagonal gives a small object a few points a cell, and since every
    cell keeps one, far more than the fraction: the textured fixture's box kept 29 % at 10 %.)

    Args:
        position: ``(N, 3) float32`` world positions. object_id: ``(N,) int``.
        texel_size: by object id, its texel's world length or None (for ``cell_texels``).
    """
    config = config or SelectionConfig()
    objects = object_id.long()
    if config.rank_by != "coverage" or objects.numel() == 0:
        return objects
    p = position.to(torch.float64)
    groups = torch.zeros_like(objects)
    wanted = config.cell_samples / config.fraction
    first = 0
    for k in torch.unique(objects).tolist():  # a few objects, each vectorised
        mine = torch.nonzero(objects == k).squeeze(1)
        offset = p[mine] - p[mine].min(dim=0).values
        extent = offset.max(dim=0).values
        texel = texel_size[k] if texel_size is not None and k < len(texel_size) else None
        if config.cell_size is not None:
            cells = _cell_numbers(offset, extent, config.cell_size)
        elif config.cell_texels is not None and texel is not None:
            cells = _cell_numbers(offset, extent, config.cell_texels * texel)
        else:
            size = max(float(extent.norm()), TINY)
            cells = torch.zeros_like(mine)  # one cell: the whole object
            for _ in range(_MAX_HALVINGS):
                size /= 2.0
                candidate = _cell_numbers(offset, extent, size)
                if len(mine) / torch.unique(candidate).numel() < wanted:
                    break
                cells = candidate
        numbers, inverse = torch.unique(cells, return_inverse=True)
        groups[mine] = first + inverse
        first += numbers.numel()
    return groups


def _cell_numbers(offset: torch.Tensor, extent: torch.Tensor, size: float) -> torch.Tensor:
    """``(n,) int64`` the grid cell of each ``offset: (n, 3) float64`` (>= 0, at most
    ``extent``) for cells of edge ``size``, as one number (row-major)."""
    counts = (extent / size).floor().long() + 1
    if float(counts.double().prod()) > 2.0**62:
        raise ValueError(f"cell_size {size:g} is too small for an object {extent.tolist()} wide")
    cell = (offset / size).floor().long()
    return (cell[:, 0] * counts[1] + cell[:, 1]) * counts[2] + cell[:, 2]


def point_groups(points: DRPoints, config: SelectionConfig | None = None) -> torch.Tensor:
    """``(N,) int64`` :func:`selection_groups` of ``points``, their texels' lengths read from
    their material records (what :func:`select` and a Dataset's reselections rank within)."""
    texels = texel_sizes(points.info.materials, points.object_names)
    return selection_groups(points.position, points.object_id, config, texels)


#: Halvings of an object's diagonal tried for its coverage cells (2^-20 of it at most).
_MAX_HALVINGS = 20


def top_fraction_per_object(
    scores: torch.Tensor, object_id: torch.Tensor, fraction: float
) -> torch.Tensor:
    """``(N,) bool``: per object (or any group id, :func:`selection_groups`) the
    ``ceil(fraction * n)`` highest scores, ties to the lower index. ``scores: (N,) float32``,
    ``object_id: (N,) int``."""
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
    keep = torch.ceil(counts.to(torch.float64) * fraction - _COUNT_ROUNDING).long()
    selected = torch.zeros(n, dtype=torch.bool, device=scores.device)
    selected[order] = rank < keep[objects]
    return selected


def select(
    points: DRPoints,
    config: SelectionConfig | None = None,
    observation_values: torch.Tensor | None = None,
    radiance: torch.Tensor | None = None,
) -> DRPoints:
    """Fill ``score`` and ``selected``: the top ``config.fraction`` of each object's points,
    or under ``coverage`` of each of its cells (:func:`selection_groups`), by ``config.rank_by``
    or by the values or radiance given (:func:`selection_scores`). ``info.selection`` records
    ``config`` (:func:`selection_of` reads it back)."""
    config = config or SelectionConfig()
    scores = selection_scores(points, config, observation_values, radiance)
    groups = point_groups(points, config)
    selected = top_fraction_per_object(scores, groups, config.fraction)
    info = points.info.replace(selection=dataclasses.asdict(config))
    return points.replace(score=scores, selected=selected, info=info)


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
    width, height = points.image_sizes[camera].tolist()
    mask = torch.zeros((height, width), dtype=torch.bool, device=index.device)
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
