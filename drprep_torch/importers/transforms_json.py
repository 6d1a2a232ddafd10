"""Cameras from a NeRF-style ``transforms.json`` (as nerfstudio and instant-ngp write it)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..cameras import Camera, check_intrinsics, check_rigid, focal_from_fov, to_opencv
from ..errors import InputError, shown
from ..imageio import LDR_SUFFIXES, image_size
from .readers import FieldReader, json_object


def cameras_from_transforms(path: Path, encoding: str = "linear") -> tuple[list[Camera], str]:
    """Cameras of a NeRF-style ``transforms.json``.

    OpenGL convention; ``camera_angle_x`` or ``fl_x``/``fl_y``/``cx``/``cy``, globally or per
    frame. A ``file_path`` without a suffix names the one file beside it with an image suffix
    (``.exr`` first). PNG and JPEG frames need ``encoding: srgb`` (here, or the file's own
    ``encoding`` key); a distorting ``camera_model`` or non-zero distortion coefficient is
    refused (the cameras are pinholes).

    Returns:
        The cameras and the encoding of their images.
    """
    if not path.is_file():
        raise InputError(path, "", "transforms file not found")
    try:
        data = json.loads(path.read_text(), object_pairs_hook=json_object)
    except RecursionError as exc:
        raise InputError(path, "", "not valid JSON: nested too deeply") from exc
    except (ValueError, UnicodeDecodeError, OSError) as exc:  # JSONDecodeError is a ValueError
        raise InputError(path, "", f"not valid JSON: {shown(str(exc))}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise InputError(path, "frames", "must be a list of frames")
    r = FieldReader(path, path.parent)
    encoding = data.get("encoding", encoding)
    _check_pinhole(r, data, "")
    cameras = []
    for i, frame in enumerate(data["frames"]):
        where = f"frames[{i}]"
        if not isinstance(frame, dict) or "file_path" not in frame:
            raise r.error(where, "each frame needs file_path and transform_matrix")
        image_path = _frame_image(r, frame["file_path"], f"{where}.file_path")
        width, height = image_size(image_path, f"{where}.file_path", encoding)
        _check_pinhole(r, frame, where)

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
    return cameras, encoding


#: Suffixes tried, in order, for a ``file_path`` that has none.
IMAGE_SUFFIXES = (".exr", *LDR_SUFFIXES)
#: ``camera_model`` values that are pinholes (nerfstudio's and COLMAP's names).
PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
#: Distortion coefficients of those formats; any that is non-zero bends rays.
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def _frame_image(r: FieldReader, value: object, where: str) -> Path:
    path = r.path(value, where)
    if path.suffix:
        return path
    found = [path.with_suffix(s) for s in IMAGE_SUFFIXES if path.with_suffix(s).is_file()]
    if not found:
        raise r.error(where, f"no image {path.name}.* (tried {', '.join(IMAGE_SUFFIXES)})")
    return found[0]


def _check_pinhole(r: FieldReader, entry: dict, where: str) -> None:
    at = f"{where}." if where else ""
    model = entry.get("camera_model")
    if model is not None and model not in PINHOLE_MODELS and model != "OPENCV":
        raise r.error(
            f"{at}camera_model",
            f"{shown(model)} is not a pinhole: undistort the images first (supported: "
            f"{', '.join(PINHOLE_MODELS)}, or OPENCV with zero distortion)",
        )
    for key in DISTORTION_KEYS:
        value = entry.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int | float) or value != 0:
            raise r.error(
                f"{at}{key}",
                f"distortion {shown(value)}: the cameras are pinholes; undistort the images "
                "first and give their pinhole intrinsics",
            )
