"""Per-view detail: from each point's multi-view fit to a value for every observation's pixel.

The multi-view fit (:mod:`.denoising`) gives a point one value, right for a plain diffuse
surface: the walls of a plain scene keep it bit for bit. Which objects are textured or
view-dependent is read from the residuals of that fit (:mod:`.surface_kinds`). Then:

- on a view-dependent object each camera's residual (from the fit scaled by the object's view
  factor) is fitted by a local plane and the object's lobe in that camera's image
  (:mod:`.gloss_guide`, :func:`.image_filters.local_guided_fit`), so every view keeps its own
  gloss; its highlight observations are fitted among themselves in a smaller window;
- on a textured object each observation gets the non-local mean of its aligned multi-view
  estimate (own pixel and the other views' taps at its spot), demodulated by the direct
  irradiance and averaged in the log domain (:func:`.image_filters.nonlocal_means`, twice:
  the second pass compares the first's patches and is reprojected), then rescaled per
  object, camera and channel to the mean of the observed radiance (the log average of noisy
  values is low by about half their variance) and kept within its own pixel's noise; where
  asked, it is blended with Open Image Denoise's value on the same estimates where it found
  few likes (:mod:`.oidn_prior`).
  Both the taps' test and the patches' judge noise by the object's noise curve over the
  direct irradiance and the share of it from area lights (:mod:`.noise_curve`).

Before either, the other views' taps judge the highlight flags again (a bright texel, or a
firefly whose surroundings the other views see as bright, is no highlight).

Radiance is unbounded: nothing is clipped, only kept non-negative.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import partial

import torch

from .. import spill
from ..colour import luminance
from ..engine import active_engine
from ..errors import is_count, is_real, require
from ..points import DRPoints
from ..points_info import TEXTURED, VIEW_DEPENDENT, SurfaceRecord
from ..scene import AreaLight, Light, Scene
from . import oidn_prior
from .image_filters import effective_pixels, epanechnikov_window
from .neighbourhoods import SharedTables
from .noise_curve import sampled_share
from .surface_kinds import (
    fit_at,
    fit_donors,
    surface_kinds,
    surface_statistics,
)
from .texture_filter import textures
from .view_filters import view_planes
from .view_samples import own_view_neighbours, tap_luminance

#: The weight of Open Image Denoise's value against non-local means' where the prior is asked
#: for (chosen among 2-16 on the textured fixtures; :mod:`.oidn_prior`).
OIDN_PRIOR_WEIGHT = 8.0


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
            most this many times the observation's own: by the surface test, the noise
            curve and the highlight flags' second judgement, which want many taps.
        estimate_footprint_ratio: the same for a textured observation's aligned estimate,
            whose taps should be no blurrier than its own pixel: a coarser view's bilinear
            tap is the texture averaged wider, which on marks narrower than two pixels costs
            more than its noise saves (at 1.5, one camera of a fresh draw's wall of marks
            was above its noisy input; at 1.0, 0.91 of it at most).
        robust_scale: taps farther than this many noise deviations from the first average
            are down-weighted (:func:`.view_samples.aligned_estimate`).
        view_window: the window of the local fit on a view-dependent object (a plane and the
            object's lobe, Epanechnikov weights), pixels.
        fit_window: the window its multi-view fit is first smoothed over (a plane), pixels.
        highlight_window: the window highlight observations are fitted in, among themselves.
        lobe_bins: bins of the half-vector angle the lobe is fitted in, per light
            (:func:`.gloss_guide.lobe_guide`).
        light_samples: points an area light is sampled at for the lobe.
        guide_ridge: the lobe's coefficient is drawn to 0 with this weight, per unit of
            window weight, in units of the object's mean radiance squared.
        patch, search: non-local means' patch and search window, pixels.
        similarity: non-local means' ``h`` in units of the noise expected between two patches.
        guided_similarity: the same in the second pass, whose patches are the first pass's
            (:func:`.texture_filter.texture_cameras`).
        own_interval: a textured observation's value stays within this many noise deviations
            of its own pixel (log luminance).
        oidn_weight: Open Image Denoise's value on the aligned estimates is blended with
            non-local means' with this weight, in units of non-local means' (a pixel's own
            weight is 1), so it decides where a pixel found few likes (:mod:`.oidn_prior`).
            0, the default, leaves non-local means alone: the prior costs about 0.8 s an
            800^2 camera on two cores, mostly Open Image Denoise's own, more than the rest of
            the texture filter; on the scale benchmark's textured capture 5-13 raw passes
            more (``bench_scale.py --oidn-prior``: 21.6 -> 34.5, 31.9 -> 44.7 and 30.8 ->
            36.3 at 32 cameras, 27.5 -> 37.5 and 28.7 -> 39.7 at 100).
            :data:`OIDN_PRIOR_WEIGHT` is the weight it was measured at
            (``drprep preprocess --oidn-prior``).
        oidn_interval: Open Image Denoise's value stays within this many noise deviations
            of the own pixel (log luminance), narrower than ``own_interval``: the prior
            paints over marks that no other view resolves (on the tiles' wall of marks 2
            let one camera of a fresh draw above its noisy input, 1.09x; 1.5 kept it at
            0.97x and the tiled floor's grout lines most of the gain).
        oidn_wide_interval: the same in a group (an object in a camera, or its silhouette)
            where the prior's departures beyond ``oidn_interval`` go both ways, as noise's
            do (:func:`.oidn_prior.intervals`): there the interval held back mostly pixels
            whose noise the curve under-reads, the grout lines' (chosen among 3, 4, 6 and
            none on the tiles' draws).
        oidn_sidedness: a group whose far departures average this many noise deviations
            or more in one direction keeps ``oidn_interval``: the prior is erasing a kind of
            feature there (on the tiles' wall of marks 2.97-3.53 on seven draws, their
            floors 0.94-1.79, the textured fixture's objects -0.4-2.3; a silhouette's group may
            go either way, the wall of marks' 1.0-4.0).
        oidn_texture_effect: with the prior, an object is textured where its texture's
            energy exceeds this fraction of the noise its aligned estimate keeps (1 without
            it, :func:`.surface_kinds.surface_kinds`): the prior removes more of that noise
            than non-local means alone, so a finer texture is worth the per-view filter (the
            tiles' fine checkerboard, at 0.61-0.88 of the bar on seven draws).
        oidn_device: where Open Image Denoise runs: ``"auto"`` (a CUDA GPU where torch and
            Open Image Denoise both have one, even with the capture on the CPU; else the
            CPU; on a cluster, each worker's own), ``"cpu"`` or ``"cuda"``
            (:func:`.oidn_prior.task_device`).
        noise_bins: bins of direct irradiance the noise is measured in, per object.
        share_bins: bins of the share of that irradiance from area lights (sampled, where a
            point or directional light's is exact) it is measured in, per object.
    """

    significance: float = 5.0
    gate_samples: int = 20_000
    max_views: int = 4
    footprint_ratio: float = 1.5
    estimate_footprint_ratio: float = 1.0
    robust_scale: float = 2.0
    view_window: int = 13
    fit_window: int = 9
    highlight_window: int = 9
    lobe_bins: int = 40
    light_samples: int = 16
    guide_ridge: float = 0.1
    patch: int = 3
    search: int = 7
    similarity: float = 0.35
    guided_similarity: float = 1.0
    own_interval: float = 2.0
    oidn_weight: float = 0.0
    oidn_interval: float = 1.5
    oidn_wide_interval: float = 4.0
    oidn_sidedness: float = 2.7
    oidn_texture_effect: float = 0.5
    oidn_device: str = "auto"
    noise_bins: int = 8
    share_bins: int = 4

    def __post_init__(self) -> None:
        reals = ("significance", "footprint_ratio", "estimate_footprint_ratio", "robust_scale")
        intervals = ("own_interval", "oidn_interval", "oidn_wide_interval", "oidn_sidedness")
        for name in (*reals, "similarity", "guided_similarity", *intervals, "oidn_texture_effect"):
            value = getattr(self, name)
            require(is_real(value) and value > 0, name, "> 0", value)
        wide, narrow = self.oidn_wide_interval, self.oidn_interval
        require(wide >= narrow, "oidn_wide_interval", f">= oidn_interval ({narrow})", wide)
        for name in ("guide_ridge", "oidn_weight"):
            value = getattr(self, name)
            require(is_real(value) and value >= 0, name, ">= 0", value)
        devices = ", ".join(oidn_prior.DEVICES)
        known = self.oidn_device in oidn_prior.DEVICES
        require(known, "oidn_device", f"one of {devices}", self.oidn_device)
        if self.oidn_weight > 0:  # before any image is read, not at the first textured camera
            found = importlib.util.find_spec("pyoidn") is not None
            require(found, "oidn_weight", "0 without pyoidn (the 'oidn' extra)", self.oidn_weight)
            # "cuda" where there is none is refused here too, not at the first camera.
            oidn_prior.denoiser_device(self.oidn_device, torch.device("cpu"))
        counts = ("gate_samples", "max_views", "noise_bins", "share_bins", "lobe_bins")
        for name in (*counts, "light_samples"):
            value = getattr(self, name)
            require(is_count(value) and value >= 1, name, "an integer >= 1", value)
        for name in ("view_window", "fit_window", "highlight_window", "patch", "search"):
            value = getattr(self, name)
            ok = is_count(value) and value >= 1 and value % 2 == 1
            require(ok, name, "an odd integer >= 1", value)


