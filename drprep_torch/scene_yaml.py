"""Loading a :class:`~drprep_torch.scene.Scene` from YAML (and NeRF ``transforms.json``).

The YAML is plain data (a safe loader that also refuses duplicate keys and deep nesting);
every mapping is checked against the keys it may hold, so a typo is an error that names the
valid keys. Relative paths resolve against the YAML file's folder. Everything is checked before
any image is read, and every file is checked before any ray is cast: the images are read, the
references' headers too. See ``SPEC.md`` ("Scene description") for the format.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import yaml

from .cameras import (
    CONVENTION_TO_OPENCV,
    Camera,
    check_intrinsics,
    check_rigid,
    focal_from_fov,
    to_opencv,
)
from .errors import InputError, resolved, shown
from .imageio import exr_size, invalid_pixel_mask, read_exr
from .scene import AreaLight, Light, PointLight, Scene, SceneObject, load_mesh

#: Deepest nesting of lists and mappings a scene or transforms file may have (a scene needs 5).
MAX_DEPTH = 32
#: Longest camera name: it becomes part of output file names.
MAX_NAME_LENGTH = 128


class _SceneLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys (the last would silently win) and
    nesting deeper than :data:`MAX_DEPTH` (the composer recurses per level)."""

    _depth = 0

    def compose_node(self, parent, index):
        if self._depth >= MAX_DEPTH:
            raise yaml.composer.ComposerError(
                None, None, f"nested deeper than {MAX_DEPTH} levels", self.peek_event().start_mark
            )
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            first: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # merged keys may be overridden: that is what a merge is for
                key = self.construct_object(key_node, deep=True)
                try:
                    seen = first.setdefault(key, key_node.start_mark)
                except TypeError:
                    continue  # unhashable: the base constructor reports it
                if seen is not key_node.start_mark:
                    raise yaml.constructor.ConstructorError(
                        "while reading a mapping",
                        node.start_mark,
                        f"duplicate key {shown(key)} (first at line {seen.line + 1})",
                        key_node.start_mark,
                    )
        return super().construct_mapping(node, deep)


