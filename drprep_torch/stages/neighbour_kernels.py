"""Compiled inner loops over points (numba, parallel over points): the neighbourhood stages'.

The neighbourhood of a point is the union, over its observations, of the window of pixels
around the observation in that camera, kept where the pixel holds another observation of a
point of the same object that is not mixed and lies within the point's world radius. A pixel
holds at most one observation (``obs_map``), so a neighbour is an observation, and everything
about it (radiance, point, position, normal, irradiance) comes from the observation and point
tables: the stages need no per-pixel buffer but the map.

The observations of a point are visited best view first (smallest pixel footprint), and
gathering stops after the window that reaches ``max_neighbours``: a point seen by 25 cameras
would otherwise gather 25 windows, ~1,200 pixels, where ~150 estimate its statistics as well.

Each kernel loops over points with ``numba.prange`` and writes only its own point's outputs,
so results do not depend on the number of threads. The points are visited along ``order``
(a Z-order curve): a shard ``first:stop`` is the points ``order[first:stop]``, its rows come
in that order, and :meth:`.neighbourhoods.NeighbourTables.in_point_order` puts the joined
rows back in point order. Points close in space share most of their neighbours, whose rows
then come from cache: in index order the same fit takes about twice as long, in a random
order six to eight times. The torch forms beside each dispatcher (``*_torch``) compute the
same quantities on any device and are tested equal.

The kernels take their arrays as named tables (``NamedTuple``s, which numba compiles to plain
structs: reading a field costs what reading an argument does).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..compiled import NUMBA_OPTIONS, exp_in_place
from ..numerics import TINY
from ..projection import pixel_footprint


class NeighbourArrays(NamedTuple):
    """:class:`.neighbourhoods.NeighbourTables` as contiguous numpy arrays."""

    offsets: np.ndarray  # (N + 1,) int64, point n's observations: visit[offsets[n]:offsets[n + 1]]
    visit: np.ndarray  # (M,) int64, best view first
    obs_camera: np.ndarray  # (M,) int32
    obs_x: np.ndarray  # (M,) int32, pixel column holding the observation
    obs_y: np.ndarray  # (M,) int32, pixel row
    obs_point: np.ndarray  # (M,) int64
    obs_usable: np.ndarray  # (M,) bool, may be a neighbour (not mixed)
    obs_map: np.ndarray  # (P,) int32, every camera's pixels to the observation held, -1 none
    cam_offset: np.ndarray  # (C + 1,) int64, each camera's first pixel in obs_map
    cam_width: np.ndarray  # (C,) int64
    cam_height: np.ndarray  # (C,) int64
    position: np.ndarray  # (N, 3) float32
    object_id: np.ndarray  # (N,) int32
    footprint: np.ndarray  # (N,) float32, mean pixel footprint: the radius's unit
    order: np.ndarray  # (N,) int64, the points in visiting order (Z-order)


class NeighbourBounds(NamedTuple):
    """How far a neighbourhood reaches (:class:`.neighbourhoods.NeighbourhoodConfig`)."""

    window: int  # half-size in pixels of each observation's window
    max_neighbours: int  # windows are gathered until this many neighbours are found
    radius_footprints: float  # world radius, in the point's mean footprints


class FitValues(NamedTuple):
    """What the irradiance fit reads beside the neighbourhood tables."""

    normal: np.ndarray  # (N, 3) float32
    irradiance: np.ndarray  # (N,) float64, each point's direct irradiance (luminance)
    log_irradiance: np.ndarray  # (N,) float64
    obs_irradiance: np.ndarray  # (M,) float32, its pixel's irradiance over its point's
    radiance: np.ndarray  # (M, 3) float32
    luminance: np.ndarray  # (M,) float32
    obs_factor: np.ndarray  # (M,) float32, the weight of the observation as a neighbour


class FitScales(NamedTuple):
    """The irradiance fit's weights: the inverse scales of its exponent, and its ridge."""

    inv_distance: float
    inv_normal_angle: float
    inv_irradiance: float
    ridge: float


