"""Write ``data/textured`` (a textured scene as Mitsuba XML) and render its images.

    python scripts/render_textured.py

The fixture of texture-preserving denoising: a floor with a wood-like bitmap (grain lines and
knots one to four pixels wide in the views), a back wall with a bitmap of stripes and dots, a
box with Mitsuba's procedural ``checkerboard``, and a plain diffuse ball, lit by an area light
and a point light. The script writes the meshes (OBJ with texture coordinates), the two
bitmaps (PNG, generated here from a seed) and ``scene.xml`` with five unnamed sensors, then
renders every sensor with Mitsuba's path tracer: 8 spp noisy images and 1024 spp references
(``images/sensor<i>.exr``, ``reference/sensor<i>.exr``); ``configs/textured.yaml`` names them.
Rendering again gives the committed images to within float rounding (a few pixels in a
thousand differ in their last bits: the path tracer's threads sum in varying order).
"""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from render_cornell_box import render_views, sensor_element  # noqa: E402

from drprep_torch.mitsuba_loader import import_mitsuba, load_mitsuba_file  # noqa: E402

DATA = ROOT / "data" / "textured"
RES, SPP, REFERENCE_SPP, SEED = 192, 8, 1024, 11
#: Camera centres (the scene spans [-1, 1] on x and z, the floor at y = 0), all looking at
#: the box's top corner region.
CAMERAS = [(0.0, 1.2, 3.2), (1.9, 1.5, 2.6), (-1.9, 1.4, 2.7), (0.9, 2.4, 2.4), (-0.8, 0.7, 3.0)]
TARGET = (0.0, 0.45, 0.0)
FOV_Y = 45.0


