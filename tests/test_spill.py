"""The spill store: arrays in memory-mapped files give the same numbers as ordinary ones, and
its governor keeps the resident set under the limit."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from drprep_torch.pipeline import PreprocessConfig
from drprep_torch.run import run_preprocess
from drprep_torch.spill import HIGH_WATER, SpillStore, resident_bytes, spilling

from .conftest import TEXTURED

MB = 1 << 20


def _peak_resident() -> int:
    """The resident set's high-water mark since the last :func:`_reset_peak`."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmHWM")


def _reset_peak() -> None:
    Path("/proc/self/clear_refs").write_text("5")


def test_a_spilled_array_lives_in_an_unlinked_file_and_keeps_its_data_through_a_trim(tmp_path):
    store = SpillStore(tmp_path, limit=1 << 40, engaged=True)
    values = np.random.default_rng(0).standard_normal((512, 1024)).astype(np.float32)
    spilled = store.array(values)
    assert spilled is not values and store.holds(spilled) and not store.holds(values)
    assert list(tmp_path.iterdir()) == []  # the file is unlinked once mapped
    spilled[7] = 3.0
    store.trim()
    values[7] = 3.0
    np.testing.assert_array_equal(spilled, values)
    tensor = store.tensor(torch.from_numpy(values))
    assert store.holds(tensor.numpy()) and torch.equal(tensor, torch.from_numpy(values))
    assert store.array(spilled) is spilled
    assert store.spilled_bytes == 2 * values.nbytes