def view_detail(
    points: DRPoints,
    config: ViewDetailConfig | None = None,
    tables: SharedTables | None = None,
    lights: Sequence[Light] = (),
) -> DRPoints:
    """Per-observation values on textured and view-dependent objects (module docstring).

    Args:
        points: denoised DRPoints (``obs_denoised`` the multi-view fit), flags set.
        config: the tests' thresholds and the filters' windows.
        tables: the neighbourhood tables, shared with the other stages.
        lights: the scene's lights, in the order of ``points.light_names``: a view-dependent
            object's lobe is fitted per light (without them its planes go unguided), and the
            noise is measured by which lights give a point its light (without them, by the
            irradiance alone).

    Returns:
        A copy of ``points`` with ``obs_denoised`` replaced on the observations of textured
        and view-dependent objects (plain objects keep the fit bit for bit), highlight flags
        cleared where the other views contradict them (:func:`_texel_highlights_cleared`),
        and ``info.surfaces``: per object its kind and the two z-scores.
    """
    config = config or ViewDetailConfig()
    if config.oidn_weight > 0:
        # The cameras go to the engine's workers only for a capture on the CPU (per_camera).
        remote = points.device.type == "cpu" and active_engine().remote
        device = oidn_prior.task_device(config.oidn_device, points.device, remote)
        config = replace(config, oidn_device=device)
    neighbour_tables = (tables or SharedTables())(points)
    donors = fit_donors(points)
    share = _area_share(points, lights)
    stats = surface_statistics(
        points,
        donors,
        neighbour_tables,
        config.gate_samples,
        config.max_views,
        config.footprint_ratio,
        config.noise_bins,
        share,
        config.share_bins,
    )
    plane_pixels = effective_pixels(epanechnikov_window(config.view_window))
    effect = config.oidn_texture_effect if config.oidn_weight > 0 else 1.0
    kinds = surface_kinds(stats, config.significance, plane_pixels, effect)
    obj = points.object_id.long()
    textured = torch.tensor([k == TEXTURED for k in kinds], dtype=torch.bool, device=obj.device)
    on_textured = textured[obj][points.obs_point]
    given = points.obs_denoised
    points = _texel_highlights_cleared(points, neighbour_tables, donors, on_textured, config)
    del on_textured
    out = points.obs_denoised
    guided = partial(view_planes, lights=tuple(lights))
    for kind, apply in ((VIEW_DEPENDENT, guided), (TEXTURED, partial(textures, share=share))):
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
    # The report says whether the textured targets had Open Image Denoise's prior.
    settings = {**points.info.config, "oidn_weight": config.oidn_weight}
    if config.oidn_weight > 0:
        settings["oidn_device"] = config.oidn_device
    info = points.info.replace(surfaces=surfaces, config=settings)
    return points.replace(obs_denoised=out, obs_highlight=points.obs_highlight, info=info)


