"""``--out`` replaces only a previous drprep output; interrupted runs leave nothing behind."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drprep_torch.cli import main
from drprep_torch.output_folder import MARKER, is_output_folder, output_folder, sweep_stale

from .conftest import CORNELL_BOX
from .scenes import floor_under_point_light


def tree_digest(root: Path) -> dict[str, str]:
    """Every path under ``root`` with a hash of its content (or its link target)."""
    out = {}
    for path in sorted(root.rglob("*")):
        key = str(path.relative_to(root))
        if path.is_symlink():
            out[key] = "link:" + os.readlink(path)
        elif path.is_file():
            out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
        else:
            out[key] = "dir"
    return out


@pytest.fixture
def scene_path(tmp_path) -> Path:
    return floor_under_point_light(tmp_path / "scene")


def _run(scene: Path, out: Path, *extra: str) -> int:
    return main(["preprocess", str(scene), "--out", str(out), "--no-progress", *extra])


def _outs(scene: Path) -> dict[str, Path]:
    folder = scene.parent
    (folder.parent / "notes.txt").write_text("the user's own file")
    (folder.parent / "mine").mkdir()
    (folder.parent / "mine" / "thesis.tex").write_text("the user's own folder")
    (folder.parent / "link").symlink_to(folder.parent / "mine")
    return {
        "an existing file": folder.parent / "notes.txt",
        "a non-empty folder of the user's": folder.parent / "mine",
        "a symbolic link": folder.parent / "link",
        "the scene file's folder": folder,
        "the images folder": folder / "images",
        "the meshes folder": folder / "meshes",
        "an ancestor of the inputs": folder.parent,
        "a path under a file": folder.parent / "notes.txt" / "out",
        "the scene file itself": scene,
    }


REFUSED = [
    "an existing file",
    "a non-empty folder of the user's",
    "a symbolic link",
    "the scene file's folder",
    "the images folder",
    "the meshes folder",
    "an ancestor of the inputs",
    "a path under a file",
    "the scene file itself",
]


@pytest.mark.parametrize("case", REFUSED)
def test_out_that_is_not_a_drprep_output_is_refused_and_nothing_changes(
    case, scene_path, tmp_path, capsys
):
    out = _outs(scene_path)[case]
    before = tree_digest(tmp_path)
    assert _run(scene_path, out) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and str(out) in err[0], err
    assert tree_digest(tmp_path) == before


def test_out_inside_an_input_output_is_refused(scene_path, tmp_path, capsys):
    """A previous output whose denoised image is now an input may not be replaced."""
    out = tmp_path / "out"
    assert _run(scene_path, out) == 0
    import yaml

    data = yaml.safe_load(scene_path.read_text())
    data["cameras"]["list"][0]["image"] = str(out / "denoised" / "a.exr")
    scene_path.write_text(yaml.safe_dump(data))
    before = tree_digest(tmp_path)
    assert _run(scene_path, out) == 2
    assert "holds the scene's input" in capsys.readouterr().err
    assert tree_digest(tmp_path) == before


def test_new_path_empty_folder_and_previous_output_are_accepted(scene_path, tmp_path):
    new = tmp_path / "deep" / "new" / "out"
    assert _run(scene_path, new) == 0 and is_output_folder(new)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _run(scene_path, empty) == 0 and is_output_folder(empty)
    (new / "stale.txt").write_text("from the earlier run")
    assert _run(scene_path, new) == 0
    assert not (new / "stale.txt").exists() and (new / MARKER).is_file()
    assert not [p.name for p in new.parent.iterdir() if p.name.startswith(".")]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_parent_is_refused_before_any_work(scene_path, tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert _run(scene_path, locked / "out") == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        locked.chmod(0o700)


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _host_tag(out: Path) -> str:
    """The host part of this machine's temporary names (``.out.tmp-HOST-PID-xxxx``)."""
    with output_folder(out) as tmp:
        return tmp.name.split("-")[1]


