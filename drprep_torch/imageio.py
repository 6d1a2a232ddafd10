"""HDR images in and out (OpenEXR) and 8-bit masks out (PNG).

Radiance stays linear and unbounded: nothing here scales, clips or tone-maps. Pixels that a
renderer or a sensor left as NaN, ±Inf or negative are not silently used; they are marked
invalid by :func:`invalid_pixel_mask` and counted.

Nothing here redirects the process's file descriptors or streams, which belong to the host
program and its other threads. A file whose offset table shows chunks missing (a writer that
stopped early, a copy cut in half) is refused before anything is decoded; damage inside the
pixel data is found by OpenEXR's decoder, which then also writes its own complaint to the
process's stdout and stderr, beside the :class:`InputError` raised here.
"""

from __future__ import annotations

import errno
import os
from dataclasses import dataclass
from pathlib import Path

import kornia
import numpy as np
import OpenEXR
import torch
from PIL import Image

from ._atomic import atomic_file
from .errors import InputError, shown
from .memory import total_memory

RGB_CHANNELS = ("R", "G", "B")

# OpenEXR decodes and encodes an image's blocks on its own thread pool, which is off (0
# threads) unless someone sets it; a caller's own setting is left alone.
if OpenEXR.global_thread_count() == 0:
    OpenEXR.set_global_thread_count(os.cpu_count() or 1)

# Missing chunks are found from the offset table before any pixel is decoded (decoding them
# makes OpenEXR print its own complaints). Only the older reader class can tell; without it,
# the decoder's error is reported instead.
_input_file = getattr(OpenEXR, "InputFile", None)


def _exr_error(path: Path, field: str, exc: Exception) -> InputError:
    detail = str(exc) or type(exc).__name__
    return InputError(path, field, f"not a readable OpenEXR file ({shown(detail)[1:-1]})")


def _open_exr(path: Path, field: str, header_only: bool):
    """The opened EXR and its channel names, or InputError naming what is wrong."""
    if not path.is_file():
        what = "is a folder, not an EXR file" if path.is_dir() else "file not found"
        raise InputError(path, field, what)
    try:
        exr = OpenEXR.File(str(path), separate_channels=True, header_only=header_only)
        header = exr.header()
        names = [c.name for c in header["channels"]]
    except Exception as exc:  # OpenEXR raises bare RuntimeError/Exception for corrupt files
        raise _exr_error(path, field, exc) from exc
    missing = [c for c in RGB_CHANNELS if c not in names]
    if missing:
        raise InputError(
            path,
            field,
            f"EXR has no {', '.join(missing)} channel(s); channels present: {shown(sorted(names))}",
        )
    subsampled = [
        c.name
        for c in header["channels"]
        if c.name in RGB_CHANNELS and (c.xSampling, c.ySampling) != (1, 1)
    ]
    if subsampled:
        raise InputError(
            path,
            field,
            f"channel(s) {', '.join(subsampled)} are subsampled: need full-size R, G, B",
        )
    low, high = header["dataWindow"]
    width, height = int(high[0] - low[0] + 1), int(high[1] - low[1] + 1)
    if width < 1 or height < 1:
        raise InputError(path, field, f"EXR has an empty data window ({width}x{height})")
    return header, (width, height)


def _check_complete(path: Path, field: str) -> None:
    """Refuse a file whose offset table shows chunks missing, before anything is decoded."""
    if _input_file is None:
        return
    try:
        exr = _input_file(str(path))
        try:
            complete = exr.isComplete()
        finally:
            exr.close()
    except Exception as exc:  # as in _open_exr
        raise _exr_error(path, field, exc) from exc
    if not complete:
        raise InputError(
            path, field, "not a readable OpenEXR file: chunks of its pixels are missing (cut short)"
        )


