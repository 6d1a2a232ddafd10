"""``report.json``: what preprocessing found and what it cost.

Counts per camera and per object, excluded pixels by reason, rays by kind, Embree time and
stage timings. Everything is plain, strict JSON (a statistic that has no value, such as the
mean of an empty region, is ``null``), so the file reads anywhere.
"""

from __future__ import annotations

import json
import math
import platform
from pathlib import Path
from types import UnionType
from typing import Any

import numpy as np
import torch

from ._atomic import atomic_file
from .errors import InputError, shown
from .imageio import read_exr
from .points import DRPoints
from .region_stats import grouped_region_statistics
from .scene import Scene
from .stages.selection import selected_counts
from .tracing.raytracing import HIT_LIGHT

#: What the report's numbers are measured in.
UNITS = {
    "luminance": (
        "max, min, mean, std and rmse of a region: Y = 0.2126 R + 0.7152 G + 0.0722 B of the "
        "images' linear RGB times luminance_scale, in the images' radiance unit times that "
        "scale (cd/m^2 where the scale makes it so)"
    ),
    "std": "standard deviation of the luminance over the region's pixels (the paper's RMSE)",
    "rmse": "root mean square of the luminance's difference to the reference image",
    "x, y": "CIE 1931 chromaticity of the region's mean colour",
    "relmse": "mean of (Y - Y_ref)^2 / (Y_ref^2 + 1e-4), no unit",
    "psnr": "dB, the peak being the reference's largest luminance in the region",
    "seconds": "wall-clock seconds",
    "memory": "bytes",
}


