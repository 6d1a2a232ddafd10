"""Mitsuba XML scenes: read by Mitsuba itself, equal to the YAML route, refused elements named."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
import torch
import yaml
from PIL import Image

from drprep_torch import DRPoints, load_scene, preprocess
from drprep_torch.cli import main
from drprep_torch.errors import InputError
from drprep_torch.imageio import write_exr
from drprep_torch.scene import DirectionalLight
from drprep_torch.stages.formation import FormationConfig, form_points

from .conftest import ROOT
from .scenes import quad

FIXTURE = ROOT / "data" / "cornell_box_direct"
XML = FIXTURE / "scene.xml"
IMAGES = str(FIXTURE / "images" / "{name}.exr")
#: A Cornell box written as published Mitsuba scenes are (scripts/render_mitsuba_cbox.py).
CBOX = ROOT / "data" / "mitsuba_cbox"
CBOX_IMAGES = str(CBOX / "images" / "{name}.exr")


def test_xml_scene_is_the_shipped_yaml_scene(mi):
    from_yaml = load_scene(ROOT / "configs" / "cornell_box_direct.yaml")
    from_xml = load_scene(XML, IMAGES, str(FIXTURE / "reference" / "{name}.exr"))
    assert from_xml.object_names == from_yaml.object_names
    assert from_xml.light_names == from_yaml.light_names
    assert from_xml.camera_names == from_yaml.camera_names
    pairs = zip(
        from_yaml.objects + from_yaml.lights, from_xml.objects + from_xml.lights, strict=True
    )
    for a, b in pairs:
        np.testing.assert_array_equal(b.mesh.vertices, a.mesh.vertices)
        np.testing.assert_array_equal(b.mesh.faces, a.mesh.faces)
    np.testing.assert_allclose(from_xml.lights[0].radiance, from_yaml.lights[0].radiance, 1e-6)
    # The YAML holds Mitsuba's float32 camera parameters rounded to 7 digits.
    for a, b in zip(from_yaml.cameras, from_xml.cameras, strict=True):
        assert b.reference is not None and (a.width, a.height) == (b.width, b.height)
        np.testing.assert_allclose(b.to_world, a.to_world, atol=1e-6)
        np.testing.assert_allclose([b.fx, b.fy, b.cx, b.cy], [a.fx, a.fy, a.cx, a.cy], rtol=1e-6)
    white = from_xml.objects[0].material
    assert white["type"] == "diffuse"
    np.testing.assert_allclose(
        white["parameters"]["reflectance.value"], [0.885809, 0.698859, 0.666422]
    )


def test_xml_scene_forms_the_points_of_a_yaml_scene_with_its_numbers(mi, tmp_path):
    """The same meshes, light and cameras written as YAML (full precision) give the same
    points, objects and observations, bit for bit."""
    from_xml = load_scene(XML, IMAGES)
    light = from_xml.lights[0]
    cameras = [
        {
            "name": c.name,
            "image": str(c.image),
            "to_world": c.to_world.tolist(),
            "intrinsics": {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy},
        }
        for c in from_xml.cameras
    ]
    meshes = FIXTURE / "meshes"
    config = {
        "objects": [{"name": n, "mesh": str(meshes / f"{n}.ply")} for n in from_xml.object_names],
        "lights": [
            {
                "name": light.name,
                "type": "area",
                "mesh": str(meshes / f"{light.name}.ply"),
                "radiance": light.radiance.tolist(),
            }
        ],
        "cameras": {"convention": "opencv", "list": cameras},
    }
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(config))
    from_yaml = load_scene(tmp_path / "scene.yaml")
    p, q = form_points(from_yaml, FormationConfig()), form_points(from_xml, FormationConfig())
    assert (p.num_points, p.num_observations) == (q.num_points, q.num_observations)
    for name in ("object_id", "position", "normal", "irradiance", "light_visibility"):
        assert torch.equal(getattr(p, name), getattr(q, name)), name
    for name in ("obs_offsets", "obs_camera", "obs_pixel", "obs_radiance"):
        assert torch.equal(getattr(p, name), getattr(q, name)), name
    assert q.info.materials["red_wall"]["type"] == "diffuse"
    assert p.info.materials is None


def test_materials_survive_the_points_file(mi, tmp_path):
    points = form_points(load_scene(XML, IMAGES), FormationConfig())
    points.save(tmp_path / "points.safetensors")
    loaded = DRPoints.load(tmp_path / "points.safetensors")
    assert loaded.info.materials == points.info.materials
    assert set(loaded.info.materials) == set(points.object_names)


def test_the_yaml_can_name_a_mitsuba_scene_and_its_image_pattern(mi, tmp_path):
    config = tmp_path / "scene.yaml"
    config.write_text(
        f"mitsuba: {XML}\nimages: {FIXTURE / 'images'}/{{name}}.exr\nluminance_scale: 2.0\n"
    )
    scene = load_scene(config)
    assert scene.camera_names == ["cam0", "cam1", "cam2"] and scene.luminance_scale == 2.0
    assert config in scene.files and XML in scene.files


def _sensor_xml(film: str, extra: str = "") -> str:
    return f"""
    <sensor type="perspective" id="cam">
      <float name="fov" value="35"/>{extra}
      <transform name="to_world">
        <lookat origin="0.3, 0.2, 4" target="0, 0, 0" up="0, 1, 0"/>
      </transform>
      <film type="hdrfilm">{film}<rfilter type="box"/></film>
    </sensor>"""


def _write_xml(folder, body: str, size=(48, 40), sensor: str | None = None):
    """A plane under a point light, seen by one sensor, and a blank image of ``size``."""
    (folder / "images").mkdir(exist_ok=True)
    write_exr(folder / "images" / "cam.exr", np.full((size[1], size[0], 3), 0.1, np.float32))
    film = f'<integer name="width" value="{size[0]}"/><integer name="height" value="{size[1]}"/>'
    text = f"""<scene version="3.0.0">
    <shape type="rectangle" id="plane"><bsdf type="diffuse"/></shape>
    {body}
    {sensor if sensor is not None else _sensor_xml(film)}
    </scene>"""
    (folder / "scene.xml").write_text(textwrap.dedent(text))
    return folder / "scene.xml", str(folder / "images" / "{name}.exr")


@pytest.mark.parametrize(
    "film, extra",
    [
        ('<integer name="width" value="48"/><integer name="height" value="40"/>', ""),
        (
            '<integer name="width" value="64"/><integer name="height" value="40"/>'
            '<integer name="crop_offset_x" value="10"/><integer name="crop_offset_y" value="0"/>'
            '<integer name="crop_width" value="48"/><integer name="crop_height" value="40"/>',
            '<string name="fov_axis" value="y"/>'
            '<float name="principal_point_offset_x" value="0.07"/>'
            '<float name="principal_point_offset_y" value="-0.04"/>',
        ),
        (  # the principal point (film centre, 64, 48) lies outside this crop
            '<integer name="width" value="128"/><integer name="height" value="96"/>'
            '<integer name="crop_offset_x" value="80"/><integer name="crop_offset_y" value="56"/>'
            '<integer name="crop_width" value="48"/><integer name="crop_height" value="40"/>',
            "",
        ),
    ],
    ids=[
        "full film",
        "crop window, fov on y, shifted principal point",
        "crop window in a corner, principal point outside it",
    ],
)
def test_camera_rays_are_mitsubas_own(mi, tmp_path, rng, film, extra):
    point = '<emitter type="point"><point name="position" x="0" y="0" z="2"/></emitter>'
    xml, images = _write_xml(tmp_path, point, sensor=_sensor_xml(film, extra))
    (camera,) = load_scene(xml, images).cameras
    sensor = mi.load_file(str(xml), optimize=False).sensors()[0]
    u = rng.random((64, 2))
    ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(u[:, 0], u[:, 1]), mi.Point2f(0.5, 0.5))
    theirs = np.array(ray.d, np.float64).reshape(3, -1).T
    _, ours = camera.rays(u * [camera.width, camera.height])
    np.testing.assert_allclose(ours, theirs, atol=2e-6)
    # Mitsuba starts its rays on the near plane: on the same line through the centre.
    start = np.array(ray.o, np.float64).reshape(3, -1).T - camera.center
    np.testing.assert_allclose(np.cross(start, theirs), 0.0, atol=1e-5)


def test_a_directional_light_lights_as_mitsuba_renders_it(mi, tmp_path):
    sun = """
    <shape type="cube" id="block">
      <transform name="to_world"><scale value="0.2"/><translate z="0.2"/></transform>
      <bsdf type="diffuse"/>
    </shape>
    <emitter type="directional" id="sun">
      <vector name="direction" x="0.5" y="-0.3" z="-1"/>
      <rgb name="irradiance" value="2.0, 1.5, 1.0"/>
    </emitter>"""
    xml, images = _write_xml(tmp_path, sun, size=(64, 64))
    scene = load_scene(xml, images)
    (light,) = scene.lights
    assert isinstance(light, DirectionalLight) and light.name == "sun"
    np.testing.assert_allclose(light.direction, np.array([0.5, -0.3, -1]) / np.sqrt(1.34))
    points = form_points(scene, FormationConfig())
    mitsuba_scene = mi.load_file(str(xml), optimize=False)
    direct = mi.load_dict({"type": "direct"})
    rendered = np.array(mi.render(mitsuba_scene, integrator=direct, spp=16), np.float32)[..., :3]
    plane_index = scene.object_names.index("plane")
    plane = points.object_id == plane_index
    c = points.obs_camera == 0
    obs = torch.nonzero(c & plane[points.obs_point]).squeeze(1)
    xy = points.obs_pixel[obs].floor().long()
    theirs = torch.from_numpy(rendered)[xy[:, 1], xy[:, 0]]
    ours = points.irradiance[points.obs_point[obs], 0] * 0.5 / np.pi  # Mitsuba's default 0.5
    inside = torch.from_numpy(_away_from_edges(rendered))[xy[:, 1], xy[:, 0]]
    assert inside.sum() > 500
    torch.testing.assert_close(ours[inside], theirs[inside], rtol=2e-3, atol=1e-4)
    # The block's shadow on the plane: black in Mitsuba's render, and no point there.
    view = points.views[0]
    flat = torch.from_numpy(_away_from_edges(rendered))
    shadow = (view.object_id == plane_index) & flat & torch.from_numpy(rendered.sum(2) == 0)
    assert shadow.sum() > 20 and not view.direct[shadow].any()


def _away_from_edges(image: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood is flat (off shadow and object edges)."""
    y = image.sum(axis=2)
    padded = np.pad(y, 1, mode="edge")
    windows = np.stack(
        [padded[i : i + y.shape[0], j : j + y.shape[1]] for i in range(3) for j in range(3)]
    )
    return (windows.max(0) - windows.min(0)) <= 1e-3 * np.maximum(y, 1e-3)