def wood(size: int, rng: np.random.Generator) -> np.ndarray:
    """``(size, size, 3) uint8``: warm grain lines along u, a few dark knots, in sRGB."""
    v, u = np.mgrid[0:size, 0:size] / size
    warp = 0.02 * np.sin(2 * math.pi * (3 * u + rng.random())) + 0.01 * np.sin(2 * math.pi * 11 * u)
    rings = np.sin(2 * math.pi * 40 * (v + warp)) > 0.55  # thin dark lines
    tone = 0.55 + 0.15 * np.sin(2 * math.pi * (5 * v + 2 * warp))
    for cx, cy in rng.random((4, 2)):
        tone = np.where((u - cx) ** 2 + ((v - cy) * 1.6) ** 2 < 0.0012, 0.18, tone)
    tone = np.where(rings, tone * 0.45, tone)
    rgb = np.stack([tone, tone * 0.68, tone * 0.42], axis=-1)
    return (np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def stripes_and_dots(size: int) -> np.ndarray:
    """``(size, size, 3) uint8``: vertical stripes of three widths and a grid of dots."""
    v, u = np.mgrid[0:size, 0:size] / size
    colour = np.empty((size, size, 3))
    colour[:] = (0.8, 0.8, 0.75)
    band = (u * 24).astype(int)
    width = np.array([0.5, 0.25, 0.12])[band % 3]
    stripe = (u * 24) % 1.0 < width
    colour[stripe] = (0.15, 0.3, 0.65)
    dots = ((u * 16) % 1.0 - 0.5) ** 2 + ((v * 16) % 1.0 - 0.5) ** 2 < 0.03
    colour[dots & (v > 0.5)] = (0.75, 0.15, 0.1)
    return (colour * 255).astype(np.uint8)


def obj_with_uv(mesh: trimesh.Trimesh, uv: np.ndarray) -> str:
    """An OBJ file's text: positions, one texture coordinate per vertex, faces ``v/vt``."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in face) for face in mesh.faces]
    return "\n".join(lines) + "\n"


def quad(corner, edge_u, edge_v) -> tuple[trimesh.Trimesh, np.ndarray]:
    corner, edge_u, edge_v = (np.asarray(a, float) for a in (corner, edge_u, edge_v))
    vertices = [corner, corner + edge_u, corner + edge_u + edge_v, corner + edge_v]
    mesh = trimesh.Trimesh(vertices, [[0, 1, 2], [0, 2, 3]], process=False)
    return mesh, np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)


def box_with_uv(centre, size) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A box whose every face has its own vertices and the unit square as its texture."""
    box = trimesh.creation.box(extents=size)
    box.apply_translation(centre)
    box.unmerge_vertices()
    uv = np.zeros((len(box.vertices), 2))
    for f, face in enumerate(box.faces):
        normal = box.face_normals[f]
        axes = [i for i in range(3) if abs(normal[i]) < 0.5]
        corners = box.vertices[face][:, axes]
        low, high = box.vertices[:, axes].min(0), box.vertices[:, axes].max(0)
        uv[face] = (corners - low) / (high - low)
    return box, uv


def write_scene() -> None:
    rng = np.random.default_rng(SEED)
    for folder in ("meshes", "textures", "images", "reference"):
        (DATA / folder).mkdir(parents=True, exist_ok=True)
    Image.fromarray(wood(256, rng)).save(DATA / "textures" / "wood.png")
    Image.fromarray(stripes_and_dots(256)).save(DATA / "textures" / "stripes.png")
    parts = {
        "floor": quad((-1.5, 0, 1.5), (3, 0, 0), (0, 0, -3)),
        "wall": quad((-1.5, 0, -1.0), (3, 0, 0), (0, 2, 0)),
        "box": box_with_uv((0.45, 0.3, -0.2), (0.6, 0.6, 0.6)),
        "light": quad((-0.4, 2.2, 0.9), (0, 0, -0.8), (0.8, 0, 0)),  # facing down
    }
    for name, (mesh, uv) in parts.items():
        (DATA / "meshes" / f"{name}.obj").write_text(obj_with_uv(mesh, uv))
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    ball.apply_translation((-0.55, 0.3, 0.35))
    ball.export(DATA / "meshes" / "ball.ply")
    (DATA / "scene.xml").write_text(scene_xml())


def path_scene(res: int) -> ET.Element:
    """A ``<scene>`` with a ``res`` default and a path tracer of depth 4."""
    root = ET.Element("scene", version="3.0.0")
    ET.SubElement(root, "default", name="res", value=str(res))
    integrator = ET.SubElement(root, "integrator", type="path")
    ET.SubElement(integrator, "integer", name="max_depth", value="4")
    return root


def shape(root, file: str, bsdf: ET.Element | None = None, kind: str = "obj") -> ET.Element:
    """A ``<shape>`` of a mesh file under ``root``, with its BSDF."""
    element = ET.SubElement(root, "shape", type=kind)
    ET.SubElement(element, "string", name="filename", value=file)
    if bsdf is not None:
        element.append(bsdf)
    return element


def bitmap_bsdf(file: str, scale: float) -> ET.Element:
    """A diffuse BSDF whose reflectance is a bitmap, its uv scaled by ``scale``."""
    bsdf = ET.Element("bsdf", type="diffuse")
    texture = ET.SubElement(bsdf, "texture", type="bitmap", name="reflectance")
    ET.SubElement(texture, "string", name="filename", value=file)
    uv = ET.SubElement(texture, "transform", name="to_uv")
    ET.SubElement(uv, "scale", x=str(scale), y=str(scale))
    return bsdf


def checker_bsdf(color0: str, color1: str, scale: str) -> ET.Element:
    """A diffuse BSDF whose reflectance is Mitsuba's ``checkerboard``."""
    bsdf = ET.Element("bsdf", type="diffuse")
    texture = ET.SubElement(bsdf, "texture", type="checkerboard", name="reflectance")
    ET.SubElement(texture, "rgb", name="color0", value=color0)
    ET.SubElement(texture, "rgb", name="color1", value=color1)
    uv = ET.SubElement(texture, "transform", name="to_uv")
    ET.SubElement(uv, "scale", x=scale, y=scale)
    return bsdf


def plain_bsdf(reflectance: str) -> ET.Element:
    """A diffuse BSDF of one RGB reflectance."""
    bsdf = ET.Element("bsdf", type="diffuse")
    ET.SubElement(bsdf, "rgb", name="reflectance", value=reflectance)
    return bsdf


def scene_xml() -> str:
    root = path_scene(RES)
    shape(root, "meshes/floor.obj", bitmap_bsdf("textures/wood.png", 1.5))
    shape(root, "meshes/wall.obj", bitmap_bsdf("textures/stripes.png", 1.0))
    shape(root, "meshes/box.obj", checker_bsdf("0.75, 0.7, 0.2", "0.1, 0.25, 0.15", "4"))
    shape(root, "meshes/ball.ply", plain_bsdf("0.6, 0.55, 0.5"), kind="ply")
    light = shape(root, "meshes/light.obj")
    emitter = ET.SubElement(light, "emitter", type="area")
    ET.SubElement(emitter, "rgb", name="radiance", value="9, 8.5, 8")
    point = ET.SubElement(root, "emitter", type="point")
    ET.SubElement(point, "point", name="position", x="1.4", y="1.6", z="1.2")
    ET.SubElement(point, "rgb", name="intensity", value="2.5, 2.5, 2.5")
    for origin in CAMERAS:
        sensor_element(root, origin, TARGET, FOV_Y, "$res")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def main() -> None:
    write_scene()
    mi = import_mitsuba("llvm_ad_rgb")
    scene = load_mitsuba_file(mi, DATA / "scene.xml")
    names = [sensor.id() for sensor in scene.sensors()]
    render_views(mi, scene, names, DATA.name, SPP, REFERENCE_SPP, SEED, FOV_Y)


if __name__ == "__main__":
    main()
