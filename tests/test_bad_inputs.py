"""Every bad input gets one line naming the file and the field, exit 2, and nothing is lost.

The CLI table breaks a valid scene one way per row (a YAML field, a mesh, an image, a reference,
an option, ``drprep report``'s input) and checks: exit status 2, one stderr line that names the
field and says what was wrong, the line of bounded length, nothing new on disk and the previous
output untouched. The API table checks the exception type and message of nonsense handed to
the Python API. A hypothesis test mutates a valid scene at random and checks the CLI only ever
exits 0 or 2.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
import torch
import trimesh
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from drprep_torch import (
    DenoiseConfig,
    DRPointDataset,
    LightSamplingConfig,
    MixedPixelConfig,
    MixedReconstructionConfig,
    NeighbourhoodConfig,
    NoiseConfig,
    ReselectOnPlateau,
    SampleWeights,
    SelectionConfig,
    batch_loader,
)
from drprep_torch.cli import main
from drprep_torch.imageio import write_exr
from drprep_torch.output_folder import output_folder
from drprep_torch.tracing.config import TracingConfig

from .scenes import floor_under_point_light, quad
from .test_output_folder import tree_digest

#: Longest error line a bad input may produce (bounded whatever the input's size).
MAX_LINE = 600


def _edit(change):
    """A breaker that edits the scene YAML's data."""

    def breaker(path: Path) -> Path:
        data = yaml.safe_load(path.read_text())
        change(data)
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return breaker


def _text(text: str):
    """A breaker that replaces the scene YAML's text."""

    def breaker(path: Path) -> Path:
        path.write_text(text)
        return path

    return breaker


def _file(relative: str, content):
    """A breaker that writes ``content`` (bytes, or a callable of the folder) to a scene file."""

    def breaker(path: Path) -> Path:
        target = path.parent / relative
        if callable(content):
            content(target)
        else:
            target.write_bytes(content)
        return path

    return breaker


