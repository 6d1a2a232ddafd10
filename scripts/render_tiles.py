"""Write ``data/tiles`` (a second textured scene as Mitsuba XML) and render its images.

    python scripts/render_tiles.py [--seed S --jitter J --name NAME]

Made after the per-view stage's thresholds were fixed, to check them on textures they were
not tuned on: a floor of tiles with grout lines one to two pixels wide, a back wall of small
glyph-like marks, a rotated box of bricks, a box with a fine Mitsuba ``checkerboard`` and a
plain diffuse cylinder, lit by a point light and an area light placed differently from the
first textured scene's. Six unnamed sensors at 160^2; 8 spp noisy images and 1024 spp
references, as ``scripts/render_textured.py`` renders its fixture. ``--seed`` draws other
textures (tile tones, marks, bricks), ``--jitter`` moves the cameras by that standard
deviation (world units) and ``--name`` writes ``data/<name>`` instead: a fresh scene of the
same kind, to check a change made after looking at this one.
"""

from __future__ import annotations

import argparse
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
from render_textured import (  # noqa: E402
    bitmap_bsdf,
    box_with_uv,
    checker_bsdf,
    obj_with_uv,
    path_scene,
    plain_bsdf,
    quad,
    shape,
)

from drprep_torch.mitsuba_loader import import_mitsuba, load_mitsuba_file  # noqa: E402

RES, SPP, REFERENCE_SPP, SEED = 160, 8, 1024, 23
CAMERAS = [
    (0.3, 1.0, 3.0), (2.2, 1.3, 2.0), (-2.0, 1.6, 2.2), (0.6, 2.6, 2.0), (-0.9, 0.8, 2.9),
    (1.2, 0.7, 2.8),
]  # fmt: skip
TARGET = (0.0, 0.4, -0.1)
FOV_Y = 48.0


def tiles(size: int, rng: np.random.Generator) -> np.ndarray:
    """``(size, size, 3) uint8``: square tiles of two glazes, each tile's tone a little off,
    between dark grout lines."""
    v, u = np.mgrid[0:size, 0:size] / size
    n = 8
    i, j = (u * n).astype(int), (v * n).astype(int)
    tone = 0.85 + 0.15 * rng.random((n, n))[j, i]
    glaze = np.where((i + j) % 2 == 0, 1.0, 0.0)[..., None]
    colour = glaze * np.array([0.75, 0.72, 0.62]) + (1 - glaze) * np.array([0.35, 0.45, 0.55])
    colour = colour * tone[..., None]
    grout = ((u * n) % 1.0 < 0.04) | ((v * n) % 1.0 < 0.04)
    colour[grout] = (0.12, 0.11, 0.1)
    return (np.clip(colour, 0, 1) * 255).astype(np.uint8)


def glyphs(size: int, rng: np.random.Generator) -> np.ndarray:
    """``(size, size, 3) uint8``: rows of small dark marks on a pale ground, like print."""
    colour = np.empty((size, size, 3))
    colour[:] = (0.82, 0.8, 0.72)
    for row in range(6, size - 8, 12):
        col = 4
        while col < size - 8:
            w, h = rng.integers(2, 6), rng.integers(4, 8)
            if rng.random() < 0.85:
                colour[row : row + h, col : col + w] = (0.1, 0.1, 0.18)
            col += w + rng.integers(2, 4)
    return (colour * 255).astype(np.uint8)


def bricks(size: int, rng: np.random.Generator) -> np.ndarray:
    """``(size, size, 3) uint8``: offset rows of red bricks with light mortar."""
    v, u = np.mgrid[0:size, 0:size] / size
    rows = 8
    r = (v * rows).astype(int)
    shifted = u * 4 + 0.5 * (r % 2)
    b = shifted.astype(int)
    tone = 0.8 + 0.2 * rng.random((rows, 6))[r, b % 6]
    colour = np.stack([0.62 * tone, 0.22 * tone, 0.14 * tone], -1)
    mortar = ((v * rows) % 1.0 < 0.1) | (shifted % 1.0 < 0.05)
    colour[mortar] = (0.7, 0.68, 0.62)
    return (np.clip(colour, 0, 1) * 255).astype(np.uint8)


