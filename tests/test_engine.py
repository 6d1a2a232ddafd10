"""Engines: a run's shards on a Dask cluster give the files of the single-process run bit for
bit, a worker that dies has its shards redone, and a cluster that cannot be reached is one line
and exit status 2."""

from __future__ import annotations

import json
import os
import socket
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import drprep_torch
from drprep_torch import dask_engine, engine
from drprep_torch.engine import InProcess, map_ranges, running, split
from drprep_torch.pipeline import PreprocessConfig
from drprep_torch.run import run_preprocess

from .conftest import GLOSSY_SPHERE, TEXTURED


@pytest.mark.parametrize(("count", "shards", "smallest"), [(10, 3, 1), (7, 8, 1), (100, 8, 30)])
def test_split_covers_the_range_in_order_with_near_equal_shards(count, shards, smallest):
    parts = split(count, shards, smallest)
    assert [a for a, _ in parts] == [0] + [b for _, b in parts[:-1]] and parts[-1][1] == count
    sizes = [b - a for a, b in parts]
    assert len(parts) <= shards and max(sizes) - min(sizes) <= max(sizes) // 2 + 1
    assert len(parts) == 1 or min(sizes) >= smallest
    assert split(0, shards) == []


def _sums(shard, values, scale):
    first, stop = shard
    return values[first:stop] * scale, np.arange(first, stop)


class _Shards:
    """An engine that runs in this process but as many shards as a cluster of four would."""

    workers, remote = 4, False

    def shards_wanted(self):
        return 16

    share = staticmethod(InProcess().share)
    release = staticmethod(InProcess().release)
    each = InProcess.each
    map = InProcess.map

    def close(self):
        pass


def test_ranged_results_come_back_in_shard_order_whatever_the_shards(monkeypatch):
    monkeypatch.setattr(engine, "SMALLEST_POINT_SHARD", 10)
    values = np.random.default_rng(0).standard_normal(1000)
    whole = map_ranges(_sums, 1000, values, 2.0, name="test")
    assert [len(parts) for parts in whole] == [1, 1]  # in this process: one shard
    with running(_Shards()):
        parts = map_ranges(_sums, 1000, values, 2.0, name="test")
    assert len(parts[0]) == 16
    np.testing.assert_array_equal(np.concatenate(parts[0]), whole[0][0])
    np.testing.assert_array_equal(np.concatenate(parts[1]), np.arange(1000))


