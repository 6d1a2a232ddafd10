"""The per-view stage's filters, camera by camera: local planes guided by the object's lobe on
view-dependent objects and non-local means of the demodulated multi-view estimates on
textured ones.

Each camera's filter reads only values that no camera's filter writes (the multi-view fit, the
aligned estimates made beforehand), and writes only its own observations, so the cameras are
independent. On the CPU each filter runs per block of cameras on the active engine
(:mod:`drprep_torch.engine`), its inputs shared once; elsewhere it runs here, on the points'
device. Either way every camera's values are the same.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import torch

from ..colour import luminance
from ..engine import active_engine, joined, map_shared_ranges, sharing, split
from ..numerics import TINY, TINY_F64
from ..points import DRPoints
from .gloss_guide import lobe_guide, view_cosines, view_factor
from .image_filters import local_guided_fit, local_linear_fit, nonlocal_means
from .neighbourhoods import NeighbourTables
from .noise_curve import NoiseCurve, log_noise_at
from .surface_kinds import fit_at
from .view_samples import EstimateInputs, multi_view_estimate, multi_view_estimate_shard

#: Observations handled at once where a whole-capture sum builds temporaries.
CHUNK = 1 << 20


class PlaneInputs(NamedTuple):
    """What the local planes read, per target observation (``k`` of them)."""

    pixel: Any  # (k, 2) float32, continuous pixel coordinates
    fit: Any  # (k, 3) float32, the multi-view fit, scaled by the view factor
    guide: Any  # (k,) float64, the lobe (:func:`.gloss_guide.lobe_guide`)
    has_fit: Any  # (k,) bool
    usable: Any  # (k,) bool, neither mixed nor noisy
    unmixed: Any  # (k,) bool
    highlight: Any  # (k,) bool
    residual: Any  # (k, 3) float64, radiance minus fit
    obj: Any  # (k,) int32
    by_camera: Any  # (k,) int64, the targets camera after camera, in index order
    camera_start: Any  # (C + 1,) int64, where each camera's run starts in ``by_camera``
    image_sizes: Any  # (C, 2) int64, width and height


class TextureInputs(NamedTuple):
    """What non-local means reads: the observations' (``M``) and points' (``N``) tables."""

    obs_map: Any  # (P,) int32, every camera's pixels to the observation held, -1 none
    cam_offset: Any  # (C + 1,) int64
    image_sizes: Any  # (C, 2) int64
    on_target: Any  # (M,) bool
    aligned: Any  # (M, 3) float32, the aligned multi-view estimates, on the targets
    tap_total: Any  # (M,) float32, their taps' total weight
    obs_point: Any  # (M,) int64
    obs_pixel: Any  # (M, 2) float32
    obs_mixed: Any  # (M,) bool
    obs_radiance: Any  # (M, 3) float32
    object_id: Any  # (N,) int32
    irradiance: Any  # (N,) float64, the luminance of the direct irradiance
    share: Any  # (N,) float64, its share from area lights
    noise_levels: Any  # (objects, bins) float64, :class:`.noise_curve.NoiseCurve`
    noise_shares: Any  # (objects, share_bins) float64
    noise_curve: Any  # (objects, share_bins, bins) float64
    floor: Any  # (objects,) float64, :func:`shading_floor`


def view_planes(points, tables, donors, targets, stats, config, out, lights=()) -> None:
    """Each camera's own residual from the fit, fitted by local planes guided by the object's
    lobe, on the targets (the observations of view-dependent objects). The fit is first
    scaled by the object's view factor (:mod:`.gloss_guide`). The residual is absolute, per
    channel: gloss adds radiance, and a channel the fit puts near zero has no ratio to speak
    of."""
    fit, has_fit = fit_at(points, donors, targets)
    usable = (~points.obs_mixed & ~points.obs_noisy)[targets] & has_fit
    highlight = points.obs_highlight[targets] > 0
    obj = points.object_id[points.obs_point[targets]]
    fit = fit.double()
    guide = torch.zeros(len(targets), dtype=torch.float64, device=fit.device)
    for k in torch.unique(obj).tolist():
        mine = torch.nonzero(obj == k).squeeze(1)
        observed = points.obs_radiance[targets[mine]]
        cosine = view_cosines(points, targets[mine])
        f0, f1, f2 = view_factor(fit[mine], observed, cosine, (usable & ~highlight)[mine]).tolist()
        fit[mine] *= (f0 + f1 * cosine + f2 * cosine * cosine)[:, None]
        residual = luminance(observed.double() - fit[mine])
        guide[mine] = lobe_guide(
            points, targets[mine], residual, usable[mine], list(lights), config.lobe_bins,
            config.light_samples,
        )  # fmt: skip
    camera = points.obs_camera[targets].long()
    order = torch.sort(camera, stable=True).indices
    counts = torch.bincount(camera, minlength=points.num_cameras)
    inputs = PlaneInputs(
        pixel=points.obs_pixel[targets],
        fit=fit.float(),
        guide=guide,
        has_fit=has_fit,
        usable=usable,
        unmixed=~points.obs_mixed[targets],
        highlight=highlight,
        residual=points.obs_radiance[targets].double() - fit,
        obj=points.object_id[points.obs_point[targets]],
        by_camera=order,
        camera_start=torch.cat([counts.new_zeros(1), torch.cumsum(counts, 0)]),
        image_sizes=points.image_sizes.to(points.device),
    )
    for rows, values in _per_camera(plane_cameras, inputs, points, config, "view-planes"):
        out[targets[rows]] = values


def plane_cameras(block: tuple[int, int], inputs: PlaneInputs, config) -> list[tuple]:
    """An engine's task: the local planes of cameras ``block = (first, stop)``.

    Returns:
        ``(rows, values)`` pairs: target rows and their corrected values, ``(n, 3) float32``.
    """
    inputs = _tensors(inputs)
    out = []
    margin = max(config.view_window, config.fit_window) // 2
    for c in range(*block):
        rows = inputs.by_camera[inputs.camera_start[c] : inputs.camera_start[c + 1]]
        for k in torch.unique(inputs.obj[rows]).tolist():
            mine = rows[inputs.obj[rows] == k]
            row, col, h, w = crop(inputs.image_sizes, c, inputs.pixel[mine], margin)
            device = inputs.fit.device
            fit = inputs.fit[mine].double()
            # The fit carries its points' noise, which the residual's planes would add back:
            # it is smoothed first, by a plane over a smaller window (the sphere's insides
            # 0.0051 -> 0.0043 relMSE).
            image = torch.zeros(3, h, w, dtype=torch.float64, device=device)
            image[:, row, col] = fit.T
            mask = torch.zeros(h, w, dtype=torch.float64, device=device)
            mask[row, col] = (inputs.has_fit & inputs.unmixed)[mine].double()
            smooth, count = local_linear_fit(image, mask, config.fit_window)
            # A mixed pixel's plane would be an extrapolation: it keeps its point's fit.
            smoothed = (count[row, col] >= 3) & inputs.unmixed[mine]
            base = torch.where(smoothed[:, None], smooth[:, row, col].T, fit)
            image[:, row, col] = (inputs.residual[mine] + fit - base).T
            guide = torch.zeros(h, w, dtype=torch.float64, device=device)
            guide[row, col] = inputs.guide[mine]
            # Where the lobe barely varies over a window, its coefficient is noise: it is
            # drawn to 0 with a weight in the object's own radiance scale in this camera.
            guide_ridge = config.guide_ridge * float(luminance(fit).mean()) ** 2
            for group, window in ((~inputs.highlight, config.view_window),
                                  (inputs.highlight, config.highlight_window)):  # fmt: skip
                mask = torch.zeros(h, w, dtype=torch.float64, device=device)
                mask[row, col] = (inputs.usable & group)[mine].double()
                plane, count = local_guided_fit(image, guide, mask, window, 1e-2, guide_ridge)
                take = (group & inputs.has_fit)[mine] & (count[row, col] >= 3)
                corrected = base + plane[:, row, col].T
                out.append((mine[take], corrected[take].clamp(min=0).float()))
    return out


def textures(
    points, tables: NeighbourTables, donors, targets, stats, config, out, share=None
) -> None:
    """Non-local means of the aligned multi-view estimates, demodulated by the direct
    irradiance, on the targets (the observations of textured objects) but highlights
    (:func:`texture_cameras`).

    The estimates are made first, in observation order, a point's observations one after
    another: they read the same few pixels of the same other cameras, which a camera-by-camera
    order fetches from memory once per observation (about twice as slow at 32 cameras). They
    wait in ``out``, and the filter then runs camera by camera, so what it builds is one
    camera's and the memory does not grow with the number of cameras.

    ``share: (N,)`` each point's share of its direct irradiance from area lights, which the
    noise curve reads (:mod:`.noise_curve`); None, 0 everywhere."""
    device = points.device
    targets = targets[points.obs_highlight[targets] == 0]
    irradiance_of_point = luminance(points.irradiance.sum(dim=1)).double()
    floor = shading_floor(points, targets, irradiance_of_point)  # reads the fit: first
    tap_total = torch.zeros(points.num_observations, dtype=torch.float32, device=device)
    curve = NoiseCurve(*(t.to(device, torch.float64) for t in stats["noise_curve"]))
    if share is None:
        share = torch.zeros_like(irradiance_of_point)
    share = share.to(device, torch.float64)
    noise = (curve, irradiance_of_point, share)
    _aligned_estimates(points, tables, targets, noise, config, out, tap_total)
    on_target = torch.zeros(points.num_observations, dtype=torch.bool, device=device)
    on_target[targets] = True
    inputs = TextureInputs(
        obs_map=tables.obs_map,
        cam_offset=tables.cam_offset,
        image_sizes=points.image_sizes.to(device),
        on_target=on_target,
        aligned=out,
        tap_total=tap_total,
        obs_point=points.obs_point,
        obs_pixel=points.obs_pixel,
        obs_mixed=points.obs_mixed,
        obs_radiance=points.obs_radiance,
        object_id=points.object_id,
        irradiance=irradiance_of_point,
        share=share,
        noise_levels=curve.levels,
        noise_shares=curve.shares,
        noise_curve=curve.values,
        floor=floor,
    )
    for mine, values in _per_camera(texture_cameras, inputs, points, config, "view-textures"):
        out[mine] = values


def _aligned_estimates(points, tables, targets, noise, config, out, tap_total) -> None:
    """``out`` and ``tap_total`` on the targets: their aligned multi-view estimates, a chunk of
    targets at a time, in shards of the chunk on the engine's workers (on the CPU).
    ``noise``: the noise curve and each point's irradiance luminance and area-light share."""
    settings = (config.max_views, config.footprint_ratio, config.robust_scale)
    curve, irradiance, share = noise

    def noise_of(chosen: torch.Tensor) -> torch.Tensor:
        # In chunks: the interpolation's temporaries are a dozen values per observation.
        out = torch.empty(len(chosen), dtype=torch.float64, device=chosen.device)
        for start in range(0, len(chosen), CHUNK):
            point = points.obs_point[chosen[start : start + CHUNK]]
            obj = points.object_id[point].long()
            out[start : start + CHUNK] = log_noise_at(curve, obj, irradiance[point], share[point])
        return out

    if points.device.type != "cpu":
        for start in range(0, len(targets), CHUNK):
            chosen = targets[start : start + CHUNK]
            aligned, total = multi_view_estimate(
                points, tables, chosen, noise_of(chosen), *settings
            )
            out[chosen], tap_total[chosen] = aligned.float(), total.float()
        return
    inputs = EstimateInputs.of(points, tables, targets, noise_of(targets), *settings)
    with sharing(inputs) as (shared,):
        for start in range(0, len(targets), CHUNK):
            stop = min(start + CHUNK, len(targets))
            parts = map_shared_ranges(
                multi_view_estimate_shard, (start, stop), shared, name="view-estimate"
            )
            aligned = torch.from_numpy(joined(parts[0], np.zeros((0, 3))))
            total = torch.from_numpy(joined(parts[1], np.zeros(0)))
            chosen = targets[start:stop]
            out[chosen], tap_total[chosen] = aligned.float(), total.float()


