"""Tiny scenes written into a temporary folder, with known answers.

Each helper writes meshes (PLY), EXR images and a scene YAML the way a user would, so tests go
through the same loading code as the CLI.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import yaml

from drprep_torch.imageio import write_exr


def quad(center, normal, size: float, up=(0.0, 1.0, 0.0)) -> trimesh.Trimesh:
    """A square of side ``size`` centred at ``center``, wound so its face normal is ``normal``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    up = np.asarray(up, float)
    if abs(np.dot(up, n)) > 0.9:
        up = np.array([1.0, 0.0, 0.0])
    u = np.cross(up, n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    h = size / 2.0
    c = np.asarray(center, float)
    vertices = [c - h * u - h * v, c + h * u - h * v, c + h * u + h * v, c - h * u + h * v]
    return trimesh.Trimesh(np.array(vertices), np.array([[0, 1, 2], [0, 2, 3]]), process=False)


def look_at(origin, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """OpenCV camera-to-world (x right, y down, z forward) looking from origin to target."""
    origin, target, up = (np.asarray(a, float) for a in (origin, target, up))
    z = target - origin
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, origin
    return m


def write_scene(
    folder: Path,
    objects: dict[str, trimesh.Trimesh],
    lights: list[dict],
    cameras: list[dict],
    size: tuple[int, int] = (32, 32),
    image_value=(1.0, 0.5, 0.25),
    extra: dict | None = None,
) -> Path:
    """Write a scene folder and return its YAML path.

    Args:
        objects: name -> mesh.
        lights: YAML light entries; an area light may carry ``trimesh`` under ``"mesh"``.
        cameras: entries with ``name``, ``to_world`` (4x4, opencv unless the entry or extra
            says otherwise) and ``fov_y`` or ``intrinsics``; ``image`` may be an array.
        size: (width, height) of generated images.
        image_value: constant RGB of generated images.
        extra: top-level keys to add or override (for bad-input tests).
    """
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "meshes").mkdir(exist_ok=True)
    (folder / "images").mkdir(exist_ok=True)
    data: dict = {"luminance_scale": 1.0, "objects": [], "lights": [], "cameras": {"list": []}}
    for name, mesh in objects.items():
        mesh.export(folder / "meshes" / f"{name}.ply")
        data["objects"].append({"name": name, "mesh": f"meshes/{name}.ply"})
    for light in lights:
        light = dict(light)
        if isinstance(light.get("mesh"), trimesh.Trimesh):
            light["mesh"].export(folder / "meshes" / f"{light['name']}.ply")
            light["mesh"] = f"meshes/{light['name']}.ply"
        data["lights"].append(_plain(light))
    w, h = size
    for cam in cameras:
        cam = dict(cam)
        image = cam.pop("image", None)
        if image is None or isinstance(image, np.ndarray):
            pixels = image if image is not None else np.broadcast_to(image_value, (h, w, 3))
            write_exr(folder / "images" / f"{cam['name']}.exr", np.asarray(pixels, np.float32))
            image = f"images/{cam['name']}.exr"
        cam["image"] = image
        data["cameras"]["list"].append(_plain(cam))
    data.update(extra or {})
    path = folder / "scene.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def floor_under_point_light(folder: Path, size=(48, 40), light_height=1.0) -> Path:
    """A 2x2 floor (normal +y) at y = 0 with a point light above and two cameras."""
    return write_scene(
        folder,
        {"floor": quad([0, 0, 0], [0, 1, 0], 2.0, up=(0, 0, 1))},
        [
            {
                "name": "bulb",
                "type": "point",
                "position": [0.2, light_height, 0.1],
                "intensity": [2.0, 2.0, 2.0],
            }
        ],
        [
            {"name": "a", "to_world": look_at([0, 2.0, 2.0], [0, 0, 0]), "fov_y": 50.0},
            {"name": "b", "to_world": look_at([1.5, 1.8, -1.5], [0, 0, 0]), "fov_y": 45.0},
        ],
        size=size,
    )


def triangle_mesh(mesh: trimesh.Trimesh):
    """A drprep TriangleMesh from a trimesh, without going through a file."""
    from drprep_torch.scene import TriangleMesh

    faces = np.asarray(mesh.faces, np.int64)
    return TriangleMesh(np.asarray(mesh.vertices, float), faces, np.arange(len(faces)))


def memory_scene(objects: dict[str, trimesh.Trimesh], lights: list):
    """A Scene with objects and lights only (no cameras), for ray and lighting tests."""
    from drprep_torch.scene import Scene, SceneObject

    objs = [SceneObject(name, triangle_mesh(mesh)) for name, mesh in objects.items()]
    return Scene(objs, lights, [], [], [])


def area_light(mesh: trimesh.Trimesh, radiance, two_sided=False, occluder=True, name="panel"):
    from drprep_torch.scene import AreaLight

    return AreaLight(name, triangle_mesh(mesh), np.asarray(radiance, float), two_sided, occluder)


def point_light(position, intensity, name="bulb"):
    from drprep_torch.scene import PointLight

    return PointLight(name, np.asarray(position, float), np.asarray(intensity, float))
