"""The DRPoints file: one safetensors file, checked whole when it is loaded.

Safetensors holds tensors and a text header, nothing that could run code, and can be
memory-mapped. A file holds the format name and version, the scene's content hash, the names
and ``info`` (JSON in the header), every tensor (the per-camera pixel buffers only when asked
for) and a SHA-256 checksum over all of them. Loading refuses, as :class:`InputError`
naming the file and the field, anything a later stage would trip over: a missing or extra
tensor, a dtype or shape that disagrees with the others, offsets that do not partition the
observations, an index
past its table (camera, object, point, pixel), or a checksum that does not match (a flipped
byte).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import safetensors
import torch

from ._atomic import atomic_file
from .cameras import check_intrinsics, check_rigid
from .errors import InputError, shown
from .memory import total_memory

#: Bumped whenever the saved layout changes; other versions are refused, not misread.
FORMAT_VERSION = 4
FORMAT_NAME = "drprep_torch.DRPoints"

#: Per-point tensors: name -> (dtype, trailing shape, with "L" for the number of lights).
POINT_TENSORS = {
    "position": (torch.float32, (3,)),
    "normal": (torch.float32, (3,)),
    "object_id": (torch.int32, ()),
    "primitive_id": (torch.int32, ()),
    "light_visibility": (torch.float32, ("L",)),
    "irradiance": (torch.float32, ("L", 3)),
    "score": (torch.float32, ()),
    "selected": (torch.bool, ()),
}
#: Per-observation tensors, likewise.
OBSERVATION_TENSORS = {
    "obs_camera": (torch.int32, ()),
    "obs_pixel": (torch.float32, (2,)),
    "obs_radiance": (torch.float32, (3,)),
    "obs_noisy": (torch.bool, ()),
    "obs_highlight": (torch.uint8, ()),
    "obs_mixed": (torch.bool, ()),
    "obs_denoised": (torch.float32, (3,)),
}
#: Per-camera tensors, likewise.
CAMERA_TENSORS = {
    "camera_to_world": (torch.float32, (4, 4)),
    "intrinsics": (torch.float32, (4,)),
    "image_sizes": (torch.int64, (2,)),
}
#: Per-pixel buffers of each camera view: name -> (dtype, trailing shape after (H, W)).
VIEW_TENSORS = {
    "object_id": (torch.int32, ()),
    "primitive_id": (torch.int32, ()),
    "normal": (torch.float32, (3,)),
    "point": (torch.int32, ()),
    "radiance": (torch.float32, (3,)),
    "valid": (torch.bool, ()),
}
_NAMES = ("object_names", "camera_names", "light_names")
_HASHES = ("scene_hash", "geometry_hash")
#: Bytes a camera pixel takes where a training loop renders it (an RGB float32 render and its
#: target): what a file's image sizes are checked against, with the machine's memory.
IMAGE_BYTES_PER_PIXEL = 24


def checksum(tensors: dict[str, torch.Tensor], views: list[dict], meta: dict) -> str:
    """SHA-256 over every tensor's name, dtype, shape and bytes, and the metadata."""
    h = hashlib.sha256()

    def add(name: str, t: torch.Tensor) -> None:
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.detach().cpu().contiguous().view(torch.uint8).reshape(-1).numpy().data)

    for name in sorted(tensors):
        add(name, tensors[name])
    for c, view in enumerate(views):
        for name in sorted(view):
            add(f"views[{c}].{name}", view[name])
    h.update(json.dumps(meta, sort_keys=True, default=str).encode())
    return h.hexdigest()