def texture_cameras(block: tuple[int, int], inputs: TextureInputs, config) -> list[tuple]:
    """An engine's task: non-local means on the targets of cameras ``block = (first, stop)``.

    Per camera, on the log of the aligned estimates over the direct irradiance:
    - a first pass compares the patches themselves (``config.similarity``);
    - a second pass averages the same values but compares the first pass's patches, whose
      noise is lower, so a flat texel finds many more of its like while an edge still parts
      them (``config.guided_similarity``: wide, as neighbouring estimates share other views'
      pixels and their differences are noisier than their weights say);
    - the result is rescaled per object and channel to the observed mean, and kept within
      ``config.own_interval`` noise deviations of the observation's own pixel (a mark that
      no other view resolves and no patch repeats would otherwise take its surroundings).
    The pixels that are not mixed are filtered among themselves, then the mixed ones: a
    silhouette's pixel is alike only to others along its edge. Each pixel's noise is its
    object's at its direct irradiance and area-light share (:func:`.noise_curve.log_noise_at`),
    over the taps it averages.

    Returns:
        ``(observations, values)`` pairs, the values ``(n, 3) float32``.
    """
    inputs = _tensors(inputs)
    out = []
    margin = config.search // 2 + config.patch // 2
    objects = len(inputs.noise_levels)
    curve = NoiseCurve(inputs.noise_levels, inputs.noise_shares, inputs.noise_curve)
    for c in range(*block):
        index = _held_by(inputs.obs_map, inputs.cam_offset, c)
        mine = index[inputs.on_target[index]]
        if len(mine) == 0:
            continue
        device = mine.device
        point = inputs.obs_point[mine]
        obj = inputs.object_id[point].long()
        irradiance = inputs.irradiance[point]
        own_noise = log_noise_at(curve, obj, irradiance, inputs.share[point])
        aligned = inputs.aligned[mine].double()
        shading = aligned / irradiance.clamp(min=TINY)[:, None]
        log_shading = torch.log(shading.clamp(min=0) + inputs.floor[obj][:, None])
        mixed = inputs.obs_mixed[mine]
        row, col, h, w = crop(inputs.image_sizes, c, inputs.obs_pixel[mine], margin)
        values = torch.zeros(3, h, w, dtype=torch.float64, device=device)
        values[:, row, col] = log_shading.T
        var = torch.zeros(h, w, dtype=torch.float64, device=device)
        var[row, col] = own_noise / (1.0 + inputs.tap_total[mine].double())
        # A silhouette's mixed pixel is alike only to others along its edge: they are a
        # group of their own, so one filter serves both.
        group = obj + objects * mixed.long()
        object_image = torch.full((h, w), -1, dtype=torch.int64, device=device)
        object_image[row, col] = group
        mask = torch.zeros(h, w, dtype=torch.bool, device=device)
        mask[row, col] = True
        mean, weight = _two_passes(values, var, mask, object_image, config)
        filtered = weight[row, col] > 0
        g = group[filtered]
        level = (
            torch.exp(mean[:, row[filtered], col[filtered]].T)
            - inputs.floor[obj[filtered]][:, None]
        )
        estimate = irradiance[filtered][:, None] * level.clamp(min=0)
        # Per group in this camera and per channel (a noisier channel's log average is lower:
        # one factor for all three shifted the colour), the observed mean is kept: the log
        # average and the robust taps both lose fireflies' energy, the observations do not.
        observed = inputs.obs_radiance[mine[filtered]].double()
        sums = torch.zeros(2 * objects, 3, dtype=torch.float64, device=device)
        want = sums.index_add(0, g, observed)
        got = sums.index_add(0, g, estimate)
        scale = torch.where(got > 0, want / got.clamp(min=TINY_F64), 1.0)
        aligned[filtered] = within_own_noise(
            estimate * scale[g],
            observed,
            inputs.floor[obj[filtered]] * irradiance[filtered],
            config.own_interval * own_noise[filtered].sqrt(),
        )
        out.append((mine, aligned.clamp(min=0).float()))
    return out


