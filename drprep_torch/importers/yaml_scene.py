"""Loading a :class:`~drprep_torch.scene.Scene` from YAML, or from a Mitsuba XML scene.

The YAML is plain data (a safe loader that also refuses duplicate keys and deep nesting);
every mapping is checked against the keys it may hold, so a typo is an error that names the
valid keys. Relative paths resolve against the YAML file's folder. Everything is checked before
any image is read, and every file is checked before any ray is cast: the images are read, the
references' headers too. README.md ("The scene file") describes the format.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml

from ..cameras import (
    CONVENTION_TO_OPENCV,
    Camera,
    check_intrinsics,
    check_rigid,
    focal_from_fov,
    to_opencv,
)
from ..errors import InputError, resolved, shown
from ..imageio import ENCODINGS, exr_size, image_size
from ..scene import AreaLight, DirectionalLight, Light, PointLight, Scene, SceneObject, load_mesh
from .mitsuba_xml import ImageSpec, load_mitsuba_scene
from .readers import FieldReader, assemble_scene, kind_of
from .transforms_json import cameras_from_transforms

#: Deepest nesting of lists and mappings a scene or transforms file may have (a scene needs 5).
MAX_DEPTH = 32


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


# --------------------------------------------------------------------------------------------

_TOP_KEYS = {"luminance_scale", "objects", "lights", "cameras"}
_MITSUBA_KEYS = {"mitsuba", "images", "references", "luminance_scale", "defines"}
_OBJECT_KEYS = {"name", "mesh"}
_AREA_KEYS = {"name", "type", "mesh", "radiance", "two_sided", "occluder"}
_POINT_KEYS = {"name", "type", "position", "intensity"}
_DIRECTIONAL_KEYS = {"name", "type", "direction", "irradiance"}
_CAMERAS_KEYS = {"convention", "list", "transforms", "encoding"}
_CAMERA_KEYS = {"name", "image", "reference", "to_world", "fov_y", "intrinsics"}
_INTRINSICS_KEYS = {"fx", "fy", "cx", "cy", "width", "height"}


def load_scene(
    path: str | Path,
    images: ImageSpec | None = None,
    references: ImageSpec | None = None,
    defines: Mapping[str, object] | None = None,
) -> Scene:
    """Load a scene, its meshes and its camera images.

    Args:
        path: a scene YAML (format in README.md, "The scene file"), which may name a Mitsuba
            scene (``mitsuba: scene.xml`` with ``images``), or a Mitsuba XML file.
        images, references: for an XML file only, each sensor's image: a pattern
            (``images/{name}.exr``, ``{name}`` the sensor's name), one file when there is one
            sensor, a list in sensor order or a mapping from sensor name; relative paths are
            read from the working folder, as any command-line path is.
        defines: for an XML file only, values of its ``<default>`` parameters (Mitsuba's
            ``-D res=128``).

    Returns:
        The :class:`Scene`, with every camera's image read and its invalid pixels counted.

    Raises:
        InputError: any problem, naming the file and the field.
    """
    path = resolved(Path(path), None, "")
    if path.suffix.lower() == ".xml":
        if images is None:
            raise InputError(
                path, "--images", "a Mitsuba scene needs its images: --images 'images/{name}.exr'"
            )
        return load_mitsuba_scene(path, images, references, defines=defines)
    for option, value in (
        ("--images", images),
        ("--references", references),
        ("--define", defines or None),
    ):
        if value is not None:
            raise InputError(
                path, option, "applies to a Mitsuba XML scene; a YAML scene names its images"
            )
    data = _read_yaml(path)
    r = FieldReader(path, path.parent)
    if isinstance(data, dict) and "mitsuba" in data:
        return _load_mitsuba_entry(r, data)
    data = r.mapping(data, "", _TOP_KEYS, required=("objects", "lights", "cameras"))
    scale = _luminance_scale(r, data)
    objects = _load_objects(r, data["objects"])
    lights = _load_lights(r, data["lights"])
    cameras, where_of, encodings, camera_files = _load_cameras(r, data["cameras"])
    files = [path, *camera_files]
    return assemble_scene(objects, lights, cameras, where_of, scale, path, files, encodings)


def _luminance_scale(r: FieldReader, data: dict) -> float:
    scale = r.number(data.get("luminance_scale", 1.0), "luminance_scale")
    if scale <= 0:
        raise r.error("luminance_scale", f"must be > 0, got {scale}")
    return scale


def _load_mitsuba_entry(r: FieldReader, data: dict) -> Scene:
    data = r.mapping(data, "", _MITSUBA_KEYS, required=("mitsuba", "images"))
    xml = r.path(data["mitsuba"], "mitsuba")
    for key in ("images", "references"):
        value = data.get(key)
        if value is not None and not isinstance(value, str | dict | list):
            raise r.error(
                key,
                f"must be a {{name}} pattern, a file, a list or a mapping, got {kind_of(value)}",
            )
    defines = data.get("defines", {})
    if not isinstance(defines, dict):
        raise r.error("defines", f"must be a mapping of names to values, got {kind_of(defines)}")
    for key, value in defines.items():
        if not isinstance(key, str) or not key:
            raise r.error("defines", f"names must be non-empty strings, got {shown(key)}")
        if isinstance(value, bool) or not isinstance(value, str | int | float):
            raise r.error(f"defines.{key}", f"must be a string or a number, got {shown(value)}")
    return load_mitsuba_scene(
        xml,
        data["images"],
        data.get("references"),
        _luminance_scale(r, data),
        base=r.base,
        named_in=r.file,
        defines=defines,
    )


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


def _unique(r: FieldReader, names: list[str], where: str, kind: str, fold_case=False) -> None:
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


def _load_objects(r: FieldReader, value: object) -> list[SceneObject]:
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


def _load_lights(r: FieldReader, value: object) -> list[Light]:
    if not isinstance(value, list) or not value:
        raise r.error("lights", "the scene has no lights: at least one area or point light")
    lights: list[Light] = []
    for i, entry in enumerate(value):
        where = f"lights[{i}]"
        if not isinstance(entry, dict):
            raise r.error(where, f"must be a mapping, got {kind_of(entry)}")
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
        elif kind == "directional":
            entry = r.mapping(
                entry, where, _DIRECTIONAL_KEYS, required=("name", "direction", "irradiance")
            )
            direction = r.vector(entry["direction"], f"{where}.direction")
            if not np.abs(direction).max() > 0:
                raise r.error(f"{where}.direction", "must not be zero")
            direction = direction / np.abs(direction).max()  # no overflow in the norm
            lights.append(
                DirectionalLight(
                    r.name(entry["name"], f"{where}.name"),
                    direction / np.linalg.norm(direction),
                    r.emission(entry["irradiance"], f"{where}.irradiance"),
                )
            )
        else:
            raise r.error(
                f"{where}.type", f"must be 'area', 'point' or 'directional', got {shown(kind)}"
            )
    _unique(r, [light.name for light in lights], "lights", "lights")
    return lights


def _load_cameras(r: FieldReader, value: object):
    """Cameras, where each camera's image was named, the images' encodings, and the camera
    files read (``transforms.json``).

    Every camera is checked from its entry and its image headers (image and reference) first;
    the pixels are read only once all of them passed, so a bad last camera costs no reading.
    """
    value = r.mapping(value, "cameras", _CAMERAS_KEYS)
    convention = value.get("convention", "opencv")
    if not isinstance(convention, str) or convention not in CONVENTION_TO_OPENCV:
        raise r.error(
            "cameras.convention",
            f"must be one of {', '.join(CONVENTION_TO_OPENCV)}, got {shown(convention)}",
        )
    encoding = value.get("encoding", "linear")
    if not isinstance(encoding, str) or encoding not in ENCODINGS:
        raise r.error("cameras.encoding", f"must be one of {', '.join(ENCODINGS)}")
    entries = value.get("list", [])
    if not isinstance(entries, list):
        raise r.error("cameras.list", f"must be a list, got {kind_of(entries)}")
    cameras: list[Camera] = []
    where_of: list[tuple[Path, str]] = []
    for i, entry in enumerate(entries):
        where = f"cameras.list[{i}]"
        entry = r.mapping(entry, where, _CAMERA_KEYS, required=("name", "image", "to_world"))
        cameras.append(_camera_from_entry(r, entry, where, convention, encoding))
        where_of.append((r.file, f"{where}.image"))
    encodings = [encoding] * len(cameras)
    files = []
    if "transforms" in value:
        json_path = r.path(value["transforms"], "cameras.transforms")
        files.append(json_path)
        found, found_encoding = cameras_from_transforms(json_path, encoding)
        for i, cam in enumerate(found):
            cameras.append(cam)
            where_of.append((json_path, f"frames[{i}].file_path"))
            encodings.append(found_encoding)
    if not cameras:
        raise r.error("cameras", "no cameras: give cameras.list or cameras.transforms")
    _unique(r, [c.name for c in cameras], "cameras.list", "cameras", fold_case=True)
    return cameras, where_of, encodings, files


def _reference(r: FieldReader, entry: dict, where: str, size: tuple[int, int], image: Path):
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


def _camera_from_entry(
    r: FieldReader, entry: dict, where: str, convention: str, encoding: str
) -> Camera:
    name = r.file_name(entry["name"], f"{where}.name")
    image_path = r.path(entry["image"], f"{where}.image")
    width, height = image_size(image_path, f"{where}.image", encoding)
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