@pytest.mark.parametrize("tmpfs", ["1m"], indirect=True)
def test_an_array_the_spill_disk_cannot_hold_is_an_os_error_naming_its_folder(tmpfs):
    store = SpillStore(tmpfs, limit=1 << 40, min_bytes=1, engaged=True)
    held = store.empty(MB // 4, np.uint8)
    held[:] = 1  # its pages are there to be written
    with pytest.raises(OSError, match="No space left on device") as raised:
        store.empty(4 * MB, np.uint8)
    assert raised.value.filename == str(tmpfs)
    assert list(tmpfs.iterdir()) == [] and held.sum() == MB // 4


def test_small_arrays_and_an_unengaged_store_stay_in_ordinary_memory(tmp_path):
    store = SpillStore(tmp_path, limit=1 << 40)
    assert not store.holds(store.empty((1024, 1024), np.float32))
    assert not store.engage_for(1000) and store.engage_for(1 << 40)
    assert not store.holds(store.empty(16, np.float32))
    assert store.holds(store.empty((1024, 1024), np.float32))


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc")
def test_the_governor_keeps_the_resident_set_under_the_limit_while_arrays_are_written(tmp_path):
    limit = int((resident_bytes() + 256 * MB) / HIGH_WATER)  # 256 MiB below the mark
    with SpillStore(tmp_path, limit=limit, engaged=True) as store:
        array = store.empty((1024, 256 * 1024), np.float32)  # 1 GiB, four times that
        _reset_peak()
        for rows in range(0, len(array), 16):  # 16 MiB at a time, as a kernel writes
            array[rows : rows + 16] = rows
        peak = _peak_resident()
        assert store.trims > 0
    assert peak < limit
    assert array[::16, 0].tolist() == list(range(0, 1024, 16))  # nothing lost to the trims


def _run(folder: Path, **spill) -> Path:
    out = folder / "out"
    if spill:
        (folder / "spill").mkdir(parents=True)
        with spilling(SpillStore(folder / "spill", **spill)):
            run_preprocess(TEXTURED, out, progress=False, keep_views=True)
    else:
        run_preprocess(TEXTURED, out, progress=False, keep_views=True)
    return out


def test_a_run_that_spills_everything_writes_the_same_files_bit_for_bit(tmp_path):
    """Every array of one or more bytes spilled, and the governor trimming all the time."""
    memory = _run(tmp_path / "memory")
    spilled = _run(tmp_path / "spilled", limit=1, min_bytes=1, engaged=True)
    files = sorted(p.relative_to(memory) for p in memory.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(spilled) for p in spilled.rglob("*") if p.is_file())
    assert any(f.suffix == ".exr" for f in files) and Path("points.safetensors") in files
    for name in files:
        if name.name != "report.json":  # it holds the run's timings
            assert (memory / name).read_bytes() == (spilled / name).read_bytes(), name
    assert not (spilled / ".spill").exists()


def test_a_capture_over_the_limit_spills_into_the_outputs_temporary_folder(tmp_path, monkeypatch):
    import drprep_torch.spill as spill

    seen = []
    make = spill.SpillStore.empty

    def empty(self, shape, dtype):
        seen.append(self.folder)
        return make(self, shape, dtype)

    monkeypatch.setattr(spill.SpillStore, "empty", empty)
    monkeypatch.setattr("drprep_torch.spill.PIPELINE_BYTES_PER_PIXEL", 1 << 20)
    report = run_preprocess(TEXTURED, tmp_path / "out", PreprocessConfig(memory_limit=1 << 30))
    spilt = {p for p in seen if p.name == ".spill"}
    assert len(spilt) == 1 and next(iter(spilt)).parent.name.startswith(".out.tmp-")
    assert report["config"]["spilled_bytes"] > 0
    assert report["config"]["memory_limit"] == 1 << 30
    assert not any(p.name == ".spill" for p in (tmp_path / "out").iterdir())
    assert os.listdir(tmp_path) == ["out"]


@pytest.mark.parametrize(
    ("text", "size"), [("8GB", 8 * 10**9), ("8GiB", 8 << 30), ("1.5g", 15 * 10**8), ("2e9", 2e9)]
)
def test_memory_limit_sizes_read_as_people_write_them(text, size):
    from drprep_torch.cli_arguments import memory_size

    assert memory_size(text) == size


@pytest.mark.parametrize("text", ["8 apples", "-8GB", "512MB", "nanGB", ""])
def test_a_bad_memory_limit_exits_2_in_one_line(tmp_path, capsys, text):
    from drprep_torch.cli import main

    out = tmp_path / "out"
    assert main(["preprocess", str(TEXTURED), "--out", str(out), "--memory-limit", text]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--memory-limit" in err[0]
    assert not out.exists()


def test_a_spill_folder_that_is_not_a_folder_is_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match=r"^spill_folder must be None or an existing folder"):
        PreprocessConfig(spill_folder=str(tmp_path / "missing"))
    assert PreprocessConfig(spill_folder=tmp_path).spill_folder == tmp_path


def test_the_command_line_and_the_config_refuse_the_same_smallest_limit():
    from drprep_torch import cli_arguments, pipeline

    assert cli_arguments.MIN_MEMORY_LIMIT == pipeline.MIN_MEMORY_LIMIT
    with pytest.raises(ValueError, match="memory_limit"):
        PreprocessConfig(memory_limit=pipeline.MIN_MEMORY_LIMIT - 1)
    assert PreprocessConfig().resident_limit() > 0


def test_a_capture_larger_than_the_spill_disk_is_refused_in_one_line_before_any_image(
    tmp_path, monkeypatch
):
    import shutil

    from drprep_torch import InputError, load_scene

    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(
        "drprep_torch.importers.readers.shutil.disk_usage",
        lambda _: usage._replace(free=1 << 20),
    )
    monkeypatch.setattr("drprep_torch.importers.readers.read_image", None)  # never reached
    with (
        spilling(SpillStore(tmp_path, limit=1 << 30, engaged=True)),
        pytest.raises(InputError, match=r"spills about .* GiB to the output's disk, which has 0"),
    ):
        load_scene(TEXTURED)


def test_freed_memory_is_given_back_without_starting_a_process(monkeypatch):
    """The trim finds libc among the symbols the process already holds: a child started to
    look it up (``ldconfig -p``) is forked from a process then holding the capture's images,
    and to a sampler of the process tree it holds their high-water mark a second time."""
    import platform
    import subprocess

    from drprep_torch import memory

    def started(*args, **kwargs):
        raise AssertionError(f"a process was started: {args}")

    monkeypatch.setattr(subprocess, "Popen", started)
    memory._trim.cache_clear()
    memory.release_free_memory()
    if platform.libc_ver()[0] == "glibc":
        assert memory._trim() is not None