def _two_passes(values, variance, mask, objects, config) -> tuple[torch.Tensor, torch.Tensor]:
    """Non-local means on ``values``, then again with the first result as the guide (its
    noise: the variance over the first pass's weight)."""
    window = (config.patch, config.search)
    pilot, first = nonlocal_means(values, variance, mask, objects, *window, config.similarity)
    pilot_var = variance / first.clamp(min=1.0)
    return nonlocal_means(
        values, pilot_var, mask, objects, *window, config.guided_similarity, pilot
    )


def within_own_noise(
    estimate: torch.Tensor, own: torch.Tensor, floor: torch.Tensor, deviation: torch.Tensor
) -> torch.Tensor:
    """``estimate: (k, 3)`` scaled so that its luminance lies within ``deviation: (k,)`` of
    the own pixel's ``own: (k, 3)`` in the log domain (``log(Y + floor)``, ``floor: (k,)``
    the radiance below which differences stop counting); an estimate with no luminance
    takes the own pixel's colour."""
    y, own_y = luminance(estimate), luminance(own)
    log_own = torch.log(own_y.clamp(min=0) + floor)
    log_y = torch.log(y.clamp(min=0) + floor)
    kept = torch.exp(torch.clamp(log_y, log_own - deviation, log_own + deviation))
    kept = (kept - floor).clamp(min=0)
    dark = y <= TINY_F64
    colour = torch.where(dark[:, None], own / own_y.clamp(min=TINY_F64)[:, None], estimate)
    base = torch.where(dark, 1.0, y.clamp(min=TINY_F64))
    return colour * (kept / base)[:, None]


