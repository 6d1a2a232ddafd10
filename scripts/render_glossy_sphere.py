"""Render the glossy fixture: a rough-plastic sphere on a diffuse floor, seen by four cameras.

    python scripts/render_glossy_sphere.py [--alpha A --turn DEGREES --seed S --name NAME]

Mitsuba 3 (llvm_ad_rgb): an icosphere mesh with ``roughplastic`` (GGX, alpha 0.08) over a
diffuse floor, lit by an area light above and a point light to the side; four 128 x 128 views
on an arc, box pixel filter, path tracing (depth 4) at 8 spp (the noisy images) and 1024 spp
(the references). Writes ``data/glossy_sphere/`` (meshes, images, references, materials.json,
and the same scene as Mitsuba XML, ``scene.xml``, for fitting its roughness) and
``configs/glossy_sphere.yaml``. The highlight tests read it.

``--alpha`` sets the sphere's roughness, ``--turn`` swings the arc of cameras by that many
degrees about the vertical, ``--seed`` draws other noise and ``--name`` writes
``data/<name>`` and ``configs/<name>.yaml`` instead: a fresh glossy scene, to check a change
made after looking at this one.
"""

from __future__ import annotations

import argparse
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

SIZE, SPP, REFERENCE_SPP, FOV_Y = 128, 8, 1024, 40.0
ALPHA = 0.08
SPHERE_COLOUR = [0.2, 0.3, 0.6]
FLOOR_COLOUR = [0.6, 0.6, 0.6]
PANEL_RADIANCE = [20.0, 20.0, 20.0]
BULB = {"position": [1.5, 1.5, 1.0], "intensity": [6.0, 6.0, 6.0]}
ARC = (-40.0, -15.0, 10.0, 35.0)


def arc_cameras(turn: float = 0.0) -> dict[str, list[float]]:
    """Camera centres on an arc in front of the sphere (degrees about the vertical, swung by
    ``turn``), all looking at the origin."""
    return {
        f"cam{k}": [2.2 * math.sin(a), 0.9, 2.2 * math.cos(a)]
        for k, a in enumerate(np.radians(np.array(ARC) + turn))
    }


