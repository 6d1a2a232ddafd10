"""``drprep fit``: from a points file to fitted materials, a scene file that renders them,
the loss of every step, and one line for every bad input."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from drprep_torch.cli import main
from drprep_torch.imageio import read_exr

from .conftest import ROOT

DIRECT = ROOT / "data" / "cornell_box_direct"


@pytest.fixture(scope="module")
def direct_box(mi, tmp_path_factory):
    """The direct-only Cornell box's points, and a copy of its scene whose reflectances all
    start at 0.5 (the same geometry, so the same geometry hash)."""
    folder = tmp_path_factory.mktemp("direct_box")
    shutil.copytree(DIRECT / "meshes", folder / "meshes")
    text = (DIRECT / "scene.xml").read_text()
    start = folder / "start.xml"
    start.write_text(_grey(text))
    points = folder / "points"
    images = str(DIRECT / "images" / "{name}.exr")
    args = ["preprocess", str(DIRECT / "scene.xml"), "--images", images, "--fraction", "0.1"]
    assert main([*args, "--out", str(points), "--no-progress"]) == 0
    return start, points / "points.safetensors", folder


def _grey(text: str) -> str:
    import re

    return re.sub(r'(<rgb name="reflectance" value=")[^"]*(")', r"\g<1>0.5, 0.5, 0.5\g<2>", text)


def _render_errors(mi, xml) -> dict[str, float]:
    """Mean squared difference of the scene's renders (256 spp) from the box's ``images``
    (8 spp, whose own noise is most of it) and from its ``reference`` renders (1024 spp)."""
    from drprep_torch.mitsuba_loader import load_mitsuba_file

    scene = load_mitsuba_file(mi, xml)  # its sensors named as the images are
    errors: dict[str, list[float]] = {"images": [], "reference": []}
    for k, sensor in enumerate(scene.sensors()):
        render = np.array(mi.render(scene, sensor=sensor, spp=256, seed=k))[..., :3]
        for folder, found in errors.items():
            image = read_exr(DIRECT / folder / f"{sensor.id()}.exr")
            found.append(float(np.mean((render - image) ** 2)))
    return {folder: float(np.mean(found)) for folder, found in errors.items()}


def test_fit_writes_a_scene_that_renders_closer_to_the_images_than_its_start(
    mi, direct_box, tmp_path, capsys
):
    start, points, _ = direct_box
    out = tmp_path / "fitted"
    args = ["fit", str(start), "--points", str(points), "--out", str(out), "--iterations", "150"]
    assert main([*args, "--lr", "0.03", "--no-progress"]) == 0
    assert "fitted 7 keys" in capsys.readouterr().out
    result = json.loads((out / "fitted.json").read_text())
    assert result["integrator"]["type"] == "direct"  # the scene file's own
    assert (result["observed_targets"], result["pixel_filter"]) == ("view_dependent", "box")
    assert result["iterations"] == 150
    with open(out / "loss.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 150 and float(rows[-1]["loss"]) < float(rows[0]["loss"])
    red = np.array(result["values"]["red_wall.bsdf.reflectance.value"])
    np.testing.assert_allclose(red, [0.570068, 0.0430135, 0.0443706], rtol=0.05, atol=0.005)
    fitted_error, start_error = _render_errors(mi, out / "scene.xml"), _render_errors(mi, start)
    for folder, factor in (("images", 1.0), ("reference", 0.25)):
        assert fitted_error[folder] < factor * start_error[folder], (fitted_error, start_error)


def test_fit_writes_a_fitted_texture_beside_the_scene_that_uses_it(mi, textured_quad, tmp_path):
    xml, points_in_memory, truth = textured_quad
    points = tmp_path / "points.safetensors"
    points_in_memory.save(points)
    out = tmp_path / "fitted"
    key = "floor.bsdf.reflectance.data"
    args = ["fit", str(xml), "--points", str(points), "--out", str(out), "--keys", key]
    args += ["--rank-by", "coverage", "--fraction", "0.3", "--iterations", "60", "--lr", "0.05"]
    assert main([*args, "--no-progress"]) == 0
    result = json.loads((out / "fitted.json").read_text())
    assert result["texture_levels"] == {key: 5}  # all: 16, 8, 4, 2, 1 texels a side
    texture = out / result["values"][key]["file"]
    assert result["values"][key]["shape"] == list(truth.shape)
    fitted = read_exr(texture)
    assert float(np.abs(fitted - truth).mean()) < float(np.abs(0.5 - truth).mean())
    loaded = mi.traverse(mi.load_file(str(out / "scene.xml")))
    np.testing.assert_allclose(np.array(loaded[key]), fitted, rtol=1e-5, atol=1e-6)
    # The same geometry, so the same points train it further.
    from drprep_torch.importers.mitsuba_xml import mitsuba_geometry_hash

    assert mitsuba_geometry_hash(out / "scene.xml") == mitsuba_geometry_hash(xml)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_the_targets_and_the_pixel_filter_are_chosen_and_recorded(direct_box, tmp_path):
    start, points, _ = direct_box
    out = tmp_path / "fitted"
    args = ["fit", str(start), "--points", str(points), "--out", str(out), "--iterations", "2"]
    choice = ["--observed-targets", "all", "--pixel-filter", "point", "--no-progress"]
    assert main([*args, *choice]) == 0
    result = json.loads((out / "fitted.json").read_text())
    assert (result["observed_targets"], result["pixel_filter"]) == ("all", "point")


@pytest.mark.parametrize("tmpfs", ["4k"], indirect=True)  # a page: the output's marker
def test_a_full_disk_after_the_fit_exits_1_in_one_line_and_leaves_nothing(
    direct_box, tmpfs, capsys
):
    start, points, _ = direct_box
    out = tmpfs / "fitted"
    args = ["fit", str(start), "--points", str(points), "--out", str(out), "--iterations", "2"]
    assert main([*args, "--no-progress"]) == 1
    line = _one_line(capsys)
    assert f"writing {out}: No space left on device: free space there" in line, line
    assert list(tmpfs.iterdir()) == []


def test_a_key_the_scene_does_not_have_exits_2_naming_it(direct_box, tmp_path, capsys):
    start, points, _ = direct_box
    out = tmp_path / "out"
    args = ["fit", str(start), "--points", str(points), "--out", str(out)]
    assert main([*args, "--keys", "floor.bsdf.roughness"]) == 2
    assert "floor.bsdf.roughness" in _one_line(capsys) and not out.exists()


@pytest.mark.parametrize("option", [["--texture-levels", "0"], ["--smoothness", "-1"]])
def test_bad_texture_settings_exit_2(direct_box, tmp_path, capsys, option):
    start, points, _ = direct_box
    out = tmp_path / "fitted"
    args = ["fit", str(start), "--points", str(points), "--out", str(out), *option]
    assert main(args) == 2
    assert option[0].lstrip("-") in _one_line(capsys)
    assert not out.exists()


def test_points_of_another_scene_exit_2(mi, direct_box, cornell_points, tmp_path, capsys):
    start, _, _ = direct_box
    other = tmp_path / "other.safetensors"
    cornell_points.save(other)  # the path-traced box: other cameras
    out = tmp_path / "out"
    assert main(["fit", str(start), "--points", str(other), "--out", str(out)]) == 2
    assert "another scene" in _one_line(capsys) and not out.exists()


def test_an_integrator_without_a_derivative_exits_2_naming_those_that_work(
    direct_box, tmp_path, capsys
):
    start, points, _ = direct_box
    out = tmp_path / "out"
    args = ["fit", str(start), "--points", str(points), "--out", str(out)]
    assert main([*args, "--integrator", "path"]) == 2
    line = _one_line(capsys)
    assert "'path'" in line and "prb" in line and not out.exists()


def test_a_key_the_scene_file_does_not_set_exits_2(textured_quad, tmp_path, capsys):
    """The light's BSDF is Mitsuba's default, made at load: nothing in the file to write."""
    xml, points_in_memory, _ = textured_quad
    points = tmp_path / "points.safetensors"
    points_in_memory.save(points)
    out = tmp_path / "out"
    args = ["fit", str(xml), "--points", str(points), "--out", str(out)]
    assert main([*args, "--keys", "light.bsdf.reflectance.value"]) == 2
    assert "cannot be written back" in _one_line(capsys) and not out.exists()


def test_a_scene_file_mitsuba_cannot_read_exits_2(direct_box, tmp_path, capsys):
    _, points, folder = direct_box
    broken = folder / "broken.xml"
    broken.write_text('<scene version="3.0.0"><shape type="ply"><string name="filename" '
                      'value="meshes/missing.ply"/></shape></scene>')  # fmt: skip
    out = tmp_path / "out"
    assert main(["fit", str(broken), "--points", str(points), "--out", str(out)]) == 2
    assert "broken.xml" in _one_line(capsys) and not out.exists()


def test_a_scene_files_path_integrator_fits_through_prb(mi):
    from drprep_torch.fit_run import scene_integrator
    from drprep_torch.mitsuba_loader import parse_scene_file

    path_traced = parse_scene_file(mi, ROOT / "data" / "cornell_box" / "scene.xml")
    assert scene_integrator(mi, path_traced, None) == {"type": "prb", "max_depth": 8}
    direct = scene_integrator(mi, parse_scene_file(mi, DIRECT / "scene.xml"), 3)
    assert direct == {"type": "direct", "emitter_samples": 1, "bsdf_samples": 1, "max_depth": 3}