def shading_floor(points, observations, irradiance_of_point) -> torch.Tensor:
    """``(objects,) float64`` a soft floor under each object's log shading, 1 % of its mean
    (of the multi-view fit over the direct irradiance, on ``observations``): it keeps the log
    differences of near-black channels from reading as texture."""
    obj = points.object_id[points.obs_point[observations]].long()
    objects = len(points.object_names)
    floor = torch.zeros(objects, dtype=torch.float64, device=points.device)
    for start in range(0, len(observations), CHUNK):
        span = slice(start, start + CHUNK)
        chosen = observations[span]
        irradiance = irradiance_of_point[points.obs_point[chosen]].clamp(min=TINY)
        floor.index_add_(0, obj[span], luminance(points.obs_denoised[chosen].double()) / irradiance)
    return 1e-2 * floor / torch.bincount(obj, minlength=objects).clamp(min=1)


def crop(image_sizes: torch.Tensor, camera: int, pixel: torch.Tensor, margin: int):
    """Rows and columns of a camera's observations at continuous ``pixel: (k, 2)`` within the
    bounding box (widened by ``margin``) they lie in, and that box's size:
    ``(row, col, height, width)``."""
    width, height = image_sizes[camera].tolist()
    xy = pixel.floor().long()
    col, row = xy[:, 0], xy[:, 1]
    top, left = max(int(row.min()) - margin, 0), max(int(col.min()) - margin, 0)
    bottom = min(int(row.max()) + margin + 1, height)
    right = min(int(col.max()) + margin + 1, width)
    return row - top, col - left, bottom - top, right - left


