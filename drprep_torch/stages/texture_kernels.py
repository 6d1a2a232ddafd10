"""Compiled per-camera steps (numba) of :func:`.texture_filter.texture_cameras` on the CPU: one
loop over a camera's targets builds the images that non-local means reads, and one brings
its result back to radiance.

The torch form there (any device) gathers each of the capture's tables separately and makes
a dozen temporaries the size of the targets. Here each target's rows are read once, in
parallel over targets, and every target writes only its own pixel and row; what is left is
mostly the reads themselves, a camera's targets being spread over the whole capture.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..colour import LUMINANCE_WEIGHTS
from ..compiled import NUMBA_OPTIONS
from ..numerics import TINY, TINY_F64

_WR, _WG, _WB = (float(w) for w in LUMINANCE_WEIGHTS)


class TargetTables(NamedTuple):
    """What both steps read of the capture: the observations' (``M``) and points' (``N``)
    tables (:class:`.texture_filter.TextureInputs`)."""

    obs_point: np.ndarray  # (M,) int64
    obs_pixel: np.ndarray  # (M, 2) float32
    obs_mixed: np.ndarray  # (M,) bool
    obs_radiance: np.ndarray  # (M, 3) float32
    aligned: np.ndarray  # (M, 3) float32, the aligned multi-view estimates
    tap_total: np.ndarray  # (M,) float32
    object_id: np.ndarray  # (N,) int32
    irradiance: np.ndarray  # (N,) float64, luminance of the direct irradiance
    noise: np.ndarray  # (N,) float64, one pixel's log-domain noise variance
    floor: np.ndarray  # (objects,) float64, the shading floor


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def texture_images_kernel(mine, t, margin, width, height):
    """The log shading images of one camera's targets ``mine: (k,) int64``, within their
    bounding box widened by ``margin`` and kept inside the ``width x height`` image.

    Returns ``values: (3, h, w) float64`` (log of the aligned estimate over the irradiance,
    plus the object's floor), ``variance: (h, w) float64`` (the point's noise over one plus
    the taps' weight), ``groups: (h, w) int64`` (the object, and mixed pixels a group of
    their own past the objects; -1 off the targets), ``mask: (h, w) bool`` and each target's
    ``row, col: (k,) int64`` in the box.
    """
    k = mine.shape[0]
    objects = t.floor.shape[0]
    row = np.empty(k, np.int64)
    col = np.empty(k, np.int64)
    for i in numba.prange(k):
        o = mine[i]
        col[i] = math.floor(t.obs_pixel[o, 0])
        row[i] = math.floor(t.obs_pixel[o, 1])
    top, left = max(row.min() - margin, 0), max(col.min() - margin, 0)
    bottom, right = min(row.max() + margin + 1, height), min(col.max() + margin + 1, width)
    h, w = bottom - top, right - left
    values = np.zeros((3, h, w), np.float64)
    variance = np.zeros((h, w), np.float64)
    groups = np.full((h, w), -1, np.int64)
    mask = np.zeros((h, w), np.bool_)
    for i in numba.prange(k):
        o = mine[i]
        n = t.obs_point[o]
        obj = t.object_id[n]
        y, x = row[i] - top, col[i] - left
        row[i], col[i] = y, x
        irradiance = max(t.irradiance[n], TINY)
        for c in range(3):
            shading = max(np.float64(t.aligned[o, c]) / irradiance, 0.0)
            values[c, y, x] = math.log(shading + t.floor[obj])
        variance[y, x] = t.noise[n] / (1.0 + np.float64(t.tap_total[o]))
        groups[y, x] = obj + objects * (1 if t.obs_mixed[o] else 0)
        mask[y, x] = True
    return values, variance, groups, mask, row, col


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def texture_values_kernel(mine, row, col, mean, weight, t, own_interval):
    """One camera's filtered values at its targets ``mine: (k,) int64``, from non-local
    means' ``mean: (3, h, w)`` and ``weight: (h, w)`` at their ``row, col: (k,)``.

    Per target the log mean back to radiance (times the irradiance); per group and channel
    rescaled to the observed mean; kept within ``own_interval`` noise deviations of the own
    pixel in log luminance (an estimate with no luminance takes the own pixel's colour). A
    target with no weight keeps its aligned estimate. Returns ``(k, 3) float32``, at least 0.
    """
    k = mine.shape[0]
    objects = t.floor.shape[0]
    estimate = np.zeros((k, 3), np.float64)
    group = np.full(k, -1, np.int64)
    for i in numba.prange(k):
        y, x = row[i], col[i]
        if weight[y, x] <= 0.0:
            continue
        o = mine[i]
        n = t.obs_point[o]
        obj = t.object_id[n]
        group[i] = obj + objects * (1 if t.obs_mixed[o] else 0)
        for c in range(3):
            level = max(math.exp(mean[c, y, x]) - t.floor[obj], 0.0)
            estimate[i, c] = t.irradiance[n] * level
    # The per-group sums in one thread, in index order: the same on any number of threads.
    want = np.zeros((2 * objects, 3), np.float64)
    got = np.zeros((2 * objects, 3), np.float64)
    for i in range(k):
        g = group[i]
        if g < 0:
            continue
        for c in range(3):
            want[g, c] += np.float64(t.obs_radiance[mine[i], c])
            got[g, c] += estimate[i, c]
    scale = np.ones((2 * objects, 3), np.float64)
    for g in range(2 * objects):
        for c in range(3):
            if got[g, c] > 0.0:
                scale[g, c] = want[g, c] / max(got[g, c], TINY_F64)
    out = np.empty((k, 3), np.float32)
    for i in numba.prange(k):
        o = mine[i]
        g = group[i]
        if g < 0:
            for c in range(3):
                out[i, c] = np.float32(max(np.float64(t.aligned[o, c]), 0.0))
            continue
        n = t.obs_point[o]
        floor = t.floor[t.object_id[n]] * t.irradiance[n]
        er = estimate[i, 0] * scale[g, 0]
        eg = estimate[i, 1] * scale[g, 1]
        eb = estimate[i, 2] * scale[g, 2]
        own_r = np.float64(t.obs_radiance[o, 0])
        own_g = np.float64(t.obs_radiance[o, 1])
        own_b = np.float64(t.obs_radiance[o, 2])
        value = er * _WR + eg * _WG + eb * _WB
        own = own_r * _WR + own_g * _WG + own_b * _WB
        deviation = own_interval * math.sqrt(t.noise[n])
        log_own = math.log(max(own, 0.0) + floor)
        log_value = math.log(max(value, 0.0) + floor)
        kept = math.exp(min(max(log_value, log_own - deviation), log_own + deviation))
        kept = max(kept - floor, 0.0)
        if value <= TINY_F64:
            base = max(own, TINY_F64)
            er, eg, eb = own_r / base, own_g / base, own_b / base
            factor = kept
        else:
            factor = kept / max(value, TINY_F64)
        out[i, 0] = np.float32(max(er * factor, 0.0))
        out[i, 1] = np.float32(max(eg * factor, 0.0))
        out[i, 2] = np.float32(max(eb * factor, 0.0))
    return out
