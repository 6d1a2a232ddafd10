"""Masked filters on one camera's image, as the per-view stages need them.

Both take a ``mask`` of the pixels that may be read; non-local means also takes an ``object``
image of who they belong to, so a pixel only ever reads pixels of its own object and never
blends a surface with the one behind it. Each is a dispatcher: on the CPU it runs the compiled
loop of :mod:`.filter_kernels`, elsewhere the torch form (``conv2d``, ``avg_pool2d``) beside it,
which computes the same values.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..numerics import SOLVE_JITTER, TINY
from . import filter_kernels


def local_linear_fit(
    values: torch.Tensor, mask: torch.Tensor, window: int, ridge: float = 1e-2
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pixel, the weighted least-squares plane through the masked ``values`` of its
    ``window x window`` neighbourhood, read at the pixel.

    A plane rather than a mean: where the radiance has a gradient across the window (a glossy
    lobe's flank), a mean is biased toward the window's centre of mass, a plane is not.

    Args:
        values: ``(C, H, W) float64``. mask: ``(H, W) float64`` 1 where a value may be read.
        window: odd size in pixels. ridge: added to the slope terms' normal equations (per
            neighbour), so a window whose pixels lie on a line gets its mean.

    Returns:
        ``(C, H, W)`` the fitted values and ``(H, W)`` the number of pixels read.
    """
    if values.device.type != "cpu":
        return local_linear_fit_torch(values, mask, window, ridge)
    fitted, count = filter_kernels.local_linear_fit_kernel(
        _array(values, np.float64), _array(mask, np.float64), int(window), float(ridge)
    )
    return torch.from_numpy(fitted), torch.from_numpy(count)


