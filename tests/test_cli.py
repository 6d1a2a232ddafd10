"""The ``drprep`` command: a good run writes its outputs; bad input exits 2 with one line."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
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
    args = ["preprocess", str(scene_path), "--out", str(out), "--no-progress", "--keep-views"]
    assert main(args) == 0
    assert "points" in capsys.readouterr().out
    points = DRPoints.load(out / "points.safetensors")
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


def test_console_script_prints_one_line_for_a_damaged_image(scene_path, tmp_path):
    """The installed entry point exits 2 with one line on stderr and nothing on stdout, even
    where the EXR library itself reports the damage."""
    image = scene_path.parent / "images" / "a.exr"
    image.write_bytes(image.read_bytes()[: image.stat().st_size // 2])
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
    assert result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    assert "a.exr: cameras.list[0].image: not a readable OpenEXR file" in line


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
    points = DRPoints.load(out / "points.safetensors")
    assert set(points.primitive_id.unique().tolist()) <= {0, 1}


def test_preprocess_writes_denoised_images_noise_masks_and_region_statistics(scene_path, tmp_path):
    from drprep_torch.imageio import read_exr

    out = tmp_path / "out"
    args = ["preprocess", str(scene_path), "--out", str(out), "--no-progress", "--keep-views"]
    assert main(args) == 0
    points = DRPoints.load(out / "points.safetensors")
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
    points = DRPoints.load(out / "points.safetensors")
    assert not (out / "denoised").exists()
    assert torch.equal(points.obs_denoised, points.obs_radiance)
    regions = json.loads((out / "report.json").read_text())["regions"]
    assert {image for camera in regions.values() for r in camera.values() for image in r} == {
        "noisy"
    }


def test_a_no_denoise_report_keeps_the_noisy_images_against_their_references(tmp_path, capsys):
    from .conftest import CORNELL_BOX

    out = tmp_path / "out"
    argv = ["preprocess", str(CORNELL_BOX), "--out", str(out), "--no-progress", "--no-denoise"]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[3:-1]]
    assert {r[2] for r in rows} == {"noisy", "reference"}
    noisy = [r for r in rows if r[2] == "noisy"]
    assert len(noisy) == 3 * 7 and all(float(r[12]) > 0 for r in noisy)  # relMSE


def test_report_command_prints_a_table_of_the_region_statistics(tmp_path, capsys):
    from .conftest import CORNELL_BOX

    out = tmp_path / "out"
    assert main(["preprocess", str(CORNELL_BOX), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert "luminance" in table[0] and "luminance_scale 1" in table[0]  # the units
    assert table[1].split() == [
        "camera", "region", "image", "pixels", "max", "min", "mean", "std", "x", "y", "rmse",
        "relMSE", "PSNR",
    ]  # fmt: skip
    rows = [line.split() for line in table[3:-1]]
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
    points = DRPoints.load(out / "points.safetensors")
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


def test_rank_by_is_recorded_in_the_points_file_and_served_by_its_dataset(scene_path, tmp_path):
    from drprep_torch import DRPointDataset
    from drprep_torch.stages.selection import SelectionConfig, select

    out = tmp_path / "out"
    args = ["preprocess", str(scene_path), "--out", str(out), "--no-progress"]
    args += ["--fraction", "0.1", "--rank-by", "coverage", "--cell-size", "0.5"]
    assert main(args) == 0
    points = DRPoints.load(out / "points.safetensors")
    assert points.info.selection["rank_by"] == "coverage"
    assert points.info.selection["cell_size"] == 0.5
    ds = DRPointDataset(points)  # the file's rule: reselections keep to its cells
    assert ds.selection == SelectionConfig(fraction=0.1, rank_by="coverage", cell_size=0.5)
    again = select(points, ds.selection)
    assert torch.equal(again.selected, points.selected)


def test_a_rule_without_a_fraction_keeps_every_point_and_records_the_rule(scene_path, tmp_path):
    out = tmp_path / "out"
    args = ["preprocess", str(scene_path), "--out", str(out), "--no-progress"]
    assert main([*args, "--rank-by", "irradiance"]) == 0
    points = DRPoints.load(out / "points.safetensors")
    assert bool(points.selected.all()) and points.info.selection["rank_by"] == "irradiance"


def test_cells_in_texels_are_recorded_and_plain_objects_keep_the_default_cells(
    scene_path, tmp_path
):
    from drprep_torch.stages.selection import SelectionConfig, select

    out = tmp_path / "out"
    args = ["preprocess", str(scene_path), "--out", str(out), "--no-progress"]
    assert main([*args, "--fraction", "0.1", "--rank-by", "coverage", "--cell-texels", "4"]) == 0
    points = DRPoints.load(out / "points.safetensors")
    assert points.info.selection["cell_texels"] == 4.0
    default = select(points, SelectionConfig(fraction=0.1, rank_by="coverage"))
    assert torch.equal(points.selected, default.selected)  # no bitmap: no texels


@pytest.mark.parametrize(
    "option",
    [
        ["--rank-by", "brightness"],
        ["--cell-size", "-1"],
        ["--cell-texels", "0"],
        ["--cell-size", "0.5", "--cell-texels", "4"],
    ],
)
def test_bad_rank_options_exit_2(scene_path, tmp_path, capsys, option):
    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), *option]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option[-2].lstrip("-").split("-")[0] in err[0]
    assert not out.exists()


@pytest.mark.parametrize("fraction", ["0", "1.5"])
def test_bad_fraction_exits_2(scene_path, tmp_path, capsys, fraction):
    out = tmp_path / "out"
    args = ["preprocess", str(scene_path), "--out", str(out), "--fraction", fraction]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fraction" in err[0]
    assert not out.exists()


def test_report_json_is_strict_json_with_null_for_missing_statistics(scene_path, tmp_path):
    hidden = quad([0, -5, 0], [0, 1, 0], 1.0, up=(0, 0, 1))  # under the floor: never lit
    hidden.export(scene_path.parent / "meshes" / "hidden.ply")
    data = yaml.safe_load(scene_path.read_text())
    data["objects"].append({"name": "hidden", "mesh": "meshes/hidden.ply"})
    scene_path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0

    def refuse(constant):
        raise AssertionError(f"report.json holds {constant}, which strict JSON parsers reject")

    report = json.loads((out / "report.json").read_text(), parse_constant=refuse)
    empty = report["regions"]["a"]["hidden"]["noisy"]
    assert empty["pixels"] == 0 and empty["mean"] is None and empty["x"] is None


def test_report_piped_into_a_reader_that_leaves_early_is_no_error(scene_path, tmp_path):
    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    command = [sys.executable, "-m", "drprep_torch.cli", "report", str(out)]
    # `true` leaves before the report is printed: the write meets a closed pipe.
    shell = f"{subprocess.list2cmdline(command)} | true; exit ${{PIPESTATUS[0]}}"
    result = subprocess.run(["bash", "-c", shell], capture_output=True, text=True)
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr


def test_points_file_leaves_the_pixel_buffers_out_unless_asked(scene_path, tmp_path):
    from drprep_torch import DRPointDataset

    lean, full = tmp_path / "lean", tmp_path / "full"
    assert main(["preprocess", str(scene_path), "--out", str(lean), "--no-progress"]) == 0
    args = ["preprocess", str(scene_path), "--out", str(full), "--no-progress", "--keep-views"]
    assert main(args) == 0
    without, with_views = (
        DRPoints.load(lean / "points.safetensors"),
        DRPoints.load(full / "points.safetensors"),
    )
    assert without.views == [] and len(with_views.views) == 2
    assert torch.equal(without.obs_denoised, with_views.obs_denoised)
    pixels = sum(v.object_id.numel() for v in with_views.views)
    saved = (full / "points.safetensors").stat().st_size - (
        lean / "points.safetensors"
    ).stat().st_size
    assert saved >= 30 * pixels  # the buffers are what makes a file large
    a, b = DRPointDataset(without, fraction=0.5), DRPointDataset(with_views, fraction=0.5)
    assert torch.equal(a[torch.arange(len(a))]["direction"], b[torch.arange(len(b))]["direction"])


def test_help_version_and_option_errors_load_none_of_the_pipeline():
    """What makes them answer at once: torch, numba, Embree and kornia stay unimported."""
    probe = (
        "import sys\n"
        "from drprep_torch.cli import main\n"
        "codes = [main(['--help']), main(['--version']), main(['preprocess', 'x', '--bogus'])]\n"
        "heavy = {'torch', 'numba', 'embreex', 'kornia', 'trimesh', 'mitsuba'} & set(sys.modules)\n"
        "print(codes, sorted(heavy), file=sys.stderr)\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert result.stderr.strip().splitlines()[-1] == "[0, 0, 2] []", result.stderr


def test_report_json_says_its_units(scene_path, tmp_path):
    out = tmp_path / "out"
    assert main(["preprocess", str(scene_path), "--out", str(out), "--no-progress"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["luminance_scale"] == 1.0
    assert "luminance_scale" in report["units"]["luminance"] and "dB" in report["units"]["psnr"]
    stats = next(iter(next(iter(report["regions"].values())).values()))["noisy"]
    assert "std" in stats and "rmse" not in stats  # no reference: no error to measure


FIXTURES = {
    "cornell_box": ["configs/cornell_box.yaml"],
    "cornell_box_direct": ["configs/cornell_box_direct.yaml"],
    "still_life": ["configs/still_life.yaml"],
    "glossy_sphere": ["configs/glossy_sphere.yaml"],
    "textured": ["configs/textured.yaml"],
    "tiles": ["configs/tiles.yaml"],
    "mitsuba_cbox": [
        "data/mitsuba_cbox/cbox.xml",
        "--define",
        "res=96",
        "--images",
        "data/mitsuba_cbox/images/{name}.exr",
    ],
}


@pytest.mark.slow
@pytest.mark.parametrize("fixture", list(FIXTURES))
def test_no_output_is_negative_or_not_finite(fixture, tmp_path, monkeypatch):
    """Radiance is never negative: not in the points file, not in any denoised image."""
    from drprep_torch.imageio import read_exr

    from .conftest import ROOT

    if fixture in ("mitsuba_cbox", "textured"):
        pytest.importorskip("mitsuba")
    monkeypatch.chdir(ROOT)
    out = tmp_path / "out"
    assert main(["preprocess", *FIXTURES[fixture], "--out", str(out), "--no-progress"]) == 0
    points = DRPoints.load(out / "points.safetensors")
    for name in ("obs_radiance", "obs_denoised"):
        values = getattr(points, name)
        assert bool(torch.isfinite(values).all()) and float(values.min()) >= 0.0, name
    images = sorted((out / "denoised").glob("*.exr"))
    assert len(images) == points.num_cameras
    for image in images:
        pixels = read_exr(image, "denoised")
        assert np.isfinite(pixels).all() and pixels.min() >= 0.0, image.name


def test_oidn_prior_asks_the_texture_filter_for_open_image_denoise_s_prior():
    from drprep_torch.cli import _preprocess_config, build_parser
    from drprep_torch.stages.view_detail import OIDN_PRIOR_WEIGHT

    parser = build_parser()
    argv = ["preprocess", "scene.yaml", "--out", "out"]
    plain = _preprocess_config(parser.parse_args(argv))
    asked = _preprocess_config(parser.parse_args([*argv, "--oidn-prior"]))
    assert plain.view_detail.oidn_weight == 0.0
    assert asked.view_detail.oidn_weight == OIDN_PRIOR_WEIGHT > 0
    assert asked.view_detail.oidn_device == "auto"
    on_cpu = _preprocess_config(parser.parse_args([*argv, "--oidn-prior", "--oidn-device", "cpu"]))
    assert on_cpu.view_detail.oidn_device == "cpu"


def test_oidn_device_takes_each_of_the_prior_s_devices_and_refuses_another_name(capsys):
    """The parser spells them out, so that ``--help`` needs no torch; they are the stage's."""
    from drprep_torch.cli import build_parser
    from drprep_torch.stages.oidn_prior import DEVICES

    parser = build_parser()
    argv = ["preprocess", "scene.yaml", "--out", "out", "--oidn-device"]
    assert [parser.parse_args([*argv, device]).oidn_device for device in DEVICES] == list(DEVICES)
    with pytest.raises(SystemExit) as exited:
        parser.parse_args([*argv, "gpu"])
    assert exited.value.code == 2 and "invalid choice: 'gpu'" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_oidn_device_cuda_where_there_is_none_exits_2_in_one_line_before_anything_is_written(
    scene_path, tmp_path, capsys
):
    out = tmp_path / "out"
    argv = ["preprocess", str(scene_path), "--out", str(out), "--no-progress", "--oidn-prior"]
    assert main([*argv, "--oidn-device", "cuda"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "oidn_device must be auto or cpu where torch and Open Image Denoise see no" in line
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