def test_sweep_removes_only_temporaries_of_dead_drprep_runs(tmp_path):
    out = tmp_path / "out"
    host, dead = _host_tag(out), _dead_pid()
    stale = tmp_path / f".out.tmp-{host}-{dead}-abc"
    stale.mkdir()
    (stale / MARKER).write_text((out / MARKER).read_text())
    (stale / "points.safetensors").write_bytes(b"half written")
    empty = tmp_path / f".out.tmp-{host}-{dead}-def"
    empty.mkdir()
    alive = tmp_path / f".out.tmp-{host}-{os.getpid()}-ghi"
    alive.mkdir()
    foreign = tmp_path / f".out.tmp-{host}-{dead}-jkl"  # not drprep's: no marker, has files
    foreign.mkdir()
    (foreign / "keep.txt").write_text("not ours")
    other_host = tmp_path / f".out.tmp-00000000-{dead}-pqr"
    other_host.mkdir()
    other_name = tmp_path / f".other.tmp-{host}-{dead}-mno"
    other_name.mkdir()
    assert sorted(sweep_stale(out)) == sorted([stale, empty])
    for kept in (alive, foreign, other_host, other_name):
        assert kept.is_dir()
    assert is_output_folder(out)


def test_sweep_restores_an_output_a_killed_run_had_moved_aside(tmp_path):
    out = tmp_path / "out"
    host = _host_tag(out)
    (out / "points.safetensors").write_bytes(b"the previous output")
    aside = tmp_path / f".out.old-{host}-{_dead_pid()}-xyz"
    aside.mkdir()
    out.rename(aside / "out")
    assert sweep_stale(out) == [aside]
    assert (out / "points.safetensors").read_bytes() == b"the previous output"
    assert not aside.exists()


def _start(out: Path, *extra: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "drprep_torch.cli", "preprocess", str(CORNELL_BOX)]
    return subprocess.Popen(
        [*command, "--out", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _freeze_once_writing(process: subprocess.Popen, parent: Path, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        if any(p.name.startswith(".out.tmp-") for p in parent.iterdir()):
            # Frozen at once, so the write phase cannot finish before the caller's signal
            # (delivered when the caller resumes it).
            process.send_signal(signal.SIGSTOP)
            return True
        time.sleep(0.002)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_while_writing_removes_the_temporary_and_keeps_the_old_output(
    tmp_path, signum, code
):
    out = tmp_path / "out"
    assert main(["preprocess", str(CORNELL_BOX), "--out", str(out), "--no-progress"]) == 0
    before = tree_digest(tmp_path)
    for _ in range(3):  # the write phase is short: try again if the run finished first
        process = _start(out, "--no-progress")
        caught = _freeze_once_writing(process, tmp_path)
        if caught:
            process.send_signal(signum)
            process.send_signal(signal.SIGCONT)
        _, err = process.communicate(timeout=120)
        if caught and process.returncode == code:
            break
    assert process.returncode == code, err
    assert "Traceback" not in err and err.strip().splitlines() == [
        f"drprep: interrupted by {signal.Signals(signum).name}"
    ]
    assert tree_digest(tmp_path) == before  # no temporary left, the old output intact


@pytest.mark.slow
def test_signal_while_tracing_exits_130_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    process = _start(out, "--progress")
    assert process.stderr.read(6)  # the first progress bar: preprocessing has started
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130 and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_a_killed_run_leaves_a_temporary_that_the_next_run_sweeps(tmp_path):
    out = tmp_path / "out"
    for _ in range(3):
        process = _start(out, "--no-progress")
        caught = _freeze_once_writing(process, tmp_path)
        if caught:
            process.kill()
        process.communicate(timeout=120)
        if caught and process.returncode == -signal.SIGKILL:
            break
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]
    assert leftovers and not out.exists()
    assert main(["preprocess", str(CORNELL_BOX), "--out", str(out), "--no-progress"]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