def build_report(
    scene: Scene,
    points: DRPoints,
    timings: dict[str, float] | None = None,
    regions: dict | None = None,
) -> dict:
    """Summarise a preprocessing run.

    Args:
        scene: the scene the points were made from.
        points: the result.
        timings: extra wall times in seconds (loading, writing) to record beside the stages'.
        regions: per camera name, its :func:`camera_regions`.

    Returns:
        A JSON-serialisable dict.
    """
    object_id = points.object_id.cpu().numpy()
    obs_count = points.obs_count.cpu().numpy()
    per_camera = torch.bincount(points.obs_camera.long(), minlength=len(scene.cameras)).tolist()
    cameras = {}
    views = zip(scene.cameras, points.views, scene.invalid_counts, per_camera, strict=True)
    for cam, view, counts, observations in views:
        hit = view.object_id.cpu().numpy()
        cameras[cam.name] = {
            "size": [cam.width, cam.height],
            "pixels": int(hit.size),
            "object_pixels": int((hit >= 0).sum()),
            "light_pixels": int((hit == HIT_LIGHT).sum()),
            "direct_pixels": int(view.direct.sum()),
            "observations": observations,
            "invalid_pixels": {
                "nan": counts.nan,
                "inf": counts.inf,
                "negative": counts.negative,
                "total": counts.total,
            },
        }
    objects = {}
    k = len(scene.objects)
    points_of = np.bincount(object_id, minlength=k)
    # A point's observations are its cameras: summed per object, they are its observations.
    observations_of = np.bincount(object_id, weights=obs_count, minlength=k).astype(np.int64)
    for index, obj in enumerate(scene.objects):
        objects[obj.name] = {
            "points": int(points_of[index]),
            "observations": int(observations_of[index]),
            "mean_cameras_per_point": (
                float(observations_of[index] / points_of[index]) if points_of[index] else 0.0
            ),
            "triangles": len(obj.mesh.faces),
            "dropped_degenerate_triangles": int(obj.mesh.dropped_faces),
        }
    info = points.info
    seconds = _rounded({**info.seconds, **(timings or {})})
    histogram = np.bincount(obs_count, minlength=len(scene.cameras) + 1)
    report: dict[str, Any] = {
        "scene": str(scene.path) if scene.path else None,
        "scene_hash": scene.content_hash,
        "luminance_scale": float(scene.luminance_scale),
        "units": UNITS,
        "counts": {
            "points": points.num_points,
            "observations": points.num_observations,
            "points_by_camera_count": {str(i): int(c) for i, c in enumerate(histogram) if i},
            "invalid_pixels": sum(c.total for c in scene.invalid_counts),
        },
        "cameras": cameras,
        "objects": objects,
        "lights": scene.light_names,
        "rays": {k: int(v) for k, v in info.rays.items()},
        "embree_seconds": _rounded(info.embree_seconds),
        "seconds": seconds,
        "memory": points.memory_bytes(),
        "config": {**info.config, **info.execution},
        "versions": {
            "drprep_torch": _version(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "numpy": np.__version__,
        },
    }
    report["counts"].update(
        noisy_observations=int(points.obs_noisy.sum()),
        highlight_observations=int((points.obs_highlight > 0).sum()),
        mixed_observations=int(points.obs_mixed.sum()),
    )
    if info.selection is not None:
        report["selection"] = {**info.selection, "objects": selected_counts(points)}
    if info.surfaces is not None:
        report["surfaces"] = info.to_json()["surfaces"]
    if regions is not None:
        report["regions"] = regions
    return report


def camera_regions(
    scene: Scene, points: DRPoints, c: int, denoised: torch.Tensor | None = None
) -> dict:
    """One camera's region statistics: per object (its direct-lit pixels) and over all
    direct-lit pixels, of the noisy, the denoised (``(H, W, 3)``, when the multi-view stages
    ran) and the reference images (:func:`grouped_region_statistics`). One camera at a time,
    so no run holds every image."""
    camera, view = scene.cameras[c], points.views[c]
    direct = view.direct.reshape(-1)
    objects = view.object_id.reshape(-1)[direct].long()
    k = len(scene.object_names)
    images = {"noisy": torch.from_numpy(scene.images[c]).reshape(-1, 3)[direct]}
    if denoised is not None:
        images["denoised"] = denoised.reshape(-1, 3)[direct]
    ref = None
    if camera.reference is not None:
        ref = torch.from_numpy(read_exr(camera.reference, "reference")).reshape(-1, 3)[direct]
        images["reference"] = ref
    scale = scene.luminance_scale
    names = [*scene.object_names, "direct"]
    out: dict = {name: {} for name in names}
    for image, rgb in images.items():
        against = None if image == "reference" else ref
        stats = grouped_region_statistics(rgb, objects, k, against, scale, union=True)
        for name, region in zip(names, stats, strict=True):
            out[name][image] = region
    return out


def strict_json(value: object) -> object:
    """``value`` with every NaN and ±Inf float replaced by ``None``, so that it is strict JSON
    (``null``) that any parser reads, not Python's ``NaN`` extension."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(v) for v in value]
    return value


def write_report(path: str | Path, report: dict) -> None:
    """Write ``report`` as indented strict JSON (non-finite numbers as ``null``), atomically."""
    text = json.dumps(strict_json(report), indent=2, allow_nan=False)
    with atomic_file(path) as tmp:
        tmp.write_text(text + "\n")


def _rounded(seconds: dict) -> dict[str, float]:
    return {k: round(float(v), 6) for k, v in seconds.items()}


def _version() -> str:
    from . import __version__

    return __version__


# -- reading a report back (drprep report) -------------------------------------------------

_STAT_KEYS = ("pixels", "max", "min", "mean", "std", "x", "y")
#: Statistics present only against a reference.
_REFERENCE_KEYS = ("rmse", "relmse", "psnr")


def _number(value: object) -> str:
    return "-" if value is None else f"{value:.4g}"


def format_report(report: dict) -> str:
    """The region statistics of a ``report.json`` (checked by :func:`check_report`) as a
    table: a row per camera, region and image (noisy, denoised, reference), under a line
    that says the units."""
    scale = report.get("luminance_scale", 1.0)
    lines = [
        f"luminance (max, min, mean, std, rmse): Y of the linear RGB times luminance_scale "
        f"{_number(scale)}, in the images' units; std: over the region's pixels; rmse, "
        "relMSE and PSNR (dB): against the reference image",
    ]
    header = f"{'camera':8} {'region':12} {'image':9} {'pixels':>7} {'max':>9} {'min':>9} "
    header += f"{'mean':>9} {'std':>9} {'x':>7} {'y':>7} {'rmse':>9} {'relMSE':>8} {'PSNR':>6}"
    lines += [header, "-" * len(header)]
    for camera, regions in report.get("regions", {}).items():
        for region, images in regions.items():
            for image, st in images.items():
                if not st["pixels"]:
                    continue
                row = f"{camera:8} {region:12} {image:9} {st['pixels']:7d} "
                row += " ".join(f"{_number(st[k]):>9}" for k in ("max", "min", "mean", "std"))
                row += " " + " ".join(f"{_number(st[k]):>7}" for k in ("x", "y"))
                if "relmse" in st:
                    row += f" {_number(st.get('rmse')):>9} {_number(st['relmse']):>8}"
                    row += f" {_number(st.get('psnr')):>6}"
                lines.append(row)
    counts = report["counts"]
    lines.append(
        f"{counts['points']} points, {counts['observations']} observations; "
        f"noisy {counts.get('noisy_observations', 0)}, highlight "
        f"{counts.get('highlight_observations', 0)}, mixed {counts.get('mixed_observations', 0)}"
    )
    selection = report.get("selection")
    if selection:
        lines.append(f"selected (fraction {selection['fraction']}):")
        for name, c in selection["objects"].items():
            lines.append(
                f"  {name:12} {c['selected_points']:7d} of {c['points']:7d} points, "
                f"{c['selected_observations']:7d} observations"
            )
    return "\n".join(lines)


def check_report(report: Any, path: Path) -> dict:
    """Require the fields :func:`format_report` reads, with their types.

    Raises:
        InputError: naming ``path`` and the first field that is missing or of the wrong type.
    """

    def need(value: Any, kind: type | tuple | UnionType, where: str, what: str) -> None:
        if isinstance(value, bool) or not isinstance(value, kind):
            raise InputError(path, where, f"must be {what}, got {shown(value)}")

    def count(value: Any, where: str) -> None:
        need(value, int, where, "a count")
        if value < 0:
            raise InputError(path, where, f"must be a count >= 0, got {value}")

    need(report, dict, "", "a JSON object (a drprep report)")
    need(report.get("counts"), dict, "counts", "an object")
    for key in ("points", "observations"):
        count(report["counts"].get(key), f"counts.{key}")
    for key in ("noisy_observations", "highlight_observations", "mixed_observations"):
        if key in report["counts"]:
            count(report["counts"][key], f"counts.{key}")
    need(report.get("regions", {}), dict, "regions", "an object")
    for camera, regions in report.get("regions", {}).items():
        need(regions, dict, f"regions.{camera}", "an object")
        for region, images in regions.items():
            need(images, dict, f"regions.{camera}.{region}", "an object")
            for image, st in images.items():
                where = f"regions.{camera}.{region}.{image}"
                need(st, dict, where, "an object")
                count(st.get("pixels"), f"{where}.pixels")
                keys = _STAT_KEYS[1:] + tuple(k for k in _REFERENCE_KEYS if k in st)
                for key in keys:
                    if st["pixels"] and st.get(key) is not None:
                        need(st.get(key), int | float, f"{where}.{key}", "a number or null")
    selection = report.get("selection")
    if selection:
        need(selection, dict, "selection", "an object")
        need(selection.get("fraction"), int | float, "selection.fraction", "a number")
        need(selection.get("objects"), dict, "selection.objects", "an object")
        for name, c in selection["objects"].items():
            need(c, dict, f"selection.objects.{name}", "an object")
            for key in ("points", "selected_points", "selected_observations"):
                count(c.get(key), f"selection.objects.{name}.{key}")
    return report