@pytest.mark.parametrize(
    ("settings", "field"),
    [({"workers": 0}, "workers"), ({"workers": 2, "scheduler": "tcp://h:1"}, "workers"),
     ({"scheduler": " "}, "scheduler"), ({"workers": 1.5}, "workers")],
)  # fmt: skip
def test_bad_cluster_settings_are_refused_by_name(settings, field):
    with pytest.raises(ValueError, match=f"^{field} must be"):
        PreprocessConfig(**settings)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    from drprep_torch.cli import main

    monkeypatch.setattr(dask_engine, "CONNECT_TIMEOUT", 1.0)
    out = tmp_path / "out"
    address = f"tcp://127.0.0.1:{_free_port()}"
    assert main(["preprocess", str(TEXTURED), "--out", str(out), "--scheduler", address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scheduler" in err[0] and address in err[0], err
    assert not out.exists() and os.listdir(tmp_path) == []


def test_workers_without_the_extra_name_what_to_install(tmp_path, capsys, monkeypatch):
    from drprep_torch.cli import main

    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    out = tmp_path / "out"
    assert main(["preprocess", str(TEXTURED), "--out", str(out), "--workers", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "workers" in err[0] and "[distributed]" in err[0], err
    assert not out.exists()


def test_workers_that_would_take_the_memory_limit_are_refused_before_one_starts(
    tmp_path, capsys, monkeypatch
):
    from drprep_torch.cli import main

    monkeypatch.setattr(engine.DaskEngine, "local", None)  # starting one would fail loudly
    out = tmp_path / "out"
    args = ["--workers", "8", "--memory-limit", "4GB"]  # 8 x 1.5 GiB of 3.7 GiB
    assert main(["preprocess", str(TEXTURED), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "workers" in err[0] and "memory limit" in err[0], err
    assert not out.exists()


def test_workers_and_a_scheduler_together_are_refused_by_the_command_line(tmp_path, capsys):
    from drprep_torch.cli import main

    args = ["preprocess", str(TEXTURED), "--out", str(tmp_path / "o"), "--workers", "2"]
    assert main([*args, "--scheduler", "tcp://h:1"]) == 2
    assert "not allowed" in capsys.readouterr().err


# -- on a cluster ------------------------------------------------------------------------------


def _files(out: Path) -> dict[str, bytes]:
    """Every file of an output folder but the report, which holds the run's timings; and
    from the report, the rays cast by kind (the workers' counted with the rest)."""
    files = {
        str(p.relative_to(out)): p.read_bytes()
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.name != "report.json"
    }
    report = json.loads((out / "report.json").read_text())
    return {**files, "rays": json.dumps(report["rays"], sort_keys=True).encode()}


def _assert_same_files(out: Path, expected: dict[str, bytes]) -> None:
    files = _files(out)
    assert files.keys() == expected.keys()
    for name, data in files.items():
        assert data == expected[name], name


@pytest.fixture(scope="module")
def single_process(tmp_path_factory) -> dict[str, bytes]:
    out = tmp_path_factory.mktemp("single") / "out"
    run_preprocess(TEXTURED, out, progress=False, keep_views=True)
    return _files(out)


@pytest.fixture
def small_shards(monkeypatch) -> list[int]:
    """Shards of a few hundred points (the fixture has ~20 k), counted as they are made."""
    monkeypatch.setattr(engine, "SMALLEST_POINT_SHARD", 512)
    made: list[int] = []

    def counted(count, shards, smallest=1):
        out = split(count, shards, smallest)
        made.append(len(out))
        return out

    monkeypatch.setattr(engine, "split", counted)  # as map_ranges makes the shards
    return made


@pytest.fixture
def submitted(monkeypatch) -> dict[str, int]:
    """The tasks sent to a cluster, counted by stage name."""
    counts: dict[str, int] = {}
    submit = engine.DaskEngine._submit

    def spied(self, fn, tasks, shared, name):
        counts[name] = counts.get(name, 0) + len(tasks)
        return submit(self, fn, tasks, shared, name)

    monkeypatch.setattr(engine.DaskEngine, "_submit", spied)
    return counts


@pytest.mark.slow
@pytest.mark.distributed
def test_a_two_worker_cluster_writes_the_single_process_files(
    tmp_path, single_process, small_shards, submitted
):
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    report = run_preprocess(
        TEXTURED, out, PreprocessConfig(workers=2), progress=False, keep_views=True
    )
    assert report["config"]["workers"] == 2
    assert small_shards and all(n == 8 for n in small_shards)  # noise and denoise, 4 a worker
    # Formation's rays, the per-view stage's texture filter and the mixed-pixel blend too.
    stages = {"primary", "direct-light", "visibility", "noise", "denoise", "view-estimate",
              "view-textures", "mixed-blend"}  # fmt: skip
    assert stages <= submitted.keys()
    assert submitted["direct-light"] > 8 and submitted["visibility"] > 8, submitted
    _assert_same_files(out, single_process)


@pytest.mark.slow
@pytest.mark.distributed
def test_a_glossy_scene_on_a_two_worker_cluster_writes_the_single_process_files(
    tmp_path, small_shards, submitted
):
    """A view-dependent object: its local planes run per block of cameras on the workers."""
    pytest.importorskip("distributed")
    run_preprocess(GLOSSY_SPHERE, tmp_path / "single", progress=False, keep_views=True)
    expected = _files(tmp_path / "single")
    run_preprocess(
        GLOSSY_SPHERE, tmp_path / "out", PreprocessConfig(workers=2), progress=False,
        keep_views=True,
    )  # fmt: skip
    assert "view-planes" in submitted
    _assert_same_files(tmp_path / "out", expected)


@pytest.mark.slow
@pytest.mark.distributed
def test_a_spilling_run_on_a_two_worker_cluster_writes_the_single_process_files(
    tmp_path, single_process, small_shards
):
    """Every array spilled and the client's governor trimming all the time, while the
    workers map the shared tables from the store's folder."""
    pytest.importorskip("distributed")
    from drprep_torch.spill import SpillStore, spilling

    (tmp_path / "spill").mkdir()
    store = SpillStore(tmp_path / "spill", limit=1, min_bytes=1, engaged=True)
    with spilling(store):
        run_preprocess(
            TEXTURED, tmp_path / "out", PreprocessConfig(workers=2), progress=False,
            keep_views=True,
        )  # fmt: skip
    assert store.trims > 0 and small_shards
    _assert_same_files(tmp_path / "out", single_process)
    assert list((tmp_path / "spill").iterdir()) == []  # the shared files went with their stage


@pytest.mark.slow
@pytest.mark.distributed
def test_on_a_cluster_each_worker_chooses_where_open_image_denoise_runs(
    textured_points_with_oidn_prior, monkeypatch
):
    """This process sees a CUDA GPU, as a user's desktop may; the workers, started afresh on
    this CPU-only machine, see none and run the prior on their CPUs: the values of a run in
    one process on the CPU, and the report says each worker chose."""
    pytest.importorskip("distributed")
    pytest.importorskip("pyoidn")
    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device: the workers would see it too")
    from drprep_torch.stages import oidn_prior
    from drprep_torch.stages.view_detail import OIDN_PRIOR_WEIGHT, ViewDetailConfig

    monkeypatch.setattr(oidn_prior, "_cuda_denoiser", lambda: True)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    detail = ViewDetailConfig(oidn_weight=OIDN_PRIOR_WEIGHT)
    assert oidn_prior.denoiser_device(detail.oidn_device, torch.device("cpu")).type == "cuda"
    config = PreprocessConfig(view_detail=detail, workers=2)
    points = drprep_torch.preprocess(drprep_torch.load_scene(TEXTURED), config, progress=False)
    assert points.info.config["oidn_device"] == "auto"
    assert textured_points_with_oidn_prior.info.config["oidn_device"] == "cpu"
    assert torch.equal(points.obs_denoised, textured_points_with_oidn_prior.obs_denoised)


def _mapped_sum(shard, tables, scale):
    first, stop = shard
    return (tables.values[first:stop] * scale + tables.offset,)


@pytest.mark.distributed
def test_a_local_cluster_maps_what_it_shares_from_files_it_removes(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from typing import NamedTuple

    from drprep_torch.spill import SpillStore, spilling

    class Tables(NamedTuple):
        values: np.ndarray
        offset: float

    monkeypatch.setattr(engine, "SMALLEST_POINT_SHARD", 1000)
    tables = Tables(np.arange(1 << 20, dtype=np.float64), 0.5)  # 8 MB: written to a file
    made = []
    to_files = dask_engine._to_files

    def spied(value, folder, files):
        out = to_files(value, folder, files)
        made.extend(files)
        return out

    monkeypatch.setattr(dask_engine, "_to_files", spied)
    cluster = engine.DaskEngine.local(2)
    try:
        with spilling(SpillStore(tmp_path, limit=1 << 40)), running(cluster):
            parts = map_ranges(_mapped_sum, len(tables.values), tables, 2.0, name="test")
    finally:
        cluster.close()
    assert len(parts[0]) == 8 and made and all(p.parent == tmp_path for p in made)
    np.testing.assert_array_equal(np.concatenate(parts[0]), tables.values * 2.0 + 0.5)
    assert list(tmp_path.iterdir()) == []  # released with the stage


def _plus(task, values):
    return float(values.sum()) + task


@pytest.mark.distributed
def test_a_shared_value_whose_last_copy_dies_is_sent_again():
    """Dask's memory manager keeps one worker's copy of a broadcast value that no task needs
    yet; when that worker dies the value is gone for good and every task reading it is
    cancelled. The engine sends the value again and resubmits them."""
    import time
    from contextlib import suppress

    distributed = pytest.importorskip("distributed")

    def die():
        os._exit(1)

    cluster = engine.DaskEngine.local(2)
    try:
        handle = cluster.share(np.arange(10.0))
        client = cluster.client
        client.amm.run_once()
        deadline = time.monotonic() + 20
        while len(client.who_has([handle])[handle.key]) != 1 and time.monotonic() < deadline:
            time.sleep(0.1)
        holder = client.who_has([handle])[handle.key]
        assert len(holder) == 1  # the memory manager dropped the other copy
        with suppress(distributed.comm.CommClosedError):
            client.run(die, workers=list(holder), nanny=False)
        while handle.status != "cancelled" and time.monotonic() < deadline:
            time.sleep(0.1)
        assert handle.status == "cancelled"  # lost with its worker
        assert cluster.map(_plus, [1, 2, 3], handle, name="test") == [46.0, 47.0, 48.0]
        cluster.release(handle)
    finally:
        cluster.close()


def _die_once(distributed, marker: str):
    """A worker plugin: the first worker to start a denoising shard exits on the spot, as a
    machine that goes down does (no exception, no clean-up)."""

    class DieOnce(distributed.WorkerPlugin):
        name = "die-once"

        def transition(self, key, start, finish, **kwargs) -> None:
            if finish == "executing" and str(key).startswith("drprep-denoise-"):
                try:
                    os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
                except FileExistsError:
                    return
                os._exit(1)

    return DieOnce()


@pytest.mark.slow
@pytest.mark.distributed
def test_a_worker_that_dies_mid_run_has_its_shard_redone(tmp_path, single_process, small_shards):
    distributed = pytest.importorskip("distributed")
    marker = tmp_path / "died"
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, dashboard_address=None, silence_logs=50
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        client.register_plugin(_die_once(distributed, str(marker)))
        config = PreprocessConfig(scheduler=cluster.scheduler_address)
        run_preprocess(TEXTURED, tmp_path / "out", config, progress=False, keep_views=True)
    assert marker.exists()  # a worker did die
    _assert_same_files(tmp_path / "out", single_process)
