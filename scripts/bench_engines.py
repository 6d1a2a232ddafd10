"""Dask against Ray on the same shards: the primary pass and the multi-view fit of a capture.

    python scripts/bench_engines.py                        # 32 cameras at 800^2, 2 workers
    python scripts/bench_engines.py --cameras 100 --workers 2 --engines dask

The capture is bench_scale.py's (the shipped Cornell box from N cameras, cached renders). Its
DRPoints are formed once in this process, with the mixed-pixel and noise flags, and then two
stages are run, on the same shards, three ways:

- in this process, as one shard: the baseline, what ``drprep preprocess`` does alone;
- on a local Dask ``distributed`` cluster of N worker processes, through the package's own
  engine (``drprep_torch.dask_engine.DaskEngine``; one thread each, the kernels use numba's
  threads), what is shared scattered to every worker once, a task per shard;
- on a local Ray cluster of N CPUs (a worker process per CPU), what is shared put once in
  its object store, a task per shard.

The stages: ``primary``, blocks of cameras (the geometry shared, the hits sent back), and
``noise`` and ``denoise``, ranges of points (the neighbourhood tables and the luminance, or
the fit's values, shared). For each
engine and stage it prints the seconds to start the cluster, to share the inputs, and for the
shards end to end; the median seconds of a shard inside its task; the bytes shared and sent
back; and whether the results equal the baseline's bit for bit. A shard's cost inside its
task, and the bytes, are what DESIGN.md's cluster estimates are made from.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT))


def timed(task, fn, *args):
    """``fn(task, *args)`` and the seconds it took where it ran."""
    start = time.perf_counter()
    result = fn(task, *args)
    return result, time.perf_counter() - start


def _bytes(value) -> int:
    return len(pickle.dumps(value, protocol=5))


def _prepare(scene_path: Path):
    from drprep_torch import load_scene
    from drprep_torch.colour import luminance
    from drprep_torch.numerics import TINY
    from drprep_torch.stages.denoising import DenoiseConfig, fit_inputs, view_weight
    from drprep_torch.stages.formation import FormPoints
    from drprep_torch.stages.mixed_pixels import DetectMixedPixels
    from drprep_torch.stages.neighbourhoods import NeighbourTables
    from drprep_torch.stages.noise import DetectNoise, NoiseConfig

    scene = load_scene(scene_path)
    points = DetectMixedPixels()(FormPoints(progress=False)(scene))
    points = DetectNoise(scene=scene)(points)
    config = DenoiseConfig()
    weight = view_weight(points, config)
    weight[points.obs_highlight > 0] = 0.0
    irradiance = luminance(points.irradiance.sum(dim=1)).clamp(min=TINY)
    ones = torch.ones(points.num_observations)
    tables = NeighbourTables.of(points)
    fit = fit_inputs(points, tables, config, weight, irradiance, ones)
    noise = NoiseConfig()
    y = np.ascontiguousarray(luminance(points.obs_radiance).numpy(), dtype=np.float32)
    summary = (fit[0], y, noise.neighbourhood.kernel_bounds(), float(noise.fence))
    return scene, points, summary, fit


def _stages(scene, points, summary, fit, shards: int):
    """Per stage: the task, its shards and what they share."""
    from drprep_torch.engine import split
    from drprep_torch.stages.neighbour_kernels import irradiance_fit_shard, luminance_summary_shard
    from drprep_torch.tracing.config import TracingConfig
    from drprep_torch.tracing.primary import primary_block
    from drprep_torch.tracing.worker_rays import geometry_only

    geometry = geometry_only(scene)
    return {
        "primary": (primary_block, split(len(scene.cameras), shards), (geometry, TracingConfig())),
        "noise": (luminance_summary_shard, split(points.num_points, shards), summary),
        "denoise": (irradiance_fit_shard, split(points.num_points, shards), fit),
    }


def _same(parts: list, baseline) -> bool:
    if isinstance(baseline, list):  # primary: per block, per camera, four arrays
        cameras = [camera for block, _, _ in parts for camera in block]
        ref = [camera for block, _, _ in baseline for camera in block]
        return all(
            all(np.array_equal(a, b) for a, b in zip(x, y, strict=True))
            for x, y in zip(cameras, ref, strict=True)
        )
    return all(
        np.array_equal(np.concatenate([p[k] for p in parts]), baseline[k], equal_nan=True)
        for k in range(len(baseline))
    )


def _measure(name: str, start_engine, stages: dict, baselines: dict, workers: int) -> dict:
    start = time.perf_counter()
    engine = start_engine(workers)
    out: dict = {"start_seconds": time.perf_counter() - start}
    try:
        for stage, (fn, shards, shared) in stages.items():
            t0 = time.perf_counter()
            handles = [engine.share(value) for value in shared]
            t1 = time.perf_counter()
            results = engine.map(timed, shards, fn, *handles)
            t2 = time.perf_counter()
            parts = [r for r, _ in results]
            out[stage] = {
                "shards": len(shards),
                "share_seconds": t1 - t0,
                "shards_seconds": t2 - t1,
                "median_shard_seconds": statistics.median(s for _, s in results),
                "shared_bytes": sum(_bytes(v) for v in shared),
                "result_bytes": sum(_bytes(p) for p in parts),
                "identical": _same(parts, baselines[stage]),
            }
            print(name, stage, json.dumps(out[stage]), file=sys.stderr)
    finally:
        engine.close()
    return out


def _dask(workers: int):
    """The package's own engine: a local Dask cluster, outside a spill store (the tables are
    scattered to each worker, as to a cluster elsewhere)."""
    from drprep_torch.dask_engine import DaskEngine

    return DaskEngine.local(workers)


class _Ray:
    def __init__(self, workers: int) -> None:
        import ray

        self.ray = ray
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        self.remote = ray.remote(timed)  # the only task: ``map``'s fn is always ``timed``

    def share(self, value):
        return self.ray.put(value)

    def map(self, fn, tasks, *shared, name="shard"):
        return self.ray.get([self.remote.remote(s, *shared) for s in tasks])

    def close(self) -> None:
        self.ray.shutdown()


#: The capture the cluster estimate is for, and the cluster: workers of 16 cores on 10 Gbit/s
#: links (1.25 GB/s), the client on one of them.
ESTIMATE = {"views": 1000, "width": 3840, "height": 2160, "workers": (8, 64), "cores": 16,
            "link_bytes_per_second": 1.25e9,
            # Points per pixel of one camera: 1.62 measured at 32 views of 800², 2.18 at 200
            # of 1024² (a point is a pixel no earlier camera's point claimed); 2.5 assumed.
            "points_per_camera_pixel": 2.5}  # fmt: skip


def cluster_estimate(report: dict, engine: str = "dask") -> dict:
    """Per stage, from this run's per-shard costs: the work in core-seconds, the bytes moved
    and the expected seconds at each cluster size of :data:`ESTIMATE`, for its capture.

    A shard's cost per core is its median seconds inside the task times the cores each worker
    had here (``cpu_count / workers``) over the pixels or points it held. Observations scale
    with the pixels (the measured observations per pixel), points as
    ``points_per_camera_pixel``. Shared inputs are broadcast: each worker is sent the whole of
    them from the client, whose link carries them all, and the results come back over it.
    """
    e, measured = ESTIMATE, report["engines"][engine]
    pixels = report["cameras"] * report["size"] ** 2
    target_pixels = e["views"] * e["width"] * e["height"]
    target = {
        "pixels": target_pixels,
        "observations": target_pixels * report["observations"] / pixels,
        "points": e["points_per_camera_pixel"] * e["width"] * e["height"],
    }
    here = {"pixels": pixels, "observations": report["observations"], "points": report["points"]}
    cores_per_worker = report["cpu_count"] / report["workers"]
    out: dict = {"capture": target, "assumptions": {k: v for k, v in e.items()}}
    for stage, unit in (("primary", "pixels"), ("noise", "points"), ("denoise", "points")):
        m = measured[stage]
        per_unit = m["median_shard_seconds"] * cores_per_worker / (here[unit] / m["shards"])
        work = per_unit * target[unit]
        shared = m["shared_bytes"] * target["observations"] / here["observations"]
        if stage == "primary":
            shared = m["shared_bytes"]  # the geometry: the same scene
        results = m["result_bytes"] * target[unit] / here[unit]
        row = {
            "core_seconds": work,
            "core_seconds_per_unit": per_unit,
            "shared_bytes_per_worker": shared,
            "result_bytes": results,
        }
        for workers in e["workers"]:
            compute = work / (workers * e["cores"])
            moved = (shared * workers + results) / e["link_bytes_per_second"]
            row[f"seconds_at_{workers}"] = {"compute": compute, "client_link": moved}
        out[stage] = row
    return out


def main() -> None:
    from bench_scale import render_scene

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, default=32)
    parser.add_argument("--size", type=int, default=800)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--shards-per-worker", type=int, default=4)
    parser.add_argument("--engines", nargs="*", default=["dask", "ray"])
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache/drprep_torch/scale")
    args = parser.parse_args()
    scene_path = render_scene(args.cache, args.cameras, args.size, 4)
    start = time.perf_counter()
    scene, points, summary, fit = _prepare(scene_path)
    prepare = time.perf_counter() - start
    stages = _stages(scene, points, summary, fit, args.workers * args.shards_per_worker)
    baselines, baseline_seconds = {}, {}
    for stage, (fn, shards, shared) in stages.items():
        whole = [(0, shards[-1][1])]
        start = time.perf_counter()
        result = fn(whole[0], *shared)
        baseline_seconds[stage] = time.perf_counter() - start
        baselines[stage] = [result] if stage == "primary" else result
    engines = {"dask": _dask, "ray": _Ray}
    report = {
        "cpu_count": os.cpu_count(),
        "cameras": args.cameras,
        "size": args.size,
        "points": points.num_points,
        "observations": points.num_observations,
        "workers": args.workers,
        "prepare_seconds": prepare,
        "in_process_seconds": baseline_seconds,
        "engines": {
            name: _measure(name, engines[name], stages, baselines, args.workers)
            for name in args.engines
        },
    }
    for result in report["engines"].values():
        result["shards_over_in_process"] = {
            stage: result[stage]["shards_seconds"] / baseline_seconds[stage] for stage in stages
        }
    if "dask" in report["engines"]:
        report["cluster_estimate"] = cluster_estimate(report)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
