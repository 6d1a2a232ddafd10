"""HDR images in and out (OpenEXR) and 8-bit masks out (PNG).

Radiance stays linear and unbounded: nothing here scales, clips or tone-maps. Pixels that a
renderer or a sensor left as NaN, ±Inf or negative are not silently used; they are marked
invalid by :func:`invalid_pixel_mask` and counted.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import kornia
import numpy as np
import OpenEXR
import torch
from PIL import Image

from ._atomic import atomic_file
from .errors import InputError, shown

RGB_CHANNELS = ("R", "G", "B")

# OpenEXR decodes and encodes an image's blocks on its own thread pool, which is off (0
# threads) unless someone sets it; a caller's own setting is left alone.
if OpenEXR.global_thread_count() == 0:
    OpenEXR.set_global_thread_count(os.cpu_count() or 1)


@contextlib.contextmanager
def _library_output() -> Iterator[list[str]]:
    """Collect what the OpenEXR library writes to the process's stdout and stderr during the
    block (it reports corrupt files there as well as by raising), instead of letting it reach
    the user beside drprep's own one-line error. Yields a list that holds those lines after."""
    lines: list[str] = []
    try:
        fds = [stream.fileno() for stream in (sys.stdout, sys.stderr)]
    except (AttributeError, OSError, ValueError):  # no real streams (an embedding host)
        yield lines
        return
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(fd) for fd in fds]
    with tempfile.TemporaryFile() as sink:
        for fd in fds:
            os.dup2(sink.fileno(), fd)
        try:
            yield lines
        finally:
            for fd, copy in zip(fds, saved, strict=True):
                os.dup2(copy, fd)
                os.close(copy)
            sink.seek(0)
            lines.extend(sink.read(4096).decode(errors="replace").splitlines())


def _exr_error(path: Path, field: str, exc: Exception, said: list[str]) -> InputError:
    detail = str(exc) or (said[-1] if said else type(exc).__name__)
    return InputError(path, field, f"not a readable OpenEXR file ({shown(detail)[1:-1]})")


def _open_exr(path: Path, field: str, header_only: bool):
    """The opened EXR and its channel names, or InputError naming what is wrong."""
    if not path.is_file():
        what = "is a folder, not an EXR file" if path.is_dir() else "file not found"
        raise InputError(path, field, what)
    with _library_output() as said:
        try:
            exr = OpenEXR.File(str(path), separate_channels=True, header_only=header_only)
            header = exr.header()
            names = [c.name for c in header["channels"]]
        except Exception as exc:  # OpenEXR raises bare RuntimeError/Exception for corrupt files
            error = exc
        else:
            error = None
    if error is not None:
        raise _exr_error(path, field, error, said) from error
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
    return exr, (width, height)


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
    exr, (width, height) = _open_exr(path, field, header_only=False)
    with _library_output() as said:
        try:
            channels = exr.channels()
            planes = [np.asarray(channels[c].pixels, dtype=np.float32) for c in RGB_CHANNELS]
        except Exception as exc:  # a header that reads but pixel data that does not
            error = exc
        else:
            error = None
    if error is not None:
        raise _exr_error(path, field, error, said) from error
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
        OpenEXR.File(header, channels).write(str(tmp))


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