REFUSED = {
    "analytic sphere": (
        '<shape type="sphere" id="ball"/><emitter type="point"/>',
        ["shape 'ball'", "is not a triangle mesh"],
    ),
    "environment map": (
        '<emitter type="constant" id="sky"/>',
        ["emitter 'sky'", "is not supported"],
    ),
    "spot light": (
        '<emitter type="spot" id="spot"/>',
        ["emitter 'spot'", "is not supported"],
    ),
    "textured area light": (
        '<shape type="rectangle" id="panel"><emitter type="area">'
        '<texture type="checkerboard" name="radiance"/></emitter></shape>',
        ["shape 'panel' emitter", "texture"],
    ),
    "no light": ("", ["no area, point or directional light"]),
}


@pytest.mark.parametrize("body, expected", REFUSED.values(), ids=REFUSED.keys())
def test_elements_drprep_cannot_model_are_refused_by_name(mi, tmp_path, body, expected):
    xml, images = _write_xml(tmp_path, body)
    with pytest.raises(InputError) as caught:
        load_scene(xml, images)
    message = str(caught.value)
    assert "\n" not in message and str(xml) in message
    for text in expected:
        assert text in message, message


SENSORS = {
    "thin lens": (
        '<sensor type="thinlens" id="cam"><float name="aperture_radius" value="0.1"/>'
        '<float name="focus_distance" value="4"/><film type="hdrfilm"/></sensor>',
        ["sensor 'cam'", "not supported"],
    ),
    "image of another size": (
        _sensor_xml('<integer name="width" value="32"/><integer name="height" value="40"/>'),
        ["cam.exr", "32x40"],
    ),
}


