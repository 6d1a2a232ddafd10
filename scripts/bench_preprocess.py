"""Benchmark point formation against raw embreex on the same Embree scene and ray counts.

    python scripts/bench_preprocess.py            # both cases, JSON on stdout
    python scripts/bench_preprocess.py --case fixture --repeat 5

Point formation is timed alone (``PreprocessConfig(multi_view=False)``, its own targets);
the later stages run once more and their seconds are reported beside it.

Cases: ``fixture`` (the shipped Cornell box, 3 x 256 x 256) and ``large`` (the same geometry
seen by 4 cameras at 512 x 512, with synthetic images). Each case runs in a fresh process so
its peak memory (max RSS) is its own.

For each case it reports rays cast by kind, wall time of every stage, the pipeline's rays per
second, and the raw embreex throughput on the same Embree scene with the same number of rays of
each kind (primary closest-hit rays through the pixels, shadow rays from surface points to
light samples, visibility rays from surface points to cameras), each kind cast with one plain
``EmbreeScene.run`` call (single-threaded, as embreex runs) and, for reference, through the
package's two-thread chunked tracer. Timings are medians over ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGETS = {"ratio_to_raw_embreex": 0.6, "large_end_to_end_s": 5.0, "peak_memory_gb": 2.0}


def write_large_scene(folder: Path, size: int = 512) -> Path:
    """The Cornell box geometry, 4 cameras at ``size`` x ``size``, synthetic radiance."""
    from drprep_torch.imageio import write_exr
    from tests.scenes import look_at

    base = yaml.safe_load((ROOT / "configs" / "cornell_box.yaml").read_text())
    meshes = ROOT / "data" / "cornell_box"
    rng = np.random.default_rng(0)
    cameras = []
    origins = [[0, 0, 3.9], [0.9, 0.35, 3.7], [-0.85, -0.3, 3.7], [0.4, 0.8, 3.2]]
    for i, origin in enumerate(origins):
        image = rng.gamma(2.0, 0.15, size=(size, size, 3)).astype(np.float32)
        write_exr(folder / f"cam{i}.exr", image)
        to_world = look_at(origin, [0, 0, 0])
        cameras.append(
            {
                "name": f"cam{i}",
                "image": f"cam{i}.exr",
                "to_world": to_world.tolist(),
                "fov_y": 39.3077,
            }
        )
    for entry in base["objects"] + base["lights"]:
        entry["mesh"] = str(meshes / "meshes" / Path(entry["mesh"]).name)
    base["cameras"] = {"convention": "opencv", "list": cameras}
    path = folder / "scene.yaml"
    path.write_text(yaml.safe_dump(base, sort_keys=False))
    return path


def raw_embreex(scene, rays: dict[str, int], repeat: int) -> dict:
    """Cast the same number of rays of each kind straight through embreex."""
    from drprep_torch.scene import AreaLight
    from drprep_torch.tracing.light_geometry import sample_area_light
    from drprep_torch.tracing.raytracing import RayTracer

    rng = np.random.default_rng(0)
    tracer = RayTracer(scene)
    embree = tracer._embree  # the very Embree scene the pipeline traces
    origins, directions = [], []
    for cam in scene.cameras:
        o, d = cam.rays(cam.pixel_centers())
        origins.append(o)
        directions.append(d)
    prim_o = np.ascontiguousarray(np.concatenate(origins), np.float32)
    prim_d = np.ascontiguousarray(np.concatenate(directions), np.float32)
    hits = tracer.intersect(prim_o, prim_d)
    on_object = np.flatnonzero(hits.object_id >= 0)
    normal = hits.normal[on_object]
    surface = tracer.offset(hits.position[on_object], normal)

    def from_surface(count: int):
        pick = rng.integers(0, len(surface), count)
        return np.ascontiguousarray(surface[pick])

    light = next(light for light in scene.lights if isinstance(light, AreaLight))
    shadow_o = from_surface(rays.get("shadow", 0))
    targets, _ = sample_area_light(light, rng.random((len(shadow_o), 2)))
    shadow_d = np.ascontiguousarray(targets - shadow_o, np.float32)
    shadow_t = np.full(len(shadow_o), 1 - 1e-5, np.float32)
    vis_o = from_surface(rays.get("visibility", 0))
    centres = np.stack([c.center for c in scene.cameras]).astype(np.float32)
    vis_d = np.ascontiguousarray(centres[rng.integers(0, len(centres), len(vis_o))] - vis_o)
    vis_t = np.full(len(vis_o), 1 - 1e-5, np.float32)

    def single():
        start = time.perf_counter()
        embree.run(prim_o[: rays["primary"]], prim_d[: rays["primary"]], output=1)
        embree.run(shadow_o, shadow_d, query="OCCLUDED", dists=shadow_t)
        embree.run(vis_o, vis_d, query="OCCLUDED", dists=vis_t)
        return time.perf_counter() - start

    def threaded():
        start = time.perf_counter()
        tracer.intersect(prim_o[: rays["primary"]], prim_d[: rays["primary"]])
        tracer.occluded(shadow_o, shadow_d, shadow_t)
        tracer.occluded(vis_o, vis_d, vis_t)
        return time.perf_counter() - start

    total = rays["primary"] + len(shadow_o) + len(vis_o)
    single_s = statistics.median(single() for _ in range(repeat))
    threaded_s = statistics.median(threaded() for _ in range(repeat))
    tracer.close()
    return {
        "rays": total,
        "single_thread_seconds": single_s,
        "single_thread_rays_per_s": total / single_s,
        "two_thread_seconds": threaded_s,
        "two_thread_rays_per_s": total / threaded_s,
    }


def run_case(case: str, repeat: int) -> dict:
    from drprep_torch.importers.yaml_scene import load_scene
    from drprep_torch.pipeline import PreprocessConfig
    from drprep_torch.run import run_preprocess

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        config = (
            ROOT / "configs" / "cornell_box.yaml" if case == "fixture" else write_large_scene(tmp)
        )
        formation_only = PreprocessConfig(multi_view=False)
        reports = [
            run_preprocess(config, tmp / "out", formation_only, progress=False)
            for _ in range(repeat)
        ]
        scene = load_scene(config)
        formation_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        formation = [
            sum(r["seconds"][k] for k in ("primary", "direct_light", "visibility", "assemble"))
            for r in reports
        ]
        median_run = reports[int(np.argsort(formation)[len(formation) // 2])]
        rays = median_run["rays"]
        raw = raw_embreex(scene, rays, repeat)
        # The multi-view stages (noise, highlights, denoising) once, for their cost; measured
        # last, so the peak memory above is point formation's own.
        full = run_preprocess(config, tmp / "out", progress=False)["seconds"]
        full_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    total_rays = sum(rays.values())
    formation_s = statistics.median(formation)
    return {
        "case": case,
        "cameras": {n: c["size"] for n, c in median_run["cameras"].items()},
        "points": median_run["counts"]["points"],
        "observations": median_run["counts"]["observations"],
        "rays": rays,
        "stage_seconds": median_run["seconds"],
        "formation_seconds": formation_s,
        "end_to_end_seconds": statistics.median(r["seconds"]["total"] for r in reports),
        "pipeline_rays_per_s": total_rays / formation_s,
        "raw_embreex": raw,
        "ratio_to_raw_embreex": (total_rays / formation_s) / raw["single_thread_rays_per_s"],
        "ratio_to_two_thread_embreex": (total_rays / formation_s) / raw["two_thread_rays_per_s"],
        "multi_view_stage_seconds": {k: full[k] for k in ("mixed", "noise", "denoise")},
        "end_to_end_with_multi_view_seconds": full["total"],
        "peak_memory_gb": formation_peak,
        "peak_memory_with_multi_view_gb": full_peak,
        "repeat": repeat,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=["fixture", "large", "all"], default="all")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--in-process", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.in_process:
        print(json.dumps(run_case(args.case, args.repeat)))
        return
    cases = ["fixture", "large"] if args.case == "all" else [args.case]
    results = {}
    for case in cases:
        out = subprocess.run(
            [
                sys.executable,
                __file__,
                "--case",
                case,
                "--repeat",
                str(args.repeat),
                "--in-process",
            ],
            check=True,
            capture_output=True,
            text=True,
        )
        results[case] = json.loads(out.stdout.strip().splitlines()[-1])
    checks = {}
    for case, r in results.items():
        checks[f"{case}_ratio_to_raw_embreex"] = (
            r["ratio_to_raw_embreex"] >= TARGETS["ratio_to_raw_embreex"]
        )
        checks[f"{case}_peak_memory"] = r["peak_memory_gb"] < TARGETS["peak_memory_gb"]
    if "large" in results:
        checks["large_end_to_end"] = (
            results["large"]["end_to_end_seconds"] < TARGETS["large_end_to_end_s"]
        )
    report = {
        "cpu_count": os.cpu_count(),
        "targets": TARGETS,
        "cases": results,
        "meets_targets": checks,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
