"""Region statistics of HDR images, as the paper's Tables 1-2 report them.

One function computes them, so the report and the tests measure the same thing: max, min,
mean and standard deviation of the luminance over the region (what the paper's tables call
"RMSE"), the CIE xy of the region's mean colour and, against a reference, the root mean
square error, relMSE and PSNR.
"""

from __future__ import annotations

import math

import torch

from .colour import chromaticity, luminance

#: relMSE denominators are ``reference^2 + RELMSE_EPSILON`` (luminance units squared).
RELMSE_EPSILON = 1e-4


def region_statistics(
    rgb: torch.Tensor, reference: torch.Tensor | None = None, luminance_scale: float = 1.0
) -> dict[str, float]:
    """Statistics of the pixels of one region.

    Args:
        rgb: ``(N, 3)`` linear RGB of the region's pixels.
        reference: ``(N, 3)`` the same pixels of a clean image, for relMSE and PSNR.
        luminance_scale: factor from ``Y`` to the reported luminance unit.

    Returns:
        ``pixels, max, min, mean, std, x, y`` (``std``: the standard deviation of the
        luminance over the region, the paper's "RMSE") and, with a reference, ``rmse`` (the
        root mean square of ``Y - Y_ref``), ``relmse`` (mean of
        ``(Y - Y_ref)^2 / (Y_ref^2 + eps)``) and ``psnr`` (dB, peak = the reference's max).
        Luminance is ``Y`` times ``luminance_scale``. Empty regions give ``pixels = 0`` and
        NaN elsewhere.
    """
    rgb = torch.as_tensor(rgb)
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f"region_statistics expects (N, 3) RGB, got shape {tuple(rgb.shape)}")
    labels = torch.zeros(rgb.shape[0], dtype=torch.int64, device=rgb.device)
    return grouped_region_statistics(rgb, labels, 1, reference, luminance_scale)[0]


def grouped_region_statistics(
    rgb: torch.Tensor,
    labels: torch.Tensor,
    regions: int,
    reference: torch.Tensor | None = None,
    luminance_scale: float = 1.0,
    union: bool = False,
) -> list[dict[str, float]]:
    """:func:`region_statistics` of several regions at once, in one pass over the pixels.

    Args:
        rgb: ``(N, 3)`` linear RGB; reference: ``(N, 3)`` or None.
        labels: ``(N,) int64`` the region of each pixel, in ``[0, regions)``.
        union: also the statistics of all the pixels, combined from the regions' sums
            (the spread by the law of total variance) rather than by a second pass.

    Returns:
        One statistics dict per region, in label order, and with ``union`` the whole last.
    """
    rgb = torch.as_tensor(rgb, dtype=torch.float64)
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f"region_statistics expects (N, 3) RGB, got shape {tuple(rgb.shape)}")
    labels = labels.long()
    keys = ["max", "min", "mean", "std", "x", "y"] + (
        ["rmse", "relmse", "psnr"] if reference is not None else []
    )
    count = torch.bincount(labels, minlength=regions).double()

    def per_region(values: torch.Tensor) -> torch.Tensor:
        return torch.zeros(regions, dtype=torch.float64, device=rgb.device).index_add_(
            0, labels, values
        )

    def extreme(values: torch.Tensor, reduce: str) -> torch.Tensor:
        start = torch.full((regions,), math.nan, dtype=torch.float64, device=rgb.device)
        return start.scatter_reduce(0, labels, values, reduce, include_self=False)

    y = luminance(rgb, luminance_scale)
    total_y = per_region(y)
    mean = total_y / count.clamp(min=1)
    sums = {
        "pixels": count,
        "y": total_y,
        "deviation": per_region((y - mean[labels]) ** 2),
        "rgb": torch.stack([per_region(rgb[:, k]) for k in range(3)], dim=1),
        "max": extreme(y, "amax"),
        "min": extreme(y, "amin"),
    }
    if reference is not None:
        reference = torch.as_tensor(reference, dtype=torch.float64)
        if reference.shape != rgb.shape:
            raise ValueError(f"reference shape {tuple(reference.shape)} != {tuple(rgb.shape)}")
        y_ref = luminance(reference, luminance_scale)
        error = (y - y_ref) ** 2
        sums["relative"] = per_region(error / (y_ref**2 + RELMSE_EPSILON))
        sums["error"] = per_region(error)
        sums["peak"] = extreme(y_ref, "amax")
    if union:
        sums = {name: torch.cat([value, _union(name, value, sums)]) for name, value in sums.items()}
    return _statistics(sums, keys)


def _union(name: str, value: torch.Tensor, sums: dict) -> torch.Tensor:
    """``(1, ...)`` the sum ``name`` over every region (extremes: over the non-empty ones)."""
    if name in ("max", "min", "peak"):
        empty = sums["pixels"] == 0
        if bool(empty.all()):
            return value[:1] * math.nan
        reduce = torch.amin if name == "min" else torch.amax
        return reduce(value[~empty], dim=0, keepdim=True)
    if name != "deviation":
        return value.sum(dim=0, keepdim=True)
    count = sums["pixels"]
    mean = sums["y"] / count.clamp(min=1)
    overall = sums["y"].sum() / count.sum().clamp(min=1)
    return (value + count * (mean - overall) ** 2).sum(dim=0, keepdim=True)


def _statistics(sums: dict[str, torch.Tensor], keys: list[str]) -> list[dict[str, float]]:
    """Each region's statistics dict from its sums."""
    count = sums["pixels"]
    safe = count.clamp(min=1)
    xy = chromaticity(sums["rgb"] / safe[:, None])
    columns = {
        "max": sums["max"],
        "min": sums["min"],
        "mean": sums["y"] / safe,
        "std": (sums["deviation"] / safe).clamp(min=0).sqrt(),
        "x": xy[:, 0],
        "y": xy[:, 1],
    }
    if "error" in sums:
        columns["relmse"] = sums["relative"] / safe
        mse = sums["error"] / safe
        columns["rmse"] = mse.sqrt()
        with torch.no_grad():
            psnr = 10.0 * torch.log10(sums["peak"] ** 2 / mse)
        columns["psnr"] = torch.where(mse > 0, psnr, math.inf)
    table = {k: v.tolist() for k, v in columns.items()}
    out = []
    for r, n in enumerate(count.long().tolist()):
        if n == 0:
            out.append({"pixels": 0, **{k: math.nan for k in keys}})
        else:
            out.append({"pixels": n, **{k: table[k][r] for k in keys}})
    return out