def write_xml(data: Path, cameras: dict[str, list[float]], alpha: float) -> None:
    """``data/scene.xml``: the rendered scene as Mitsuba XML, its meshes and sensors as
    rendered (a ``MitsubaRays`` fit of the sphere's roughness reads it)."""
    colour = lambda value: ", ".join(repr(float(v)) for v in value)  # noqa: E731
    sensors = "".join(
        f"""  <sensor type="perspective" id="{name}">
    <float name="fov" value="{FOV_Y:g}"/>
    <string name="fov_axis" value="y"/>
    <transform name="to_world">
      <lookat origin="{colour(origin)}" target="0, 0, 0" up="0, 1, 0"/>
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="{SIZE}"/>
      <integer name="height" value="{SIZE}"/>
      <string name="pixel_format" value="rgb"/>
      <string name="component_format" value="float32"/>
      <rfilter type="box"/>
    </film>
  </sensor>
"""
        for name, origin in cameras.items()
    )
    (data / "scene.xml").write_text(
        f"""<scene version="3.0.0">
  <integrator type="path">
    <integer name="max_depth" value="4"/>
  </integrator>
  <shape type="ply" id="sphere">
    <string name="filename" value="meshes/sphere.ply"/>
    <boolean name="face_normals" value="true"/>
    <bsdf type="roughplastic">
      <string name="distribution" value="ggx"/>
      <float name="alpha" value="{alpha:g}"/>
      <rgb name="diffuse_reflectance" value="{colour(SPHERE_COLOUR)}"/>
    </bsdf>
  </shape>
  <shape type="ply" id="floor">
    <string name="filename" value="meshes/floor.ply"/>
    <boolean name="face_normals" value="true"/>
    <bsdf type="diffuse">
      <rgb name="reflectance" value="{colour(FLOOR_COLOUR)}"/>
    </bsdf>
  </shape>
  <shape type="ply" id="panel">
    <string name="filename" value="meshes/panel.ply"/>
    <boolean name="face_normals" value="true"/>
    <bsdf type="diffuse">
      <rgb name="reflectance" value="0, 0, 0"/>
    </bsdf>
    <emitter type="area">
      <rgb name="radiance" value="{colour(PANEL_RADIANCE)}"/>
    </emitter>
  </shape>
  <emitter type="point" id="bulb">
    <point name="position" value="{colour(BULB["position"])}"/>
    <rgb name="intensity" value="{colour(BULB["intensity"])}"/>
  </emitter>
{sensors}</scene>
"""
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--alpha", type=float, default=ALPHA)
    parser.add_argument("--turn", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--name", default="glossy_sphere")
    args = parser.parse_args()
    cameras_at = arc_cameras(args.turn)
    mi = import_mitsuba("llvm_ad_rgb")
    data = ROOT / "data" / args.name
    for sub in ("meshes", "images", "reference"):
        (data / sub).mkdir(parents=True, exist_ok=True)
    meshes = {
        "sphere": trimesh.creation.icosphere(subdivisions=4, radius=0.5),
        "floor": trimesh.Trimesh(
            [[-2, -0.5, -2], [2, -0.5, -2], [2, -0.5, 2], [-2, -0.5, 2]], [[0, 2, 1], [0, 3, 2]]
        ),
        "panel": trimesh.Trimesh(
            [[-0.3, 2, -0.3], [0.3, 2, -0.3], [0.3, 2, 0.3], [-0.3, 2, 0.3]], [[0, 1, 2], [0, 2, 3]]
        ),  # its normals face down, onto the sphere
    }
    for name, mesh in meshes.items():
        mesh.export(data / "meshes" / f"{name}.ply", encoding="binary")

    def ply(name: str, bsdf: dict, **extra) -> dict:
        path = str(data / "meshes" / f"{name}.ply")
        return {"type": "ply", "filename": path, "face_normals": True, "bsdf": bsdf, **extra}

    rgb = lambda value: {"type": "rgb", "value": value}  # noqa: E731
    scene: dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 4},
        "sphere": ply(
            "sphere",
            {"type": "roughplastic", "distribution": "ggx", "alpha": args.alpha,
             "diffuse_reflectance": rgb(SPHERE_COLOUR)},
        ),
        "floor": ply("floor", {"type": "diffuse", "reflectance": rgb(FLOOR_COLOUR)}),
        "panel": ply(
            "panel",
            {"type": "diffuse", "reflectance": rgb([0.0, 0.0, 0.0])},
            emitter={"type": "area", "radiance": rgb(PANEL_RADIANCE)},
        ),
        "bulb": {"type": "point", "position": BULB["position"],
                 "intensity": rgb(BULB["intensity"])},
    }  # fmt: skip
    for name, origin in cameras_at.items():
        scene[name] = perspective_sensor(mi, origin, [0, 0, 0], SIZE, FOV_Y)
    loaded = mi.load_dict(scene)
    cameras = render_views(mi, loaded, cameras_at, args.name, SPP, REFERENCE_SPP, args.seed, FOV_Y)
    config = {
        "luminance_scale": 1.0,
        "objects": [
            {"name": n, "mesh": f"../data/{args.name}/meshes/{n}.ply"}
            for n in ("sphere", "floor")
        ],
        "lights": [
            {"name": "panel", "type": "area", "mesh": f"../data/{args.name}/meshes/panel.ply",
             "radiance": PANEL_RADIANCE},
            {"name": "bulb", "type": "point", **BULB},
        ],
        "cameras": {"convention": "mitsuba", "list": cameras},
    }  # fmt: skip
    header = (
        f"# Glossy sphere (roughplastic GGX {args.alpha:g}), written by"
        " scripts/render_glossy_sphere.py\n"
    )
    (ROOT / "configs" / f"{args.name}.yaml").write_text(
        header + yaml.safe_dump(config, sort_keys=False, width=100, default_flow_style=None)
    )
    materials = {
        "sphere": {
            "bsdf": "roughplastic",
            "alpha": args.alpha,
            "diffuse_reflectance": SPHERE_COLOUR,
        },
        "floor": {"bsdf": "diffuse", "reflectance": FLOOR_COLOUR},
    }
    (data / "materials.json").write_text(
        json.dumps({"spp": SPP, "reference_spp": REFERENCE_SPP, "objects": materials}, indent=2)
    )
    write_xml(data, cameras_at, args.alpha)
    print(f"wrote configs/{args.name}.yaml and {data.relative_to(ROOT)}/")


if __name__ == "__main__":
    main()