@numba.njit(**NUMBA_OPTIONS)
def _gather(n, t, bounds, out_obs, out_dist):
    """Fill ``out_*`` with point ``n``'s neighbours; returns how many (<= len(out_obs))."""
    count = 0
    position = t.position
    px, py, pz = position[n, 0], position[n, 1], position[n, 2]
    r = t.footprint[n] * bounds.radius_footprints
    obj = t.object_id[n]
    window = bounds.window
    for k in range(t.offsets[n], t.offsets[n + 1]):
        if count >= bounds.max_neighbours:
            break
        o = t.visit[k]
        c = t.obs_camera[o]
        w, h = t.cam_width[c], t.cam_height[c]
        base = t.cam_offset[c]
        x0, y0 = t.obs_x[o], t.obs_y[o]
        for dy in range(-window, window + 1):
            y = y0 + dy
            if y < 0 or y >= h:
                continue
            for dx in range(-window, window + 1):
                x = x0 + dx
                if x < 0 or x >= w:
                    continue
                q = t.obs_map[base + y * w + x]
                if q < 0 or not t.obs_usable[q]:
                    continue
                p = t.obs_point[q]
                if t.object_id[p] != obj:
                    continue
                ex, ey, ez = position[p, 0] - px, position[p, 1] - py, position[p, 2] - pz
                d = math.sqrt(ex * ex + ey * ey + ez * ez) / r
                if d > 1.0:
                    continue
                out_obs[count] = q
                out_dist[count] = d
                count += 1
    return count


@numba.njit(**NUMBA_OPTIONS)
def _quantile(values, lo, n, q):
    """Linear-interpolation quantile ``q`` of ``values[lo:lo + n]`` (sorted); NaN if empty."""
    if n <= 0:
        return np.nan
    pos = lo + q * (n - 1)
    below = int(pos)  # pos >= 0: truncation is the floor
    above = min(below + 1, lo + n - 1)
    frac = pos - below
    return values[below] + frac * (values[above] - values[below])


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def luminance_summary_kernel(t, bounds, luminance, fence, first, stop):
    """Per point of ``t.order[first:stop]``, the robust summary of its neighbours'
    luminance: median, mean and IQR of the values inside the IQR fences ``[Q1 - fence IQR,
    Q3 + fence IQR]``, and their count.

    Returns four ``(stop - first,)`` arrays (float32, float32, float32, int32), a row per
    point in that order; NaN where empty.
    """
    n_points = stop - first
    slots = bounds.max_neighbours + (2 * bounds.window + 1) ** 2
    median = np.full(n_points, np.nan, np.float32)
    mean = np.full(n_points, np.nan, np.float32)
    good_iqr = np.full(n_points, np.nan, np.float32)
    good = np.zeros(n_points, np.int32)
    for row in numba.prange(n_points):
        nb = np.empty(slots, np.int64)
        dist = np.empty(slots, np.float32)
        count = _gather(t.order[first + row], t, bounds, nb, dist)
        if count == 0:
            continue
        values = np.empty(count, np.float64)
        for i in range(count):
            values[i] = luminance[nb[i]]
        values.sort()
        q1 = _quantile(values, 0, count, 0.25)
        q3 = _quantile(values, 0, count, 0.75)
        iqr = q3 - q1
        low, high = q1 - fence * iqr, q3 + fence * iqr
        begin = np.searchsorted(values, low, side="left")
        end = np.searchsorted(values, high, side="right")
        kept = end - begin
        good[row] = kept
        if kept <= 0:
            continue
        total = 0.0
        for i in range(begin, end):
            total += values[i]
        mean[row] = total / kept
        median[row] = _quantile(values, begin, kept, 0.5)
        good_iqr[row] = _quantile(values, begin, kept, 0.75) - _quantile(values, begin, kept, 0.25)
    return median, mean, good_iqr, good


def luminance_summary_shard(shard, t, luminance, bounds, fence):
    """:func:`luminance_summary_kernel` over the points ``order[first:stop]``, ``shard =
    (first, stop)``: a task an engine (:mod:`drprep_torch.engine`) runs where the tables
    were sent."""
    return luminance_summary_kernel(t, bounds, luminance, fence, *shard)


