"""Every Mitsuba material loads, and its record names its type, parameters, nested BSDFs and
textures (file, filtering, uv transform, resolution) without their texels."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from PIL import Image

from drprep_torch import DRPoints, load_scene, preprocess
from drprep_torch.cli import main
from drprep_torch.imageio import write_exr

BITMAP = (
    '<texture type="bitmap" name="{name}"><string name="filename" value="wood.png"/>{extra}'
    "</texture>"
)
SCALE_UV = '<transform name="to_uv"><scale x="2" y="3"/></transform>'
NEAREST = '<string name="filter_type" value="nearest"/>'
RAW = '<boolean name="raw" value="true"/>'


def _bitmap(name: str, extra: str = "") -> str:
    return BITMAP.format(name=name, extra=extra)


#: family: (the BSDF, what its record holds: (path in the record, value)).
FAMILIES = {
    "bitmap, nearest, to_uv": (
        f'<bsdf type="diffuse">{_bitmap("reflectance", SCALE_UV + NEAREST)}</bsdf>',
        [
            ("type", "diffuse"),
            ("textures.reflectance.type", "bitmap"),
            ("textures.reflectance.file", "wood.png"),
            ("textures.reflectance.resolution", [6, 8]),
            ("textures.reflectance.filter", "nearest"),
            ("textures.reflectance.wrap", "repeat"),
            ("textures.reflectance.parameters.to_uv", [[2, 0, 0], [0, 3, 0], [0, 0, 1]]),
        ],
    ),
    "checkerboard": (
        '<bsdf type="diffuse"><texture type="checkerboard" name="reflectance">'
        '<rgb name="color0" value="0.2"/><rgb name="color1" value="0.7"/></texture></bsdf>',
        [
            ("textures.reflectance.type", "checkerboard"),
            ("textures.reflectance.parameters.color0.value", 0.2),
            ("textures.reflectance.parameters.color1.value", 0.7),
        ],
    ),
    "mesh attribute": (
        '<bsdf type="diffuse"><texture type="mesh_attribute" name="reflectance">'
        '<string name="name" value="vertex_color"/></texture></bsdf>',
        [
            ("textures.reflectance.type", "mesh_attribute"),
            ("textures.reflectance.attribute", "vertex_color"),
        ],
    ),
    "twosided": (
        '<bsdf type="twosided"><bsdf type="roughplastic"><float name="alpha" value="0.2"/>'
        "</bsdf></bsdf>",
        [
            ("type", "twosided"),
            ("bsdfs.brdf_0", "roughplastic"),
            ("parameters.brdf_0.alpha", 0.2),
        ],
    ),
    "blendbsdf with a textured weight": (
        f'<bsdf type="blendbsdf">{_bitmap("weight")}<bsdf type="diffuse"/>'
        '<bsdf type="conductor"/></bsdf>',
        [
            ("bsdfs.bsdf_0", "diffuse"),
            ("bsdfs.bsdf_1", "conductor"),
            ("textures.weight.type", "bitmap"),
            ("textures.weight.filter", "bilinear"),
        ],
    ),
    "mask": (
        f'<bsdf type="mask">{_bitmap("opacity")}<bsdf type="diffuse"/></bsdf>',
        [("type", "mask"), ("textures.opacity.file", "wood.png")],
    ),
    "bumpmap": (
        f'<bsdf type="bumpmap">{_bitmap("arg", RAW)}<bsdf type="roughconductor"/></bsdf>',
        [
            ("type", "bumpmap"),
            ("bsdfs.nested_bsdf", "roughconductor"),
            ("textures.nested_texture.type", "bitmap"),
        ],
    ),
    "normalmap": (
        f'<bsdf type="normalmap">{_bitmap("normalmap", RAW)}<bsdf type="diffuse"/></bsdf>',
        [("type", "normalmap"), ("textures.normalmap.resolution", [6, 8])],
    ),
    "spectrum": (
        '<bsdf type="roughplastic"><spectrum name="diffuse_reflectance" '
        'value="400:0.1, 500:0.5, 600:0.9, 700:0.9"/></bsdf>',
        [("type", "roughplastic")],
    ),
    "principled": (
        '<bsdf type="principled"><rgb name="base_color" value="0.3, 0.4, 0.5"/>'
        '<float name="roughness" value="0.25"/></bsdf>',
        [("parameters.base_color.value", [0.3, 0.4, 0.5]), ("parameters.roughness.value", 0.25)],
    ),
}


def _scene(folder, bsdf: str):
    """A coloured square carrying ``bsdf`` under a point light, one sensor and its image."""
    (folder / "images").mkdir(parents=True, exist_ok=True)
    # An ASCII PLY with a float colour per vertex (Mitsuba's "vertex_color" attribute).
    header = ["ply", "format ascii 1.0", "element vertex 4"]
    header += [f"property float {p}" for p in ("x", "y", "z", "red", "green", "blue")]
    header += ["element face 2", "property list uchar int vertex_indices", "end_header"]
    vertices = ["-1 -1 0 1 0 0", "1 -1 0 0 1 0", "1 1 0 0 0 1", "-1 1 0 1 1 1"]
    (folder / "square.ply").write_text("\n".join([*header, *vertices, "3 0 1 2", "3 0 2 3", ""]))
    rng = np.random.default_rng(0)
    Image.fromarray((rng.random((8, 6, 3)) * 255).astype(np.uint8)).save(folder / "wood.png")
    write_exr(folder / "images" / "cam.exr", np.full((24, 32, 3), 0.1, np.float32))
    text = f"""<scene version="3.0.0">
    <shape type="ply" id="square"><string name="filename" value="square.ply"/>{bsdf}</shape>
    <emitter type="point"><point name="position" x="0" y="0" z="2"/></emitter>
    <sensor type="perspective" id="cam"><float name="fov" value="60"/>
      <transform name="to_world"><lookat origin="0, 0, 3" target="0, 0, 0" up="0, 1, 0"/>
      </transform>
      <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="24"/>
        <rfilter type="box"/></film>
    </sensor></scene>"""
    (folder / "scene.xml").write_text(textwrap.dedent(text))
    return folder / "scene.xml", str(folder / "images" / "{name}.exr")


def _at(record: dict, path: str):
    """``record`` at a dotted ``path`` whose keys may hold dots (``parameters.brdf_0.alpha``):
    the longest key that matches at each level."""
    node, rest = record, path
    while rest:
        key = max((k for k in node if rest == k or rest.startswith(f"{k}.")), key=len)
        node, rest = node[key], rest[len(key) + 1 :]
    return node


@pytest.mark.parametrize("family", list(FAMILIES))
def test_every_material_family_loads_with_its_record(mi, tmp_path, family):
    bsdf, expected = FAMILIES[family]
    xml, images = _scene(tmp_path, bsdf)
    (square,) = load_scene(xml, images).objects
    record = square.material
    assert json.loads(json.dumps(record)) == record  # plain JSON, as a points file keeps it
    assert "texture (" not in json.dumps(record) and "Tensor" not in json.dumps(record)
    for path, value in expected:
        found = _at(record, path)
        if isinstance(value, str):
            assert found == value, (path, found)
        else:
            np.testing.assert_allclose(found, value, rtol=1e-6, err_msg=path)


def test_a_spectrum_is_recorded_as_the_rgb_mitsuba_renders_with(mi, tmp_path):
    xml, images = _scene(tmp_path, FAMILIES["spectrum"][0])
    (square,) = load_scene(xml, images).objects
    rgb = _at(square.material, "parameters.diffuse_reflectance.value")
    assert len(rgb) == 3 and rgb[0] > rgb[2]  # a reddish spectrum: more red than blue


def test_a_textured_scene_runs_end_to_end_and_its_texture_is_an_input(mi, tmp_path, capsys):
    xml, images = _scene(tmp_path / "scene", FAMILIES["bitmap, nearest, to_uv"][0])
    out = tmp_path / "out"
    assert main(["preprocess", str(xml), "--images", images, "--out", str(out)]) == 0
    points = DRPoints.load(out / "points.safetensors")
    assert points.info.materials["square"]["textures"]["reflectance"]["file"] == "wood.png"
    capsys.readouterr()
    # A texture inside a previous output named by --out: refused, the texture kept.
    (out / "textures").mkdir()
    (tmp_path / "scene" / "wood.png").rename(out / "textures" / "wood.png")
    xml.write_text(xml.read_text().replace('value="wood.png"', f'value="{out}/textures/wood.png"'))
    assert main(["preprocess", str(xml), "--images", images, "--out", str(out)]) == 2
    assert f"holds the scene's input {out / 'textures' / 'wood.png'}" in capsys.readouterr().err
    assert (out / "textures" / "wood.png").is_file()


def test_preprocessing_a_scene_with_every_family_keeps_the_records(mi, tmp_path):
    bsdf = FAMILIES["blendbsdf with a textured weight"][0]
    xml, images = _scene(tmp_path, bsdf)
    points = preprocess(load_scene(xml, images), progress=False)
    assert points.info.materials["square"]["bsdfs"] == {
        "bsdf_0": "diffuse",
        "bsdf_1": "conductor",
    }


def test_the_textured_fixture_names_the_textures_it_is_rendered_with(mi):
    from .conftest import ROOT

    scene = load_scene(ROOT / "configs" / "textured.yaml")
    records = {o.name: o.material for o in scene.objects}
    assert sorted(records) == ["ball", "box", "floor", "wall"]
    assert records["floor"]["textures"]["reflectance"]["file"] == "wood.png"
    assert records["wall"]["textures"]["reflectance"]["resolution"] == [256, 256]
    assert records["box"]["textures"]["reflectance"]["type"] == "checkerboard"
    assert "textures" not in records["ball"]
    textures = ROOT / "data" / "textured" / "textures"
    assert {textures / "wood.png", textures / "stripes.png"} <= set(scene.files)


def test_a_bitmaps_texel_is_recorded_as_its_length_on_the_mesh(mi):
    """The floor is 3 m square with one copy of its 256-texel bitmap per unit of uv and a
    ``to_uv`` scale of 1.5; the wall is 3 m by 2 m with one copy, so its texel's length is
    the square root of its area."""
    from .conftest import ROOT

    scene = load_scene(ROOT / "configs" / "textured.yaml")
    records = {o.name: o.material for o in scene.objects}
    floor = records["floor"]["textures"]["reflectance"]["texel_size"]
    wall = records["wall"]["textures"]["reflectance"]["texel_size"]
    assert floor == pytest.approx(3.0 / (1.5 * 256), rel=1e-9)
    assert wall == pytest.approx((6.0 / 256**2) ** 0.5, rel=1e-9)
    assert "texel_size" not in records["box"]["textures"]["reflectance"]  # procedural
