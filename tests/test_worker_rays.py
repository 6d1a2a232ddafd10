"""Ray queries shared out to an engine's workers answer as this process's tracer does, bit for
bit, however many shards they are cut into, and their rays are counted here."""

from __future__ import annotations

import numpy as np
import pytest

from drprep_torch import engine
from drprep_torch.engine import InProcess
from drprep_torch.tracing.config import LightSamplingConfig
from drprep_torch.tracing.lighting import direct_illumination, light_geometries
from drprep_torch.tracing.raytracing import RayTracer
from drprep_torch.tracing.worker_rays import WorkerRays

from .scenes import area_light, memory_scene, point_light, quad

UP = np.array([0.0, 1.0, 0.0])


class _ShardsHere:
    """A remote engine in all but name: its tasks get the shared handles and run here, in as
    many shards as a cluster of four workers would cut them into; each task is counted."""

    workers, remote = 4, True

    def __init__(self) -> None:
        self.tasks: dict[str, int] = {}

    def shards_wanted(self) -> int:
        return 16

    def share(self, value):
        return value

    def release(self, handle) -> None:
        pass

    def each(self, fn, tasks, *shared, name="shard"):
        self.tasks[name] = self.tasks.get(name, 0) + len(tasks)
        return InProcess().each(fn, tasks, *shared, name=name)


@pytest.fixture
def scene():
    """A floor under a panel, a blocker casting a penumbra, and a bulb."""
    panel = area_light(quad([0, 1.0, 0], -UP, 1.0, up=(0, 0, 1)), [3.0, 2.0, 1.0])
    objects = {
        "floor": quad([0, 0, 0], UP, 4.0, up=(0, 0, 1)),
        "blocker": quad([0.4, 0.6, 0], UP, 0.6, up=(0, 0, 1)),
    }
    return memory_scene(objects, [panel, point_light([1.0, 1.5, 0.5], [2.0, 2.0, 2.0])])


def _floor(rng, n):
    xz = rng.uniform(-1.9, 1.9, size=(n, 2))
    positions = np.stack([xz[:, 0], np.zeros(n), xz[:, 1]], axis=1).astype(np.float32)
    return positions, np.tile(UP.astype(np.float32), (n, 1))


@pytest.mark.parametrize("outline", [0, 8])
def test_direct_light_in_shards_is_this_process_s_bit_for_bit(scene, rng, monkeypatch, outline):
    monkeypatch.setattr(engine, "SMALLEST_POINT_SHARD", 100)
    positions, normals = _floor(rng, 40_000)
    config = LightSamplingConfig()
    here, there = RayTracer(scene), RayTracer(scene)
    expected = direct_illumination(
        here, positions, normals, scene.lights, config, stream=7, outline_samples=outline,
        geometry=light_geometries(scene.lights),
    )  # fmt: skip
    engines = _ShardsHere()
    with WorkerRays.shared(there, scene, engines) as rays:
        got = rays.direct_illumination(positions, normals, config, 7, outline)
    assert engines.tasks["direct-light"] > 1
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)
    assert 0 < expected[0][:, 0].mean() < 1  # the blocker's shadow is in the batch
    assert there.rays == here.rays  # the workers' rays counted in this process


def test_visibility_segments_in_shards_are_this_process_s(scene, rng, monkeypatch):
    monkeypatch.setattr(engine, "SMALLEST_POINT_SHARD", 100)
    origins, _ = _floor(rng, 5_000)
    origins[:, 1] = 1e-3
    centres = rng.uniform([-2, 0.2, -2], [2, 2, 2], size=(6, 3)).astype(np.float32)
    point = rng.integers(0, len(origins), 30_000)
    camera = rng.integers(0, len(centres), 30_000)
    engines = _ShardsHere()
    with WorkerRays.shared(RayTracer(scene), scene, engines) as rays:
        got = rays.visible(origins, centres, point, camera)
    here = WorkerRays(RayTracer(scene), scene, InProcess())
    expected = here.visible(origins, centres, point, camera)
    assert engines.tasks["visibility"] > 1 and 0 < expected.mean() < 1
    np.testing.assert_array_equal(got, expected)
    assert rays.tracer.rays["visibility"] == here.tracer.rays["visibility"] == 30_000


def test_small_batches_stay_in_this_process(scene, rng):
    positions, normals = _floor(rng, 50)
    engines = _ShardsHere()
    with WorkerRays.shared(RayTracer(scene), scene, engines) as rays:
        rays.direct_illumination(positions, normals, LightSamplingConfig())
        rays.visible(positions, positions[:2], np.arange(50), np.zeros(50, np.int64))
    assert engines.tasks == {}
