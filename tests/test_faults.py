"""Faults of the host and of hand-edited files: one line, the right exit status, nothing lost.

The CLI table breaks a Mitsuba XML scene, its options or the machine one way per row and
checks the exit status (2 for bad input, 1 for a fault of the machine), one stderr line that
says what was wrong and what to do, and every file under the test's folder unchanged. The
points-file rows edit a valid file and re-seal its checksum, as a hand edit would; the API rows
hand nonsense to training. Beside the tables: the process's streams stay the host's, the same
inputs give the same bytes, and sizes read from headers are refused before they are allocated.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from drprep_torch import DRPointDataset, DRPoints, InputError, load_scene, preprocess
from drprep_torch.cli import main
from drprep_torch.imageio import read_exr, write_exr
from drprep_torch.output_folder import output_folder
from drprep_torch.points_file import checksum

from .conftest import ROOT
from .test_output_folder import tree_digest

CBOX = ROOT / "data" / "mitsuba_cbox"
#: The fixture's images were rendered at res=96 (its file's default is 256).
CBOX_ARGS = ["--images", "images/{name}.exr", "-D", "res=96"]
MAX_LINE = 600
#: Peak resident memory a refused oversized header may cost (the interpreter and torch
#: included).
MAX_REFUSAL_RSS = 1 << 30


@pytest.fixture
def cbox(tmp_path, monkeypatch) -> Path:
    """A copy of the Mitsuba Cornell box, the working folder, with a previous output ``prev``."""
    folder = tmp_path / "scene"
    shutil.copytree(CBOX, folder)
    monkeypatch.chdir(folder)
    with output_folder(folder / "prev") as tmp:
        (tmp / "points.safetensors").write_bytes(b"a previous run's points")
    return folder


def _edit(relative: str, old: str, new: str):
    def change(folder: Path) -> None:
        path = folder / relative
        text = path.read_text()
        assert old in text, (relative, old)
        path.write_text(text.replace(old, new))

    return change


def _move_into_output(what: str, files: tuple[str, ...]):
    """Move the scene's ``what`` folder into the previous output and point ``files`` at it."""

    def change(folder: Path) -> None:
        shutil.move(folder / what, folder / "prev" / what)
        for name in files:
            path = folder / name
            path.write_text(path.read_text().replace(f"{what}/", f"prev/{what}/"))

    return change


def _yaml(text: str):
    def change(folder: Path) -> None:
        (folder / "scene.yaml").write_text(text)

    return change


def _point_light(position: str):
    return _edit(
        "cbox.xml",
        "</scene>",
        f'<emitter type="point"><point name="position" value="{position}"/></emitter></scene>',
    )


def _mount_point(folder: Path, monkeypatch) -> None:
    real = os.path.ismount
    prev = (folder / "prev").resolve()
    monkeypatch.setattr(os.path, "ismount", lambda p: Path(p).resolve() == prev or real(p))


