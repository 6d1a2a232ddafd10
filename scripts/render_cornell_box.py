"""Render Mitsuba 3's Cornell box into a drprep_torch scene: meshes, EXRs and the YAML.

Every shape of ``mi.cornell_box()`` is exported as a world-space PLY, and Mitsuba renders a scene
built from exactly those PLYs (flat face normals), so the geometry drprep_torch traces is the
geometry the images were rendered from. Three 256x256 cameras look into the box; each gets a
noisy image (few samples per pixel) and a reference (many). A ``box`` pixel filter makes a pixel
exactly the radiance through its footprint.

    python scripts/render_cornell_box.py                       # path tracer -> data/cornell_box
    python scripts/render_cornell_box.py --integrator direct   # direct light -> ..._direct

Needs the ``render`` extra and, for the vectorised ``llvm_ad_rgb`` variant, a libLLVM (set
``DRJIT_LIBLLVM_PATH``; Debian's libllvm19 works, 15 does not).
"""

from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import trimesh
import yaml

from drprep_torch.imageio import write_exr

ROOT = Path(__file__).resolve().parents[1]

#: Mitsuba shape key -> drprep object name.
OBJECT_NAMES = {
    "floor": "floor",
    "ceiling": "ceiling",
    "back": "back_wall",
    "green-wall": "green_wall",
    "red-wall": "red_wall",
    "small-box": "short_box",
    "large-box": "tall_box",
}
LIGHT_KEY, LIGHT_NAME = "light", "ceiling_light"

#: (origin, target) of each camera; up is +y. cam0 is Mitsuba's own Cornell-box camera.
CAMERAS = {
    "cam0": ([0.0, 0.0, 3.9], [0.0, 0.0, 0.0]),
    "cam1": ([0.9, 0.35, 3.7], [0.0, -0.05, 0.0]),
    "cam2": ([-0.85, -0.3, 3.7], [0.0, 0.05, 0.0]),
}
FOV_Y = 39.3077


def shape_mesh(shape: dict) -> trimesh.Trimesh:
    """World-space triangles of a Mitsuba ``rectangle`` or ``cube`` with the same orientation."""
    matrix = np.array(shape["to_world"].matrix, dtype=np.float64)
    if shape["type"] == "rectangle":
        # Mitsuba's rectangle: [-1, 1]^2 in z = 0, normal +z.
        vertices = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
        faces = np.array([[0, 1, 2], [0, 2, 3]])
        mesh = trimesh.Trimesh(vertices, faces, process=False)
    elif shape["type"] == "cube":
        mesh = trimesh.creation.box(extents=[2.0, 2.0, 2.0])  # [-1, 1]^3, outward normals
    else:
        raise ValueError(f"unsupported shape type {shape['type']!r}")
    mesh.apply_transform(matrix)
    return mesh


def bsdf_reflectance(box: dict, shape: dict) -> list[float]:
    ref = shape["bsdf"]
    bsdf = box[ref["id"]] if ref.get("type") == "ref" else ref
    return [float(v) for v in bsdf["reflectance"]["value"]]


def build_render_scene(
    mi, box: dict, meshes_dir: Path, integrator: str, size: int, cameras: dict | None = None
) -> dict:
    """The Mitsuba scene of the exported meshes, seen by ``cameras`` (name -> (origin,
    target); default :data:`CAMERAS`)."""
    scene: dict = {"type": "scene"}
    for key, name in OBJECT_NAMES.items():
        scene[name] = {
            "type": "ply",
            "filename": str(meshes_dir / f"{name}.ply"),
            "face_normals": True,
            "bsdf": {
                "type": "diffuse",
                "reflectance": {"type": "rgb", "value": bsdf_reflectance(box, box[key])},
            },
        }
    light = box[LIGHT_KEY]
    scene[LIGHT_NAME] = {
        "type": "ply",
        "filename": str(meshes_dir / f"{LIGHT_NAME}.ply"),
        "face_normals": True,
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
        "emitter": {"type": "area", "radiance": light["emitter"]["radiance"]},
    }
    for name, (origin, target) in (cameras or CAMERAS).items():
        scene[name] = perspective_sensor(
            mi, origin, target, size, FOV_Y, near_clip=0.001, far_clip=100.0
        )
    if integrator == "path":
        scene["integrator"] = {"type": "path", "max_depth": 8}
    else:
        scene["integrator"] = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 1}
    return scene