@pytest.mark.parametrize("sensor, expected", SENSORS.values(), ids=SENSORS.keys())
def test_sensors_drprep_cannot_use_are_refused(mi, tmp_path, sensor, expected):
    xml, images = _write_xml(tmp_path, '<emitter type="point"/>', sensor=sensor)
    with pytest.raises(InputError) as caught:
        load_scene(xml, images)
    for text in expected:
        assert text in str(caught.value), str(caught.value)


def test_the_cli_reads_an_xml_scene_and_refuses_a_broken_one(mi, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["preprocess", str(XML), "--images", IMAGES, "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    assert (out / "masks" / "direct_cam1.png").is_file()
    broken = tmp_path / "broken.xml"
    broken.write_text("<scene version='3.0.0'><shape type='ply'>")
    capsys.readouterr()
    argv = ["preprocess", str(broken), "--images", IMAGES, "--out", str(tmp_path / "b")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.xml" in err[0] and "Mitsuba cannot load it" in err[0]


@pytest.mark.parametrize("flip, lit", [(False, False), (True, True)])
def test_an_area_light_emits_on_the_side_mitsuba_says(mi, tmp_path, flip, lit):
    """A rectangle's normal is +z: above the plane it lights it only with flip_normals."""
    panel = f"""
    <shape type="rectangle" id="panel">
      <boolean name="flip_normals" value="{str(flip).lower()}"/>
      <transform name="to_world"><scale value="0.3"/><translate z="1.5"/></transform>
      <emitter type="area"><rgb name="radiance" value="5, 5, 5"/></emitter>
    </shape>"""
    xml, images = _write_xml(tmp_path, panel)
    scene = load_scene(xml, images)
    (light,) = scene.lights
    assert (light.mesh.face_normals[:, 2] < 0).all() == flip
    if lit:
        assert form_points(scene, FormationConfig()).num_points > 100
    else:
        with pytest.raises(InputError, match="no direct-lit point"):
            preprocess(scene, progress=False)


# -- scenes as their authors write them ---------------------------------------------------


def test_a_scene_written_as_mitsuba_data_writes_them_loads_with_the_names_of_its_files(mi):
    """Includes, <default> parameters, OBJ meshes in millimetres without ids, BSDFs and the
    area emitter attached by <ref>, sensors without ids."""
    scene = load_scene(CBOX / "cbox.xml", CBOX_IMAGES, defines={"res": 96})
    assert scene.object_names == [
        "cbox_floor",
        "cbox_ceiling",
        "cbox_back",
        "cbox_greenwall",
        "cbox_redwall",
        "cbox_smallbox",
        "cbox_largebox",
    ]
    assert scene.light_names == ["cbox_luminaire"]
    assert scene.camera_names == ["sensor0", "sensor1", "sensor2", "sensor3"]
    assert all((c.width, c.height) == (96, 96) for c in scene.cameras)
    (light,) = scene.lights
    np.testing.assert_allclose(light.radiance, [18.387, 13.9873, 6.75357], rtol=1e-6)
    # The included fragments' shared BSDFs, by their ids.
    materials = {o.name: o.material for o in scene.objects}
    assert materials["cbox_smallbox"]["id"] == materials["cbox_largebox"]["id"] == "box"
    assert materials["cbox_redwall"]["id"] == "red"
    lo, hi = (
        np.min([o.mesh.vertices.min(0) for o in scene.objects], 0),
        np.max([o.mesh.vertices.max(0) for o in scene.objects], 0),
    )
    np.testing.assert_allclose(hi - lo, [556.0, 556.0, 556.0], rtol=0.01)  # millimetres


def test_the_points_of_unnamed_sensors_lie_where_mitsuba_finds_the_surface(mi):
    """Every observation's ray, built from the sensor drprep named and the DRPoints' camera
    tables, hits Mitsuba's own scene on the observation's object, at its point."""
    from drprep_torch import DRPointDataset
    from drprep_torch.mitsuba_loader import load_mitsuba_file

    scene = load_scene(CBOX / "cbox.xml", CBOX_IMAGES, defines={"res": 96})
    points = form_points(scene, FormationConfig())
    samples = DRPointDataset(points)[torch.arange(points.num_observations)]
    theirs = load_mitsuba_file(mi, CBOX / "cbox.xml", {"res": 96})
    origin, direction = samples["origin"].double().numpy(), samples["direction"].double().numpy()
    hit = theirs.ray_intersect(mi.Ray3f(mi.Point3f(*origin.T), mi.Vector3f(*direction.T)))
    assert bool(np.all(np.array(hit.is_valid())))
    found = np.array(hit.p, np.float64).reshape(3, -1).T
    distance = np.linalg.norm(found - samples["position"].double().numpy(), axis=1)
    # Within a fraction of a millimetre in a 556 mm box: another camera sees the point through
    # the ray to the point itself, its own camera through the pixel centre that found it.
    assert np.median(distance) < 0.01 and np.quantile(distance, 0.99) < 0.5
    shapes = {s.id(): s for s in theirs.shapes()}
    lit = samples["object"].unique().tolist()
    assert [scene.object_names[i] for i in lit] == scene.object_names[:1] + scene.object_names[2:]
    for index in lit:  # every object but the ceiling, which no light reaches
        name = scene.object_names[index]
        on_it = np.array(hit.shape == mi.ShapePtr(shapes[name]))
        assert np.mean(on_it[samples["object"].numpy() == index]) > 0.99, name


def test_defines_set_the_files_default_parameters(mi, tmp_path):
    with pytest.raises(InputError, match=r"is 96x96 pixels .* 256x256 .*--define"):
        load_scene(CBOX / "cbox.xml", CBOX_IMAGES)
    config = tmp_path / "scene.yaml"
    config.write_text(
        f"mitsuba: {CBOX / 'cbox.xml'}\nimages: {CBOX_IMAGES}\ndefines: {{res: 96}}\n"
    )
    assert load_scene(config).camera_names[0] == "sensor0"
    files = [str(CBOX / "images" / f"sensor{i}.exr") for i in range(4)]
    entry = {"mitsuba": str(CBOX / "cbox.xml"), "images": files, "defines": {"res": 96}}
    config.write_text(yaml.safe_dump(entry))  # the images as a list, in sensor order
    assert [str(c.image) for c in load_scene(config).cameras] == files
    with pytest.raises(InputError, match="applies to a Mitsuba XML scene"):
        load_scene(ROOT / "configs" / "cornell_box.yaml", defines={"res": 96})


NAMING = """<scene version="3.0.0">
  <bsdf type="diffuse" id="white"/>
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>
    <integer name="height" value="8"/></film></sensor>
  <sensor type="perspective" id="front"><film type="hdrfilm"><integer name="width" value="8"/>
    <integer name="height" value="8"/></film></sensor>
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>
    <integer name="height" value="8"/></film></sensor>
  <shape type="obj"><string name="filename" value="meshes/quad.obj"/><ref id="white"/></shape>
  <shape type="obj"><string name="filename" value="meshes/quad.obj"/>
    <transform name="to_world"><translate z="-1"/></transform><ref id="white"/></shape>
  <shape type="obj" id="named"><string name="filename" value="meshes/quad.obj"/>
    <transform name="to_world"><translate z="-2"/></transform><bsdf type="diffuse"/></shape>
  <shape type="rectangle"><transform name="to_world"><translate z="-3"/></transform>
    <ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><translate z="-4"/></transform>
    <bsdf type="twosided"><bsdf type="diffuse"/></bsdf></shape>
  <emitter type="point"><point name="position" x="0" y="0" z="2"/></emitter>
</scene>"""


def _naming_scene(folder):
    (folder / "meshes").mkdir()
    (folder / "meshes" / "quad.obj").write_text(
        "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3\nf 1 3 4\n"
    )
    (folder / "scene.xml").write_text(NAMING)
    (folder / "images").mkdir()
    for name in ("sensor0", "front", "sensor2"):
        write_exr(folder / "images" / f"{name}.exr", np.full((8, 8, 3), 0.1, np.float32))
    return folder / "scene.xml"


def test_unnamed_shapes_and_sensors_are_named_by_file_bsdf_and_place(mi, tmp_path):
    xml = _naming_scene(tmp_path)
    scene = load_scene(xml, str(tmp_path / "images" / "{name}.exr"))
    assert scene.camera_names == ["sensor0", "front", "sensor2"]
    assert scene.object_names == ["quad", "quad_2", "named", "white_3", "shape_4"]


def test_images_are_a_pattern_one_file_a_list_or_a_mapping(mi, tmp_path):
    xml = _naming_scene(tmp_path)
    names = ["sensor0", "front", "sensor2"]
    files = [str(tmp_path / "images" / f"{n}.exr") for n in names]
    assert [str(c.image) for c in load_scene(xml, files).cameras] == files
    by_name = dict(zip(names, files, strict=True))
    assert [str(c.image) for c in load_scene(xml, by_name).cameras] == files
    with pytest.raises(InputError, match="lists 2 files but the scene has 3 sensors"):
        load_scene(xml, files[:2])
    with pytest.raises(InputError, match=r"names one file.* has 3 sensors"):
        load_scene(xml, files[0])
    with pytest.raises(InputError, match=r"--images\.back: no sensor has this name"):
        load_scene(xml, {**by_name, "back": files[0]})
    with pytest.raises(InputError, match=r"must hold \{name\}"):
        load_scene(xml, str(tmp_path / "images" / "{id}.exr"))
    (tmp_path / "one").mkdir()
    one, _ = _write_xml(tmp_path / "one", '<emitter type="point"/>')
    assert load_scene(one, str(tmp_path / "one" / "images" / "cam.exr")).camera_names == ["cam"]


def test_every_file_an_xml_scene_reads_is_one_of_its_inputs(mi, tmp_path):
    """The scene file, its includes, its meshes (relative and absolute) and its textures are
    the scene's inputs, as Mitsuba resolves them; a name of no file is not."""
    from drprep_torch.mitsuba_loader import scene_files, using_variant

    for folder in ("parts", "meshes", "textures", "elsewhere"):
        (tmp_path / folder).mkdir()
    quad(np.zeros(3), [0, 1, 0], 1.0).export(tmp_path / "meshes" / "floor.ply")
    quad(np.zeros(3), [0, 1, 0], 1.0).export(tmp_path / "elsewhere" / "wall.ply")
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "textures" / "wood.png")
    (tmp_path / "parts" / "shapes.xml").write_text(
        textwrap.dedent(f"""\
        <scene version="3.0.0">
          <shape type="ply" id="floor">
            <string name="filename" value="meshes/floor.ply"/>
            <bsdf type="diffuse">
              <texture type="bitmap" name="reflectance">
                <string name="filename" value="textures/wood.png"/>
              </texture>
            </bsdf>
          </shape>
          <shape type="ply" id="wall">
            <string name="filename" value="{tmp_path / "elsewhere" / "wall.ply"}"/>
          </shape>
        </scene>""")
    )
    xml = tmp_path / "scene.xml"
    xml.write_text(
        '<scene version="3.0.0"><default name="part" value="shapes"/>'
        '<include filename="parts/$part.xml"/><emitter type="point"/></scene>'
    )
    with using_variant(mi, "scalar_rgb"):
        files = scene_files(mi, xml, {"part": "shapes"})
    expected = ["scene.xml", "parts/shapes.xml", "meshes/floor.ply", "textures/wood.png"]
    expected.append("elsewhere/wall.ply")
    assert sorted(files) == sorted((tmp_path / name).resolve() for name in expected)
    assert mi.variant() == "llvm_ad_rgb"  # the caller's, given back


@pytest.mark.parametrize("name", ["textured", "mitsuba_cbox"])
def test_a_scene_mitsuba_writes_back_keeps_its_geometry_hash(mi, tmp_path, name):
    """Mitsuba's writer turns a sensor's ``lookat`` into a matrix (entries move by 1e-16, a 0
    becomes -7e-16): the same geometry, so the same points still train the copy."""
    from drprep_torch.importers.mitsuba_xml import mitsuba_geometry_hash
    from drprep_torch.mitsuba_loader import parse_scene_file
    from drprep_torch.training.fitted_scene import write_state

    xml = ROOT / "data" / name / ("cbox.xml" if name == "mitsuba_cbox" else "scene.xml")
    defines = {"res": 96} if name == "mitsuba_cbox" else {}
    write_state(mi, parse_scene_file(mi, xml, defines), tmp_path / "scene.xml")
    original = mitsuba_geometry_hash(xml, defines)
    assert mitsuba_geometry_hash(tmp_path / "scene.xml") == original
    moved = (
        (tmp_path / "scene.xml").read_text().replace('name="fov" value="', 'name="fov" value="1')
    )
    (tmp_path / "moved.xml").write_text(moved)
    assert mitsuba_geometry_hash(tmp_path / "moved.xml") != original