#: case: (change to the scene folder, arguments after `preprocess`, exit status, what the line
#: says). `{long}` in an argument is a 300-character file name.
CLI_ROWS = {
    "xml meshes inside the previous output named by --out": (
        _move_into_output("meshes", ("fragments/shapes.xml", "cbox.xml")),
        ["cbox.xml", *CBOX_ARGS, "--out", "prev"],
        2,
        ["--out: holds the scene's input", "prev/meshes/cbox_"],
    ),
    "xml includes inside the previous output named by --out": (
        _move_into_output("fragments", ("cbox.xml",)),
        ["cbox.xml", *CBOX_ARGS, "--out", "prev"],
        2,
        ["--out: holds the scene's input", "prev/fragments/"],
    ),
    "--out is a mount point": (
        _mount_point,
        ["cbox.xml", *CBOX_ARGS, "--out", "prev"],
        2,
        ["--out: is a mount point", "name a folder inside it"],
    ),
    "--images longer than a file name may be": (
        None,
        ["cbox.xml", "--images", "images/{name}{long}.exr", "-D", "res=96", "--out", "prev"],
        2,
        ["--images: '", "311 bytes long: a file or folder name has at most 255"],
    ),
    "--images with a field of the name": (
        None,
        ["cbox.xml", "--images", "images/{name}{name.foo}.exr", "--out", "prev"],
        2,
        ["--images: pattern", "only {name} may be replaced"],
    ),
    "yaml images mapping to a number": (
        _yaml(
            "mitsuba: cbox.xml\ndefines: {res: 96}\n"
            "images: {sensor0: 5, sensor1: a, sensor2: b, sensor3: c}\n"
        ),
        ["scene.yaml", "--out", "prev"],
        2,
        ["scene.yaml: images (sensor0): must be a file, got 5"],
    ),
    "xml point light at a NaN position": (
        _point_light("nan, 0, 0"),
        ["cbox.xml", *CBOX_ARGS, "--out", "prev"],
        2,
        ["cbox.xml: emitter #1 position: must be finite"],
    ),
    "xml directional light without a direction": (
        _edit(
            "cbox.xml",
            "</scene>",
            '<emitter type="directional"><vector name="direction" value="0, 0, 0"/></emitter>'
            "</scene>",
        ),
        ["cbox.xml", *CBOX_ARGS, "--out", "prev"],
        2,
        ["emitter #1 direction: must be a finite, non-zero vector"],
    ),
    "xml reference to nothing: Mitsuba's reason whole": (
        _edit("fragments/shapes.xml", '<ref id="white"/>', '<ref id="whit"/>'),
        ["cbox.xml", *CBOX_ARGS, "--out", "prev"],
        2,
        ["Mitsuba cannot load it:", 'unresolved reference to "whit"', 'with id="whit" exists'],
    ),
}


@pytest.mark.parametrize("case", list(CLI_ROWS))
def test_every_fault_is_one_line_and_loses_nothing(mi, case, cbox, capsys, monkeypatch):
    change, arguments, status, expected = CLI_ROWS[case]
    if change is _mount_point:
        change(cbox, monkeypatch)
    elif change is not None:
        change(cbox)
    before = tree_digest(cbox.parent)
    arguments = [a.replace("{long}", "a" * 300) for a in arguments]
    assert main(["preprocess", *arguments, "--no-progress"]) == status
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.strip().splitlines()
    assert line.startswith("drprep: error: ") and len(line) <= MAX_LINE, line
    assert "[parser.cpp" not in line, line
    for text in expected:
        assert text in line, (text, line)
    assert tree_digest(cbox.parent) == before