@numba.njit(**NUMBA_OPTIONS)
def _within(slope, most):
    """The factor that brings a slope into ``[0, most]``: 1 inside, else the bound over it."""
    if slope <= 0.0 or most <= 0.0:
        return 0.0
    return min(1.0, most / slope)


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def irradiance_fit_kernel(t, bounds, v, scales, first, stop):
    """Per point of ``t.order[first:stop]``, the weighted least-squares line through its neighbours'
    radiance against their irradiance relative to the point's, ``L = a + b x`` with
    ``x = E_q / E_n``, at ``x = 1``. A neighbour's ``E_q`` is what its pixel receives: its
    point's irradiance times ``obs_irradiance`` (other than 1 on a hard shadow's edge).

    A neighbour ``q``'s weight is ``obs_factor[q] * exp(-(d / s_d + theta_normal / s_n +
    |log x| / s_E))``, with ``d`` its distance over the radius and ``theta_normal`` the angle
    between its normal and the point's; ``obs_factor`` carries what depends on the neighbour
    alone (its view angle, its noise flags). The slope is ``cov(x, L) / (var(x) + ridge)``,
    kept physical: between 0 (radiance that ignores the direct light) and the proportional
    line through the mean (no light without it). The bounds are taken on the luminance and
    the three channels' slopes scaled alike, so every channel is the same combination of the
    neighbours' radiance.

    Returns, a row per point of ``t.order[first:stop]`` in that order: ``value: (n, 3)
    float32`` (NaN without neighbours); ``slope: (n, 3) float32``, the change of the value
    per unit of ``x``, shrunk toward proportional, ``(cov + ridge mean) / (var + ridge)``,
    within the same bounds at ``x = 1`` (to move the value to another irradiance: ``value +
    slope (x - 1)``); and ``weight: (n,) float64``, the sum of the weights.
    """
    n_points = stop - first
    slots = bounds.max_neighbours + (2 * bounds.window + 1) ** 2
    normal, irradiance, log_irradiance = v.normal, v.irradiance, v.log_irradiance
    ridge = scales.ridge
    value = np.full((n_points, 3), np.nan, np.float32)
    slope = np.zeros((n_points, 3), np.float32)
    total = np.zeros(n_points, np.float64)
    for row in numba.prange(n_points):
        n = t.order[first + row]
        nb = np.empty(slots, np.int64)
        dist = np.empty(slots, np.float32)
        bits = np.empty(slots, np.int64)
        count = _gather(n, t, bounds, nb, dist)
        nx, ny, nz = normal[n, 0], normal[n, 1], normal[n, 2]
        own = irradiance[n]
        sw = sx = sxx = sy = sxy = 0.0
        # Scalars rather than (3,) arrays: numba keeps them in registers (a fifth of the time).
        sr0 = sr1 = sr2 = sxr0 = sxr1 = sxr2 = 0.0
        # The weights' exponents first, then their exponentials in one vectorised call.
        weight = np.empty(count, np.float64)
        for i in range(count):
            q = nb[i]
            p = t.obs_point[q]
            cos_normal = normal[p, 0] * nx + normal[p, 1] * ny + normal[p, 2] * nz
            pixel = v.obs_irradiance[q]  # its pixel's irradiance over its point's
            change = log_irradiance[p] - log_irradiance[n]
            if pixel != 1.0:
                change += math.log(max(pixel, TINY))
            exponent = dist[i] * scales.inv_distance
            # Neighbours on one flat face share its normal to the bit, and acos(1) is 0.
            if cos_normal < 1.0:
                exponent += math.acos(max(cos_normal, -1.0)) * scales.inv_normal_angle
            weight[i] = -(exponent + abs(change) * scales.inv_irradiance)
        exp_in_place(weight, bits)
        for i in range(count):
            q = nb[i]
            factor = v.obs_factor[q]
            if factor == 0.0:
                continue
            p = t.obs_point[q]
            x = irradiance[p] * v.obs_irradiance[q] / own
            w = weight[i] * factor
            sw += w
            sx += w * x
            sxx += w * x * x
            y = v.luminance[q]
            sy += w * y
            sxy += w * x * y
            r0, r1, r2 = v.radiance[q, 0], v.radiance[q, 1], v.radiance[q, 2]
            sr0 += w * r0
            sr1 += w * r1
            sr2 += w * r2
            sxr0 += w * x * r0
            sxr1 += w * x * r1
            sxr2 += w * x * r2
        total[row] = sw
        if sw <= 0.0:
            continue
        mean_x, mean_y = sx / sw, sy / sw
        spread = max(sxx / sw - mean_x * mean_x, 0.0) + ridge
        cov_y = sxy / sw - mean_x * mean_y
        fit = _within(cov_y / spread, mean_y / mean_x)
        at_one = mean_y + fit * cov_y / spread * (1.0 - mean_x)
        shrunk = _within((cov_y + ridge * mean_y) / spread, at_one)
        for k, (r, xr) in enumerate(((sr0, sxr0), (sr1, sxr1), (sr2, sxr2))):
            mean_r = r / sw
            cov = xr / sw - mean_x * mean_r
            value[row, k] = mean_r + fit * cov / spread * (1.0 - mean_x)
            slope[row, k] = shrunk * (cov + ridge * mean_r) / spread
    return value, slope, total