def read_exr(path: str | Path, field: str = "image") -> np.ndarray:
    """Read the R, G, B channels of an OpenEXR file.

    Args:
        path: the EXR file; an alpha channel and other layers are ignored.
        field: the scene field that named the file, for the error message.

    Returns:
        ``(H, W, 3) float32``, linear RGB as stored (half promoted to float).

    Raises:
        InputError: missing or unreadable file, or no full-size R, G, B channels.
    """
    path = Path(path)
    header, (width, height) = _open_exr(path, field, header_only=True)
    # OpenEXR decodes every channel (as up to 4 bytes a sample); then the three float32
    # planes and their stack.
    need = (len(header["channels"]) + 2 * len(RGB_CHANNELS)) * 4 * width * height
    if need > total_memory():
        raise InputError(
            path,
            field,
            f"is {width}x{height} pixels: decoding it needs about {need / 2**30:.0f} GiB, more "
            f"than this machine's {total_memory() / 2**30:.0f} GiB of memory",
        )
    _check_complete(path, field)
    try:
        channels = OpenEXR.File(str(path), separate_channels=True).channels()
        planes = [np.asarray(channels[c].pixels, dtype=np.float32) for c in RGB_CHANNELS]
    except Exception as exc:  # a header that reads but pixel data that does not
        raise InputError(
            path,
            field,
            f"not a readable OpenEXR file: its pixel data cannot be decoded, the file is "
            f"damaged ({shown(str(exc) or type(exc).__name__)[1:-1]})",
        ) from exc
    if any(plane.shape != (height, width) for plane in planes):
        raise InputError(
            path,
            field,
            f"R, G, B planes of shapes {[p.shape for p in planes]} do not fill the "
            f"{width}x{height} data window",
        )
    return np.ascontiguousarray(np.stack(planes, axis=-1))


def exr_size(path: str | Path, field: str = "image") -> tuple[int, int]:
    """``(width, height)`` of an RGB OpenEXR file, from its header alone (no pixels read).

    Raises:
        InputError: as :func:`read_exr`, for what the header shows.
    """
    return _open_exr(Path(path), field, header_only=True)[1]


#: Display-encoded (LDR) image formats, read only when their encoding is declared.
LDR_SUFFIXES = (".png", ".jpg", ".jpeg")
#: How an image file may encode radiance: ``linear`` (HDR EXR, the method's input) or
#: ``srgb`` (8- or 16-bit PNG/JPEG, decoded with the sRGB transfer curve to linear values in
#: relative units).
ENCODINGS = ("linear", "srgb")


def _check_encoding(path: Path, field: str, encoding: str) -> bool:
    """Whether ``path`` is an LDR frame to decode; refuses one whose encoding is not declared."""
    if encoding not in ENCODINGS:
        raise InputError(path, field, f"encoding must be one of {', '.join(ENCODINGS)}")
    ldr = path.suffix.lower() in LDR_SUFFIXES
    if ldr and encoding != "srgb":
        raise InputError(
            path,
            field,
            f"{path.suffix} frames hold display values, not the linear radiance the method "
            "needs: give OpenEXR images, or declare encoding: srgb to decode them to linear "
            "(relative units)",
        )
    if not ldr and encoding == "srgb":
        raise InputError(path, field, "encoding srgb applies to PNG and JPEG frames, not EXR")
    return ldr


def _open_ldr(path: Path, field: str) -> Image.Image:
    if not path.is_file():
        raise InputError(path, field, "is a folder" if path.is_dir() else "file not found")
    try:
        return Image.open(path)
    except Image.DecompressionBombError as exc:  # the header claims more pixels than it may
        raise InputError(path, field, f"too large to decode: {shown(str(exc))[1:-1]}") from exc
    except (OSError, ValueError) as exc:
        raise InputError(path, field, f"not a readable image: {shown(str(exc))}") from exc


def image_size(path: str | Path, field: str = "image", encoding: str = "linear"):
    """``(width, height)`` of a camera image from its header: :func:`exr_size`, or a PNG/JPEG
    whose ``encoding`` is declared ``srgb``."""
    path = Path(path)
    if _check_encoding(path, field, encoding):
        return _open_ldr(path, field).size
    return exr_size(path, field)