def write_scene(data: Path, seed: int, jitter: float) -> None:
    rng = np.random.default_rng(seed)
    for folder in ("meshes", "textures", "images", "reference"):
        (data / folder).mkdir(parents=True, exist_ok=True)
    for name, image in (("tiles", tiles(256, rng)), ("glyphs", glyphs(256, rng)),
                        ("bricks", bricks(256, rng))):  # fmt: skip
        Image.fromarray(image).save(data / "textures" / f"{name}.png")
    brick_box, brick_uv = box_with_uv((-0.5, 0.35, -0.3), (0.5, 0.7, 0.5))
    turn = trimesh.transformations.rotation_matrix(0.5, (0, 1, 0), (-0.5, 0, -0.3))
    brick_box.apply_transform(turn)
    parts = {
        "floor": quad((-1.6, 0, 1.6), (3.2, 0, 0), (0, 0, -3.2)),
        "wall": quad((-1.6, 0, -1.1), (3.2, 0, 0), (0, 2.2, 0)),
        "bricks": (brick_box, brick_uv),
        "checker": box_with_uv((0.55, 0.2, 0.35), (0.4, 0.4, 0.4)),
        "light": quad((0.6, 2.3, 0.2), (0, 0, -0.6), (0.6, 0, 0)),  # facing down
    }
    for name, (mesh, uv) in parts.items():
        (data / "meshes" / f"{name}.obj").write_text(obj_with_uv(mesh, uv))
    column = trimesh.creation.cylinder(radius=0.18, height=0.9, sections=48)
    column.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    column.apply_translation((0.2, 0.45, -0.6))
    column.export(data / "meshes" / "column.ply")
    cameras = np.asarray(CAMERAS) + jitter * rng.standard_normal((len(CAMERAS), 3))
    (data / "scene.xml").write_text(scene_xml(cameras))


def scene_xml(cameras) -> str:
    root = path_scene(RES)
    shape(root, "meshes/floor.obj", bitmap_bsdf("textures/tiles.png", 1.0))
    shape(root, "meshes/wall.obj", bitmap_bsdf("textures/glyphs.png", 1.0))
    shape(root, "meshes/bricks.obj", bitmap_bsdf("textures/bricks.png", 1.0))
    shape(root, "meshes/checker.obj", checker_bsdf("0.2, 0.5, 0.7", "0.8, 0.75, 0.6", "6"))
    column = shape(root, "meshes/column.ply", plain_bsdf("0.5, 0.6, 0.45"), kind="ply")
    # Flat facets, as drprep's geometric normals see them: a PLY without normals gets smooth
    # vertex normals in Mitsuba, which bend the cap's across its rim and render it black.
    ET.SubElement(column, "boolean", name="face_normals", value="true")
    light = shape(root, "meshes/light.obj")
    emitter = ET.SubElement(light, "emitter", type="area")
    ET.SubElement(emitter, "rgb", name="radiance", value="12, 11.5, 11")
    point = ET.SubElement(root, "emitter", type="point")
    ET.SubElement(point, "point", name="position", x="-1.3", y="1.8", z="1.4")
    ET.SubElement(point, "rgb", name="intensity", value="3, 2.9, 2.7")
    for origin in cameras:
        sensor_element(root, tuple(float(v) for v in origin), TARGET, FOV_Y, "$res")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--jitter", type=float, default=0.0)
    parser.add_argument("--name", default="tiles")
    args = parser.parse_args()
    data = ROOT / "data" / args.name
    write_scene(data, args.seed, args.jitter)
    mi = import_mitsuba("llvm_ad_rgb")
    scene = load_mitsuba_file(mi, data / "scene.xml")
    names = [sensor.id() for sensor in scene.sensors()]
    render_views(mi, scene, names, data.name, SPP, REFERENCE_SPP, args.seed, FOV_Y)


if __name__ == "__main__":
    main()
