"""Loading a :class:`~drprep_torch.scene.Scene` from YAML (and NeRF ``transforms.json``).

The YAML is plain data (``yaml.safe_load``); every mapping is checked against the keys it may
hold, so a typo is an error that names the valid keys. Relative paths resolve against the YAML
file's folder. See ``SPEC.md`` ("Scene description") for the format.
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
from .errors import InputError
from .imageio import invalid_pixel_mask, read_exr
from .scene import AreaLight, Light, PointLight, Scene, SceneObject, load_mesh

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
            raise self.error(where, f"must be a mapping, got {type(value).__name__}")
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise self.error(
                f"{where}.{unknown[0]}" if where else unknown[0],
                f"unknown key; valid keys are: {', '.join(sorted(allowed))}",
            )
        for key in required:
            if key not in value:
                raise self.error(f"{where}.{key}" if where else key, "required key is missing")
        return value

    def number(self, value: object, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(where, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise self.error(where, f"must be finite, got {value!r}")
        return float(value)

    def vector(self, value: object, where: str, nonnegative: bool = False) -> np.ndarray:
        if not isinstance(value, list | tuple) or len(value) != 3:
            raise self.error(where, f"must be a list of 3 numbers, got {value!r}")
        out = np.array([self.number(v, f"{where}[{i}]") for i, v in enumerate(value)])
        if nonnegative and (out < 0).any():
            raise self.error(where, f"must be >= 0, got {value!r}")
        return out

    def boolean(self, value: object, where: str) -> bool:
        if not isinstance(value, bool):
            raise self.error(where, f"must be true or false, got {value!r}")
        return value

    def name(self, value: object, where: str) -> str:
        if not isinstance(value, str) or not value:
            raise self.error(where, f"must be a non-empty string, got {value!r}")
        return value

    def path(self, value: object, where: str) -> Path:
        if not isinstance(value, str) or not value:
            raise self.error(where, f"must be a file path, got {value!r}")
        return (self.base / value).resolve()


def load_scene(path: str | Path) -> Scene:
    """Load a scene YAML, its meshes and its camera images.

    Args:
        path: the scene file (format in SPEC.md, "Scene description").

    Returns:
        The :class:`Scene`, with every camera's image read and its invalid pixels counted.

    Raises:
        InputError: any problem, naming the file and the field.
    """
    path = Path(path).resolve()
    if not path.is_file():
        raise InputError(path, "", "scene file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise InputError(path, "", f"YAML syntax error{where}: {problem}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, "", f"cannot read scene file: {exc}") from exc
    r = _Reader(path, path.parent)
    data = r.mapping(data, "", _TOP_KEYS, required=("objects", "lights", "cameras"))
    scale = r.number(data.get("luminance_scale", 1.0), "luminance_scale")
    if scale <= 0:
        raise r.error("luminance_scale", f"must be > 0, got {scale}")
    objects = _load_objects(r, data["objects"])
    lights = _load_lights(r, data["lights"])
    cameras, images = _load_cameras(r, data["cameras"])
    valid, counts = [], []
    for i, image in enumerate(images):
        ok, count = invalid_pixel_mask(image)
        images[i] = np.where(ok[..., None], image, 0.0).astype(np.float32)
        valid.append(ok)
        counts.append(count)
    return Scene(objects, lights, cameras, images, valid, counts, scale, path)


def _unique(r: _Reader, names: list[str], where: str, kind: str) -> None:
    seen: set[str] = set()
    for i, name in enumerate(names):
        if name in seen:
            raise r.error(f"{where}[{i}].name", f"two {kind} are named {name!r}")
        seen.add(name)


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
            raise r.error(where, f"must be a mapping, got {type(entry).__name__}")
        kind = entry.get("type")
        if kind == "area":
            entry = r.mapping(entry, where, _AREA_KEYS, required=("name", "mesh", "radiance"))
            mesh_path = r.path(entry["mesh"], f"{where}.mesh")
            lights.append(
                AreaLight(
                    r.name(entry["name"], f"{where}.name"),
                    load_mesh(mesh_path, r.file, f"{where}.mesh"),
                    r.vector(entry["radiance"], f"{where}.radiance", nonnegative=True),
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
                    r.vector(entry["intensity"], f"{where}.intensity", nonnegative=True),
                )
            )
        else:
            raise r.error(f"{where}.type", f"must be 'area' or 'point', got {kind!r}")
    _unique(r, [light.name for light in lights], "lights", "lights")
    return lights


def _load_cameras(r: _Reader, value: object) -> tuple[list[Camera], list[np.ndarray]]:
    value = r.mapping(value, "cameras", _CAMERAS_KEYS)
    convention = value.get("convention", "opencv")
    if convention not in CONVENTION_TO_OPENCV:
        raise r.error(
            "cameras.convention",
            f"must be one of {', '.join(CONVENTION_TO_OPENCV)}, got {convention!r}",
        )
    cameras: list[Camera] = []
    images: list[np.ndarray] = []
    entries = value.get("list", [])
    if not isinstance(entries, list):
        raise r.error("cameras.list", "must be a list")
    for i, entry in enumerate(entries):
        where = f"cameras.list[{i}]"
        entry = r.mapping(entry, where, _CAMERA_KEYS, required=("name", "image", "to_world"))
        cam, image = _camera_from_entry(r, entry, where, convention)
        cameras.append(cam)
        images.append(image)
    if "transforms" in value:
        json_path = r.path(value["transforms"], "cameras.transforms")
        for cam, image in _cameras_from_transforms(json_path):
            cameras.append(cam)
            images.append(image)
    if not cameras:
        raise r.error("cameras", "no cameras: give cameras.list or cameras.transforms")
    _unique(r, [c.name for c in cameras], "cameras.list", "cameras")
    return cameras, images


def _camera_from_entry(r: _Reader, entry: dict, where: str, convention: str):
    name = r.name(entry["name"], f"{where}.name")
    image_path = r.path(entry["image"], f"{where}.image")
    image = read_exr(image_path, f"{where}.image")
    height, width = image.shape[:2]
    to_world = to_opencv(check_rigid(entry["to_world"], r.file, f"{where}.to_world"), convention)
    if ("fov_y" in entry) == ("intrinsics" in entry):
        raise r.error(where, "give exactly one of fov_y and intrinsics")
    if "fov_y" in entry:
        fov = r.number(entry["fov_y"], f"{where}.fov_y")
        if not 0 < fov < 180:
            raise r.error(f"{where}.fov_y", f"must be in (0, 180) degrees, got {fov}")
        fy = focal_from_fov(fov, height)
        fx, cx, cy = fy, width / 2.0, height / 2.0
    else:
        k = r.mapping(
            entry["intrinsics"], f"{where}.intrinsics", _INTRINSICS_KEYS, ("fx", "fy", "cx", "cy")
        )
        fx, fy, cx, cy = (r.number(k[c], f"{where}.intrinsics.{c}") for c in "fx fy cx cy".split())
        for key, actual in (("width", width), ("height", height)):
            if key in k and k[key] != actual:
                raise r.error(
                    f"{where}.intrinsics.{key}",
                    f"is {k[key]} but {image_path.name} is {width}x{height} pixels",
                )
        check_intrinsics(fx, fy, cx, cy, width, height, r.file, f"{where}.intrinsics")
    reference = r.path(entry["reference"], f"{where}.reference") if "reference" in entry else None
    cam = Camera(name, to_world, fx, fy, cx, cy, width, height, image_path, reference)
    return cam, image


def _cameras_from_transforms(path: Path):
    """Cameras of a NeRF-style ``transforms.json`` (OpenGL convention, ``camera_angle_x`` or
    ``fl_x``/``fl_y``/``cx``/``cy``, globally or per frame; ``file_path`` without a suffix means
    ``.exr``)."""
    if not path.is_file():
        raise InputError(path, "", "transforms file not found")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, "", f"not valid JSON: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise InputError(path, "frames", "must be a list of frames")
    r = _Reader(path, path.parent)
    for i, frame in enumerate(data["frames"]):
        where = f"frames[{i}]"
        if not isinstance(frame, dict) or "file_path" not in frame:
            raise r.error(where, "each frame needs file_path and transform_matrix")
        image_path = r.path(frame["file_path"], f"{where}.file_path")
        if not image_path.suffix:
            image_path = image_path.with_suffix(".exr")
        image = read_exr(image_path, f"{where}.file_path")
        height, width = image.shape[:2]

        def get(key: str, default=None, frame=frame):
            return frame.get(key, data.get(key, default))

        for key, actual in (("w", width), ("h", height)):
            if get(key) is not None and get(key) != actual:
                raise r.error(
                    f"{where}.{key}", f"is {get(key)} but {image_path.name} is {width}x{height}"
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
        name = frame.get("name", Path(str(frame["file_path"])).stem)
        to_world = to_opencv(matrix, "opengl")
        cam = Camera(str(name), to_world, fx, fy, cx, cy, width, height, image_path)
        yield cam, image
