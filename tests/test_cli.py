"""The ``drprep`` command: a good run writes its outputs; bad input exits 2 with one line."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
import torch
import trimesh
import yaml
from PIL import Image

from drprep_torch import DRPoints
from drprep_torch.cli import main

from .scenes import floor_under_point_light, quad


@pytest.fixture
def scene_path(tmp_path) -> Path:
    return floor_under_point_light(tmp_path / "scene")


def _edit(path: Path, change) -> Path:
    data = yaml.safe_load(path.read_text())
    change(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_preprocess_writes_points_masks_and_report(scene_path, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    assert "points" in capsys.readouterr().out
    points = DRPoints.load(out / "points.pt")
    report = json.loads((out / "report.json").read_text())
    assert report["counts"]["points"] == points.num_points > 0
    assert report["counts"]["observations"] == points.num_observations
    for name, view in zip(points.camera_names, points.views, strict=True):
        mask = np.array(Image.open(out / "masks" / f"direct_{name}.png"))
        assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
        np.testing.assert_array_equal(mask == 255, view.direct.numpy())
        assert report["cameras"][name]["direct_pixels"] == int(view.direct.sum())
    assert report["rays"]["primary"] == sum(v.point.numel() for v in points.views)
    assert not list(tmp_path.glob(".out.*")), "temporary folders left behind"


def test_rerun_replaces_output_folder(scene_path, tmp_path):
    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    (out / "stale.txt").write_text("from an earlier run")
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    assert not (out / "stale.txt").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def _write_exr_channels(path: Path, channels: dict[str, np.ndarray]) -> None:
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, channels).write(str(path))


def _intrinsics(**intrinsics):
    """An edit giving camera 0 pixel intrinsics instead of fov_y."""

    def change(data):
        camera = data["cameras"]["list"][0]
        camera.pop("fov_y")
        camera["intrinsics"] = intrinsics

    return change


def _no_faces(scene_dir: Path) -> None:
    cloud = trimesh.PointCloud(np.random.default_rng(0).random((10, 3)))
    cloud.export(scene_dir / "meshes" / "floor.ply")


BAD_INPUTS = {
    "missing file": (lambda p: p.with_name("nope.yaml"), "nope.yaml", "not found"),
    "yaml syntax": (
        lambda p: (p.write_text("objects: [\n  - {name: floor\n"), p)[1],
        "scene.yaml",
        "YAML syntax error at line",
    ),
    "unknown key": (
        lambda p: _edit(p, lambda d: d["objects"][0].update(colour="red")),
        "objects[0].colour",
        "valid keys are: mesh, name",
    ),
    "missing mesh": (
        lambda p: _edit(p, lambda d: d["objects"][0].update(mesh="meshes/gone.ply")),
        "objects[0].mesh",
        "mesh file not found",
    ),
    "unreadable mesh": (
        lambda p: ((p.parent / "meshes" / "floor.ply").write_bytes(b"ply\nformat nonsense\n"), p)[
            1
        ],
        "objects[0].mesh",
        "cannot read mesh",
    ),
    "mesh without faces": (
        lambda p: (_no_faces(p.parent), p)[1],
        "objects[0].mesh",
        "has no faces",
    ),
    "exr without rgb": (
        lambda p: (
            _write_exr_channels(
                p.parent / "images" / "a.exr", {"Y": np.ones((40, 48), np.float32)}
            ),
            p,
        )[1],
        "cameras.list[0].image",
        "no R, G, B channel",
    ),
    "size disagrees with intrinsics": (
        lambda p: _edit(p, _intrinsics(fx=40, fy=40, cx=24, cy=20, width=64, height=40)),
        "cameras.list[0].intrinsics.width",
        "is 64 but a.exr is 48x40",
    ),
    "principal point outside image": (
        lambda p: _edit(p, _intrinsics(fx=40, fy=40, cx=90, cy=20)),
        "cameras.list[0].intrinsics",
        "intrinsics and image size disagree",
    ),
    "non-rigid to_world": (
        lambda p: _edit(
            p, lambda d: d["cameras"]["list"][0].update(to_world=np.diag([2.0, 1, 1, 1]).tolist())
        ),
        "cameras.list[0].to_world",
        "not a rigid transform",
    ),
    "fov_y out of range": (
        lambda p: _edit(p, lambda d: d["cameras"]["list"][1].update(fov_y=180)),
        "cameras.list[1].fov_y",
        "must be in (0, 180)",
    ),
    "no lights": (lambda p: _edit(p, lambda d: d.update(lights=[])), "lights", "no lights"),
    "duplicate object names": (
        lambda p: _edit(p, lambda d: d["objects"].append(dict(d["objects"][0]))),
        "objects[1].name",
        "two objects are named 'floor'",
    ),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line_and_no_output(case, scene_path, tmp_path, capsys):
    breaker, field, message = BAD_INPUTS[case]
    path = breaker(scene_path)
    out = tmp_path / "out"
    code = main(["preprocess", str(path), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    line = err[0]
    assert line.startswith("drprep: error: ")
    assert field in line and message in line, line
    assert str(path.name) in line or "a.exr" in line or "floor.ply" in line
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_console_script_exit_status(scene_path, tmp_path):
    """The installed entry point (not just ``main``) exits 2 on bad input."""
    _edit(scene_path, lambda d: d.update(lights=[]))
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "drprep_torch.cli",
            "preprocess",
            str(scene_path),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "lights" in result.stderr


def test_nan_inf_negative_pixels_are_counted_in_report(scene_path, tmp_path):
    from drprep_torch.imageio import write_exr

    image = np.full((40, 48, 3), 0.5, np.float32)
    image[1, 1], image[2, 2, 0], image[3, 3, 2] = np.nan, np.inf, -0.1
    write_exr(scene_path.parent / "images" / "b.exr", image)
    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["cameras"]["b"]["invalid_pixels"] == {
        "nan": 1,
        "inf": 1,
        "negative": 1,
        "total": 3,
    }
    assert report["counts"]["invalid_pixels"] == 3


def test_degenerate_triangles_are_dropped_with_a_warning(scene_path, tmp_path):
    floor = quad([0, 0, 0], [0, 1, 0], 2.0, up=(0, 0, 1))
    vertices = np.vstack([floor.vertices, [[0.5, 0, 0.5]]])
    faces = np.vstack([floor.faces, [[4, 4, 0]], [[0, 1, 1]]])
    trimesh.Trimesh(vertices, faces, process=False).export(
        scene_path.parent / "meshes" / "floor.ply"
    )
    out = tmp_path / "out"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    assert any("dropped 2 degenerate triangle" in str(w.message) for w in caught)
    report = json.loads((out / "report.json").read_text())
    assert report["objects"]["floor"]["dropped_degenerate_triangles"] == 2
    assert report["objects"]["floor"]["triangles"] == 2
    points = DRPoints.load(out / "points.pt")
    assert set(points.primitive_id.unique().tolist()) <= {0, 1}


def test_preprocess_writes_denoised_images_noise_masks_and_region_statistics(scene_path, tmp_path):
    from drprep_torch.imageio import read_exr

    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    points = DRPoints.load(out / "points.pt")
    report = json.loads((out / "report.json").read_text())
    for c, name in enumerate(points.camera_names):
        denoised = read_exr(out / "denoised" / f"{name}.exr")
        view = points.views[c]
        # Pixels that hold no observation keep their observed radiance.
        untouched = ~view.direct.numpy()
        np.testing.assert_array_equal(denoised[untouched], view.radiance.numpy()[untouched])
        noisy = np.array(Image.open(out / "masks" / f"noisy_{name}.png")) == 255
        assert not (noisy & ~view.direct.numpy()).any()
        assert (out / "masks" / f"highlight_{name}.png").is_file()
        region = report["regions"][name]["floor"]
        assert region["noisy"]["pixels"] == region["denoised"]["pixels"] == int(view.direct.sum())
        assert "reference" not in region  # this scene has no reference images
    counts = report["counts"]
    assert counts["noisy_observations"] == int(points.obs_noisy.sum())
    assert counts["mixed_observations"] == int(points.obs_mixed.sum()) > 0


def test_no_denoise_stops_after_point_formation(scene_path, tmp_path):
    out = tmp_path / "out"
    assert (
        main(["preprocess", str(scene_path), "--out", str(out), "--no-progress", "--no-denoise"])
        == 0
    )
    points = DRPoints.load(out / "points.pt")
    assert not (out / "denoised").exists() and "regions" not in json.loads(
        (out / "report.json").read_text()
    )
    assert torch.equal(points.obs_denoised, points.obs_radiance)


def test_report_command_prints_a_table_of_the_region_statistics(tmp_path, capsys):
    from .conftest import CORNELL_BOX

    out = tmp_path / "out"
    assert main(["preprocess", str(CORNELL_BOX), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:4] == ["camera", "region", "image", "pixels"]
    rows = [line.split() for line in table[2:-1]]
    assert {r[2] for r in rows} == {"noisy", "denoised", "reference"}
    red = {r[2]: r for r in rows if r[0] == "cam0" and r[1] == "red_wall"}
    report = json.loads((out / "report.json").read_text())
    assert float(red["reference"][6]) == pytest.approx(
        report["regions"]["cam0"]["red_wall"]["reference"]["mean"], rel=1e-3
    )
    assert main(["report", str(tmp_path / "missing")]) == 2


def test_fraction_selects_writes_selected_masks_and_counts(scene_path, tmp_path, capsys):
    from drprep_torch import DRPointDataset

    out = tmp_path / "out"
    args = ["preprocess", str(scene_path), "--out", str(out), "--no-progress", "--fraction", "0.1"]
    assert main(args) == 0
    points = DRPoints.load(out / "points.pt")
    report = json.loads((out / "report.json").read_text())
    floor = report["selection"]["objects"]["floor"]
    assert report["selection"]["fraction"] == 0.1
    assert floor["points"] == points.num_points
    assert floor["selected_points"] == int(points.selected.sum()) == -(-points.num_points // 10)
    obs_selected = points.selected[points.obs_point]
    assert floor["selected_observations"] == int(obs_selected.sum())
    for c, name in enumerate(points.camera_names):
        mask = np.array(Image.open(out / "masks" / f"selected_{name}.png")) == 255
        index, row, column = points.observations_in(c)
        expected = np.zeros_like(mask)
        expected[row.numpy(), column.numpy()] = obs_selected[index].numpy()
        np.testing.assert_array_equal(mask, expected)
    # The saved selection is what a Dataset serves when it is given no fraction.
    assert len(DRPointDataset(points)) == int(obs_selected.sum())
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    assert "selected (fraction 0.1)" in capsys.readouterr().out


@pytest.mark.parametrize("fraction", ["0", "1.5"])
def test_bad_fraction_exits_2(scene_path, tmp_path, capsys, fraction):
    out = tmp_path / "out"
    args = ["preprocess", str(scene_path), "--out", str(out), "--fraction", fraction]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fraction" in err[0]
    assert not out.exists()
