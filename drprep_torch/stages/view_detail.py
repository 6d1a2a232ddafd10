"""Per-view detail: from each point's multi-view fit to a value for every observation's pixel.

The multi-view fit (:mod:`.denoising`) gives a point one value, right for a plain diffuse
surface: the walls of a plain scene keep it bit for bit. Which objects are textured or
view-dependent is read from the residuals of that fit (:mod:`.surface_kinds`). Then:

- on a view-dependent object each camera's residual is fitted by a local plane in that
  camera's image (:func:`.image_filters.local_linear_fit`), so every view keeps its own gloss;
  its highlight observations are fitted among themselves in a 3x3 window;
- on a textured object each observation gets the non-local mean of its aligned multi-view
  estimate (own pixel and the other views' taps at its spot), demodulated by the direct
  irradiance and averaged in the log domain (:func:`.image_filters.nonlocal_means`), then
  rescaled per object, camera and channel to the mean of the observed radiance (the log
  average of noisy values is low by about half their variance).

Before either, the other views' taps judge the highlight flags again (a bright texel, or a
firefly whose surroundings the other views see as bright, is no highlight).

Radiance is unbounded: nothing is clipped, only kept non-negative.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .. import spill
from ..colour import luminance
from ..errors import is_count, is_real, require
from ..numerics import TINY, TINY_F64
from ..points import DRPoints
from ..points_info import TEXTURED, VIEW_DEPENDENT, SurfaceRecord
from .image_filters import local_linear_fit, nonlocal_means
from .neighbourhoods import SharedTables
from .surface_kinds import (
    fit_at,
    fit_donors,
    surface_kinds,
    surface_statistics,
)
from .view_samples import (
    multi_view_estimate,
    other_view_taps,
    own_view_neighbours,
    tap_means,
)


@dataclass(frozen=True)
class ViewDetailConfig:
    """Parameters of the per-view detail stage.

    Attributes:
        significance: z-score a residual correlation must exceed for an object to count as
            textured or view-dependent (plain objects of the fixtures stay within ±4.2).
        gate_samples: about this many observations per object the correlations are measured
            on (those of a fixed hash subset of its points), which bounds the test's cost at
            any capture size; the fixtures' textured objects score z > 50 on as many.
        max_views: other cameras asked for taps at an observation's spot (the finest first).
        footprint_ratio: a camera is asked only where its pixel footprint at the point is at
            most this many times the observation's own.
        robust_scale: taps farther than this many noise deviations from the first average
            are down-weighted (:func:`.view_samples.aligned_estimate`).
        view_window: the local plane's window on a view-dependent object, pixels.
        highlight_window: the window highlight observations are fitted in, among themselves.
        patch, search: non-local means' patch and search window, pixels.
        similarity: non-local means' ``h`` in units of the noise expected between two patches.
    """

    significance: float = 5.0
    gate_samples: int = 20_000
    max_views: int = 4
    footprint_ratio: float = 1.5
    robust_scale: float = 2.0
    view_window: int = 9
    highlight_window: int = 3
    patch: int = 3
    search: int = 7
    similarity: float = 0.35

    def __post_init__(self) -> None:
        for name in ("significance", "footprint_ratio", "robust_scale", "similarity"):
            value = getattr(self, name)
            require(is_real(value) and value > 0, name, "> 0", value)
        for name in ("gate_samples", "max_views"):
            value = getattr(self, name)
            require(is_count(value) and value >= 1, name, "an integer >= 1", value)
        for name in ("view_window", "highlight_window", "patch", "search"):
            value = getattr(self, name)
            ok = is_count(value) and value >= 1 and value % 2 == 1
            require(ok, name, "an odd integer >= 1", value)


def view_detail(
    points: DRPoints, config: ViewDetailConfig | None = None, tables: SharedTables | None = None
) -> DRPoints:
    """Per-observation values on textured and view-dependent objects (module docstring).

    Args:
        points: denoised DRPoints (``obs_denoised`` the multi-view fit), flags set.
        config: the tests' thresholds and the filters' windows.
        tables: the neighbourhood tables, shared with the other stages.

    Returns:
        A copy of ``points`` with ``obs_denoised`` replaced on the observations of textured
        and view-dependent objects (plain objects keep the fit bit for bit), highlight flags
        cleared where the other views contradict them (:func:`_texel_highlights_cleared`),
        and ``info.surfaces``: per object its kind and the two z-scores.
    """
    config = config or ViewDetailConfig()
    neighbour_tables = (tables or SharedTables())(points)
    donors = fit_donors(points)
    stats = surface_statistics(
        points,
        donors,
        neighbour_tables,
        config.gate_samples,
        config.max_views,
        config.footprint_ratio,
    )
    kinds = surface_kinds(stats, config.significance, config.view_window)
    obj = points.object_id.long()
    textured = torch.tensor([k == TEXTURED for k in kinds], dtype=torch.bool, device=obj.device)
    on_textured = textured[obj][points.obs_point]
    given = points.obs_denoised
    points = _texel_highlights_cleared(points, neighbour_tables, donors, on_textured, config)
    del on_textured
    out = points.obs_denoised
    for kind, apply in ((VIEW_DEPENDENT, _view_planes), (TEXTURED, _textures)):
        chosen = torch.tensor([k == kind for k in kinds], dtype=torch.bool, device=obj.device)
        if chosen.any():
            targets = torch.nonzero(chosen[obj][points.obs_point]).squeeze(1)
            # The fit and the output may be one tensor (one copy fewer of the capture's
            # values): each filter reads the fit only at its own targets, before it writes
            # them, and the kinds' objects are disjoint. The caller's tensor is never written.
            out = spill.clone(out) if out is given else out
            apply(points, neighbour_tables, donors, targets, stats, config, out)
    surfaces = {
        name: SurfaceRecord(
            kind=kinds[k],
            texture_z=round(float(stats["texture_z"][k]), 2),
            view_z=round(float(stats["view_z"][k]), 2),
        )
        for k, name in enumerate(points.object_names)
    }
    info = points.info.replace(surfaces=surfaces)
    return points.replace(obs_denoised=out, obs_highlight=points.obs_highlight, info=info)


#: A highlight on a textured object must be this many times brighter than what the other
#: views see at its spot; otherwise the bright pixel is a bright texel seen from an angle
#: where the detector's patch tests (which compare misaligned texels) took it for gloss.
TEXEL_HIGHLIGHT_RATIO = 1.5


#: A highlight lights a patch of its own view: the pixels around it must be this many times
#: brighter than the other views see those same spots (or, where fewer than 4 of them are
#: seen by another view, than the multi-view fit there), or the flag is a firefly's.
ALIGNED_PATCH_RATIO = 1.25

#: Surrounding pixels a patch test needs, of the 8.
_SURROUNDINGS_NEEDED = 4


def _texel_highlights_cleared(points, tables, donors, on_textured, config) -> DRPoints:
    """``points`` with highlight flags cleared that the other views' taps contradict: on a
    textured object where they see the observation's spot as bright
    (:data:`TEXEL_HIGHLIGHT_RATIO`), on any object where they see its 8 surrounding spots as
    bright as its own camera does (:data:`ALIGNED_PATCH_RATIO`). Where the other views see
    too few of those spots, the multi-view fit at them stands in: a spot only one camera
    sees has no other witness, and a firefly there is as alone in its patch as elsewhere
    (the glossy fixture's real highlights are all judged by other views). A cleared
    observation kept its observed radiance as a highlight; it gets its point's fit
    (``donors``; where the point has no other observation, the mean fit of its surroundings),
    which the later filters start from."""
    flagged = torch.nonzero(points.obs_highlight > 0).squeeze(1)
    if len(flagged) == 0:
        return points
    y = luminance(points.obs_radiance)
    taps = other_view_taps(points, tables, flagged, config.max_views, config.footprint_ratio)
    others, weight = tap_means(taps, y, len(flagged))
    own = y[flagged].double()
    texel = on_textured[flagged] & (weight >= 0.5) & (own < TEXEL_HIGHLIGHT_RATIO * others)
    around, around_seen = _surroundings_seen(points, tables, flagged, y, config)
    unjudged = torch.nonzero(around_seen < _SURROUNDINGS_NEEDED).squeeze(1)
    if len(unjudged):
        fitted, fitted_count, _ = _surroundings_fitted(points, tables, donors, flagged[unjudged], y)
        around[unjudged], around_seen[unjudged] = fitted, fitted_count
    seen = around_seen >= _SURROUNDINGS_NEEDED
    firefly = seen & (around[:, 0] < ALIGNED_PATCH_RATIO * around[:, 1])
    texel |= firefly
    if not texel.any():
        return points
    cleared = flagged[texel]
    highlight = spill.clone(points.obs_highlight)
    highlight[cleared] = 0
    denoised = spill.clone(points.obs_denoised)
    donor = donors[points.obs_point[cleared]]
    lent = donor >= 0
    denoised[cleared[lent]] = points.obs_denoised[donor[lent]]
    # A point seen only as this highlight has no fit of its own: its surroundings' stands in.
    alone = cleared[~lent]
    if len(alone):
        _, count, rgb = _surroundings_fitted(points, tables, donors, alone, y)
        some = count > 0
        denoised[alone[some]] = (rgb[some] / count[some, None]).float()
    return points.replace(obs_highlight=highlight, obs_denoised=denoised)


def _surroundings_seen(points, tables, observations, y, config):
    """For each observation, the luminance summed over the usable same-object pixels around it
    in its own camera and over the other views' taps at those pixels' spots (only pixels that
    have taps count): ``(k, 2) float64``, and how many pixels counted, ``(k,)``."""
    sums = torch.zeros(len(observations), 2, dtype=torch.float64, device=y.device)
    count = torch.zeros(len(observations), dtype=torch.int64, device=y.device)
    # Eight neighbours of up to four views' four taps each: chunks bound the tap lists.
    for start in range(0, len(observations), _CHUNK_SURROUNDED):
        span = observations[start : start + _CHUNK_SURROUNDED]
        owner, neighbour = own_view_neighbours(tables, span, tables.obs_usable)
        taps = other_view_taps(points, tables, neighbour, config.max_views, config.footprint_ratio)
        seen_y, weight = tap_means(taps, y, len(neighbour))
        seen = weight >= 0.5
        pair = torch.stack([y[neighbour].double(), seen_y], 1)
        sums.index_add_(0, start + owner[seen], pair[seen])
        count.index_add_(0, start + owner[seen], torch.ones_like(owner[seen]))
    return sums, count


def _surroundings_fitted(points, tables, donors, observations, y):
    """As :func:`_surroundings_seen`, with the multi-view fit at the surrounding pixels (the
    point's, lent by ``donors`` where a pixel is a highlight itself) in place of the other
    views' taps: ``(k, 2) float64`` and ``(k,)`` pixels counted; and the fit's RGB summed
    over the same pixels, ``(k, 3) float64``."""
    owner, neighbour = own_view_neighbours(tables, observations, tables.obs_usable)
    fit, has = fit_at(points, donors, neighbour)
    owner, neighbour, fit = owner[has], neighbour[has], fit[has].double()
    pair = torch.stack([y[neighbour].double(), luminance(fit)], 1)
    sums = torch.zeros(len(observations), 2, dtype=torch.float64, device=y.device)
    rgb = torch.zeros(len(observations), 3, dtype=torch.float64, device=y.device)
    sums.index_add_(0, owner, pair)
    rgb.index_add_(0, owner, fit)
    return sums, torch.bincount(owner, minlength=len(observations)), rgb


#: Observations whose surroundings are judged at once (each asks for up to 128 taps).
_CHUNK_SURROUNDED = 1 << 15


def _crop(points: DRPoints, camera: int, index: torch.Tensor, margin: int):
    """Rows and columns of a camera's observations ``index`` within the bounding box (widened
    by ``margin``) they lie in, and that box's size: ``(row, col, height, width)``."""
    width, height = points.image_sizes[camera].tolist()
    xy = points.obs_pixel[index].floor().long()
    col, row = xy[:, 0], xy[:, 1]
    top, left = max(int(row.min()) - margin, 0), max(int(col.min()) - margin, 0)
    bottom = min(int(row.max()) + margin + 1, height)
    right = min(int(col.max()) + margin + 1, width)
    return row - top, col - left, bottom - top, right - left


def _view_planes(points, tables, donors, targets, stats, config, out) -> None:
    """Each camera's own residual from the fit, fitted by local planes, on the targets (the
    observations of view-dependent objects). The residual is absolute, per channel: gloss
    adds radiance, and a channel the fit puts near zero has no ratio to speak of."""
    fit, has_fit = fit_at(points, donors, targets)
    usable = (~points.obs_mixed & ~points.obs_noisy)[targets] & has_fit
    highlight = points.obs_highlight[targets] > 0
    residual = points.obs_radiance[targets].double() - fit.double()
    obj = points.object_id[points.obs_point[targets]]
    camera = points.obs_camera[targets]
    margin = config.view_window // 2
    for c in torch.unique(camera).tolist():
        for k in torch.unique(obj[camera == c]).tolist():
            mine = torch.nonzero((camera == c) & (obj == k)).squeeze(1)
            row, col, h, w = _crop(points, c, targets[mine], margin)
            image = torch.zeros(3, h, w, dtype=torch.float64, device=fit.device)
            image[:, row, col] = residual[mine].T
            for group, window in ((~highlight, config.view_window),
                                  (highlight, config.highlight_window)):  # fmt: skip
                mask = torch.zeros(h, w, dtype=torch.float64, device=fit.device)
                mask[row, col] = (usable & group)[mine].double()
                plane, count = local_linear_fit(image, mask, window)
                take = (group & has_fit)[mine] & (count[row, col] >= 3)
                corrected = fit[mine].double() + plane[:, row, col].T
                out[targets[mine[take]]] = corrected[take].clamp(min=0).float()


def _textures(points, tables, donors, targets, stats, config, out) -> None:
    """Non-local means of the aligned multi-view estimates, demodulated by the direct
    irradiance, on the targets (the observations of textured objects) but highlights.

    The estimates are made in observation order, a point's observations one after another:
    they read the same few pixels of the same other cameras, which a camera-by-camera order
    fetches from memory once per observation (about twice as slow at 32 cameras). They wait
    in ``out`` and the filter then runs camera by camera, so what it builds is one camera's
    and the memory does not grow with the number of cameras."""
    device = points.device
    targets = targets[points.obs_highlight[targets] == 0]
    irradiance_of_point = luminance(points.irradiance.sum(dim=1)).double()
    objects = len(points.object_names)
    floor = _shading_floor(points, targets, irradiance_of_point)  # reads the fit: first
    tap_total = torch.zeros(points.num_observations, dtype=torch.float32, device=device)
    for start in range(0, len(targets), _CHUNK):
        chosen = targets[start : start + _CHUNK]
        noise = stats["log_noise"][points.object_id[points.obs_point[chosen]].long()]
        aligned, total = multi_view_estimate(
            points, tables, chosen, noise, config.max_views, config.footprint_ratio,
            config.robust_scale,
        )  # fmt: skip
        out[chosen] = aligned.float()
        tap_total[chosen] = total.float()
    on_target = torch.zeros(points.num_observations, dtype=torch.bool, device=device)
    on_target[targets] = True
    margin = config.search // 2 + config.patch // 2
    for c in range(points.num_cameras):
        index, _ = points.pixels_of(c)
        mine = index[on_target[index]]
        if len(mine) == 0:
            continue
        point = points.obs_point[mine]
        obj = points.object_id[point].long()
        noise = stats["log_noise"][obj]
        aligned = out[mine].double()
        irradiance = irradiance_of_point[point]
        shading = aligned / irradiance.clamp(min=TINY)[:, None]
        log_shading = torch.log(shading.clamp(min=0) + floor[obj][:, None])
        mixed = points.obs_mixed[mine]
        row, col, h, w = _crop(points, c, mine, margin)
        values = torch.zeros(3, h, w, dtype=torch.float64, device=device)
        values[:, row, col] = log_shading.T
        var = torch.zeros(h, w, dtype=torch.float64, device=device)
        var[row, col] = noise / (1.0 + tap_total[mine].double())
        mask = torch.zeros(h, w, dtype=torch.bool, device=device)
        mask[row, col] = ~mixed
        object_image = torch.full((h, w), -1, dtype=torch.int64, device=device)
        object_image[row, col] = obj
        mean, weight = nonlocal_means(
            values, var, mask, object_image, config.patch, config.search, config.similarity
        )
        # A mixed observation keeps its aligned estimate: the blend of its surfaces' values
        # (:mod:`.mixed_reconstruction`) reads another texel from every other camera's
        # nearest pixel, and on the textured fixture the aligned estimate was the better.
        filtered = (weight[row, col] > 0) & ~mixed
        level = torch.exp(mean[:, row[filtered], col[filtered]].T) - floor[obj[filtered]][:, None]
        estimate = irradiance[filtered][:, None] * level.clamp(min=0)
        # Per object in this camera and per channel (a noisier channel's log average is lower:
        # one factor for all three shifted the colour), the observed mean is kept: the log
        # average and the robust taps both lose fireflies' energy, the observations do not.
        o = obj[filtered]
        sums = torch.zeros(objects, 3, dtype=torch.float64, device=device)
        want = sums.index_add(0, o, points.obs_radiance[mine[filtered]].double())
        got = sums.index_add(0, o, estimate)
        scale = torch.where(got > 0, want / got.clamp(min=TINY_F64), 1.0)
        aligned[filtered] = estimate * scale[o]
        out[mine] = aligned.clamp(min=0).float()


def _shading_floor(points, observations, irradiance_of_point) -> torch.Tensor:
    """``(objects,) float64`` a soft floor under each object's log shading, 1 % of its mean
    (of the multi-view fit over the direct irradiance, on ``observations``): it keeps the log
    differences of near-black channels from reading as texture."""
    obj = points.object_id[points.obs_point[observations]].long()
    objects = len(points.object_names)
    floor = torch.zeros(objects, dtype=torch.float64, device=points.device)
    for start in range(0, len(observations), _CHUNK):
        span = slice(start, start + _CHUNK)
        chosen = observations[span]
        irradiance = irradiance_of_point[points.obs_point[chosen]].clamp(min=TINY)
        floor.index_add_(0, obj[span], luminance(points.obs_denoised[chosen].double()) / irradiance)
    return 1e-2 * floor / torch.bincount(obj, minlength=objects).clamp(min=1)


#: Observations handled at once where a whole-capture sum builds temporaries.
_CHUNK = 1 << 20


class ViewDetail:
    """Transform: :func:`view_detail` with a fixed configuration."""

    def __init__(
        self, config: ViewDetailConfig | None = None, *, tables: SharedTables | None = None
    ) -> None:
        self.config = config or ViewDetailConfig()
        self.tables = tables

    def __call__(self, points: DRPoints) -> DRPoints:
        return view_detail(points, self.config, self.tables)

    def __repr__(self) -> str:
        return f"ViewDetail({self.config})"
