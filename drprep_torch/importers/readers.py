"""What every scene reader shares: typed access to a mapping that names file and field in its
errors, the camera images (read once all cameras passed their checks), and the Scene
assembled from its parts (invalid pixels masked, inputs listed)."""

from __future__ import annotations

import math
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import InputError, resolved, shown
from ..imageio import invalid_pixel_mask, read_image
from ..memory import PIPELINE_BYTES_PER_PIXEL, total_memory
from ..scene import Light, Scene, SceneObject
from ..spill import engage_for, spill_array

#: Longest camera name: it becomes part of output file names.
MAX_NAME_LENGTH = 128


def check_file_name(name: str, file: Path | None, where: str) -> str:
    """A camera name that becomes part of output file names: no path separators or control
    characters, at most :data:`MAX_NAME_LENGTH` characters."""
    if len(name) > MAX_NAME_LENGTH or any(c in "/\\" or not c.isprintable() for c in name):
        raise InputError(
            file,
            where,
            f"{shown(name)} cannot name output files: use at most {MAX_NAME_LENGTH} "
            "printable characters and no / or \\",
        )
    return name


class FieldReader:
    """Typed access to one YAML mapping, raising InputError with file and dotted field."""

    def __init__(self, file: Path, base: Path) -> None:
        self.file = file
        self.base = base

    def error(self, field_name: str, message: str) -> InputError:
        return InputError(self.file, field_name, message)

    def mapping(self, value: object, where: str, allowed: set[str], required=()) -> dict:
        if not isinstance(value, dict):
            raise self.error(where, f"must be a mapping, got {kind_of(value)}")
        unknown = sorted(
            shown(k) if not isinstance(k, str) else k for k in value if k not in allowed
        )
        if unknown:
            key = unknown[0] if len(unknown[0]) <= MAX_NAME_LENGTH else shown(unknown[0])
            raise self.error(
                f"{where}.{key}" if where else key,
                f"unknown key; valid keys are: {', '.join(sorted(allowed))}",
            )
        for key in required:
            if key not in value:
                raise self.error(f"{where}.{key}" if where else key, "required key is missing")
        return value

    def number(self, value: object, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(where, f"must be a number, got {shown(value)}")
        try:
            out = float(value)
        except OverflowError:  # an integer beyond float range
            out = math.inf
        if not math.isfinite(out):
            raise self.error(where, f"must be finite, got {shown(value)}")
        return out

    def vector(self, value: object, where: str) -> np.ndarray:
        if not isinstance(value, list | tuple) or len(value) != 3:
            raise self.error(where, f"must be a list of 3 numbers, got {shown(value)}")
        return np.array([self.number(v, f"{where}[{i}]") for i, v in enumerate(value)])

    def emission(self, value: object, where: str) -> np.ndarray:
        """An RGB radiance or intensity: no channel negative, at least one positive."""
        out = self.vector(value, where)
        if (out < 0).any() or not (out > 0).any():
            raise self.error(
                where,
                f"must be >= 0 in every channel and > 0 in at least one (a light that emits "
                f"nothing lights nothing), got {out.tolist()}",
            )
        return out

    def boolean(self, value: object, where: str) -> bool:
        if not isinstance(value, bool):
            raise self.error(where, f"must be true or false, got {shown(value)}")
        return value

    def name(self, value: object, where: str) -> str:
        if not isinstance(value, str) or not value:
            raise self.error(where, f"must be a non-empty string, got {shown(value)}")
        return value

    def file_name(self, value: object, where: str) -> str:
        """A name that becomes part of output file names (:func:`check_file_name`)."""
        return check_file_name(self.name(value, where), self.file, where)

    def path(self, value: object, where: str) -> Path:
        if not isinstance(value, str) or not value:
            raise self.error(where, f"must be a file path, got {shown(value)}")
        return resolved(self.base / value, self.file, where)


def kind_of(value: object) -> str:
    """How messages name the type of a value that has the wrong one."""
    return "nothing (null)" if value is None else type(value).__name__


def json_object(pairs: list[tuple[str, object]]) -> dict:
    """``object_pairs_hook`` for :func:`json.loads` that refuses duplicate keys."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {shown(key)}")
        out[key] = value
    return out


def _check_memory(cameras: Sequence[Camera], where_of, path: Path | None) -> None:
    """Refuse, from the images' headers, a capture this machine could not preprocess: one
    larger than its memory, or where the arrays spill to files, one whose largest camera
    does not fit its memory (a camera's image and buffers are made whole) or whose arrays do
    not fit the disk they spill to."""
    pixels = sum(c.width * c.height for c in cameras)
    largest = max(range(len(cameras)), key=lambda c: cameras[c].width * cameras[c].height)
    cam = cameras[largest]
    memory = total_memory()
    store = engage_for(pixels)
    if store is None:
        need, room = pixels, memory
        why = "preprocessing them needs about {need} GiB, more than this machine's {room} GiB"
        why += " of memory"
    elif cam.width * cam.height * PIPELINE_BYTES_PER_PIXEL > memory:
        need, room = cam.width * cam.height, memory
        why = "one camera needs about {need} GiB at once, more than this machine's {room} GiB"
        why += " of memory"
    else:
        need, room = pixels, shutil.disk_usage(store.folder).free
        why = "preprocessing them spills about {need} GiB to the output's disk, which has"
        why += " {room} GiB free"
    if need * PIPELINE_BYTES_PER_PIXEL > room:
        file, field_name = where_of[largest]
        gib = {
            "need": f"{need * PIPELINE_BYTES_PER_PIXEL / 2**30:.0f}",
            "room": f"{room / 2**30:.0f}",
        }
        raise InputError(
            file or path,
            field_name,
            f"the {len(cameras)} images hold {pixels / 1e6:.0f} M pixels (the largest, "
            f"{cam.image.name if cam.image else cam.name}, is {cam.width}x{cam.height}): "
            f"{why.format(**gib)}; give smaller images or fewer cameras",
        )


def assemble_scene(
    objects: list[SceneObject],
    lights: list[Light],
    cameras: list[Camera],
    where_of: Sequence[tuple[Path | None, str]],
    luminance_scale: float,
    path: Path | None,
    files: Sequence[Path] = (),
    encodings: Sequence[str] | None = None,
) -> Scene:
    """Read every camera's image and build the :class:`Scene`.

    Args:
        where_of: per camera, the file and field that named its image (for error messages).
        files: input files besides the meshes, images and references (the scene file first).
        encodings: per camera, how its image file encodes radiance (``"linear"`` default).
    """
    for cam, (file, field_name) in zip(cameras, where_of, strict=True):
        if cam.image is None:
            raise InputError(file or path, field_name, f"camera {cam.name!r} names no image")
    _check_memory(cameras, where_of, path)
    images, valid, counts = [], [], []
    encodings = encodings or ["linear"] * len(cameras)
    for cam, (file, field_name), encoding in zip(cameras, where_of, encodings, strict=True):
        image = read_image(cam.image, field_name, encoding)  # type: ignore[arg-type]  # checked above
        if image.shape[:2] != (cam.height, cam.width):  # the file changed since its header
            raise InputError(file, field_name, f"{cam.image} changed while it was read")
        ok, count = invalid_pixel_mask(image)
        if count.total:
            image = np.where(ok[..., None], image, np.float32(0))
        images.append(spill_array(image))
        valid.append(spill_array(ok))
        counts.append(count)
    named: list[Path | None] = [*files, *(o.source for o in objects)]
    named += [getattr(x, "source", None) for x in lights]
    named += [c.image for c in cameras] + [c.reference for c in cameras]
    listed = list(dict.fromkeys(Path(f) for f in named if f is not None))
    return Scene(objects, lights, cameras, images, valid, counts, luminance_scale, path, listed)