def sensor_element(parent, origin, target, fov_y: float, size: str, floats=None, **attributes):
    """A perspective ``<sensor>`` under ``parent`` looking from ``origin`` at ``target`` (+y
    up), ``fov_y`` degrees on y, ``floats`` (name -> value) after it, a square ``hdrfilm`` of
    ``size`` pixels (a number or a ``$`` parameter) with a box filter."""
    sensor = ET.SubElement(parent, "sensor", type="perspective", **attributes)
    ET.SubElement(sensor, "float", name="fov", value=str(fov_y))
    ET.SubElement(sensor, "string", name="fov_axis", value="y")
    for key, value in (floats or {}).items():
        ET.SubElement(sensor, "float", name=key, value=value)
    transform = ET.SubElement(sensor, "transform", name="to_world")
    ET.SubElement(
        transform,
        "lookat",
        origin=", ".join(map(str, origin)),
        target=", ".join(map(str, target)),
        up="0, 1, 0",
    )
    film = ET.SubElement(sensor, "film", type="hdrfilm")
    for key in ("width", "height"):
        ET.SubElement(film, "integer", name=key, value=size)
    ET.SubElement(film, "rfilter", type="box")
    return sensor


def write_scene_xml(path: Path, box: dict, integrator: str, size: int) -> None:
    """The scene of :func:`build_render_scene` as a Mitsuba XML file beside its meshes
    (``meshes/<name>.ply``), shapes and sensors named by ``id``: the same scene for
    ``drprep preprocess scene.xml --images ...`` and for Mitsuba's own tools."""
    root = ET.Element("scene", version="3.0.0")
    if integrator == "path":
        ET.SubElement(
            ET.SubElement(root, "integrator", type="path"), "integer", name="max_depth", value="8"
        )
    else:
        direct = ET.SubElement(root, "integrator", type="direct")
        for key in ("emitter_samples", "bsdf_samples"):
            ET.SubElement(direct, "integer", name=key, value="1")

    def rgb(parent, name: str, value) -> None:
        ET.SubElement(parent, "rgb", name=name, value=", ".join(f"{float(v):.7g}" for v in value))

    for key, name in OBJECT_NAMES.items():
        shape = ET.SubElement(root, "shape", type="ply", id=name)
        ET.SubElement(shape, "string", name="filename", value=f"meshes/{name}.ply")
        ET.SubElement(shape, "boolean", name="face_normals", value="true")
        rgb(
            ET.SubElement(shape, "bsdf", type="diffuse"),
            "reflectance",
            bsdf_reflectance(box, box[key]),
        )
    light = ET.SubElement(root, "shape", type="ply", id=LIGHT_NAME)
    ET.SubElement(light, "string", name="filename", value=f"meshes/{LIGHT_NAME}.ply")
    ET.SubElement(light, "boolean", name="face_normals", value="true")
    rgb(ET.SubElement(light, "bsdf", type="diffuse"), "reflectance", [0.0, 0.0, 0.0])
    rgb(
        ET.SubElement(light, "emitter", type="area"),
        "radiance",
        box[LIGHT_KEY]["emitter"]["radiance"]["value"],
    )
    for name, (origin, target) in CAMERAS.items():
        clips = {"near_clip": "0.001", "far_clip": "100"}
        sensor = sensor_element(root, origin, target, FOV_Y, str(size), clips, id=name)
        ET.SubElement(
            ET.SubElement(sensor, "sampler", type="independent"),
            "integer",
            name="sample_count",
            value="8",
        )
    ET.indent(root)
    path.write_text(ET.tostring(root, encoding="unicode") + "\n")


def render(mi, scene, sensor: int, spp: int, seed: int, batch: int = 64) -> np.ndarray:
    """Mean of several renders of at most ``batch`` spp each (bounds the JIT's memory)."""
    total, done, index = None, 0, 0
    while done < spp:
        n = min(batch, spp - done)
        image = np.array(mi.render(scene, sensor=sensor, spp=n, seed=seed * 1000 + index))
        total = image * n if total is None else total + image * n
        done += n
        index += 1
    return (total / spp).astype(np.float32)


def perspective_sensor(mi, origin, target, size: int, fov_y: float, **extra) -> dict:
    """A Mitsuba perspective sensor looking from ``origin`` at ``target`` (+y up): a square
    float32 RGB film with a box pixel filter, the vertical field of view ``fov_y`` degrees;
    ``extra`` adds sensor parameters (clip planes)."""
    return {
        "type": "perspective",
        "fov": fov_y,
        "fov_axis": "y",
        **extra,
        "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=target, up=[0, 1, 0]),
        "film": {
            "type": "hdrfilm",
            "width": size,
            "height": size,
            "pixel_format": "rgb",
            "component_format": "float32",
            "rfilter": {"type": "box"},
        },
        "sampler": {"type": "independent"},
    }


