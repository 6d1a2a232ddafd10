"""Region statistics of HDR images, as the paper's Tables 1-2 report them.

One function computes them, so the report and the tests measure the same thing: max, min,
mean and RMSE (the standard deviation over the region, as the paper uses the word) of the
luminance, the CIE xy of the region's mean colour and, against a reference, relMSE and PSNR.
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
        ``pixels, max, min, mean, rmse, x, y`` and, with a reference, ``relmse`` (mean of
        ``(Y - Y_ref)^2 / (Y_ref^2 + eps)``) and ``psnr`` (dB, peak = the reference's max).
        Empty regions give ``pixels = 0`` and NaN elsewhere.
    """
    rgb = torch.as_tensor(rgb, dtype=torch.float64)
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f"region_statistics expects (N, 3) RGB, got shape {tuple(rgb.shape)}")
    keys = ["max", "min", "mean", "rmse", "x", "y"] + (
        ["relmse", "psnr"] if reference is not None else []
    )
    if rgb.shape[0] == 0:
        return {"pixels": 0, **{k: math.nan for k in keys}}
    y = luminance(rgb, luminance_scale)
    x_, y_ = chromaticity(rgb.mean(dim=0)).tolist()
    stats = {
        "pixels": int(rgb.shape[0]),
        "max": float(y.max()),
        "min": float(y.min()),
        "mean": float(y.mean()),
        "rmse": float(y.std(unbiased=False)),
        "x": x_,
        "y": y_,
    }
    if reference is not None:
        reference = torch.as_tensor(reference, dtype=torch.float64)
        if reference.shape != rgb.shape:
            raise ValueError(f"reference shape {tuple(reference.shape)} != {tuple(rgb.shape)}")
        y_ref = luminance(reference, luminance_scale)
        error = (y - y_ref) ** 2
        stats["relmse"] = float((error / (y_ref**2 + RELMSE_EPSILON)).mean())
        mse = float(error.mean())
        peak = float(y_ref.max())
        stats["psnr"] = 10.0 * math.log10(peak**2 / mse) if mse > 0 else math.inf
    return stats