def _ply(vertices: str, faces: str, n_vertices: int, n_faces: int) -> bytes:
    header = (
        "ply\nformat ascii 1.0\n"
        f"element vertex {n_vertices}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return (header + vertices + faces).encode()


_SQUARE = "-1 0 -1\n1 0 -1\n1 0 1\n-1 0 1\n"


def _exr(shape, value=0.5, channels="RGB"):
    def write(target: Path) -> None:
        plane = np.full(shape, value, np.float32)
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        OpenEXR.File(header, {c: plane for c in channels}).write(str(target))

    return write


def _reference(content):
    """Give camera ``a`` a reference file written by ``content``."""

    def breaker(path: Path) -> Path:
        target = path.parent / "images" / "a_ref.exr"
        if callable(content):
            content(target)
        elif content is not None:
            target.write_bytes(content)
        return _edit(lambda d: d["cameras"]["list"][0].update(reference="images/a_ref.exr"))(path)

    return breaker


def _camera(**fields):
    return _edit(lambda d: d["cameras"]["list"][0].update(**fields))


def _intrinsics(**k):
    def change(data):
        camera = data["cameras"]["list"][0]
        camera.pop("fov_y")
        camera["intrinsics"] = k

    return _edit(change)


def _area_light(radiance):
    def change(data):
        data["lights"] = [
            {"name": "panel", "type": "area", "mesh": "meshes/floor.ply", "radiance": radiance}
        ]

    return _edit(change)


def _symlink_loop(relative: str):
    def breaker(path: Path) -> Path:
        target = path.parent / relative
        target.unlink()
        loop = target.with_name("loop_other")
        target.symlink_to(loop)
        loop.symlink_to(target)
        return path

    return breaker


def _scene_loop(path: Path) -> Path:
    loop = path.with_name("loop.yaml")
    other = path.with_name("loop2.yaml")
    loop.symlink_to(other)
    other.symlink_to(loop)
    return loop


def _alias_bomb(path: Path) -> Path:
    """A name that is a billion-laughs structure: 9 levels of 9 aliases (9**9 strings)."""
    levels = ["&l0 [" + ", ".join(["lol"] * 9) + "]"]
    for i in range(1, 9):
        levels.append(f"&l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]")
    data = yaml.safe_load(path.read_text())
    text = path.read_text().replace("name: floor", "name: [" + ", ".join(levels) + "]", 1)
    assert text != path.read_text() and data["objects"][0]["name"] == "floor"
    path.write_text(text)
    return path


def _duplicate_key(path: Path) -> Path:
    text = path.read_text()
    path.write_text(
        text.replace("luminance_scale: 1.0", "luminance_scale: 1.0\nluminance_scale: 2.0")
    )
    return path


def _transforms(content: str):
    def breaker(path: Path) -> Path:
        (path.parent / "transforms.json").write_text(content)
        return _edit(lambda d: d["cameras"].update(transforms="transforms.json"))(path)

    return breaker


def _all_images(value):
    def breaker(path: Path) -> Path:
        for name in ("a", "b"):
            write_exr(
                path.parent / "images" / f"{name}.exr", np.full((40, 48, 3), value, np.float32)
            )
        return path

    return breaker


def _looking_away(data):
    for camera in data["cameras"]["list"]:
        m = np.array(camera["to_world"])
        m[:3, :3] = m[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # turn the camera around
        camera["to_world"] = m.tolist()


_OK = lambda path: path  # noqa: E731 (a breaker that keeps the valid scene)
_GOOD_TO_WORLD = np.eye(4).tolist()

# name: (breaker, extra arguments, text the one line must hold: the field, then the message)
CLI_CASES = {
    "missing scene file": (lambda p: p.with_name("nope.yaml"), [], ["nope.yaml", "not found"]),
    "scene path is a folder": (lambda p: p.parent, [], ["is a folder"]),
    "scene symlink loop": (_scene_loop, [], ["loop.yaml", "cannot resolve"]),
    "yaml syntax": (_text("objects: [\n  - {name: floor\n"), [], ["YAML syntax error at line"]),
    "empty yaml": (_text(""), [], ["scene.yaml", "must be a mapping, got nothing"]),
    "yaml is a list": (_text("- 1\n- 2\n"), [], ["must be a mapping, got list"]),
    "unknown top key": (_edit(lambda d: d.update(colour=1)), [], ["colour", "unknown key"]),
    "unknown object key": (
        _edit(lambda d: d["objects"][0].update(colour="red")),
        [],
        ["objects[0].colour", "valid keys are: mesh, name"],
    ),
    "duplicate yaml key": (_duplicate_key, [], ["duplicate key 'luminance_scale'", "line"]),
    "yaml alias bomb": (_alias_bomb, [], ["objects[0].name", "must be a non-empty string"]),
    "yaml nested too deep": (
        _text("objects: " + "[" * 5000 + "]" * 5000 + "\n"),
        [],
        ["nested deeper than"],
    ),
    "missing mesh": (
        _edit(lambda d: d["objects"][0].update(mesh="meshes/gone.ply")),
        [],
        ["objects[0].mesh", "mesh file not found"],
    ),
    "mesh path is a folder": (
        _edit(lambda d: d["objects"][0].update(mesh="meshes")),
        [],
        ["objects[0].mesh", "is a folder"],
    ),
    "mesh symlink loop": (_symlink_loop("meshes/floor.ply"), [], ["objects[0].mesh", "resolve"]),
    "unreadable mesh": (
        _file("meshes/floor.ply", b"ply\nformat nonsense\n"),
        [],
        ["objects[0].mesh", "cannot read mesh"],
    ),
    "mesh without faces": (
        _file("meshes/floor.ply", lambda t: trimesh.PointCloud(np.eye(3)).export(t)),
        [],
        ["objects[0].mesh", "has no faces"],
    ),
    "mesh face past the vertices": (
        _file("meshes/floor.ply", _ply(_SQUARE, "3 0 1 2\n3 0 2 7\n", 4, 2)),
        [],
        ["objects[0].mesh", "face 1 has vertex indices [0, 2, 7]", "4 vertices"],
    ),
    "mesh negative face index": (
        _file("meshes/floor.ply", _ply(_SQUARE, "3 0 1 2\n3 0 2 -1\n", 4, 2)),
        [],
        ["objects[0].mesh", "face 1 has vertex indices [0, 2, -1]"],
    ),
    "mesh NaN vertex": (
        _file("meshes/floor.ply", _ply(_SQUARE.replace("1 0 1", "nan 0 1"), "3 0 1 2\n", 4, 1)),
        [],
        ["objects[0].mesh", "NaN or Inf vertex"],
    ),
    "mesh vertex beyond float32": (
        _file("meshes/floor.ply", _ply(_SQUARE.replace("1 0 1", "1e30 0 1"), "3 0 1 2\n", 4, 1)),
        [],
        ["objects[0].mesh", "too large to trace in float32"],
    ),
    "exr without rgb": (
        _file("images/a.exr", _exr((40, 48), channels="Y")),
        [],
        ["cameras.list[0].image", "no R, G, B channel"],
    ),
    "exr of garbage": (
        _file("images/a.exr", b"\x76\x2f\x31\x01" + b"\x00" * 50),
        [],
        ["cameras.list[0].image", "not a readable OpenEXR file"],
    ),
    "exr truncated": (
        _file("images/a.exr", lambda t: t.write_bytes(t.read_bytes()[: len(t.read_bytes()) // 2])),
        [],
        ["cameras.list[0].image", "not a readable OpenEXR file"],
    ),
    "image path is a folder": (
        _camera(image="images"),
        [],
        ["cameras.list[0].image", "is a folder"],
    ),
    "reference missing": (
        _reference(None),
        [],
        ["cameras.list[0].reference", "file not found"],
    ),
    "reference of another size": (
        _reference(_exr((20, 24))),
        [],
        ["cameras.list[0].reference", "is 24x20 pixels but the image a.exr is 48x40"],
    ),
    "reference unreadable": (
        _reference(b"not an exr"),
        [],
        ["cameras.list[0].reference", "not a readable OpenEXR file"],
    ),
    "size disagrees with intrinsics": (
        _intrinsics(fx=40, fy=40, cx=24, cy=20, width=64, height=40),
        [],
        ["cameras.list[0].intrinsics.width", "is 64 but a.exr is 48x40"],
    ),
    "principal point outside image": (
        _intrinsics(fx=40, fy=40, cx=90, cy=20),
        [],
        ["cameras.list[0].intrinsics", "intrinsics and image size disagree"],
    ),
    "focal length too long for float32": (
        _intrinsics(fx=1e9, fy=1e9, cx=24, cy=20),
        [],
        ["cameras.list[0].intrinsics", "field of view too narrow to trace in float32"],
    ),
    "non-rigid to_world": (
        _camera(to_world=np.diag([2.0, 1, 1, 1]).tolist()),
        [],
        ["cameras.list[0].to_world", "not a rigid transform"],
    ),
    "to_world of strings": (
        _camera(to_world=[["a"] * 4] * 4),
        [],
        ["cameras.list[0].to_world[0][0]", "must be a number"],
    ),
    "to_world 3x4": (
        _camera(to_world=_GOOD_TO_WORLD[:3]),
        [],
        ["cameras.list[0].to_world", "must be a 4x4 list of numbers"],
    ),
    "to_world NaN": (
        _camera(to_world=[[math.nan] * 4] * 4),
        [],
        ["cameras.list[0].to_world", "NaN or Inf"],
    ),
    "to_world far beyond float32": (
        _camera(to_world=[[1, 0, 0, 1e30], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        [],
        ["cameras.list[0].to_world", "too large to trace in float32"],
    ),
    "fov_y 180": (_camera(fov_y=180), [], ["cameras.list[0].fov_y", "must be in (0, 180)"]),
    "fov_y bool": (_camera(fov_y=True), [], ["cameras.list[0].fov_y", "must be a number"]),
    "fov_y too narrow for float32": (
        _camera(fov_y=1e-7),
        [],
        ["cameras.list[0].fov_y", "field of view too narrow to trace in float32"],
    ),
    "fov_y too wide for float32": (
        _camera(fov_y=179.9999),
        [],
        ["cameras.list[0].fov_y", "field of view too wide to trace in float32"],
    ),
    "no lights": (_edit(lambda d: d.update(lights=[])), [], ["lights", "no lights"]),
    "area light of zero radiance": (
        _area_light([0, 0, 0]),
        [],
        ["lights[0].radiance", "> 0 in at least one"],
    ),
    "area light of negative radiance": (
        _area_light([1, -1, 1]),
        [],
        ["lights[0].radiance", ">= 0 in every channel"],
    ),
    "point light of zero intensity": (
        _edit(lambda d: d["lights"][0].update(intensity=[0, 0, 0])),
        [],
        ["lights[0].intensity", "> 0 in at least one"],
    ),
    "point light of NaN intensity": (
        _edit(lambda d: d["lights"][0].update(intensity=[1, math.nan, 1])),
        [],
        ["lights[0].intensity[1]", "must be finite"],
    ),
    "unknown light type": (
        _edit(lambda d: d["lights"][0].update(type="spot")),
        [],
        ["lights[0].type", "must be 'area', 'point' or 'directional', got 'spot'"],
    ),
    "directional light without direction": (
        _edit(
            lambda d: d["lights"].append(
                {
                    "name": "sun",
                    "type": "directional",
                    "direction": [0, 0, 0],
                    "irradiance": [1, 1, 1],
                }
            )
        ),
        [],
        ["lights[1].direction", "must not be zero"],
    ),
    "directional light of no irradiance": (
        _edit(
            lambda d: d["lights"].append(
                {
                    "name": "sun",
                    "type": "directional",
                    "direction": [0, -1, 0],
                    "irradiance": [0, 0, 0],
                }
            )
        ),
        [],
        ["lights[1].irradiance", "a light that emits nothing"],
    ),
    "duplicate object names": (
        _edit(lambda d: d["objects"].append(dict(d["objects"][0]))),
        [],
        ["objects[1].name", "two objects are named 'floor'"],
    ),
    "duplicate camera names": (
        _edit(lambda d: d["cameras"]["list"][1].update(name="a")),
        [],
        ["cameras.list[1].name", "two cameras are named 'a'"],
    ),
    "camera names differing only in case": (
        _edit(lambda d: d["cameras"]["list"][1].update(name="A")),
        [],
        ["cameras.list[1].name", "differ only in case"],
    ),
    "camera name with a path separator": (
        _camera(name="../../escape"),
        [],
        ["cameras.list[0].name", "cannot name output files"],
    ),
    "luminance_scale negative": (
        _edit(lambda d: d.update(luminance_scale=-1)),
        [],
        ["luminance_scale", "must be > 0"],
    ),
    "luminance_scale bool": (
        _edit(lambda d: d.update(luminance_scale=True)),
        [],
        ["luminance_scale", "must be a number"],
    ),
    "cameras.list not a list": (
        _edit(lambda d: d["cameras"].update(list={"a": 1})),
        [],
        ["cameras.list", "must be a list"],
    ),
    "no cameras": (_edit(lambda d: d["cameras"].update(list=[])), [], ["cameras", "no cameras"]),
    "transforms missing": (
        _edit(lambda d: d["cameras"].update(transforms="gone.json")),
        [],
        ["gone.json", "transforms file not found"],
    ),
    "transforms not JSON": (_transforms("{frames: ["), [], ["transforms.json", "not valid JSON"]),
    "transforms duplicate key": (
        _transforms('{"frames": [], "frames": []}'),
        [],
        ["transforms.json", "duplicate key 'frames'"],
    ),
    "transforms frame without file_path": (
        _transforms('{"frames": [{"transform_matrix": []}]}'),
        [],
        ["transforms.json", "frames[0]", "needs file_path"],
    ),
    "no direct-lit point: light under the floor": (
        _edit(lambda d: d["lights"][0].update(position=[0, -1, 0])),
        [],
        ["scene.yaml", "no direct-lit point", "no light reaches any of them"],
    ),
    "no direct-lit point: every pixel NaN": (
        _all_images(math.nan),
        [],
        ["scene.yaml", "no direct-lit point", "NaN, Inf and negative pixels"],
    ),
    "no direct-lit point: cameras look away": (
        _edit(_looking_away),
        [],
        ["scene.yaml", "no direct-lit point", "to_world and convention"],
    ),
    "--light-samples 0": (_OK, ["--light-samples", "0"], ["--light-samples", "perfect square"]),
    "--light-samples 15": (_OK, ["--light-samples", "15"], ["--light-samples", "got '15'"]),
    "--light-samples text": (_OK, ["--light-samples", "many"], ["--light-samples", "'many'"]),
    "--penumbra-samples 3": (_OK, ["--penumbra-samples", "3"], ["--penumbra-samples", "square"]),
    "--partial-samples 8": (_OK, ["--partial-samples", "8"], ["--partial-samples", "square"]),
    "--faint-samples 8": (_OK, ["--faint-samples", "8"], ["--faint-samples", "square"]),
    "--penumbra-outline-samples -1": (
        _OK,
        ["--penumbra-outline-samples", "-1"],
        ["--penumbra-outline-samples", ">= 0"],
    ),
    "--threads -1": (_OK, ["--threads", "-1"], ["--threads", "an integer >= 1"]),
    "--threads 0": (_OK, ["--threads", "0"], ["--threads", "an integer >= 1"]),
    "--chunk-rays 0": (_OK, ["--chunk-rays", "0"], ["--chunk-rays", "an integer >= 1"]),
    "--cos-min 1.5": (_OK, ["--cos-min", "1.5"], ["--cos-min", "in [-1, 1)"]),
    "--cos-min nan": (_OK, ["--cos-min", "nan"], ["--cos-min", "in [-1, 1)"]),
    "--fraction 0": (_OK, ["--fraction", "0"], ["--fraction", "in (0, 1]"]),
    "--fraction nan": (_OK, ["--fraction", "nan"], ["--fraction", "in (0, 1]"]),
    "--seed -1": (_OK, ["--seed", "-1"], ["--seed", ">= 0"]),
    "unknown option": (_OK, ["--frobnicate"], ["unrecognized arguments: --frobnicate"]),
    "--progress with --no-progress": (_OK, ["--progress"], ["not allowed with argument"]),
}

REPORT_CASES = {
    "report: no such folder": (None, ["report.json", "no report.json here"]),
    "report: not JSON": ("{counts: 1", ["report.json", "not valid JSON"]),
    "report: nested too deep": ("[" * 100000 + "]" * 100000, ["report.json", "nested too deeply"]),
    "report: a list": ("[1, 2]", ["report.json", "must be a JSON object"]),
    "report: counts missing": ("{}", ["report.json: counts", "must be an object"]),
    "report: points not a count": (
        '{"counts": {"points": "many", "observations": 1}}',
        ["counts.points", "must be a count"],
    ),
    "report: region statistics of the wrong type": (
        '{"counts": {"points": 1, "observations": 1},'
        ' "regions": {"cam": {"floor": {"noisy": {"pixels": 3, "max": "high"}}}}}',
        ["regions.cam.floor.noisy.max", "must be a number or null"],
    ),
    "report: selection without objects": (
        '{"counts": {"points": 1, "observations": 1}, "selection": {"fraction": 0.1}}',
        ["selection.objects", "must be an object"],
    ),
}


@pytest.fixture
def scene_path(tmp_path) -> Path:
    return floor_under_point_light(tmp_path / "scene")


def _previous_output(out: Path) -> None:
    with output_folder(out) as tmp:
        (tmp / "points.safetensors").write_bytes(b"a previous run's points")


def _one_line(err: str, expected: list[str]) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("drprep: error: "), line
    assert len(line) <= MAX_LINE, len(line)
    for text in expected:
        assert text in line, (text, line)
    return line


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_bad_input_exits_2_with_one_line_and_loses_nothing(case, scene_path, tmp_path, capsys):
    breaker, extra, expected = CLI_CASES[case]
    out = tmp_path / "out"
    _previous_output(out)
    path = breaker(scene_path)
    before = tree_digest(tmp_path)
    code = main(["preprocess", str(path), "--out", str(out), "--no-progress", *extra])
    assert code == 2
    _one_line(capsys.readouterr().err, expected)
    assert tree_digest(tmp_path) == before


@pytest.mark.parametrize("case", list(REPORT_CASES))
def test_bad_report_exits_2_with_one_line(case, tmp_path, capsys):
    text, expected = REPORT_CASES[case]
    folder = tmp_path / "out"
    if text is not None:
        folder.mkdir()
        (folder / "report.json").write_text(text)
    assert main(["report", str(folder)]) == 2
    _one_line(capsys.readouterr().err, expected)


def test_the_cases_cover_more_than_forty_bad_inputs():
    assert len(CLI_CASES) + len(REPORT_CASES) + len(API_CASES) >= 40


# -- the Python API ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset(cornell_points):
    return DRPointDataset(cornell_points, fraction=0.1)


def _renders(ds, change=None):
    images = [torch.ones(*shape, 3) for shape in ds.image_shapes]
    if change is not None:
        images[0] = change(images[0])
    return images


def _set(image, value):
    image = image.clone()
    image[3, 4, 1] = value
    return image


API_CASES = {
    "float indices": (lambda ds: ds[[0.7, 1.9]], TypeError, "indices must be integers"),
    "NaN index": (lambda ds: ds[math.nan], TypeError, "indices must be integers"),
    "bool index": (lambda ds: ds[True], TypeError, "indices must be integers"),
    "bool mask": (lambda ds: ds[torch.tensor([True, False])], TypeError, "must be integers"),
    "float tensor index": (lambda ds: ds[torch.tensor(1.5)], TypeError, "must be integers"),
    "2-D indices": (lambda ds: ds[torch.zeros(2, 2, dtype=torch.long)], IndexError, "1-D"),
    "index past the end": (lambda ds: ds[10**9], IndexError, "out of range"),
    "camera -1": (lambda ds: ds.camera_samples(-1), IndexError, "camera must be an index"),
    "camera past the cameras": (lambda ds: ds.camera_samples(3), IndexError, "in [0, 3)"),
    "camera 1.5": (lambda ds: ds.camera_samples(1.5), IndexError, "camera must be an index"),
    "reselect values of the wrong length": (
        lambda ds: ds.reselect(torch.zeros(5)),
        ValueError,
        "must have shape",
    ),
    "reselect NaN values": (
        lambda ds: ds.reselect(torch.full((ds.num_observations,), math.nan)),
        ValueError,
        "finite",
    ),
    "reselect fraction 0": (
        lambda ds: ds.reselect(torch.zeros(ds.num_observations), fraction=0),
        ValueError,
        "fraction must be in (0, 1]",
    ),
    "render with NaN": (
        lambda ds: ds.render_at_observations(_renders(ds, lambda i: _set(i, math.nan))),
        ValueError,
        "NaN, Inf or negative",
    ),
    "render with Inf": (
        lambda ds: ds.render_at_observations(_renders(ds, lambda i: _set(i, math.inf))),
        ValueError,
        "NaN, Inf or negative",
    ),
    "render with a negative value": (
        lambda ds: ds.render_at_observations(_renders(ds, lambda i: _set(i, -1.0))),
        ValueError,
        "NaN, Inf or negative",
    ),
    "render of one channel": (
        lambda ds: ds.render_at_observations(_renders(ds, lambda i: i[..., :1])),
        ValueError,
        "expected (256, 256) + (3,)",
    ),
    "render of another size": (
        lambda ds: ds.render_at_observations(_renders(ds, lambda i: i[:10])),
        ValueError,
        "has shape (10, 256, 3)",
    ),
    "too few renders": (
        lambda ds: ds.render_at_observations(_renders(ds)[:2]),
        ValueError,
        "expected 3 renders",
    ),
    "hook min_delta NaN": (
        lambda ds: ReselectOnPlateau(ds, list, min_delta=math.nan),
        ValueError,
        "min_delta must be a finite number >= 0",
    ),
    "hook max_reselections -1": (
        lambda ds: ReselectOnPlateau(ds, list, max_reselections=-1),
        ValueError,
        "max_reselections must be None or an integer >= 0",
    ),
    "hook patience 0": (lambda ds: ReselectOnPlateau(ds, list, patience=0), ValueError, "patience"),
    "hook patience 2.5": (
        lambda ds: ReselectOnPlateau(ds, list, patience=2.5),
        ValueError,
        "got 2.5",
    ),
    "hook cooldown -1": (
        lambda ds: ReselectOnPlateau(ds, list, cooldown=-1),
        ValueError,
        "cooldown",
    ),
    "hook fraction NaN": (
        lambda ds: ReselectOnPlateau(ds, list, fraction=math.nan),
        ValueError,
        "fraction",
    ),
    "hook rank_by unknown": (
        lambda ds: ReselectOnPlateau(ds, list, rank_by="x"),
        ValueError,
        "rank_by",
    ),
    "hook render_fn not callable": (
        lambda ds: ReselectOnPlateau(ds, None),
        TypeError,
        "render_fn must be callable",
    ),
    "hook loss NaN": (
        lambda ds: ReselectOnPlateau(ds, list).step(math.nan),
        ValueError,
        "non-finite",
    ),
    "sample weight negative": (lambda ds: SampleWeights(noisy=-1), ValueError, "noisy must be"),
    "sample weight NaN": (lambda ds: SampleWeights(mixed=math.nan), ValueError, "mixed must be"),
    "selection fraction NaN": (
        lambda ds: SelectionConfig(fraction=math.nan),
        ValueError,
        "fraction",
    ),
    "selection camera_weight -1": (
        lambda ds: SelectionConfig(camera_weight=-1),
        ValueError,
        "camera_weight",
    ),
    "denoise scale 0": (lambda ds: DenoiseConfig(distance_scale=0), ValueError, "distance_scale"),
    "denoise ridge -1": (
        lambda ds: DenoiseConfig(irradiance_ridge=-1),
        ValueError,
        "irradiance_ridge must be >= 0",
    ),
    "partial samples 8": (
        lambda ds: LightSamplingConfig(partial_samples=8),
        ValueError,
        "partial_samples",
    ),
    "faint visibility 0": (
        lambda ds: LightSamplingConfig(faint_visibility=0.0),
        ValueError,
        "faint_visibility must be in (0, 1]",
    ),
    "noise fence NaN": (lambda ds: NoiseConfig(fence=math.nan), ValueError, "fence must be > 0"),
    "neighbourhood window -1": (lambda ds: NeighbourhoodConfig(window=-1), ValueError, "window"),
    "crease angle 0": (lambda ds: MixedPixelConfig(crease_angle=0), ValueError, "crease_angle"),
    "mixed penalty -1": (
        lambda ds: MixedReconstructionConfig(mixed_penalty=-1.0),
        ValueError,
        "mixed_penalty must be >= 0",
    ),
    "other cameras 0": (
        lambda ds: MixedReconstructionConfig(max_other_cameras=0),
        ValueError,
        "max_other_cameras must be an integer >= 1",
    ),
    "light samples 15": (lambda ds: LightSamplingConfig(area_samples=15), ValueError, "square"),
    "light seed -1": (lambda ds: LightSamplingConfig(seed=-1), ValueError, "seed must be"),
    "tracing threads 0": (lambda ds: TracingConfig(threads=0), ValueError, "threads must be"),
    "tracing chunk 0": (lambda ds: TracingConfig(chunk_rays=0), ValueError, "chunk_rays"),
    "loader batch 0": (lambda ds: batch_loader(ds, batch_size=0), ValueError, "batch_size"),
}


@pytest.mark.parametrize("case", list(API_CASES))
def test_api_refuses_nonsense_with_what_was_expected(case, dataset):
    call, error, message = API_CASES[case]
    selected = dataset.selected_points.clone()
    with pytest.raises(error) as info:
        call(dataset)
    assert message in str(info.value)
    assert torch.equal(dataset.selected_points, selected)  # a refused call changes nothing


# -- random mutations of a valid scene ---------------------------------------------------------

_BASE: dict[str, Path] = {}


def _base_scene() -> Path:
    """A small valid scene with every kind of entry: a point and an area light, a camera by
    fov_y and one by intrinsics, and a reference image."""
    if "scene" not in _BASE:
        folder = Path(tempfile.mkdtemp(prefix="drprep_mutations_")) / "scene"
        path = floor_under_point_light(folder, size=(12, 10))
        quad([0, 0.8, 0], [0, -1, 0], 0.5).export(folder / "meshes" / "panel.ply")
        write_exr(folder / "images" / "b_ref.exr", np.full((10, 12, 3), 0.5, np.float32))
        data = yaml.safe_load(path.read_text())
        data["lights"].append(
            {"name": "panel", "type": "area", "mesh": "meshes/panel.ply", "radiance": [5, 5, 5]}
        )
        b = data["cameras"]["list"][1]
        b.pop("fov_y")
        b.update(intrinsics={"fx": 12, "fy": 12, "cx": 6, "cy": 5}, reference="images/b_ref.exr")
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        _BASE["scene"] = path
    return _BASE["scene"]


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.sampled_from(["area", "point", "opengl", "meshes/floor.ply", "images/a.exr", "../"]),
    st.lists(st.floats(-10, 10), max_size=5),
    st.lists(st.lists(st.integers(-2, 2), min_size=4, max_size=4), min_size=4, max_size=4),
    st.dictionaries(st.sampled_from(["fx", "fy", "cx", "cy", "name", "x"]), st.integers(-5, 50)),
)


def _paths(value, prefix=()):
    """Every (key path) inside the scene data."""
    yield prefix
    if isinstance(value, dict):
        for key, child in value.items():
            yield from _paths(child, (*prefix, key))
    elif isinstance(value, list):
        for i, child in enumerate(value):
            yield from _paths(child, (*prefix, i))


def _mutate(data, path, action, value):
    if not path:
        return value if action == "replace" else data
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    if action == "replace":
        parent[key] = value
    elif action == "delete":
        del parent[key]
    elif action == "add" and isinstance(parent, dict):
        parent[f"extra_{type(value).__name__}"] = value
    elif action == "duplicate" and isinstance(parent, list):
        parent.append(parent[key])
    return data


@settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    choice=st.integers(0, 10**6),
    action=st.sampled_from(["replace", "replace", "delete", "add", "duplicate", "bytes"]),
    value=_VALUES,
    offset=st.floats(0, 1),
)
def test_random_mutations_only_ever_exit_0_or_2(choice, action, value, offset, capsys):
    base = _base_scene()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "scene"
        shutil.copytree(base.parent, folder)
        scene = folder / base.name
        if action == "bytes":  # flip a byte of a mesh or an image
            files = sorted(p for p in folder.rglob("*") if p.suffix in (".ply", ".exr"))
            target = files[choice % len(files)]
            raw = bytearray(target.read_bytes())
            raw[int(offset * (len(raw) - 1))] ^= 0xFF
            target.write_bytes(bytes(raw))
        else:
            data = yaml.safe_load(scene.read_text())
            paths = list(_paths(data))
            data = _mutate(data, paths[choice % len(paths)], action, value)
            scene.write_text(yaml.safe_dump(data, sort_keys=False))
        out = Path(tmp) / "out"
        code = main(["preprocess", str(scene), "--out", str(out), "--no-progress"])
        captured = capsys.readouterr()
        event(f"exit {code}")
        assert code in (0, 2), captured.err
        if code == 2:
            _one_line(captured.err, [])
            assert not out.exists()
        else:
            assert json.loads((out / "report.json").read_text())["counts"]["points"] > 0
