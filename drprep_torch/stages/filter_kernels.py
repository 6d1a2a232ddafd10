"""Compiled loops (numba) of :mod:`drprep_torch.stages.image_filters`: the same filters on a
CPU image, each parallel over bands of rows, no two threads writing one pixel, so the result
does not depend on the number of threads.

The torch forms in :mod:`.image_filters` build a full-image temporary per search offset
(non-local means) or per moment (the local plane). Here non-local means keeps a band's worth
per offset and weighs each pair once, in loops that LLVM vectorises (about 17x faster than
the torch form on two cores at 800^2), and the plane sums its window separably (about 10x).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..compiled import NUMBA_OPTIONS, exp_in_place
from ..numerics import SOLVE_JITTER

#: Rows a thread filters at once: a band reads ``patch // 2`` rows above and below it.
_BAND = 16

#: The floor of :func:`.image_filters.nonlocal_means_torch` on the noise two pixels are
#: expected to differ by (a noise-free pair would divide by zero).
VARIANCE_FLOOR = 1e-12


class MaskedImage(NamedTuple):
    """One camera's image as non-local means reads it: patches of ``guide`` are compared, and
    ``values`` averaged (the same array but in a guided pass)."""

    values: np.ndarray  # (C, H, W) float64
    guide: np.ndarray  # (C, H, W) float64
    variance: np.ndarray  # (H, W) float64, each guide pixel's noise variance
    mask: np.ndarray  # (H, W) bool, the pixels read and written
    objects: np.ndarray  # (H, W) int64, who each pixel belongs to


class NonLocalWindow(NamedTuple):
    """Non-local means' patch, search window and similarity scale."""

    patch: int  # odd size in pixels of the compared patches
    search: int  # odd size in pixels of the window searched
    similarity: float  # a pair weighs exp(-excess distance / (similarity^2 expected noise))


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def nonlocal_means_kernel(image, window, reproject):
    """:func:`.image_filters.nonlocal_means_torch` on a :class:`MaskedImage` with a
    :class:`NonLocalWindow`.

    A pair's weight is symmetric (the patch distance, the noise expected and the masks are),
    so each pair is weighed once, from the pixel above it (or left of it on its row), and
    credited to both. A band then also writes up to ``search // 2`` rows below it: the even
    bands run in parallel, then the odd ones, so no two threads write one row.

    Returns ``total: (C, H, W) float64`` (the weighted sum, not yet divided), ``weights:
    (H, W) float64`` (the pairs' own) and ``norm: (H, W) float64``, what ``total`` is divided
    by: ``weights``, or with ``reproject`` the sum of the reprojected weights.
    """
    values, mask = image.values, image.mask
    channels, height, width = values.shape
    half, pad = window.patch // 2, window.search // 2
    inverse_h2 = 1.0 / (window.similarity * window.similarity)
    total = np.zeros((channels, height, width), np.float64)
    weights = np.zeros((height, width), np.float64)
    reach = half if reproject else 0  # a 1-pixel patch reprojects to itself
    norm = np.zeros((height, width), np.float64) if reach > 0 else weights
    held = np.zeros((height, width), np.float64)  # the mask as a factor
    for y in range(height):  # the pixel itself: distance 0, weight 1
        for x in range(width):
            if mask[y, x]:
                weights[y, x] = 1.0
                held[y, x] = 1.0
    if reach > 0:  # every held pixel of its patch votes for the pixel itself
        for y in range(height):
            for x in range(width):
                if mask[y, x]:
                    votes = 0.0
                    for k in range(max(y - half, 0), min(y + half + 1, height)):
                        for j in range(max(x - half, 0), min(x + half + 1, width)):
                            votes += held[k, j]
                    norm[y, x] = votes
    for c in range(channels):
        for y in range(height):
            for x in range(width):
                total[c, y, x] = norm[y, x] * values[c, y, x]
    band_rows = max(_BAND, pad)
    bands = (height + band_rows - 1) // band_rows
    for parity in range(2):
        for pair in numba.prange((bands - parity + 1) // 2):
            top = (2 * pair + parity) * band_rows
            bottom = min(top + band_rows, height)
            _nonlocal_means_band(
                image, held, half, pad, reach, inverse_h2, top, bottom, total, weights, norm
            )
    return total, weights, norm


@numba.njit(**NUMBA_OPTIONS)
def _nonlocal_means_band(
    image, held, half, pad, reach, inverse_h2, top, bottom, total, weights, norm
):
    """The pairs of :func:`nonlocal_means_kernel` whose first pixel lies in rows
    ``top:bottom``, each offset ``(dy, dx)`` of the search window's lower half.

    Every loop runs over a row's columns ``j`` of two aligned slices, one per pixel of the
    pair, with no branch but selects, so LLVM vectorises it (the exponential too:
    :func:`~drprep_torch.compiled.exp_in_place`); a pair that the masks or the objects part
    is weighed 0 rather than skipped. On two cores at 800^2 that is 3.4x faster than a scalar
    loop that skips such pairs, and 1.7x where the mask holds a random third of the pixels
    (a camera's targets fill most of their bounding box).

    With ``reach = patch // 2`` (reprojection) the pairs' weights are found ``reach`` rows
    beyond the band too, and a pair of the band is averaged by the box sum of its
    neighbours' weights over the patch; with ``reach = 0`` by its own."""
    values, guide, variance, objects = image.values, image.guide, image.variance, image.objects
    channels, height, width = values.shape
    rows = bottom - top + 2 * (half + reach)
    pair_rows = bottom - top + 2 * reach
    # Per offset, rows top - half - reach ... bottom + half + reach: each pixel's squared
    # difference and whether the pair counts, padded by ``half`` zero columns each side, then
    # summed across the patch's columns.
    squared = np.zeros((rows, width + 2 * half), np.float64)
    both = np.zeros((rows, width + 2 * half), np.float64)
    row_squared = np.zeros((rows, width), np.float64)
    row_both = np.zeros((rows, width), np.float64)
    patch_squared = np.zeros(width, np.float64)
    patch_both = np.zeros(width, np.float64)
    # The pairs' weights, rows top - reach ... bottom + reach, padded as ``squared``; with
    # reprojection also summed across the patch's columns, then its rows.
    pair_weight = np.zeros((pair_rows, width + 2 * half), np.float64)
    row_weight = np.zeros((pair_rows, width), np.float64)
    voted = np.zeros(width, np.float64)
    exponent_bits = np.zeros(width, np.int64)
    for dy in range(0, pad + 1):
        for dx in range(-pad, pad + 1):
            if dy == 0 and dx <= 0:
                continue
            # The pairs of a row: columns x0 + j and x0 + dx + j, j < n.
            x0 = max(-dx, 0)
            n = min(width - dx, width) - x0
            x1 = x0 + dx
            if n <= 0:  # the offset is wider than the image
                continue
            for i in range(rows):
                y = top - half - reach + i
                yy = y + dy
                squared[i, :] = 0.0
                both[i, :] = 0.0
                if y < 0 or y >= height or yy >= height:
                    row_squared[i, :] = 0.0
                    row_both[i, :] = 0.0
                    continue
                sq = squared[i, half + x0 : half + x0 + n]
                bo = both[i, half + x0 : half + x0 + n]
                held_a, held_b = held[y, x0 : x0 + n], held[yy, x1 : x1 + n]
                object_a, object_b = objects[y, x0 : x0 + n], objects[yy, x1 : x1 + n]
                for j in range(n):
                    bo[j] = held_a[j] * held_b[j] if object_a[j] == object_b[j] else 0.0
                for c in range(channels):
                    guide_a, guide_b = guide[c, y, x0 : x0 + n], guide[c, yy, x1 : x1 + n]
                    for j in range(n):
                        d = guide_a[j] - guide_b[j]
                        sq[j] += d * d
                for j in range(n):
                    sq[j] = sq[j] / channels * bo[j]
                _window_sum(squared[i], 2 * half + 1, row_squared[i])
                _window_sum(both[i], 2 * half + 1, row_both[i])
            for k in range(pair_rows):
                y = top - reach + k  # the patch's rows: k ... k + 2 * half
                pair_weight[k, :] = 0.0
                if y < 0 or y >= height - dy:
                    row_weight[k, :] = 0.0
                    continue
                patch_squared[:] = row_squared[k]
                patch_both[:] = row_both[k]
                for i in range(k + 1, k + 2 * half + 1):
                    rs, rb = row_squared[i], row_both[i]
                    for x in range(width):
                        patch_squared[x] += rs[x]
                        patch_both[x] += rb[x]
                yy = y + dy
                counts = both[k + half, half + x0 : half + x0 + n]
                s, b = patch_squared[x0 : x0 + n], patch_both[x0 : x0 + n]
                variance_a, variance_b = variance[y, x0 : x0 + n], variance[yy, x1 : x1 + n]
                w = pair_weight[k, half + x0 : half + x0 + n]
                for j in range(n):
                    expected = max(variance_a[j] + variance_b[j], VARIANCE_FLOOR)
                    excess = s[j] / max(b[j], 1.0) - expected
                    w[j] = -excess * inverse_h2 / expected if excess > 0.0 else 0.0
                exp_in_place(w, exponent_bits)
                for j in range(n):
                    w[j] = w[j] if counts[j] != 0.0 else 0.0
                if reach > 0:
                    _window_sum(pair_weight[k], 2 * half + 1, row_weight[k])
            for y in range(top, min(bottom, height - dy)):
                k = y - top + reach
                yy = y + dy
                w = pair_weight[k, half + x0 : half + x0 + n]
                if reach > 0:
                    v = voted[:n]
                    v[:] = row_weight[k - reach, x0 : x0 + n]
                    for i in range(k - reach + 1, k + reach):
                        rw = row_weight[i, x0 : x0 + n]
                        for j in range(n):
                            v[j] += rw[j]
                    rw = row_weight[k + reach, x0 : x0 + n]
                    counts = both[k + half, half + x0 : half + x0 + n]
                    for j in range(n):
                        v[j] = (v[j] + rw[j]) * counts[j]
                else:
                    v = w
                for c in range(channels):
                    total_a, values_b = total[c, y, x0 : x0 + n], values[c, yy, x1 : x1 + n]
                    for j in range(n):
                        total_a[j] += v[j] * values_b[j]
                    total_b, values_a = total[c, yy, x1 : x1 + n], values[c, y, x0 : x0 + n]
                    for j in range(n):
                        total_b[j] += v[j] * values_a[j]
                weights_a, weights_b = weights[y, x0 : x0 + n], weights[yy, x1 : x1 + n]
                for j in range(n):
                    weights_a[j] += w[j]
                for j in range(n):
                    weights_b[j] += w[j]
                if reach > 0:
                    norm_a, norm_b = norm[y, x0 : x0 + n], norm[yy, x1 : x1 + n]
                    for j in range(n):
                        norm_a[j] += v[j]
                    for j in range(n):
                        norm_b[j] += v[j]


@numba.njit(**NUMBA_OPTIONS)
def _window_sum(row, size, out):
    """``out[x] = row[x] + ... + row[x + size - 1]`` for every ``x`` of ``out``, one
    vectorised pass per term (a running sum is a chain LLVM cannot vectorise)."""
    out[:] = row[: len(out)]
    for k in range(1, size):
        shifted = row[k : k + len(out)]
        for x in range(len(out)):
            out[x] += shifted[x]


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def local_linear_fit_kernel(values, mask, window, ridge):
    """:func:`.image_filters.local_linear_fit_torch` on ``values: (C, H, W) float64`` and
    ``mask: (H, W) float64``; returns the fitted ``(C, H, W)`` and the counts ``(H, W)``.

    The window's moments are separable (a row pass with powers of dx, then a column pass
    with powers of dy), and only the plane's value at the pixel is needed: Cramer's rule on
    the 3x3 normal equations gives it without the slopes.
    """
    channels, height, width = values.shape
    half = window // 2
    # Row pass: sum of m dx^a (a = 0, 1, 2) and of m v dx^a (a = 0, 1) per channel.
    rows = np.zeros((3 + 2 * channels, height, width), np.float64)
    for y in numba.prange(height):
        for x in range(width):
            for k in range(max(x - half, 0), min(x + half + 1, width)):
                m = mask[y, k]
                if m == 0.0:
                    continue
                d = float(k - x)
                rows[0, y, x] += m
                rows[1, y, x] += m * d
                rows[2, y, x] += m * d * d
                for c in range(channels):
                    v = m * values[c, y, k]
                    rows[3 + 2 * c, y, x] += v
                    rows[4 + 2 * c, y, x] += v * d
    fitted = np.zeros((channels, height, width), np.float64)
    count = np.zeros((height, width), np.float64)
    for y in numba.prange(height):
        rhs = np.zeros(channels * 3, np.float64)
        for x in range(width):
            n = sx = sy = sxx = syy = sxy = 0.0
            rhs[:] = 0.0
            for k in range(max(y - half, 0), min(y + half + 1, height)):
                d = float(k - y)
                n += rows[0, k, x]
                sx += rows[1, k, x]
                sy += d * rows[0, k, x]
                sxx += rows[2, k, x]
                syy += d * d * rows[0, k, x]
                sxy += d * rows[1, k, x]
                for c in range(channels):
                    rhs[3 * c] += rows[3 + 2 * c, k, x]
                    rhs[3 * c + 1] += rows[4 + 2 * c, k, x]
                    rhs[3 * c + 2] += d * rows[3 + 2 * c, k, x]
            count[y, x] = n
            g00 = n + SOLVE_JITTER
            g11 = sxx + ridge * n + SOLVE_JITTER
            g22 = syy + ridge * n + SOLVE_JITTER
            # Cofactors of the first column of the symmetric gram [[g00, sx, sy], [sx, g11,
            # sxy], [sy, sxy, g22]]: x0 = (c0 b0 + c1 b1 + c2 b2) / det.
            c0 = g11 * g22 - sxy * sxy
            c1 = sxy * sy - sx * g22
            c2 = sx * sxy - g11 * sy
            det = g00 * c0 + sx * c1 + sy * c2
            if det == 0.0:
                continue
            for c in range(channels):
                b0, b1, b2 = rhs[3 * c], rhs[3 * c + 1], rhs[3 * c + 2]
                fitted[c, y, x] = (c0 * b0 + c1 * b1 + c2 * b2) / det
    return fitted, count


@numba.njit(parallel=True, **NUMBA_OPTIONS)
def local_guided_fit_kernel(values, guide, mask, window, ridge, guide_ridge):
    """:func:`.image_filters.local_guided_fit_torch` on ``values: (C, H, W)``, ``guide: (H,
    W)`` and ``mask: (H, W)``, all float64; returns the fitted ``(C, H, W)`` and the counts
    ``(H, W)``.

    The Epanechnikov disc is not separable, so each pixel sums its window directly (about
    1 s for an 800^2 image on two cores); the 4x4 normal equations are solved once per pixel
    for all channels.
    """
    channels, height, width = values.shape
    half = window // 2
    reach = float(half + 1) ** 2
    fitted = np.zeros((channels, height, width), np.float64)
    count = np.zeros((height, width), np.float64)
    for y in numba.prange(height):
        gram = np.zeros((4, 4), np.float64)
        rhs = np.zeros((4, channels), np.float64)
        for x in range(width):
            gram[:, :] = 0.0
            rhs[:, :] = 0.0
            n = 0.0
            for k in range(max(y - half, 0), min(y + half + 1, height)):
                dy = float(k - y)
                for j in range(max(x - half, 0), min(x + half + 1, width)):
                    m = mask[k, j]
                    if m == 0.0:
                        continue
                    n += m
                    dx = float(j - x)
                    w = m * (1.0 - (dx * dx + dy * dy) / reach)
                    if w <= 0.0:
                        continue
                    g = guide[k, j]
                    f1, f2, f3 = g, dx, dy
                    gram[0, 0] += w
                    gram[0, 1] += w * f1
                    gram[0, 2] += w * f2
                    gram[0, 3] += w * f3
                    gram[1, 1] += w * f1 * f1
                    gram[1, 2] += w * f1 * f2
                    gram[1, 3] += w * f1 * f3
                    gram[2, 2] += w * f2 * f2
                    gram[2, 3] += w * f2 * f3
                    gram[3, 3] += w * f3 * f3
                    for c in range(channels):
                        v = w * values[c, k, j]
                        rhs[0, c] += v
                        rhs[1, c] += v * f1
                        rhs[2, c] += v * f2
                        rhs[3, c] += v * f3
            count[y, x] = n
            if gram[0, 0] == 0.0:
                continue
            total = gram[0, 0]
            gram[1, 1] += guide_ridge * total
            gram[2, 2] += ridge * total
            gram[3, 3] += ridge * total
            for a in range(4):
                gram[a, a] += SOLVE_JITTER
            if _cholesky_solve_4(gram, rhs):
                for c in range(channels):
                    fitted[c, y, x] = rhs[0, c] + rhs[1, c] * guide[y, x]
    return fitted, count


@numba.njit(**NUMBA_OPTIONS)
def _cholesky_solve_4(gram, rhs) -> bool:
    """Solve ``gram @ x = rhs`` in place of ``rhs`` for a symmetric positive definite
    ``gram: (4, 4)`` whose upper triangle is filled (numba's own solve needs scipy's LAPACK);
    False where it is not positive definite."""
    lower = np.zeros((4, 4), np.float64)
    for i in range(4):
        for j in range(i + 1):
            total = gram[j, i]
            for k in range(j):
                total -= lower[i, k] * lower[j, k]
            if i == j:
                if total <= 0.0:
                    return False
                lower[i, i] = math.sqrt(total)
            else:
                lower[i, j] = total / lower[j, j]
    for c in range(rhs.shape[1]):
        for i in range(4):
            total = rhs[i, c]
            for k in range(i):
                total -= lower[i, k] * rhs[k, c]
            rhs[i, c] = total / lower[i, i]
        for i in range(3, -1, -1):
            total = rhs[i, c]
            for k in range(i + 1, 4):
                total -= lower[k, i] * rhs[k, c]
            rhs[i, c] = total / lower[i, i]
    return True