def _area_share(points: DRPoints, lights: Sequence[Light]) -> torch.Tensor | None:
    """``(N,) float64`` each point's share of its direct irradiance from area lights, or None
    without lights."""
    if not lights:
        return None
    if len(lights) != points.irradiance.shape[1]:
        raise ValueError(
            f"{len(lights)} lights given for points lit by {points.irradiance.shape[1]}"
        )
    sampled = torch.tensor([isinstance(light, AreaLight) for light in lights])
    return sampled_share(points.irradiance, sampled)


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
    others, weight = tap_luminance(
        points, tables, flagged, config.max_views, config.footprint_ratio
    )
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
    # Eight neighbours of up to four views' four taps each: where the taps are listed (off
    # the CPU), chunks bound the lists.
    for start in range(0, len(observations), _CHUNK_SURROUNDED):
        span = observations[start : start + _CHUNK_SURROUNDED]
        owner, neighbour = own_view_neighbours(tables, span, tables.obs_usable)
        seen_y, weight = tap_luminance(
            points, tables, neighbour, config.max_views, config.footprint_ratio
        )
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


class ViewDetail:
    """Transform: :func:`view_detail` with a fixed configuration."""

    def __init__(
        self,
        config: ViewDetailConfig | None = None,
        *,
        scene: Scene | None = None,
        tables: SharedTables | None = None,
    ) -> None:
        self.config = config or ViewDetailConfig()
        self.lights: list[Light] = [] if scene is None else list(scene.lights)
        self.tables = tables

    def __call__(self, points: DRPoints) -> DRPoints:
        return view_detail(points, self.config, self.tables, self.lights)

    def __repr__(self) -> str:
        return f"ViewDetail({len(self.lights)} lights, {self.config})"
