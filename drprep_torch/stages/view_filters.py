"""The per-view stage's filters, camera by camera: local planes guided by the object's lobe on
view-dependent objects (:func:`view_planes`), and what both filters share to run camera by
camera (:func:`per_camera`); non-local means of textured objects is
:mod:`.texture_filter`.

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
from ..engine import active_engine, sharing, split
from ..points import DRPoints
from .gloss_guide import lobe_guide, view_cosines, view_factor
from .image_filters import local_guided_fit, local_linear_fit
from .surface_kinds import fit_at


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
    for rows, values in per_camera(plane_cameras, inputs, points, config, "view-planes"):
        out[targets[rows]] = values


def plane_cameras(block: tuple[int, int], inputs: PlaneInputs, config) -> list[tuple]:
    """An engine's task: the local planes of cameras ``block = (first, stop)``.

    Returns:
        ``(rows, values)`` pairs: target rows and their corrected values, ``(n, 3) float32``.
    """
    inputs = as_tensors(inputs)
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


def crop(image_sizes: torch.Tensor, camera: int, pixel: torch.Tensor, margin: int):
    """Rows and columns of a camera's observations at continuous ``pixel: (k, 2)`` within the
    bounding box (widened by ``margin``) they lie in, and that box's size:
    ``(row, col, height, width)``."""
    width, height = image_sizes[camera].tolist()
    row, col, (top, left, bottom, right) = box(width, height, pixel, margin)
    return row - top, col - left, bottom - top, right - left


def box(width: int, height: int, pixel: torch.Tensor, margin: int):
    """The pixels ``row, col: (k,)`` that continuous ``pixel: (k, 2)`` fall in, and their
    bounding box widened by ``margin`` within a ``width x height`` image:
    ``(row, col, (top, left, bottom, right))``, bottom and right exclusive."""
    xy = pixel.floor().long()
    col, row = xy[:, 0], xy[:, 1]
    top, left = max(int(row.min()) - margin, 0), max(int(col.min()) - margin, 0)
    bottom = min(int(row.max()) + margin + 1, height)
    right = min(int(col.max()) + margin + 1, width)
    return row, col, (top, left, bottom, right)


def held_by(obs_map: torch.Tensor, cam_offset: torch.Tensor, c: int) -> torch.Tensor:
    """Camera ``c``'s observations, in index order."""
    held = obs_map[int(cam_offset[c]) : int(cam_offset[c + 1])]
    return torch.sort(held[held >= 0].long()).values


def per_camera(task, inputs: Any, points: DRPoints, config, name: str) -> Iterator:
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


def as_tensors(inputs: Any) -> Any:
    """``inputs`` with their arrays as tensors (views, nothing copied)."""
    return type(inputs)(*(torch.from_numpy(v) if isinstance(v, np.ndarray) else v for v in inputs))