def _json_object(pairs: list[tuple[str, object]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {shown(key)}")
        out[key] = value
    return out


# --------------------------------------------------------------------------------------------

_TOP_KEYS = {"luminance_scale", "objects", "lights", "cameras"}
_OBJECT_KEYS = {"name", "mesh"}
_AREA_KEYS = {"name", "type", "mesh", "radiance", "two_sided", "occluder"}
_POINT_KEYS = {"name", "type", "position", "intensity"}
_CAMERAS_KEYS = {"convention", "list", "transforms"}
_CAMERA_KEYS = {"name", "image", "reference", "to_world", "fov_y", "intrinsics"}
_INTRINSICS_KEYS = {"fx", "fy", "cx", "cy", "width", "height"}


class _Reader:
    """Typed access to one YAML mapping, raising InputError with file and dotted field."""

    def __init__(self, file: Path, base: Path) -> None:
        self.file = file
        self.base = base

    def error(self, field_name: str, message: str) -> InputError:
        return InputError(self.file, field_name, message)

    def mapping(self, value: object, where: str, allowed: set[str], required=()) -> dict:
        if not isinstance(value, dict):
            raise self.error(where, f"must be a mapping, got {_kind(value)}")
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
        """A name that becomes part of output file names: no path separators or control
        characters, at most :data:`MAX_NAME_LENGTH` characters."""
        name = self.name(value, where)
        if len(name) > MAX_NAME_LENGTH or any(c in "/\\" or not c.isprintable() for c in name):
            raise self.error(
                where,
                f"{shown(name)} cannot name output files: use at most {MAX_NAME_LENGTH} "
                "printable characters and no / or \\",
            )
        return name

    def path(self, value: object, where: str) -> Path:
        if not isinstance(value, str) or not value:
            raise self.error(where, f"must be a file path, got {shown(value)}")
        return resolved(self.base / value, self.file, where)


def _kind(value: object) -> str:
    return "nothing (null)" if value is None else type(value).__name__


def load_scene(path: str | Path) -> Scene:
    """Load a scene YAML, its meshes and its camera images.

    Args:
        path: the scene file (format in SPEC.md, "Scene description").

    Returns:
        The :class:`Scene`, with every camera's image read and its invalid pixels counted.

    Raises:
        InputError: any problem, naming the file and the field.
    """
    path = resolved(Path(path), None, "")
    data = _read_yaml(path)
    r = _Reader(path, path.parent)
    data = r.mapping(data, "", _TOP_KEYS, required=("objects", "lights", "cameras"))
    scale = r.number(data.get("luminance_scale", 1.0), "luminance_scale")
    if scale <= 0:
        raise r.error("luminance_scale", f"must be > 0, got {scale}")
    objects = _load_objects(r, data["objects"])
    lights = _load_lights(r, data["lights"])
    cameras, images, camera_files = _load_cameras(r, data["cameras"])
    valid, counts = [], []
    for i, image in enumerate(images):
        ok, count = invalid_pixel_mask(image)
        if count.total:
            images[i] = np.where(ok[..., None], image, np.float32(0))
        valid.append(ok)
        counts.append(count)
    files = [path, *camera_files]
    files += [o.source for o in objects] + [getattr(x, "source", None) for x in lights]
    files += [c.image for c in cameras] + [c.reference for c in cameras]
    files = list(dict.fromkeys(f for f in files if f is not None))
    return Scene(objects, lights, cameras, images, valid, counts, scale, path, files)


def _read_yaml(path: Path) -> object:
    if not path.is_file():
        raise InputError(
            path, "", "is a folder, not a scene file" if path.is_dir() else "scene file not found"
        )
    try:
        return yaml.load(path.read_text(), Loader=_SceneLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise InputError(path, "", f"YAML syntax error{where}: {shown(problem)[1:-1]}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, "", f"cannot read scene file: {shown(str(exc))}") from exc


def _unique(r: _Reader, names: list[str], where: str, kind: str, fold_case=False) -> None:
    """Names must differ (camera names, which name output files, also in letter case: two
    files that differ only in case are one file on macOS and Windows)."""
    seen: dict[str, str] = {}
    for i, name in enumerate(names):
        key = name.casefold() if fold_case else name
        if key in seen:
            also = (
                "" if seen[key] == name else f" and {shown(seen[key])} (names differ only in case)"
            )
            raise r.error(f"{where}[{i}].name", f"two {kind} are named {shown(name)}{also}")
        seen[key] = name


def _load_objects(r: _Reader, value: object) -> list[SceneObject]:
    if not isinstance(value, list) or not value:
        raise r.error("objects", "must be a non-empty list")
    objects = []
    for i, entry in enumerate(value):
        where = f"objects[{i}]"
        entry = r.mapping(entry, where, _OBJECT_KEYS, required=("name", "mesh"))
        name = r.name(entry["name"], f"{where}.name")
        mesh_path = r.path(entry["mesh"], f"{where}.mesh")
        objects.append(SceneObject(name, load_mesh(mesh_path, r.file, f"{where}.mesh"), mesh_path))
    _unique(r, [o.name for o in objects], "objects", "objects")
    return objects


def _load_lights(r: _Reader, value: object) -> list[Light]:
    if not isinstance(value, list) or not value:
        raise r.error("lights", "the scene has no lights: at least one area or point light")
    lights: list[Light] = []
    for i, entry in enumerate(value):
        where = f"lights[{i}]"
        if not isinstance(entry, dict):
            raise r.error(where, f"must be a mapping, got {_kind(entry)}")
        kind = entry.get("type")
        if kind == "area":
            entry = r.mapping(entry, where, _AREA_KEYS, required=("name", "mesh", "radiance"))
            mesh_path = r.path(entry["mesh"], f"{where}.mesh")
            lights.append(
                AreaLight(
                    r.name(entry["name"], f"{where}.name"),
                    load_mesh(mesh_path, r.file, f"{where}.mesh"),
                    r.emission(entry["radiance"], f"{where}.radiance"),
                    r.boolean(entry.get("two_sided", False), f"{where}.two_sided"),
                    r.boolean(entry.get("occluder", True), f"{where}.occluder"),
                    mesh_path,
                )
            )
        elif kind == "point":
            entry = r.mapping(entry, where, _POINT_KEYS, required=("name", "position", "intensity"))
            lights.append(
                PointLight(
                    r.name(entry["name"], f"{where}.name"),
                    r.vector(entry["position"], f"{where}.position"),
                    r.emission(entry["intensity"], f"{where}.intensity"),
                )
            )
        else:
            raise r.error(f"{where}.type", f"must be 'area' or 'point', got {shown(kind)}")
    _unique(r, [light.name for light in lights], "lights", "lights")
    return lights


def _load_cameras(r: _Reader, value: object) -> tuple[list[Camera], list[np.ndarray], list[Path]]:
    """Cameras, their images and the camera files read (``transforms.json``).

    Every camera is checked from its entry and its EXR headers (image and reference) first;
    the pixels are read only once all of them passed, so a bad last camera costs no reading.
    """
    value = r.mapping(value, "cameras", _CAMERAS_KEYS)
    convention = value.get("convention", "opencv")
    if not isinstance(convention, str) or convention not in CONVENTION_TO_OPENCV:
        raise r.error(
            "cameras.convention",
            f"must be one of {', '.join(CONVENTION_TO_OPENCV)}, got {shown(convention)}",
        )
    entries = value.get("list", [])
    if not isinstance(entries, list):
        raise r.error("cameras.list", f"must be a list, got {_kind(entries)}")
    cameras: list[Camera] = []
    where_of: list[tuple[Path, str]] = []
    for i, entry in enumerate(entries):
        where = f"cameras.list[{i}]"
        entry = r.mapping(entry, where, _CAMERA_KEYS, required=("name", "image", "to_world"))
        cameras.append(_camera_from_entry(r, entry, where, convention))
        where_of.append((r.file, f"{where}.image"))
    files = []
    if "transforms" in value:
        json_path = r.path(value["transforms"], "cameras.transforms")
        files.append(json_path)
        for i, cam in enumerate(_cameras_from_transforms(json_path)):
            cameras.append(cam)
            where_of.append((json_path, f"frames[{i}].file_path"))
    if not cameras:
        raise r.error("cameras", "no cameras: give cameras.list or cameras.transforms")
    _unique(r, [c.name for c in cameras], "cameras.list", "cameras", fold_case=True)
    images = []
    for cam, (file, field_name) in zip(cameras, where_of, strict=True):
        image = read_exr(cam.image, field_name)
        if image.shape[:2] != (cam.height, cam.width):  # the file changed since its header
            raise InputError(file, field_name, f"{cam.image} changed while it was read")
        images.append(image)
    return cameras, images, files


def _reference(r: _Reader, entry: dict, where: str, size: tuple[int, int], image: Path):
    """The reference EXR's path, checked now (its header: readable, RGB, the image's size)
    although reports read it only at the end of a run."""
    if "reference" not in entry:
        return None
    path = r.path(entry["reference"], f"{where}.reference")
    actual = exr_size(path, f"{where}.reference")
    if actual != size:
        raise r.error(
            f"{where}.reference",
            f"{path.name} is {actual[0]}x{actual[1]} pixels but the image {image.name} is "
            f"{size[0]}x{size[1]}: a reference must show the same pixels",
        )
    return path


def _camera_from_entry(r: _Reader, entry: dict, where: str, convention: str) -> Camera:
    name = r.file_name(entry["name"], f"{where}.name")
    image_path = r.path(entry["image"], f"{where}.image")
    width, height = exr_size(image_path, f"{where}.image")
    to_world = to_opencv(check_rigid(entry["to_world"], r.file, f"{where}.to_world"), convention)
    if ("fov_y" in entry) == ("intrinsics" in entry):
        raise r.error(where, "give exactly one of fov_y and intrinsics")
    if "fov_y" in entry:
        fov = r.number(entry["fov_y"], f"{where}.fov_y")
        if not 0 < fov < 180:
            raise r.error(f"{where}.fov_y", f"must be in (0, 180) degrees, got {fov}")
        fy = focal_from_fov(fov, height)
        fx, cx, cy = fy, width / 2.0, height / 2.0
        check_intrinsics(fx, fy, cx, cy, width, height, r.file, f"{where}.fov_y")
    else:
        k = r.mapping(
            entry["intrinsics"], f"{where}.intrinsics", _INTRINSICS_KEYS, ("fx", "fy", "cx", "cy")
        )
        fx, fy, cx, cy = (r.number(k[c], f"{where}.intrinsics.{c}") for c in "fx fy cx cy".split())
        for key, actual in (("width", width), ("height", height)):
            if key in k and (isinstance(k[key], bool) or k[key] != actual):
                raise r.error(
                    f"{where}.intrinsics.{key}",
                    f"is {shown(k[key])} but {image_path.name} is {width}x{height} pixels",
                )
        check_intrinsics(fx, fy, cx, cy, width, height, r.file, f"{where}.intrinsics")
    reference = _reference(r, entry, where, (width, height), image_path)
    return Camera(name, to_world, fx, fy, cx, cy, width, height, image_path, reference)


def _cameras_from_transforms(path: Path) -> list[Camera]:
    """Cameras of a NeRF-style ``transforms.json`` (OpenGL convention, ``camera_angle_x`` or
    ``fl_x``/``fl_y``/``cx``/``cy``, globally or per frame; ``file_path`` without a suffix means
    ``.exr``)."""
    if not path.is_file():
        raise InputError(path, "", "transforms file not found")
    try:
        data = json.loads(path.read_text(), object_pairs_hook=_json_object)
    except RecursionError as exc:
        raise InputError(path, "", "not valid JSON: nested too deeply") from exc
    except (ValueError, UnicodeDecodeError, OSError) as exc:  # JSONDecodeError is a ValueError
        raise InputError(path, "", f"not valid JSON: {shown(str(exc))}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise InputError(path, "frames", "must be a list of frames")
    r = _Reader(path, path.parent)
    cameras = []
    for i, frame in enumerate(data["frames"]):
        where = f"frames[{i}]"
        if not isinstance(frame, dict) or "file_path" not in frame:
            raise r.error(where, "each frame needs file_path and transform_matrix")
        image_path = r.path(frame["file_path"], f"{where}.file_path")
        if not image_path.suffix:
            image_path = image_path.with_suffix(".exr")
        width, height = exr_size(image_path, f"{where}.file_path")

        def get(key: str, default=None, frame=frame):
            return frame.get(key, data.get(key, default))

        for key, actual in (("w", width), ("h", height)):
            if get(key) is not None and (isinstance(get(key), bool) or get(key) != actual):
                raise r.error(
                    f"{where}.{key}",
                    f"is {shown(get(key))} but {image_path.name} is {width}x{height}",
                )
        if get("fl_x") is not None:
            fx = r.number(get("fl_x"), f"{where}.fl_x")
        elif get("camera_angle_x") is not None:
            angle = math.degrees(r.number(get("camera_angle_x"), f"{where}.camera_angle_x"))
            if not 0 < angle < 180:
                raise r.error(f"{where}.camera_angle_x", f"must be in (0, pi), got {angle} deg")
            fx = focal_from_fov(angle, width)
        else:
            raise r.error(where, "needs fl_x or camera_angle_x")
        fy = r.number(get("fl_y", fx), f"{where}.fl_y")
        cx = r.number(get("cx", width / 2.0), f"{where}.cx")
        cy = r.number(get("cy", height / 2.0), f"{where}.cy")
        check_intrinsics(fx, fy, cx, cy, width, height, path, where)
        matrix = check_rigid(frame.get("transform_matrix"), path, f"{where}.transform_matrix")
        name = r.file_name(frame.get("name", Path(str(frame["file_path"])).stem), f"{where}.name")
        to_world = to_opencv(matrix, "opengl")
        cameras.append(Camera(name, to_world, fx, fy, cx, cy, width, height, image_path))
    return cameras