def _held_by(obs_map: torch.Tensor, cam_offset: torch.Tensor, c: int) -> torch.Tensor:
    """Camera ``c``'s observations, in index order."""
    held = obs_map[int(cam_offset[c]) : int(cam_offset[c + 1])]
    return torch.sort(held[held >= 0].long()).values


def _per_camera(task, inputs: Any, points: DRPoints, config, name: str) -> Iterator:
    """``task``'s results over every camera, as they come: per block of cameras on the active
    engine when the points are on the CPU (the inputs shared once as arrays), else here."""
    cameras = points.num_cameras
    if points.device.type != "cpu":
        yield from task((0, cameras), inputs, config)
        return
    engine = active_engine()
    arrays = type(inputs)(*(_array(value) for value in inputs))
    # Here, one camera a task: its results are written before the next camera's are made.
    blocks = split(cameras, engine.shards_wanted() if engine.remote else cameras)
    with sharing(arrays) as (shared,):
        for _, part in engine.each(task, blocks, shared, config, name=name):
            yield from part


def _array(value: Any) -> Any:
    return value.numpy() if isinstance(value, torch.Tensor) else value


def _tensors(inputs: Any) -> Any:
    """``inputs`` with their arrays as tensors (views, nothing copied)."""
    return type(inputs)(*(torch.from_numpy(v) if isinstance(v, np.ndarray) else v for v in inputs))
