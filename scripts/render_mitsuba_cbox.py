"""Write the meshes of ``data/mitsuba_cbox`` and render its images from its own XML.

    python scripts/render_mitsuba_cbox.py

``data/mitsuba_cbox/cbox.xml`` is a Cornell box written as published Mitsuba scenes are
(millimetres, OBJ meshes, ``<ref>`` BSDFs and emitter, unnamed sensors, included fragments):
the fixture of the importer's naming and of the preprocess-then-train flow. This script
exports Mitsuba's ``cornell_box()`` shapes as OBJ files in millimetres (turned half a turn
about +y, so the open side faces -z as in Mitsuba's own ``cbox``; every face with its own
vertices, so Mitsuba's smooth normals are the flat ones), then loads the XML as drprep does
(:func:`drprep_torch.mitsuba_loader.load_mitsuba_file`, ``res=96``) and renders every sensor
with the file's ``direct`` integrator: 8 spp noisy images and 1024 spp references, written
as ``images/sensor<i>.exr`` and ``reference/sensor<i>.exr``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from render_cornell_box import render, shape_mesh  # noqa: E402

from drprep_torch.imageio import write_exr  # noqa: E402
from drprep_torch.mitsuba_loader import import_mitsuba, load_mitsuba_file  # noqa: E402

DATA = ROOT / "data" / "mitsuba_cbox"
RES, SPP, REFERENCE_SPP, SEED = 96, 8, 1024, 7
#: ``cornell_box()`` key -> OBJ file stem (Mitsuba's ``cbox`` names).
MESHES = {
    "floor": "cbox_floor",
    "ceiling": "cbox_ceiling",
    "back": "cbox_back",
    "green-wall": "cbox_greenwall",
    "red-wall": "cbox_redwall",
    "small-box": "cbox_smallbox",
    "large-box": "cbox_largebox",
    "light": "cbox_luminaire",
}
#: From ``cornell_box()``'s [-1, 1]^3 to millimetres, [0, 556]^3, half a turn about +y.
TO_MILLIMETRES = np.array(
    [[-278.0, 0, 0, 278.0], [0, 278.0, 0, 278.0], [0, 0, -278.0, 278.0], [0, 0, 0, 1.0]]
)


def write_meshes(mi) -> None:
    box = mi.cornell_box()
    (DATA / "meshes").mkdir(parents=True, exist_ok=True)
    for key, stem in MESHES.items():
        mesh = shape_mesh(box[key])
        mesh.apply_transform(TO_MILLIMETRES)
        mesh.unmerge_vertices()
        text = trimesh.exchange.obj.export_obj(
            mesh, include_normals=False, include_color=False, include_texture=False, digits=6
        )
        (DATA / "meshes" / f"{stem}.obj").write_text(text)


def main() -> None:
    mi = import_mitsuba("llvm_ad_rgb")
    write_meshes(mi)
    scene = load_mitsuba_file(mi, DATA / "cbox.xml", {"res": RES})
    for index, sensor in enumerate(scene.sensors()):
        noisy = render(mi, scene, index, SPP, SEED + index)
        reference = render(mi, scene, index, REFERENCE_SPP, SEED + 100 + index)
        write_exr(DATA / "images" / f"{sensor.id()}.exr", noisy)
        write_exr(DATA / "reference" / f"{sensor.id()}.exr", reference, half=True)
        print(f"{sensor.id()}: {RES}x{RES}, noisy {SPP} spp, reference {REFERENCE_SPP} spp")


if __name__ == "__main__":
    main()