def local_linear_fit_torch(
    values: torch.Tensor, mask: torch.Tensor, window: int, ridge: float = 1e-2
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`local_linear_fit` as convolutions and a batched solve (any device)."""
    half = window // 2
    dx, dy = _window_offsets(window, values.dtype, values.device)
    kernels = torch.stack([torch.ones_like(dx), dx, dy, dx * dx, dy * dy, dx * dy])[:, None]
    m = F.conv2d(mask[None, None], kernels, padding=half)[0]  # (6, H, W)
    n, sx, sy, sxx, syy, sxy = m
    reg = ridge * n
    gram = torch.stack(
        [
            torch.stack([n, sx, sy], -1),
            torch.stack([sx, sxx + reg, sxy], -1),
            torch.stack([sy, sxy, syy + reg], -1),
        ],
        -2,
    )  # (H, W, 3, 3)
    gram = gram + SOLVE_JITTER * torch.eye(3, dtype=values.dtype, device=values.device)
    rhs = F.conv2d((values * mask)[:, None], kernels[:3], padding=half)  # (C, 3, H, W)
    solution = torch.linalg.solve(gram[None], rhs.permute(0, 2, 3, 1)[..., None])
    return solution[..., 0, 0], n


def epanechnikov_window(window: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """``(window, window)`` weights ``1 - r^2 / (window // 2 + 1)^2``, zero beyond: the kernel
    of least mean squared error for a local linear fit (a box window of the same reach
    weighs its far, most biased pixels as much as the near ones)."""
    dx, dy = _window_offsets(window, dtype, device)
    return (1.0 - (dx * dx + dy * dy) / (window // 2 + 1) ** 2).clamp(min=0)


def _window_offsets(window: int, dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """``(window, window)`` each: the column and row offset of every pixel from the centre."""
    half = window // 2
    d = torch.arange(-half, half + 1, dtype=dtype, device=device)
    dy, dx = torch.meshgrid(d, d, indexing="ij")
    return dx, dy


def effective_pixels(weights: torch.Tensor) -> float:
    """How many equally weighted pixels average the noise down as much as ``weights`` do."""
    return float(weights.sum() ** 2 / (weights * weights).sum())


def local_guided_fit(
    values: torch.Tensor,
    guide: torch.Tensor,
    mask: torch.Tensor,
    window: int,
    ridge: float = 1e-2,
    guide_ridge: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pixel, the Epanechnikov-weighted least-squares fit of the masked ``values`` of its
    ``window x window`` neighbourhood by ``a + b guide + plane``, read at the pixel.

    A guide that predicts the shape of what is fitted (a gloss lobe's) lets the window grow:
    the plane alone cannot follow a lobe's curvature, so it must stay small and keeps more
    noise.

    Args:
        values: ``(C, H, W) float64``. guide: ``(H, W) float64`` in the values' units.
        mask: ``(H, W) float64`` 1 where a value may be read.
        window: odd size in pixels. ridge: added per unit of weight to the slopes' normal
            equations, as :func:`local_linear_fit`'s. guide_ridge: the same for the guide's
            coefficient, in the values' units squared: where the guide barely varies over the
            window its coefficient is noise, and it is drawn to 0 (the plane alone).

    Returns:
        ``(C, H, W)`` the fitted values and ``(H, W)`` the number of pixels read.
    """
    if values.device.type != "cpu":
        return local_guided_fit_torch(values, guide, mask, window, ridge, guide_ridge)
    fitted, count = filter_kernels.local_guided_fit_kernel(
        _array(values, np.float64),
        _array(guide, np.float64),
        _array(mask, np.float64),
        int(window),
        float(ridge),
        float(guide_ridge),
    )
    return torch.from_numpy(fitted), torch.from_numpy(count)


def local_guided_fit_torch(
    values: torch.Tensor,
    guide: torch.Tensor,
    mask: torch.Tensor,
    window: int,
    ridge: float = 1e-2,
    guide_ridge: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`local_guided_fit` as convolutions and a batched solve (any device)."""
    half = window // 2
    kernel = epanechnikov_window(window, values.dtype, values.device)
    dx, dy = _window_offsets(window, values.dtype, values.device)
    ones = torch.ones_like(kernel)
    # Moments of the weighted window: the features are (1, guide, dx, dy) of each neighbour.
    plain = torch.stack([kernel, kernel * dx, kernel * dy, kernel * dx * dx, kernel * dy * dy,
                         kernel * dx * dy, ones])[:, None]  # fmt: skip
    guided = plain[:3]
    m = F.conv2d(mask[None, None], plain, padding=half)[0]  # (7, H, W)
    w, wx, wy, wxx, wyy, wxy, count = m
    g = guide * mask
    mg = F.conv2d(torch.stack([g, g * guide])[:, None], guided, padding=half)  # (2, 3, H, W)
    wg, wgx, wgy = mg[0]
    wgg = mg[1, 0]
    reg = ridge * w
    gram = torch.stack(
        [
            torch.stack([w, wg, wx, wy], -1),
            torch.stack([wg, wgg + guide_ridge * w, wgx, wgy], -1),
            torch.stack([wx, wgx, wxx + reg, wxy], -1),
            torch.stack([wy, wgy, wxy, wyy + reg], -1),
        ],
        -2,
    )  # (H, W, 4, 4)
    gram = gram + SOLVE_JITTER * torch.eye(4, dtype=values.dtype, device=values.device)
    masked = values * mask
    sums = F.conv2d(
        torch.cat([masked, masked * guide])[:, None], guided, padding=half
    )  # (2C, 3, H, W): (y, y dx, y dy) then (y g, ., .)
    channels = values.shape[0]
    rhs = torch.stack(
        [sums[:channels, 0], sums[channels:, 0], sums[:channels, 1], sums[:channels, 2]], -1
    )  # (C, H, W, 4)
    solution = torch.linalg.solve(gram[None], rhs[..., None])[..., 0]
    return solution[..., 0] + solution[..., 1] * guide, count


def nonlocal_means(
    log_values: torch.Tensor,
    variance: torch.Tensor,
    mask: torch.Tensor,
    objects: torch.Tensor,
    patch: int = 3,
    search: int = 7,
    similarity: float = 0.35,
    guide: torch.Tensor | None = None,
    reproject: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Non-local means on log values: each pixel averages the pixels of its search window
    whose ``patch x patch`` surroundings look alike, so a texel is averaged with texels of
    its own kind and never across an edge. With a ``guide`` (a first pass's result, say) the
    patches compared are the guide's, and ``variance`` is the guide's noise.

    The patch distance is the mean squared log difference over the pixels both patches hold,
    compared with what noise alone gives (the two pixels' variances summed): a candidate's
    weight is ``exp(-max(d - expected, 0) / (similarity^2 expected))``. In the log domain a
    firefly is one large value among many, not an energy that spreads.

    Args:
        log_values: ``(C, H, W) float64`` log radiance (any normalisation).
        variance: ``(H, W) float64`` each pixel's noise variance in the log domain (of the
            guide's pixel where there is one).
        mask: ``(H, W) bool`` pixels that are read and written. objects: ``(H, W) int64``.
        guide: ``(C, H, W) float64`` whose patches weigh the pairs; ``log_values`` if None.
        reproject: average each pixel by the weights of every patch that holds it, not
            only its own: a pair of pixels weighs the sum of the weights of the pairs of
            patches that align them (the weights' box sum over the patch). A flat texel
            joins more of its like, and a pixel whose own patch is like no other, beside an
            edge, is still averaged where a neighbouring patch finds its like.

    Returns:
        ``(C, H, W)`` the weighted mean of the log values and ``(H, W)`` the sum of the
        pairs' own weights (0 outside the mask), reprojected or not.
    """
    if guide is not None and guide.shape != log_values.shape:
        raise ValueError(f"guide shape {tuple(guide.shape)} != {tuple(log_values.shape)}")
    if log_values.device.type != "cpu":
        return nonlocal_means_torch(
            log_values, variance, mask, objects, patch, search, similarity, guide, reproject
        )
    values = _array(log_values, np.float64)
    image = filter_kernels.MaskedImage(
        values=values,
        guide=values if guide is None else _array(guide, np.float64),
        variance=_array(variance, np.float64),
        mask=_array(mask, np.bool_),
        objects=_array(objects, np.int64),
    )
    window = filter_kernels.NonLocalWindow(int(patch), int(search), float(similarity))
    total, weights, norm = filter_kernels.nonlocal_means_kernel(image, window, bool(reproject))
    total, weights, norm = (torch.from_numpy(a) for a in (total, weights, norm))
    return total / norm.clamp(min=TINY), weights


def nonlocal_means_torch(
    log_values: torch.Tensor,
    variance: torch.Tensor,
    mask: torch.Tensor,
    objects: torch.Tensor,
    patch: int = 3,
    search: int = 7,
    similarity: float = 0.35,
    guide: torch.Tensor | None = None,
    reproject: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`nonlocal_means` as one shifted image and box filter per search offset (any
    device)."""
    channels, height, width = log_values.shape
    pad, half = search // 2, patch // 2
    inside = mask.to(log_values.dtype)
    guide = log_values if guide is None else guide

    def padded(t: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
        return F.pad(t[None], (pad, pad, pad, pad), value=fill)[0]

    values_p = padded(log_values * inside)
    guide_p = padded(guide * inside)
    inside_p = padded(inside[None])[0]
    objects_p = padded(objects[None].to(log_values.dtype), -1.0)[0]
    variance_p = padded(variance[None])[0]
    own_object = objects.to(log_values.dtype)
    total = torch.zeros(channels, height, width, dtype=log_values.dtype, device=mask.device)
    weights = torch.zeros(height, width, dtype=log_values.dtype, device=mask.device)
    norm = torch.zeros_like(weights) if reproject else weights
    for dy in range(-pad, pad + 1):
        rows = slice(pad + dy, pad + dy + height)
        for dx in range(-pad, pad + 1):
            cols = slice(pad + dx, pad + dx + width)
            other = values_p[:, rows, cols]
            both = inside * inside_p[rows, cols] * (objects_p[rows, cols] == own_object)
            squared = ((guide - guide_p[:, rows, cols]) ** 2).mean(0) * both
            pooled = F.avg_pool2d(
                torch.stack([squared, both])[None], patch, stride=1, padding=half
            )[0]
            distance = pooled[0] / pooled[1].clamp(min=TINY)
            expected = (variance + variance_p[rows, cols]).clamp(min=filter_kernels.VARIANCE_FLOOR)
            w = torch.exp(-(distance - expected).clamp(min=0) / (similarity**2 * expected))
            w = w * both
            weights += w
            if reproject:  # the box sum over the patch, with zeros past the image
                w = F.avg_pool2d(w[None, None], patch, 1, half, divisor_override=1)[0, 0] * both
                norm += w
            total += w * other
    return total / norm.clamp(min=TINY), weights


def _array(t: torch.Tensor, dtype) -> np.ndarray:
    return np.ascontiguousarray(t.detach().numpy(), dtype=dtype)
