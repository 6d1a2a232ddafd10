"""Render the diffuse still life: a ball, a block and a pillar on a floor before a wall.

    python scripts/render_still_life.py

Mitsuba 3 (llvm_ad_rgb): five diffuse meshes (curved, flat and faceted, each its own colour)
lit by a rectangular area light above (soft shadows) and a point light to the side (hard
shadows); four 160 x 160 views on an arc, box pixel filter, path tracing (depth 4) at 8 spp
(the noisy images) and 1024 spp (the references). Writes ``data/still_life/`` (meshes, images,
references, materials.json) and ``configs/still_life.yaml``: the denoising benchmark's second
scene.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import trimesh
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from render_cornell_box import perspective_sensor, render_views  # noqa: E402

from drprep_torch.mitsuba_loader import import_mitsuba  # noqa: E402

SIZE, SPP, REFERENCE_SPP, FOV_Y = 160, 8, 1024, 45.0
COLOURS = {
    "floor": [0.55, 0.55, 0.55],
    "wall": [0.5, 0.45, 0.35],
    "ball": [0.7, 0.35, 0.15],
    "block": [0.2, 0.3, 0.7],
    "pillar": [0.3, 0.6, 0.3],
}
PANEL_RADIANCE = [12.0, 12.0, 11.0]
BULB = {"position": [-1.6, 1.8, 1.4], "intensity": [4.0, 3.6, 3.0]}
TARGET = [0.0, 0.35, -0.2]
#: Camera centres on an arc in front of the objects, all looking at TARGET.
CAMERAS = {
    f"cam{k}": [3.0 * math.sin(a), 1.3, 3.0 * math.cos(a) - 0.2]
    for k, a in enumerate(np.radians([-45.0, -15.0, 15.0, 40.0]))
}


def meshes() -> dict[str, trimesh.Trimesh]:
    """World-space meshes, y up, the floor at y = 0; the panel's normals face down."""
    floor = trimesh.Trimesh(
        [[-2.5, 0, -1.5], [2.5, 0, -1.5], [2.5, 0, 2.5], [-2.5, 0, 2.5]], [[0, 2, 1], [0, 3, 2]]
    )
    wall = trimesh.Trimesh(
        [[-2.5, 0, -1.5], [2.5, 0, -1.5], [2.5, 2.5, -1.5], [-2.5, 2.5, -1.5]],
        [[0, 1, 2], [0, 2, 3]],
    )
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    ball.apply_translation([-0.55, 0.4, 0.15])
    block = trimesh.creation.box(extents=[0.6, 0.6, 0.6])
    block.apply_transform(trimesh.transformations.rotation_matrix(math.radians(30), [0, 1, 0]))
    block.apply_translation([0.6, 0.3, -0.1])
    pillar = trimesh.creation.cylinder(radius=0.2, height=1.0, sections=48)
    pillar.apply_transform(trimesh.transformations.rotation_matrix(math.radians(-90), [1, 0, 0]))
    pillar.apply_translation([0.0, 0.5, -0.85])
    panel = trimesh.Trimesh(
        [[-0.1, 2.4, 0.25], [0.7, 2.4, 0.25], [0.7, 2.4, 0.75], [-0.1, 2.4, 0.75]],
        [[0, 1, 2], [0, 2, 3]],
    )
    return {"floor": floor, "wall": wall, "ball": ball, "block": block, "pillar": pillar,
            "panel": panel}  # fmt: skip


def main() -> None:
    mi = import_mitsuba("llvm_ad_rgb")
    data = ROOT / "data" / "still_life"
    for sub in ("meshes", "images", "reference"):
        (data / sub).mkdir(parents=True, exist_ok=True)
    for name, mesh in meshes().items():
        mesh.export(data / "meshes" / f"{name}.ply", encoding="binary")

    def ply(name: str, bsdf: dict, **extra) -> dict:
        path = str(data / "meshes" / f"{name}.ply")
        return {"type": "ply", "filename": path, "face_normals": True, "bsdf": bsdf, **extra}

    rgb = lambda value: {"type": "rgb", "value": value}  # noqa: E731
    scene: dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 4},
        **{n: ply(n, {"type": "diffuse", "reflectance": rgb(c)}) for n, c in COLOURS.items()},
        "panel": ply(
            "panel",
            {"type": "diffuse", "reflectance": rgb([0.0, 0.0, 0.0])},
            emitter={"type": "area", "radiance": rgb(PANEL_RADIANCE)},
        ),
        "bulb": {"type": "point", "position": BULB["position"],
                 "intensity": rgb(BULB["intensity"])},
    }  # fmt: skip
    for name, origin in CAMERAS.items():
        scene[name] = perspective_sensor(mi, origin, TARGET, SIZE, FOV_Y)
    loaded = mi.load_dict(scene)
    cameras = render_views(mi, loaded, CAMERAS, "still_life", SPP, REFERENCE_SPP, 0, FOV_Y)
    config = {
        "luminance_scale": 1.0,
        "objects": [
            {"name": n, "mesh": f"../data/still_life/meshes/{n}.ply"} for n in COLOURS
        ],
        "lights": [
            {"name": "panel", "type": "area", "mesh": "../data/still_life/meshes/panel.ply",
             "radiance": PANEL_RADIANCE},
            {"name": "bulb", "type": "point", **BULB},
        ],
        "cameras": {"convention": "mitsuba", "list": cameras},
    }  # fmt: skip
    header = "# Diffuse still life (area and point lights), by scripts/render_still_life.py\n"
    (ROOT / "configs" / "still_life.yaml").write_text(
        header + yaml.safe_dump(config, sort_keys=False, width=100, default_flow_style=None)
    )
    materials = {n: {"bsdf": "diffuse", "reflectance": c} for n, c in COLOURS.items()}
    (data / "materials.json").write_text(
        json.dumps({"spp": SPP, "reference_spp": REFERENCE_SPP, "objects": materials}, indent=2)
    )
    print(f"wrote configs/still_life.yaml and {data.relative_to(ROOT)}/")


if __name__ == "__main__":
    main()