def render_views(
    mi, scene, names, name: str, spp: int, reference_spp: int, seed: int, fov_y: float
) -> list[dict]:
    """Render every sensor of ``scene`` (``names``, in sensor order) into ``data/<name>/``: a
    noisy image at ``spp`` and a half-float reference at ``reference_spp``, seeded by
    ``seed`` and the sensor's index. Returns the scene YAML's camera entries."""
    data = ROOT / "data" / name
    cameras = []
    for index, cam_name in enumerate(names):
        noisy = render(mi, scene, index, spp, seed + index)
        reference = render(mi, scene, index, reference_spp, seed + 100 + index)
        write_exr(data / "images" / f"{cam_name}.exr", noisy)
        write_exr(data / "reference" / f"{cam_name}.exr", reference, half=True)
        to_world = np.array(scene.sensors()[index].world_transform().matrix, dtype=np.float64)
        cameras.append(
            {
                "name": cam_name,
                "image": f"../data/{name}/images/{cam_name}.exr",
                "reference": f"../data/{name}/reference/{cam_name}.exr",
                "to_world": [[round(float(v), 7) for v in row] for row in to_world.reshape(4, 4)],
                "fov_y": fov_y,
            }
        )
        print(f"{cam_name}: noisy {spp} spp, reference {reference_spp} spp")
    return cameras


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--integrator", choices=["path", "direct"], default="path")
    parser.add_argument("--spp", type=int, default=8, help="samples per pixel, noisy images")
    parser.add_argument("--ref-spp", type=int, default=1024, help="samples per pixel, references")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--variant", default="llvm_ad_rgb")
    parser.add_argument("--name", default=None, help="scene name (default by integrator)")
    args = parser.parse_args()
    if args.spp > 8:
        parser.error("the noisy images are meant to be noisy: --spp at most 8")
    if args.ref_spp < 1024:
        parser.error("references need at least 1024 spp")

    import mitsuba as mi

    mi.set_variant(args.variant)
    name = args.name or ("cornell_box" if args.integrator == "path" else "cornell_box_direct")
    data_dir = ROOT / "data" / name
    meshes_dir = data_dir / "meshes"
    meshes_dir.mkdir(parents=True, exist_ok=True)
    (data_dir / "images").mkdir(exist_ok=True)
    (data_dir / "reference").mkdir(exist_ok=True)

    box = mi.cornell_box()
    materials = {}
    for key, obj_name in {**OBJECT_NAMES, LIGHT_KEY: LIGHT_NAME}.items():
        shape_mesh(box[key]).export(meshes_dir / f"{obj_name}.ply", encoding="binary")
        if key != LIGHT_KEY:
            materials[obj_name] = {
                "bsdf": "diffuse",
                "reflectance": bsdf_reflectance(box, box[key]),
            }
    scene = mi.load_dict(build_render_scene(mi, box, meshes_dir, args.integrator, args.size))

    cameras = render_views(mi, scene, CAMERAS, name, args.spp, args.ref_spp, args.seed, FOV_Y)

    radiance = [float(v) for v in box[LIGHT_KEY]["emitter"]["radiance"]["value"]]
    config = {
        "luminance_scale": 1.0,
        "objects": [
            {"name": n, "mesh": f"../data/{name}/meshes/{n}.ply"} for n in OBJECT_NAMES.values()
        ],
        "lights": [
            {
                "name": LIGHT_NAME,
                "type": "area",
                "mesh": f"../data/{name}/meshes/{LIGHT_NAME}.ply",
                "radiance": radiance,
                "two_sided": False,
                "occluder": True,
            }
        ],
        "cameras": {"convention": "mitsuba", "list": cameras},
    }
    header = (
        f"# Mitsuba 3 Cornell box ({args.integrator} integrator, {args.spp} spp noisy, "
        f"{args.ref_spp} spp reference), written by scripts/render_cornell_box.py\n"
    )
    config_path = ROOT / "configs" / f"{name}.yaml"
    config_path.write_text(
        header + yaml.safe_dump(config, sort_keys=False, width=100, default_flow_style=None)
    )
    (data_dir / "materials.json").write_text(
        json.dumps(
            {
                "renderer": f"mitsuba {mi.__version__} ({args.variant})",
                "integrator": args.integrator,
                "spp": args.spp,
                "reference_spp": args.ref_spp,
                "objects": materials,
            },
            indent=2,
        )
        + "\n"
    )
    write_scene_xml(data_dir / "scene.xml", box, args.integrator, args.size)
    print(f"wrote {config_path.relative_to(ROOT)} and {data_dir.relative_to(ROOT)}/")


if __name__ == "__main__":
    main()