def save_points(path: Path, tensors: dict, views: list[dict], meta: dict) -> Path:
    """Write one DRPoints file atomically.

    Args:
        tensors: every tensor of :data:`POINT_TENSORS`, :data:`OBSERVATION_TENSORS`,
            :data:`CAMERA_TENSORS` and ``obs_offsets``.
        views: per camera, the tensors of :data:`VIEW_TENSORS`; ``[]`` leaves the per-pixel
            buffers out (they are what makes a file large: ~25 bytes a pixel).
        meta: ``scene_hash``, ``geometry_hash``, the three name lists and ``info``.
    """
    tensors = {k: t.detach().cpu().contiguous() for k, t in tensors.items()}
    views = [{k: t.detach().cpu().contiguous() for k, t in v.items()} for v in views]
    flat = dict(tensors)
    for c, view in enumerate(views):
        flat.update({f"views.{c}.{name}": t for name, t in view.items()})
    header = {
        "format": FORMAT_NAME,
        "version": str(FORMAT_VERSION),
        "views": str(len(views)),
        "meta": json.dumps(meta, sort_keys=True, default=str),
        "checksum": checksum(tensors, views, meta),
    }
    path = Path(path)
    with atomic_file(path) as tmp:
        _write_safetensors(tmp, flat, header)
    return path


#: safetensors' names of the dtypes a DRPoints file holds.
_DTYPES = {
    torch.float32: "F32",
    torch.float64: "F64",
    torch.int64: "I64",
    torch.int32: "I32",
    torch.int16: "I16",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}


def _write_safetensors(path: Path, tensors: dict[str, torch.Tensor], metadata: dict) -> None:
    """Write ``tensors`` in the safetensors layout, streaming each tensor's bytes to the file.

    ``safetensors.torch.save_file`` first copies every tensor into one bytes object, which
    doubles the memory a large points file needs; the layout is simple enough to stream: an
    8-byte little-endian header length, the JSON header (padded with spaces to 8 bytes), then
    the tensors' bytes in header order. Files are read back with safetensors itself.
    """
    entries, offset = {}, 0
    for name, t in tensors.items():
        size = t.numel() * t.element_size()
        entries[name] = {"dtype": _DTYPES[t.dtype], "shape": list(t.shape),
                         "data_offsets": [offset, offset + size]}  # fmt: skip
        offset += size
    header = json.dumps({"__metadata__": metadata, **entries}, separators=(",", ":")).encode()
    header += b" " * (-len(header) % 8)
    with open(path, "wb") as f:
        f.write(len(header).to_bytes(8, "little"))
        f.write(header)
        for t in tensors.values():
            if t.numel():
                f.write(t.contiguous().view(torch.uint8).reshape(-1).numpy().data)


