"""HDR images in and out (OpenEXR) and 8-bit masks out (PNG).

Radiance stays linear and unbounded: nothing here scales, clips or tone-maps. Pixels that a
renderer or a sensor left as NaN, ±Inf or negative are not silently used; they are marked
invalid by :func:`invalid_pixel_mask` and counted.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image

from ._atomic import atomic_file
from .errors import InputError

RGB_CHANNELS = ("R", "G", "B")


def read_exr(path: str | Path, field: str = "image") -> np.ndarray:
    """Read the R, G, B channels of an OpenEXR file.

    Args:
        path: the EXR file; an alpha channel and other layers are ignored.
        field: the scene field that named the file, for the error message.

    Returns:
        ``(H, W, 3) float32``, linear RGB as stored (half promoted to float).

    Raises:
        InputError: missing or unreadable file, or no R, G, B channels.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, field, "file not found")
    try:
        exr = OpenEXR.File(str(path), separate_channels=True)
        channels = exr.channels()
    except Exception as exc:  # OpenEXR raises bare RuntimeError/Exception for corrupt files
        raise InputError(path, field, f"not a readable OpenEXR file ({exc})") from exc
    missing = [c for c in RGB_CHANNELS if c not in channels]
    if missing:
        raise InputError(
            path,
            field,
            f"EXR has no {', '.join(missing)} channel(s); channels present: {sorted(channels)}",
        )
    planes = [np.asarray(channels[c].pixels, dtype=np.float32) for c in RGB_CHANNELS]
    return np.ascontiguousarray(np.stack(planes, axis=-1))


def write_exr(path: str | Path, rgb: np.ndarray, half: bool = False) -> None:
    """Write ``rgb: (H, W, 3)`` as an RGB OpenEXR (ZIP-compressed), atomically.

    Args:
        path: destination file.
        rgb: linear radiance; float32 unless ``half``.
        half: store 16-bit floats (about 3 significant digits, max 65504).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_exr expects (H, W, 3), got shape {rgb.shape}")
    dtype = np.float16 if half else np.float32
    channels = {c: np.ascontiguousarray(rgb[..., i].astype(dtype)) for i, c in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_file(path) as tmp:
        OpenEXR.File(header, channels).write(str(tmp))


def write_mask_png(path: str | Path, mask: np.ndarray) -> None:
    """Write ``mask: (H, W) bool`` as an 8-bit greyscale PNG (white = True), atomically."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"write_mask_png expects (H, W), got shape {mask.shape}")
    with atomic_file(path) as tmp:
        Image.fromarray(mask.astype(np.uint8) * 255, mode="L").save(tmp, format="PNG")


@dataclass(frozen=True)
class InvalidPixelCounts:
    """How many pixels of an image were excluded, by reason (a pixel counts once, first reason)."""

    nan: int = 0
    inf: int = 0
    negative: int = 0

    @property
    def total(self) -> int:
        return self.nan + self.inf + self.negative


def invalid_pixel_mask(rgb: np.ndarray) -> tuple[np.ndarray, InvalidPixelCounts]:
    """Find pixels that must not be used as radiance.

    Args:
        rgb: ``(H, W, 3)`` linear radiance.

    Returns:
        ``valid: (H, W) bool`` and the counts of NaN, ±Inf and negative pixels (any channel).
    """
    nan = np.isnan(rgb).any(axis=-1)
    inf = np.isinf(rgb).any(axis=-1) & ~nan
    with np.errstate(invalid="ignore"):
        negative = (rgb < 0).any(axis=-1) & ~nan & ~inf
    counts = InvalidPixelCounts(int(nan.sum()), int(inf.sum()), int(negative.sum()))
    return ~(nan | inf | negative), counts