def irradiance_fit_shard(shard, t, v, bounds, scales):
    """:func:`irradiance_fit_kernel` over the points ``order[first:stop]``, ``shard = (first,
    stop)`` (an engine's task, as :func:`luminance_summary_shard`)."""
    return irradiance_fit_kernel(t, bounds, v, scales, *shard)


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def visit_order_kernel(offsets, obs_camera, position, normal, cameras, max_stretch):
    """Each point's observations best view first, and each point's mean pixel footprint.

    An observation's footprint is :func:`drprep_torch.projection.pixel_footprint` in its
    camera; within a point the observations are sorted by it (ties in index order).

    Args:
        offsets: ``(N + 1,) int64`` point n's observations are ``offsets[n]:offsets[n + 1]``.
        obs_camera: ``(M,) int32``. position, normal: ``(N, 3) float32``.
        cameras: :class:`drprep_torch.projection.CameraArrays` (float32). max_stretch: the
            footprint's widest stretch.

    Returns ``visit: (M,) int64`` and ``mean_footprint: (N,) float32``.
    """
    n_points = offsets.shape[0] - 1
    visit = np.empty(obs_camera.shape[0], np.int64)
    mean = np.zeros(n_points, np.float32)
    to_world, intrinsics = cameras.to_world, cameras.intrinsics
    for n in numba.prange(n_points):
        lo, hi = offsets[n], offsets[n + 1]
        count = hi - lo
        if count == 0:
            continue
        key = np.empty(count, np.float32)
        px, py, pz = position[n, 0], position[n, 1], position[n, 2]
        nx, ny, nz = normal[n, 0], normal[n, 1], normal[n, 2]
        total = 0.0
        for i in range(count):
            c = obs_camera[lo + i]
            key[i] = pixel_footprint(
                to_world, c, intrinsics[c, 0], px, py, pz, nx, ny, nz, max_stretch
            )
            total += key[i]
            visit[lo + i] = lo + i
        mean[n] = total / count
        for i in range(1, count):  # insertion sort: a point has few observations
            k, o = key[i], visit[lo + i]
            j = i - 1
            while j >= 0 and key[j] > k:
                key[j + 1] = key[j]
                visit[lo + j + 1] = visit[lo + j]
                j -= 1
            key[j + 1] = k
            visit[lo + j + 1] = o
    return visit, mean


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def flat_pixels_kernel(obs_camera, obs_pixel, cam_offset, cam_width):
    """``(M,) int64`` each observation's pixel as an index into all cameras' pixels, camera
    after camera in raster order (no temporaries of the observations' size)."""
    out = np.empty(obs_camera.shape[0], np.int64)
    for o in numba.prange(obs_camera.shape[0]):
        c = obs_camera[o]
        x, y = math.floor(obs_pixel[o, 0]), math.floor(obs_pixel[o, 1])  # ints in numba
        out[o] = cam_offset[c] + y * cam_width[c] + x
    return out