def load_points(path: Path, scene_hash: str | None, map_location) -> tuple[dict, list, dict]:
    """Read and check a DRPoints file: ``(tensors, views, meta)`` as :func:`save_points` took
    them (``views`` is ``[]`` when the file holds none).

    Raises:
        InputError: as the module says, naming ``path`` and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "", "points file not found")
    try:
        with safetensors.safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            flat = {key: f.get_tensor(key) for key in f.keys()}
    except Exception as exc:  # safetensors raises SafetensorError and others for damage
        raise InputError(
            path, "", f"not a readable DRPoints file ({shown(str(exc))[1:-1]})"
        ) from exc
    if header.get("format") != FORMAT_NAME:
        raise InputError(path, "format", "not a DRPoints file")
    if header.get("version") != str(FORMAT_VERSION):
        raise InputError(
            path,
            "version",
            f"written in format version {shown(header.get('version'))[1:-1]}, this drprep_torch "
            f"reads version {FORMAT_VERSION}: run `drprep preprocess` again",
        )
    try:
        meta = json.loads(header.get("meta", ""))
    except ValueError as exc:
        raise InputError(path, "meta", f"unreadable metadata ({shown(str(exc))})") from exc
    except RecursionError as exc:
        raise InputError(path, "meta", "unreadable metadata (nested too deeply)") from exc
    if not isinstance(meta, dict):
        raise InputError(path, "meta", f"must be a mapping, got {shown(meta)}")
    meta = {key: meta.get(key) for key in (*_HASHES, "info", *_NAMES)}
    count = _view_count(path, header.get("views"), flat)
    views: list[dict[str, torch.Tensor]] = [{} for _ in range(count)]
    tensors = {}
    for key, t in flat.items():
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "views" and parts[1].isdigit() and int(parts[1]) < count:
            views[int(parts[1])][parts[2]] = t
        else:
            tensors[key] = t
    _check_layout(path, tensors, views, meta)
    if header.get("checksum") != checksum(tensors, views, meta):
        raise InputError(
            path,
            "checksum",
            "does not match the file's contents: the file is damaged (a changed byte) or was "
            "edited; run `drprep preprocess` again",
        )
    _check_indices(path, tensors, views, meta)
    if scene_hash is not None and meta["scene_hash"] != scene_hash:
        raise InputError(
            path,
            "scene_hash",
            f"made from another scene (hash {meta['scene_hash'][:12]}…, this scene is "
            f"{scene_hash[:12]}…): the cache is stale, run `drprep preprocess` again",
        )
    if torch.device(map_location) != torch.device("cpu"):
        tensors = {k: t.to(map_location) for k, t in tensors.items()}
        views = [{k: t.to(map_location) for k, t in v.items()} for v in views]
    return tensors, views, meta


def _view_count(path: Path, text: object, flat: dict) -> int:
    """The header's number of saved views, which the views the tensors name bound, checked
    before anything is allocated for it."""
    saved = len({key.split(".")[1] for key in flat if key.startswith("views.")})
    if not (isinstance(text, str) and text.isdigit() and len(text) <= 9):
        raise InputError(path, "views", f"must be a count of views, got {shown(text)}")
    if int(text) > saved:
        raise InputError(
            path,
            "views",
            f"says {int(text)} views but the file holds tensors for at most {saved}: the file "
            "is damaged or was edited",
        )
    return int(text)


def _check_layout(
    path: Path, tensors: object, views: list[dict[str, torch.Tensor]], meta: dict
) -> None:
    """Every tensor present, none extra, with the dtype and shape the others imply."""
    for name in _NAMES:
        names = meta[name]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError(path, name, f"must be a list of names, got {shown(names)}")
    for name in _HASHES:
        if not isinstance(meta[name], str):
            raise InputError(path, name, f"must be a string, got {shown(meta[name])}")
    if not isinstance(meta["info"], dict):
        raise InputError(path, "info", f"must be a mapping, got {shown(meta['info'])}")
    if not isinstance(tensors, dict):
        raise InputError(path, "tensors", f"must be a mapping of tensors, got {shown(tensors)}")
    expected = {**POINT_TENSORS, **OBSERVATION_TENSORS, **CAMERA_TENSORS}
    expected["obs_offsets"] = (torch.int64, ())
    _same_keys(path, "tensors", tensors, expected)
    n = int(tensors["position"].shape[0]) if tensors["position"].ndim else 0
    m = int(tensors["obs_camera"].shape[0]) if tensors["obs_camera"].ndim else 0
    sizes: dict[object, int] = {"L": len(meta["light_names"])}
    leading = {**dict.fromkeys(POINT_TENSORS, n), **dict.fromkeys(OBSERVATION_TENSORS, m)}
    leading.update(dict.fromkeys(CAMERA_TENSORS, len(meta["camera_names"])), obs_offsets=n + 1)
    for name, (dtype, trailing) in expected.items():
        shape = (leading[name], *(sizes.get(d, d) for d in trailing))
        _check_tensor(path, f"tensors.{name}", tensors[name], dtype, shape)
    if views and len(views) != len(meta["camera_names"]):
        raise InputError(
            path,
            "views",
            f"must hold none or one view per camera ({len(meta['camera_names'])}), got "
            f"{len(views)}",
        )
    for c, view in enumerate(views):
        where = f"views[{c}]"
        _same_keys(path, where, view, VIEW_TENSORS)
        if not (isinstance(view["object_id"], torch.Tensor) and view["object_id"].ndim == 2):
            raise InputError(path, f"{where}.object_id", "must be an (H, W) tensor")
        h, w = view["object_id"].shape
        if [w, h] != tensors["image_sizes"][c].tolist():
            raise InputError(path, f"{where}.object_id", "is not of the camera's image size")
        for name, (dtype, trailing) in VIEW_TENSORS.items():
            _check_tensor(path, f"{where}.{name}", view[name], dtype, (h, w, *trailing))


def _same_keys(path: Path, where: str, found: dict, expected: dict) -> None:
    missing = sorted(set(expected) - set(found))
    extra = sorted(str(k) for k in set(found) - set(expected))
    if missing or extra:
        parts = [f"missing {', '.join(missing)}"] if missing else []
        parts += [f"unexpected {shown(extra)}"] if extra else []
        raise InputError(path, where, f"{'; '.join(parts)}: not a complete DRPoints file")


def _check_tensor(path: Path, where: str, t: object, dtype: torch.dtype, shape: tuple) -> None:
    if not isinstance(t, torch.Tensor):
        raise InputError(path, where, f"must be a tensor, got {shown(t)}")
    if t.dtype != dtype or tuple(t.shape) != shape:
        raise InputError(path, where, f"must be {shape} {dtype}, got {tuple(t.shape)} {t.dtype}")


def _check_indices(path: Path, tensors: dict, views: list[dict], meta: dict) -> None:
    """Offsets partition the observations; every index lies inside the table it indexes."""
    _check_cameras(path, tensors)
    n, m = tensors["position"].shape[0], tensors["obs_camera"].shape[0]
    offsets = tensors["obs_offsets"]
    if int(offsets[0]) != 0 or int(offsets[-1]) != m or bool((offsets[1:] < offsets[:-1]).any()):
        raise InputError(
            path,
            "tensors.obs_offsets",
            f"must rise from 0 to the {m} observations, got {shown(offsets.tolist())}",
        )

    def within(where: str, t: torch.Tensor, low: int, high: int, what: str) -> None:
        if t.numel() and (int(t.min()) < low or int(t.max()) >= high):
            raise InputError(
                path,
                where,
                f"holds {int(t.min())}..{int(t.max())}, but {what} are {low}..{high - 1}",
            )

    cameras, objects = len(meta["camera_names"]), len(meta["object_names"])
    within("tensors.obs_camera", tensors["obs_camera"], 0, cameras, "camera indices")
    within("tensors.object_id", tensors["object_id"], 0, objects, "object indices")
    within("tensors.obs_highlight", tensors["obs_highlight"], 0, 3, "highlight codes")
    camera = tensors["obs_camera"].long()
    pixel = tensors["obs_pixel"]
    size = tensors["image_sizes"].to(pixel.dtype)[camera]
    if not bool(torch.isfinite(pixel).all()) or bool(((pixel < 0) | (pixel >= size)).any()):
        raise InputError(path, "tensors.obs_pixel", "holds coordinates outside their image")
    for c, view in enumerate(views):
        within(f"views[{c}].point", view["point"], -1, n, "point indices (or -1)")


def _check_cameras(path: Path, tensors: dict) -> None:
    """What the Dataset and the hook build rays and read renders from, checked as a scene
    file's cameras are (:func:`~drprep_torch.cameras.check_intrinsics`,
    :func:`~drprep_torch.cameras.check_rigid`): positive image sizes, finite positive focal
    lengths (the principal point anywhere: a crop's may lie outside the image), rigid
    camera-to-world matrices, and images that all together fit this machine's memory (the
    full-image loss and the hook allocate them)."""
    sizes = tensors["image_sizes"]
    if sizes.numel() and int(sizes.min()) < 1:
        raise InputError(path, "tensors.image_sizes", "holds an image size below 1 pixel")
    pixels = int(sizes.double().prod(1).sum()) if sizes.numel() else 0
    if pixels * IMAGE_BYTES_PER_PIXEL > total_memory():
        raise InputError(
            path,
            "tensors.image_sizes",
            f"its cameras' images hold {pixels:.3g} pixels, more than this machine's memory "
            "could hold as renders: the file is damaged or was edited",
        )
    cameras = zip(tensors["intrinsics"].tolist(), sizes.tolist(), strict=True)
    for c, ((fx, fy, cx, cy), (width, height)) in enumerate(cameras):
        where = f"tensors.intrinsics[{c}]"
        check_intrinsics(fx, fy, cx, cy, width, height, path, where, centred=False)
    for c, matrix in enumerate(tensors["camera_to_world"].double().tolist()):
        check_rigid(matrix, path, f"tensors.camera_to_world[{c}]")