def _run_cli(arguments: list[str], limit_file_bytes: int | None = None, rss: bool = False):
    """``drprep`` in a fresh process (a file-size limit set in it, its peak memory measured)."""
    code = (
        "import resource, sys\n"
        f"limit = {limit_file_bytes!r}\n"
        "if limit: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))\n"
        "from drprep_torch.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    command = [sys.executable, "-c", code, *arguments]
    if rss:
        command = ["/usr/bin/time", "-f", "peak-rss-kb %M", *command]
    return subprocess.run(command, capture_output=True, text=True, timeout=300)


def _peak_rss(result) -> int:
    found = re.search(r"peak-rss-kb (\d+)", result.stderr)
    assert found, result.stderr
    return int(found.group(1)) * 1024


def _error_lines(result) -> list[str]:
    """stderr without what ``/usr/bin/time`` adds."""
    timing = ("peak-rss-kb", "Command exited with non-zero status")
    return [line for line in result.stderr.splitlines() if not line.startswith(timing)]


def test_a_write_past_the_file_size_limit_exits_1_and_keeps_the_previous_output(mi, cbox):
    before = tree_digest(cbox.parent)
    result = _run_cli(
        ["preprocess", "cbox.xml", *CBOX_ARGS, "--out", "prev", "--no-progress"], 256 * 1024
    )
    assert result.returncode == 1, result.stderr
    (line,) = _error_lines(result)
    assert line.startswith("drprep: error: ") and "File too large" in line, line
    assert "raise it and run again" in line and "previous output is kept" in line, line
    assert tree_digest(cbox.parent) == before


# The output's files are written on several threads, so which one meets the full disk varies
# from run to run; the sizes make it the denoised images (OpenEXR's writer) on the smaller
# volume and mostly the points file on the larger.
@pytest.mark.parametrize("tmpfs", ["128k", "512k"], indirect=True)
def test_a_full_disk_and_a_real_mount_point_are_one_line_each(mi, cbox, tmpfs):
    arguments = ["preprocess", "cbox.xml", *CBOX_ARGS, "--no-progress", "--out"]
    result = _run_cli([*arguments, str(tmpfs)])
    assert result.returncode == 2
    (line,) = _error_lines(result)
    assert "is a mount point" in line and str(tmpfs / "drprep") in line, line
    result = _run_cli([*arguments, str(tmpfs / "drprep")])
    assert result.returncode == 1, result.stderr
    lines = _error_lines(result)
    assert len(lines) == 1, result.stderr
    (line,) = lines
    assert f"writing {tmpfs / 'drprep'}: No space left on device: free space there" in line, line
    assert list(tmpfs.iterdir()) == []  # the temporary is gone


# -- the points file, edited with a valid checksum ---------------------------------------------


def _header(path: Path) -> tuple[dict, int]:
    raw = path.read_bytes()
    size = int.from_bytes(raw[:8], "little")
    return json.loads(raw[8 : 8 + size]), size


def _rewrite_header(path: Path, header: dict) -> None:
    raw = path.read_bytes()
    size = int.from_bytes(raw[:8], "little")
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    path.write_bytes(len(text).to_bytes(8, "little") + text + raw[8 + size :])


def _resealed(path: Path, change) -> None:
    """Change the file's tensors or metadata with torch, and write a checksum that matches."""
    from safetensors.torch import load_file, save_file

    header, _ = _header(path)
    metadata = header["__metadata__"]
    tensors = load_file(str(path))
    meta = json.loads(metadata["meta"])
    change(tensors, meta)
    plain = {k: t for k, t in tensors.items() if not k.startswith("views.")}
    metadata["meta"] = json.dumps(meta, sort_keys=True, default=str)
    metadata["checksum"] = checksum(plain, [], meta)
    save_file(tensors, str(path), metadata=metadata)


def _set(name: str, index: tuple, value: float):
    def change(tensors, meta):
        tensors[name][index] = value

    return change


POINTS_ROWS = {
    "views claimed by the header, not held": (
        lambda p: _rewrite_header(
            p, {**_header(p)[0], "__metadata__": {**_header(p)[0]["__metadata__"], "views": "9"}}
        ),
        "views: says 9 views but the file holds tensors for at most 0",
    ),
    "NaN camera pose": (
        lambda p: _resealed(p, _set("camera_to_world", (0, 0, 3), math.nan)),
        "tensors.camera_to_world[0]: contains NaN or Inf",
    ),
    "zero focal length": (
        lambda p: _resealed(p, _set("intrinsics", (1, 0), 0.0)),
        "tensors.intrinsics[1].fx: must be > 0",
    ),
    "images larger than any machine": (
        lambda p: _resealed(p, _set("image_sizes", (0,), 10**9)),
        "tensors.image_sizes: its cameras' images hold",
    ),
    "metadata nested 200,000 deep": (
        lambda p: _deepen(p),
        "meta: unreadable metadata (nested too deeply)",
    ),
}


def _deepen(path: Path) -> None:
    header, _ = _header(path)
    header["__metadata__"]["meta"] = "[" * 200_000 + "]" * 200_000
    _rewrite_header(path, header)


@pytest.fixture(scope="module")
def cbox_points(mi) -> DRPoints:
    scene = load_scene(CBOX / "cbox.xml", str(CBOX / "images" / "{name}.exr"), defines={"res": 96})
    return preprocess(scene, progress=False)


@pytest.mark.parametrize("case", list(POINTS_ROWS))
def test_an_edited_points_file_is_refused_in_one_line(cbox_points, tmp_path, case):
    change, expected = POINTS_ROWS[case]
    path = cbox_points.save(tmp_path / "points.safetensors", views=False)
    change(path)
    with pytest.raises(InputError) as info:
        DRPoints.load(path)
    message = str(info.value)
    assert "\n" not in message and len(message) <= MAX_LINE
    assert message.startswith(f"{path}: ") and expected in message, message


def test_sizes_in_headers_are_refused_before_they_are_allocated(cbox_points, tmp_path, monkeypatch):
    """A points file claiming 10⁸ views and a 46000² EXR (2.1 G pixels) are refused within
    1 GB."""
    points = cbox_points.save(tmp_path / "points.safetensors", views=False)
    header, _ = _header(points)
    header["__metadata__"]["views"] = "100000000"
    _rewrite_header(points, header)
    load = f"from drprep_torch import DRPoints; DRPoints.load({str(points)!r})"
    result = subprocess.run(
        ["/usr/bin/time", "-f", "peak-rss-kb %M", sys.executable, "-c", load],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 1 and "views: says 100000000 views" in result.stderr
    assert _peak_rss(result) < MAX_REFUSAL_RSS

    scene = tmp_path / "scene"
    (scene / "images").mkdir(parents=True)
    huge = _exr_claiming(scene / "images" / "cam.exr", 46000, 46000)
    with monkeypatch.context() as patch:  # the check, whatever this machine's memory
        patch.setattr("drprep_torch.imageio.total_memory", lambda: 8 << 30)
        with pytest.raises(InputError, match=r"cam\.exr: image: is 46000x46000 pixels: decod"):
            read_exr(huge)
    (scene / "scene.yaml").write_text(
        "objects: [{name: floor, mesh: floor.ply}]\n"
        "lights: [{name: sun, type: point, position: [0, 2, 0], intensity: [1, 1, 1]}]\n"
        "cameras: {list: [{name: cam, image: images/cam.exr, fov_y: 40,\n"
        "  to_world: [[1, 0, 0, 0], [0, 1, 0, 1], [0, 0, 1, 3], [0, 0, 0, 1]]}]}\n"
    )
    (scene / "floor.ply").write_bytes(
        (ROOT / "data" / "cornell_box" / "meshes" / "floor.ply").read_bytes()
    )
    result = _run_cli(
        ["preprocess", str(scene / "scene.yaml"), "--out", str(tmp_path / "o")], rss=True
    )
    assert result.returncode == 2, result.stderr
    (line,) = _error_lines(result)
    assert "cameras.list[0].image: the 1 images hold 2116 M pixels" in line, line
    assert "more than this machine's" in line and "give smaller images" in line, line
    assert _peak_rss(result) < MAX_REFUSAL_RSS


def test_an_ldr_frame_claiming_more_pixels_than_pillow_decodes_is_one_line(tmp_path):
    """A PNG header claiming 30000² pixels: Pillow's decompression-bomb guard, as InputError."""
    import struct
    import zlib

    from drprep_torch.imageio import image_size

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", 30000, 30000, 8, 2, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IEND", b"")
    (tmp_path / "frame.png").write_bytes(png)
    with pytest.raises(InputError, match=r"frame\.png: frames\[0\]: too large to decode"):
        image_size(tmp_path / "frame.png", "frames[0]", "srgb")


def _exr_claiming(path: Path, width: int, height: int) -> Path:
    """A small EXR whose header is edited to claim ``width x height`` pixels."""
    write_exr(path, np.ones((2, 2, 3), np.float32))
    raw = bytearray(path.read_bytes())
    for name in (b"dataWindow\0box2i\0", b"displayWindow\0box2i\0"):
        at = raw.index(name) + len(name) + 4  # after the attribute's 4-byte size
        raw[at : at + 16] = np.array([0, 0, width - 1, height - 1], "<i4").tobytes()
    path.write_bytes(bytes(raw))
    return path


# -- the host's streams, and the same bytes from the same inputs -------------------------------


def _identity(fd: int) -> tuple[int, int]:
    stat = os.fstat(fd)
    return stat.st_dev, stat.st_ino


FIXTURES = {
    "cornell_box": [str(ROOT / "configs" / "cornell_box.yaml")],
    "cornell_box_direct": [str(ROOT / "configs" / "cornell_box_direct.yaml")],
    "still_life": [str(ROOT / "configs" / "still_life.yaml")],
    "glossy_sphere": [str(ROOT / "configs" / "glossy_sphere.yaml")],
    "textured": [str(ROOT / "configs" / "textured.yaml")],
    "tiles": [str(ROOT / "configs" / "tiles.yaml")],
    "mitsuba_cbox": [
        str(CBOX / "cbox.xml"),
        "--images",
        str(CBOX / "images" / "{name}.exr"),
        *CBOX_ARGS[2:],
    ],
}
#: What makes a run quick without changing what it reads and writes: the images, the
#: references and the masks (no denoising; one light sample).
QUICK = ["--no-denoise", "--light-samples", "1", "--penumbra-samples", "0"]
QUICK += ["--partial-samples", "0", "--faint-samples", "0", "--penumbra-outline-samples", "0"]
QUICK += ["--no-progress"]


@pytest.mark.slow
@pytest.mark.parametrize("fixture", list(FIXTURES))
def test_the_summary_line_comes_in_50_of_50_runs(mi, fixture, tmp_path, capfd):
    """While the host's own threads read EXRs (cut-short ones too), every run prints its
    summary line on the process's stdout, and fds 1 and 2 stay the ones the host had."""
    streams = [_identity(1), _identity(2)]
    damaged = tmp_path / "damaged.exr"
    write_exr(damaged, np.random.default_rng(0).random((64, 64, 3), np.float32))
    damaged.write_bytes(damaged.read_bytes()[: damaged.stat().st_size // 2])
    stop = threading.Event()

    def host_reading():
        while not stop.wait(0.005):  # now and then, as a host's own work would
            read_exr(ROOT / "data" / "glossy_sphere" / "reference" / "cam0.exr")
            with pytest.raises(InputError):
                read_exr(damaged)

    reader = threading.Thread(target=host_reading)
    reader.start()
    try:
        for run in range(50):
            out = tmp_path / "out"
            assert main(["preprocess", *FIXTURES[fixture], "--out", str(out), *QUICK]) == 0
            printed = capfd.readouterr().out.splitlines()
            assert len(printed) == 1 and f"-> {out}" in printed[0], (run, printed)
            assert [_identity(1), _identity(2)] == streams, run
    finally:
        stop.set()
        reader.join()


def test_the_same_inputs_give_the_same_bytes(mi, tmp_path, capsys):
    arguments = ["preprocess", *FIXTURES["mitsuba_cbox"], "--fraction", "0.3", "--no-progress"]
    for name, threads in (("a", "1"), ("b", "2")):
        out = tmp_path / name
        assert main([*arguments, "--out", str(out), "--threads", threads]) == 0
    first, second = ((tmp_path / n / "points.safetensors").read_bytes() for n in "ab")
    assert first == second
    report = json.loads((tmp_path / "b" / "report.json").read_text())
    assert report["config"]["threads"] == 2 and report["seconds"]["total"] > 0


# -- training -----------------------------------------------------------------------------------


def test_a_dataset_from_a_file_keeps_the_fraction_it_was_selected_with(cbox_points, tmp_path):
    from drprep_torch import select
    from drprep_torch.stages.selection import SelectionConfig

    path = select(cbox_points, SelectionConfig(fraction=0.3)).save(tmp_path / "p.safetensors")
    points = DRPoints.load(path)
    ds = DRPointDataset(points)
    assert ds.selection.fraction == 0.3
    before = ds.selected_points.clone()
    ds.reselect(torch.ones(points.num_observations))
    assert ds.selected_points.sum() == before.sum()  # 30 % before and after
    assert DRPointDataset(points, fraction=0.1).selection.fraction == 0.1


@pytest.fixture(scope="module")
def cbox_model(mi):
    from drprep_torch import MitsubaRays

    return MitsubaRays(CBOX / "cbox.xml", defines={"res": 96})


def _model(**settings):
    from drprep_torch import MitsubaRays

    return lambda: MitsubaRays(CBOX / "cbox.xml", defines={"res": 96}, **settings)


TRAINING_ROWS = {
    "spp 0": (_model(spp=0), "spp must be an integer >= 1, got 0"),
    "spp -3": (_model(spp=-3), "spp must be an integer >= 1, got -3"),
    "render_spp 0": (_model(render_spp=0), "render_spp must be an integer >= 1, got 0"),
    "a mono variant": (_model(variant="llvm_ad_mono"), "variant must be"),
    "no keys": (_model(keys=[]), "keys must be a non-empty list"),
    "a key that is not differentiable": (  # Dr.Jit names the type after the variant first set
        _model(keys=["sensor0.film.size"]),
        r"'sensor0\.film\.size' \((Scalar)?Vector2u\) cannot be fitted",
    ),
}
FIT_ROWS = {
    "batch_size 0": ({"batch_size": 0}, "batch_size must be an integer >= 1, got 0"),
    "lr NaN": ({"lr": math.nan}, "lr must be a finite number > 0, got nan"),
    "bounds with NaN": ({"bounds": (math.nan, 1.0)}, "bounds must be (low, high)"),
    "bounds reversed": ({"bounds": (1.0, 0.0)}, "bounds must be (low, high)"),
}


@pytest.mark.parametrize("case", list(TRAINING_ROWS))
def test_mitsuba_rays_refuses_bad_settings_before_any_pass(mi, case):
    build, expected = TRAINING_ROWS[case]
    with pytest.raises(ValueError) as info:
        build()
    assert re.search(expected, str(info.value)) and "\n" not in str(info.value), info.value


@pytest.mark.parametrize("case", list(FIT_ROWS))
def test_fit_refuses_bad_settings_before_any_pass(cbox_model, cbox_points, case):
    settings, expected = FIT_ROWS[case]
    before = cbox_model.named_values()
    with pytest.raises(ValueError, match=re.escape(expected)):
        cbox_model.fit(DRPointDataset(cbox_points, 0.1), 1, **settings)
    after = cbox_model.named_values()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_fit_refuses_a_dataset_of_another_scene(cbox_model, cbox_points, cornell_points):
    cbox_model.check_dataset(DRPointDataset(cbox_points, 0.1))
    with pytest.raises(ValueError, match="made from another scene"):
        cbox_model.fit(DRPointDataset(cornell_points, 0.1), 1)


@pytest.mark.parametrize("variant", ["llvm_ad_mono", "scalar_spectral"])
def test_the_variant_a_caller_set_is_neither_used_nor_lost(mi, variant, cbox_points):
    images = str(CBOX / "images" / "{name}.exr")
    expected = load_scene(CBOX / "cbox.xml", images, defines={"res": 96})
    mi.set_variant(variant)
    try:
        scene = load_scene(CBOX / "cbox.xml", images, defines={"res": 96})
        assert mi.variant() == variant
        assert scene.geometry_hash == expected.geometry_hash
        assert [o.material for o in scene.objects] == [o.material for o in expected.objects]
        from drprep_torch import MitsubaRays

        model = MitsubaRays(CBOX / "cbox.xml", defines={"res": 96})
        assert mi.variant() == variant
        ds = DRPointDataset(cbox_points, 0.1)
        batch = ds[torch.arange(64)]
        assert model(batch["origin"], batch["direction"]).shape == (64, 3)
        assert mi.variant() == variant
    finally:
        mi.set_variant("llvm_ad_rgb")


def test_a_device_torch_cannot_use_is_refused_by_name(cbox_points, tmp_path):
    path = cbox_points.save(tmp_path / "points.safetensors", views=False)
    with pytest.raises(ValueError, match="map_location must be a torch device, got 'bogus'"):
        DRPoints.load(path, map_location="bogus")
    with pytest.raises(ValueError, match="device must be a torch device"):
        DRPointDataset(cbox_points, device="gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="torch has no CUDA device here"):
            DRPointDataset(cbox_points, device="cuda")


def test_the_memory_check_lets_the_scale_benchmark_through(monkeypatch):
    """100 cameras of 800² (6.4 GB measured) fit a 16 GB machine and not a 4 GB one."""
    from types import SimpleNamespace

    from drprep_torch.importers import readers

    cameras = [SimpleNamespace(width=800, height=800, image=Path(f"c{i}.exr")) for i in range(100)]
    where = [(Path("scene.yaml"), f"cameras.list[{i}].image") for i in range(100)]
    monkeypatch.setattr(readers, "total_memory", lambda: 16 << 30)
    readers._check_memory(cameras, where, None)
    monkeypatch.setattr(readers, "total_memory", lambda: 4 << 30)
    with pytest.raises(InputError, match=r"the 100 images hold 64 M pixels .* about 7 GiB"):
        readers._check_memory(cameras, where, None)