def read_image(path: str | Path, field: str = "image", encoding: str = "linear") -> np.ndarray:
    """``(H, W, 3) float32`` linear RGB of a camera image: an EXR as stored, or a declared
    sRGB PNG/JPEG decoded to linear (8- and 16-bit; an alpha channel is ignored)."""
    path = Path(path)
    if not _check_encoding(path, field, encoding):
        return read_exr(path, field)
    image = _open_ldr(path, field)
    try:
        pixels = np.asarray(image)
    except (OSError, ValueError) as exc:
        raise InputError(path, field, f"not a readable image: {shown(str(exc))}") from exc
    peak = 65535.0 if pixels.dtype == np.uint16 or image.mode.startswith("I;16") else 255.0
    if pixels.ndim == 2:
        pixels = np.repeat(pixels[..., None], 3, axis=2)
    encoded = torch.from_numpy(pixels[..., :3].astype(np.float32) / np.float32(peak))
    linear = kornia.color.rgb_to_linear_rgb(encoded.permute(2, 0, 1))
    return np.ascontiguousarray(linear.permute(1, 2, 0).numpy())


#: Lossless OpenEXR compressions :func:`write_exr` offers: ZIP is the smallest; RLE writes
#: noisy float images twice as fast for a few percent more bytes.
EXR_COMPRESSION = {"zip": OpenEXR.ZIP_COMPRESSION, "rle": OpenEXR.RLE_COMPRESSION}


def write_exr(
    path: str | Path, rgb: np.ndarray, half: bool = False, compression: str = "zip"
) -> None:
    """Write ``rgb: (H, W, 3)`` as an RGB OpenEXR, atomically.

    Args:
        path: destination file.
        rgb: linear radiance; float32 unless ``half``.
        half: store 16-bit floats (about 3 significant digits, max 65504).
        compression: a key of :data:`EXR_COMPRESSION`.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_exr expects (H, W, 3), got shape {rgb.shape}")
    dtype = np.float16 if half else np.float32
    channels = {c: np.ascontiguousarray(rgb[..., i].astype(dtype)) for i, c in enumerate("RGB")}
    header = {"compression": EXR_COMPRESSION[compression], "type": OpenEXR.scanlineimage}
    with atomic_file(path) as tmp:
        try:
            OpenEXR.File(header, channels).write(str(tmp))
        except RuntimeError as exc:
            fault = _system_error(exc)
            if fault is None:
                raise
            raise fault from exc


def _system_error(exc: RuntimeError) -> OSError | None:
    """The ``OSError`` behind an OpenEXR write that failed in the system (a full disk, a
    file-size limit), or None. Its bindings raise a ``RuntimeError`` whose text ends with the
    system's message, so a full disk would otherwise look like a bug, not a fault of the
    machine; the longest message that matches wins."""
    text = str(exc)
    found = [(len(m), code, m) for code in errno.errorcode if (m := os.strerror(code)) in text]
    if not found:
        return None
    _, code, message = max(found)
    return OSError(code, message)


def write_mask_png(path: str | Path, mask: np.ndarray) -> None:
    """Write ``mask: (H, W) bool`` as an 8-bit greyscale PNG (white = True), atomically."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"write_mask_png expects (H, W), got shape {mask.shape}")
    with atomic_file(path) as tmp:
        # Level 1: a two-valued mask compresses nearly as well, five times faster.
        image = Image.fromarray(mask.astype(np.uint8) * 255, mode="L")
        image.save(tmp, format="PNG", compress_level=1)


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
    lowest, highest = rgb.min(initial=0.0), rgb.max(initial=0.0)  # NaN propagates to both
    if lowest >= 0 and highest < np.inf:
        return np.ones(rgb.shape[:-1], bool), InvalidPixelCounts()
    nan = np.isnan(rgb).any(axis=-1)
    inf = np.isinf(rgb).any(axis=-1) & ~nan
    with np.errstate(invalid="ignore"):
        negative = (rgb < 0).any(axis=-1) & ~nan & ~inf
    counts = InvalidPixelCounts(int(nan.sum()), int(inf.sum()), int(negative.sum()))
    return ~(nan | inf | negative), counts
