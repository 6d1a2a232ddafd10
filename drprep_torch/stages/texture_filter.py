"""The per-view filter of textured objects: non-local means of the aligned multi-view
estimates, demodulated by the direct irradiance, camera by camera (:func:`textures`).

The aligned estimates are made first, for every target, and wait in the output; each camera's
filter then reads only them and the capture's tables, and writes only its own observations,
so the cameras are independent (:func:`.view_filters.per_camera`). On the CPU each camera's
images are built and its result brought back by compiled loops
(:mod:`.texture_kernels`); elsewhere by the torch forms here, which give the same values.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from ..colour import luminance
from ..engine import joined, map_shared_ranges, sharing
from ..numerics import TINY, TINY_F64
from . import oidn_prior, texture_kernels
from .image_filters import nonlocal_means
from .neighbourhoods import NeighbourTables
from .noise_curve import NoiseCurve, point_noise
from .view_filters import as_tensors, crop, held_by, per_camera
from .view_samples import EstimateInputs, multi_view_estimate, multi_view_estimate_shard

#: Observations handled at once where a whole-capture sum builds temporaries.
CHUNK = 1 << 20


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
    noise: Any  # (N,) float64, one pixel's log-domain noise variance (:func:`point_noise`)
    floor: Any  # (objects,) float64, :func:`shading_floor`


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
    noise = point_noise(curve, points.object_id, irradiance_of_point, share.to(device))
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
        noise=noise,
        floor=floor,
    )
    for mine, values in per_camera(texture_cameras, inputs, points, config, "view-textures"):
        out[mine] = values


def _aligned_estimates(points, tables, targets, noise, config, out, tap_total) -> None:
    """``out`` and ``tap_total`` on the targets: their aligned multi-view estimates, a chunk of
    targets at a time, in shards of the chunk on the engine's workers (on the CPU).
    ``noise: (N,) float64`` each point's :func:`point_noise`."""
    settings = (config.max_views, config.estimate_footprint_ratio, config.robust_scale)

    def noise_of(chosen: torch.Tensor) -> torch.Tensor:
        return noise[points.obs_point[chosen]]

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
      pixels and their differences are noisier than their weights say), each pixel
      averaged by every patch that holds it (reprojected);
    - the result is rescaled per object and channel to the observed mean, and kept within
      ``config.own_interval`` noise deviations of the observation's own pixel (a mark that
      no other view resolves and no patch repeats would otherwise take its surroundings);
    - where ``config.oidn_weight`` is not 0, it is blended with Open Image Denoise's value on
      the same aligned estimates, kept within ``config.oidn_interval`` noise deviations (or
      ``config.oidn_wide_interval`` in a group where the prior's far departures go both
      ways), by the weight non-local means found against ``config.oidn_weight``
      (:mod:`.oidn_prior`): where a pixel has no like in its window, the learned prior
      completes the edge it straddles.
    The pixels that are not mixed are filtered among themselves, then the mixed ones: a
    silhouette's pixel is alike only to others along its edge. Each pixel's noise is its
    object's at its direct irradiance and area-light share (:func:`.noise_curve.log_noise_at`),
    over the taps it averages.

    Returns:
        ``(observations, values)`` pairs, the values ``(n, 3) float32``.
    """
    inputs = as_tensors(inputs)
    out = []
    margin = config.search // 2 + config.patch // 2
    if config.oidn_weight > 0:  # once a task: on a cluster's worker, "auto" is its own choice
        denoiser = oidn_prior.denoiser_device(config.oidn_device, inputs.obs_radiance.device)
    for c in range(*block):
        index = held_by(inputs.obs_map, inputs.cam_offset, c)
        mine = index[inputs.on_target[index]]
        if len(mine) == 0:
            continue
        values, var, groups, mask, row, col = camera_images(inputs, c, mine, margin)
        mean, weight = _two_passes(values, var, mask, groups, config)
        filtered = camera_values(inputs, mine, row, col, mean, weight, config.own_interval)
        if config.oidn_weight > 0:  # off by default: it costs about twice non-local means
            filtered = _with_image_prior(
                inputs, c, mine, filtered, weight[row, col], config, denoiser
            )
        out.append((mine, filtered))
    return out


def _with_image_prior(inputs: TextureInputs, c: int, mine, filtered, weight, config, denoiser):
    """Non-local means' ``filtered: (k, 3)`` blended with Open Image Denoise's value on the
    aligned estimates, kept within :func:`.oidn_prior.intervals` noise deviations of the own
    pixel: ``config.oidn_interval``, or ``config.oidn_wide_interval`` in a group (an object in
    this camera, or its silhouette) where the prior moves its far pixels both ways.
    ``weight: (k,)`` non-local means' total weight at each target; ``denoiser`` the device
    Open Image Denoise runs on."""
    width, height = inputs.image_sizes[c].tolist()
    start, stop = int(inputs.cam_offset[c]), int(inputs.cam_offset[c + 1])
    prior = oidn_prior.camera_prior(
        inputs.obs_map[start:stop], width, height, inputs.obs_radiance, mine,
        inputs.obs_pixel[mine], inputs.aligned[mine], denoiser,
    )  # fmt: skip
    point = inputs.obs_point[mine]
    obj = inputs.object_id[point].long()
    observed = inputs.obs_radiance[mine].double()
    # As non-local means' values are, per group and channel the observed mean is kept: Open
    # Image Denoise darkens a silhouette towards the darker side of its edge.
    group = target_groups(inputs, mine, obj)
    groups = 2 * len(inputs.floor)
    rescaled = with_observed_mean(prior, observed, group, groups)
    floor = inputs.floor[obj] * inputs.irradiance[point]
    deviation = inputs.noise[point].sqrt()
    shift = log_luminance(rescaled, floor) - log_luminance(observed, floor)
    departure = shift / deviation.clamp(min=TINY_F64)
    interval = oidn_prior.intervals(
        departure, group, groups,
        config.oidn_interval, config.oidn_wide_interval, config.oidn_sidedness,
    )  # fmt: skip
    kept = within_own_noise(rescaled, observed, floor, interval * deviation)
    blend = oidn_prior.blended(filtered.double(), kept, weight, config.oidn_weight)
    return blend.clamp(min=0).float()


def camera_images(inputs: TextureInputs, c: int, mine: torch.Tensor, margin: int) -> tuple:
    """Camera ``c``'s images for non-local means from its targets ``mine: (k,) int64``, in
    their bounding box widened by ``margin``: ``values (3, h, w)``, ``variance (h, w)``,
    ``groups (h, w)``, ``mask (h, w)`` and the targets' ``row, col (k,)``
    (:func:`.texture_kernels.texture_images_kernel`; compiled on the CPU)."""
    if mine.device.type != "cpu":
        return camera_images_torch(inputs, c, mine, margin)
    width, height = inputs.image_sizes[c].tolist()
    images = texture_kernels.texture_images_kernel(
        mine.numpy(), _tables(inputs), margin, width, height
    )
    return tuple(torch.from_numpy(a) for a in images)


def camera_images_torch(inputs: TextureInputs, c: int, mine: torch.Tensor, margin: int) -> tuple:
    """:func:`camera_images` in torch (any device)."""
    device = mine.device
    point = inputs.obs_point[mine]
    obj = inputs.object_id[point].long()
    shading = inputs.aligned[mine].double() / inputs.irradiance[point].clamp(min=TINY)[:, None]
    log_shading = torch.log(shading.clamp(min=0) + inputs.floor[obj][:, None])
    row, col, h, w = crop(inputs.image_sizes, c, inputs.obs_pixel[mine], margin)
    values = torch.zeros(3, h, w, dtype=torch.float64, device=device)
    values[:, row, col] = log_shading.T
    var = torch.zeros(h, w, dtype=torch.float64, device=device)
    var[row, col] = inputs.noise[point] / (1.0 + inputs.tap_total[mine].double())
    # A silhouette's mixed pixel is alike only to others along its edge: they are a group of
    # their own, so one filter serves both.
    groups = torch.full((h, w), -1, dtype=torch.int64, device=device)
    groups[row, col] = target_groups(inputs, mine, obj)
    mask = torch.zeros(h, w, dtype=torch.bool, device=device)
    mask[row, col] = True
    return values, var, groups, mask, row, col


def camera_values(inputs, mine, row, col, mean, weight, own_interval) -> torch.Tensor:
    """The filtered values ``(k, 3) float32`` of a camera's targets ``mine: (k,)`` from non-local
    means' ``mean: (3, h, w)`` and ``weight: (h, w)`` at their ``row, col: (k,)``
    (:func:`.texture_kernels.texture_values_kernel`; compiled on the CPU)."""
    if mine.device.type != "cpu":
        return camera_values_torch(inputs, mine, row, col, mean, weight, own_interval)
    values = texture_kernels.texture_values_kernel(
        mine.numpy(), row.numpy(), col.numpy(), mean.numpy(), weight.numpy(), _tables(inputs),
        float(own_interval),
    )  # fmt: skip
    return torch.from_numpy(values)


def camera_values_torch(inputs, mine, row, col, mean, weight, own_interval) -> torch.Tensor:
    """:func:`camera_values` in torch (any device)."""
    objects = len(inputs.floor)
    point = inputs.obs_point[mine]
    obj = inputs.object_id[point].long()
    irradiance = inputs.irradiance[point]
    aligned = inputs.aligned[mine].double()
    filtered = weight[row, col] > 0
    g = target_groups(inputs, mine, obj)[filtered]
    level = (
        torch.exp(mean[:, row[filtered], col[filtered]].T) - inputs.floor[obj[filtered]][:, None]
    )
    estimate = irradiance[filtered][:, None] * level.clamp(min=0)
    # Per group in this camera and per channel (a noisier channel's log average is lower: one
    # factor for all three shifted the colour), the observed mean is kept: the log average
    # and the robust taps both lose fireflies' energy, the observations do not.
    observed = inputs.obs_radiance[mine[filtered]].double()
    aligned[filtered] = within_own_noise(
        with_observed_mean(estimate, observed, g, 2 * objects),
        observed,
        inputs.floor[obj[filtered]] * irradiance[filtered],
        own_interval * inputs.noise[point[filtered]].sqrt(),
    )
    return aligned.clamp(min=0).float()


def _tables(inputs: TextureInputs) -> texture_kernels.TargetTables:
    return texture_kernels.TargetTables(
        *(
            np.ascontiguousarray(getattr(inputs, name).numpy())
            for name in texture_kernels.TargetTables._fields
        )
    )


def _two_passes(values, variance, mask, objects, config) -> tuple[torch.Tensor, torch.Tensor]:
    """Non-local means on ``values``, then again with the first result as the guide (its
    noise: the variance over the first pass's weight), reprojected: each pixel averaged by
    every patch that holds it (the first pass, the guide, is not: it kept the small marks
    better)."""
    window = (config.patch, config.search)
    pilot, first = nonlocal_means(values, variance, mask, objects, *window, config.similarity)
    pilot_var = variance / first.clamp(min=1.0)
    guided = (config.guided_similarity, pilot)
    return nonlocal_means(values, pilot_var, mask, objects, *window, *guided, reproject=True)


def target_groups(inputs: TextureInputs, mine: torch.Tensor, obj: torch.Tensor) -> torch.Tensor:
    """``(k,) int64`` the group each target ``mine: (k,)`` of objects ``obj: (k,)`` is filtered
    and rescaled in: its object, or for a silhouette's mixed pixel that object past the
    objects' count (of ``2 * objects`` groups), as :func:`.texture_kernels.texture_images_kernel`
    numbers them."""
    return obj + len(inputs.floor) * inputs.obs_mixed[mine].long()


def with_observed_mean(
    estimate: torch.Tensor, observed: torch.Tensor, group: torch.Tensor, groups: int
) -> torch.Tensor:
    """``estimate: (k, 3) float64`` scaled per group and channel so that its sum over each of
    ``groups`` groups (``group: (k,)``) is the ``observed: (k, 3)`` radiance's; a group or
    channel the estimate has nothing of is left as it is."""
    sums = torch.zeros(groups, 3, dtype=torch.float64, device=estimate.device)
    want, got = sums.index_add(0, group, observed), sums.index_add(0, group, estimate)
    scale = torch.where(got > 0, want / got.clamp(min=TINY_F64), 1.0)
    return estimate * scale[group]


def within_own_noise(
    estimate: torch.Tensor, own: torch.Tensor, floor: torch.Tensor, deviation: torch.Tensor
) -> torch.Tensor:
    """``estimate: (k, 3)`` scaled so that its luminance lies within ``deviation: (k,)`` of
    the own pixel's ``own: (k, 3)`` in the log domain (``log(Y + floor)``, ``floor: (k,)``
    the radiance below which differences stop counting); an estimate with no luminance
    takes the own pixel's colour."""
    y, own_y = luminance(estimate), luminance(own)
    log_own, log_y = log_luminance(own, floor), log_luminance(estimate, floor)
    kept = torch.exp(torch.clamp(log_y, log_own - deviation, log_own + deviation))
    kept = (kept - floor).clamp(min=0)
    dark = y <= TINY_F64
    colour = torch.where(dark[:, None], own / own_y.clamp(min=TINY_F64)[:, None], estimate)
    base = torch.where(dark, 1.0, y.clamp(min=TINY_F64))
    return colour * (kept / base)[:, None]


def log_luminance(rgb: torch.Tensor, floor: torch.Tensor) -> torch.Tensor:
    """``(k,)`` ``log(Y + floor)`` of ``rgb: (k, 3)``, negative luminance taken as 0: the
    domain :func:`within_own_noise` bounds estimates in."""
    return torch.log(luminance(rgb).clamp(min=0) + floor)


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
