"""Scale benchmark: the shipped Cornell box seen by many cameras at 800 x 800, end to end.

    python scripts/bench_scale.py                 # 8, 16 and 32 cameras at 800^2, JSON out
    python scripts/bench_scale.py --big           # and 100 cameras
    python scripts/bench_scale.py --cameras 32 --package-root ../old-checkout
    python scripts/bench_scale.py --textured      # the walls, floor and ceiling checkered
    python scripts/bench_scale.py --cameras 200 --size 1024 --memory-limit 8GB --repeat 1
    python scripts/bench_scale.py --cameras 32 100 --workers 1 2   # alone, and a 2-worker cluster
    python scripts/bench_scale.py --textured --cameras 32 --oidn-prior  # without and with it
    python scripts/bench_scale.py --textured --cameras 32 100 --runs 3  # the median of three

The box is rendered with Mitsuba 3 (4 spp path tracing, box filter) from cameras on a cap in
front of its open side, at most 30 degrees off the axis and 3.9 units from the centre; camera
``k`` is the same for every N (a low-discrepancy sequence), so the N-camera scene is the first N
images of the largest one, rendered once and cached outside git (``--cache``, default
``~/.cache/drprep_torch/scale``). ``--textured`` gives the five quads (walls, floor, ceiling)
a procedural checkerboard of their colour and 0.35 of it, checks about 15 pixels wide, so the
per-view filters of textured objects run over most of every image.

For each N it runs ``drprep preprocess`` (default options, denoising on) in a fresh process
and reports the seconds of every stage from ``report.json``, the wall time, the peak resident
memory of that process, the bytes per observation of the points file on disk, and as the
baseline one raw embreex closest-hit pass over every pixel of every camera on the same scene in
this process (rays made beforehand; one ``EmbreeScene.run`` per camera, as embreex runs:
one thread). ``end_to_end_passes`` is the wall time over that pass. ``--memory-limit`` is
passed to ``drprep preprocess``, and so is ``--workers`` (each N given is measured, 1 being
the process alone); the run must then stay under the limit (``peak_rss_gb``: the
sum of the tree's processes' high-water marks, read from ``/proc`` every 50 ms) and reports
the bytes it spilled. With workers that sum overstates the peak: it adds peaks that came at
different times and counts the pages of a file that several workers map once in each, so
the tree's summed resident set (``peak_tree_rss_gb``) and proportional set
(``peak_tree_pss_gb``, each shared page split among the processes that map it; every
250 ms, and only with workers: reading it slows the run, :class:`TreePeak`) are reported
beside it. ``--package-root`` runs the
preprocessing of another checkout on the same images (a before/after in one run).
``--oidn-prior`` measures each N twice, as it is by default and then with
``drprep preprocess --oidn-prior`` (Open Image Denoise's prior for textured targets),
against the same raw pass: what the prior costs, in one run. ``--runs K`` runs each
measurement K times, each against a raw pass measured just before it, and reports the run
of median ``end_to_end_passes`` with every run's passes and peaks beside it (on a shared
machine one run of the same code may take 20 % more or less than the next).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from drprep_torch.cli_arguments import memory_size

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT))

TARGETS = {
    "end_to_end_passes": 30.0,
    "spilled_passes": 40.0,
    "peak_rss_gb": {32: 3.0, 100: 8.0},
    "disk_bytes_per_obs": 60,
}
FOV_Y = 39.3077
DISTANCE = 3.9
MAX_OFF_AXIS = math.radians(30.0)


def camera_origin(k: int) -> list[float]:
    """Camera ``k``'s centre: the R2 low-discrepancy sequence mapped to the cap in front of
    the box's open side (+z), so the first N cameras are spread evenly for any N."""
    a1, a2 = 1 / 1.32471795724474602596, 1 / 1.32471795724474602596**2
    u, v = (0.5 + a1 * k) % 1.0, (0.5 + a2 * k) % 1.0
    theta = MAX_OFF_AXIS * math.sqrt(v)
    phi = 2 * math.pi * u
    direction = [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]
    return [DISTANCE * c for c in direction]


#: The box's quads and the checkerboard periods across each (a check is half a period).
CHECKERED = ("floor", "ceiling", "back_wall", "green_wall", "red_wall")
CHECK_PERIODS = 20
CHECK_DARK = 0.35


def checkered_meshes(folder: Path) -> Path:
    """The box's meshes with the quads given planar uv coordinates (the two axes a quad lies
    across, mapped to [0, 1]), which the checkerboard needs and the shipped PLYs lack."""
    import trimesh

    source, target = ROOT / "data" / "cornell_box" / "meshes", folder / "meshes"
    target.mkdir(parents=True, exist_ok=True)
    for path in source.glob("*.ply"):
        mesh = trimesh.load(path, process=False)
        if path.stem in CHECKERED:
            across = np.argsort(np.ptp(mesh.vertices, axis=0))[1:]
            span = mesh.vertices[:, across]
            uv = (span - span.min(0)) / np.ptp(span, axis=0)
            mesh.visual = trimesh.visual.TextureVisuals(uv=uv)
        mesh.export(target / path.name)
    return target


def checkered(mi, scene: dict) -> dict:
    """``scene`` (a Mitsuba dict) with the quads' diffuse colour made a checkerboard."""
    for name in CHECKERED:
        colour = scene[name]["bsdf"]["reflectance"]["value"]
        scene[name]["bsdf"]["reflectance"] = {
            "type": "checkerboard",
            "color0": {"type": "rgb", "value": colour},
            "color1": {"type": "rgb", "value": [CHECK_DARK * c for c in colour]},
            "to_uv": mi.ScalarTransform4f().scale([CHECK_PERIODS, CHECK_PERIODS, 1]),
        }
    return scene


def render_scene(cache: Path, cameras: int, size: int, spp: int, textured: bool = False) -> Path:
    """Render (or reuse) the box from ``cameras`` cameras; returns its scene YAML."""
    folder = cache / (f"cornell_box_checkered_{size}" if textured else f"cornell_box_{size}")
    (folder / "images").mkdir(parents=True, exist_ok=True)
    names = [f"cam{k:03d}" for k in range(cameras)]
    missing = [k for k, n in enumerate(names) if not (folder / "images" / f"{n}.exr").is_file()]
    meshes = checkered_meshes(folder) if textured else ROOT / "data" / "cornell_box" / "meshes"
    if missing:
        from render_cornell_box import build_render_scene, render

        from drprep_torch.imageio import write_exr
        from drprep_torch.mitsuba_loader import import_mitsuba

        mi = import_mitsuba("llvm_ad_rgb")
        box = mi.cornell_box()
        views = {names[k]: (camera_origin(k), [0.0, 0.0, 0.0]) for k in missing}
        scene = build_render_scene(mi, box, meshes, "path", size, views)
        scene = mi.load_dict(checkered(mi, scene) if textured else scene)
        for index, k in enumerate(missing):
            start = time.perf_counter()
            image = render(mi, scene, index, spp, seed=10_000 + k)
            write_exr(folder / "images" / f"{names[k]}.exr", image)
            print(f"rendered {names[k]} in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    base = yaml.safe_load((ROOT / "configs" / "cornell_box.yaml").read_text())
    for entry in base["objects"] + base["lights"]:
        entry["mesh"] = str(meshes / Path(entry["mesh"]).name)
    from tests.scenes import look_at

    base["cameras"] = {
        "convention": "opencv",
        "list": [
            {
                "name": name,
                "image": f"images/{name}.exr",
                "to_world": look_at(camera_origin(k), [0, 0, 0]).tolist(),
                "fov_y": FOV_Y,
            }
            for k, name in enumerate(names)
        ],
    }
    path = folder / f"scene_{cameras}.yaml"
    path.write_text(yaml.safe_dump(base, sort_keys=False))
    return path


def raw_primary_pass(config: Path, repeat: int) -> float:
    """Median seconds of one raw embreex closest-hit pass over every pixel of every camera."""
    from drprep_torch.importers.yaml_scene import load_scene
    from drprep_torch.tracing.config import TracingConfig
    from drprep_torch.tracing.raytracing import RayTracer

    scene = load_scene(config)
    tracer = RayTracer(scene, TracingConfig(threads=1))
    embree = tracer._embree  # the very Embree scene the pipeline traces
    rays = []
    for cam in scene.cameras:
        o, d = cam.rays(cam.pixel_centers())
        rays.append((np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)))
    del scene
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for o, d in rays:
            embree.run(o, d, output=1)
        times.append(time.perf_counter() - start)
    tracer.close()
    return statistics.median(times)


def tree_resident_bytes(pid: int, field: str = "VmRSS") -> int:
    """``field`` of ``pid`` and every process below it, summed (``/proc``): ``VmRSS`` the
    resident set now, ``VmHWM`` each process's peak since it started its program, ``Pss``
    the resident set now with each page shared by k processes counted 1/k in each (what
    the workers' mappings of one file really take)."""
    total, stack = 0, [pid]
    source = "smaps_rollup" if field == "Pss" else "status"
    while stack:
        p = stack.pop()
        try:
            status = Path(f"/proc/{p}/{source}").read_text()
            total += next(
                int(x.split()[1]) for x in status.splitlines() if x.startswith(field + ":")
            )
            for task in Path(f"/proc/{p}/task").iterdir():
                stack += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, StopIteration, ValueError):  # gone, or a kernel thread
            continue
    return total * 1024


class TreePeak:
    """Samples a process tree every ``interval`` seconds: the peak of its summed resident set
    (``peak``) and of its processes' own high-water marks (``high_water``, which also holds
    what happened between two samples, but adds peaks that came at different times); and,
    where ``proportional``, every fifth sample the peak of its proportional set (``pss``, 0
    otherwise). Reading that walks every mapping of every process under the kernel's lock on
    its memory map, which the sampled run's page faults then wait for: sampled every 250 ms
    it slowed the textured 32-camera run by 6-20 % (six pairs, each run beside one that was
    not sampled; the other samples alone: within 5 % either way), so it is read only for a
    cluster, whose workers map one file each.

    The child's ``ru_maxrss`` would not do: a forked child starts with its parent's
    high-water mark and keeps it through ``exec``, so it holds this benchmark's own peak (the
    raw pass's rays, 7.6 GB at 200 cameras of 1024²)."""

    def __init__(self, pid: int, interval: float = 0.05, proportional: bool = True) -> None:
        import threading

        self.peak = self.high_water = self.pss = 0
        self._pid, self._interval, self._proportional = pid, interval, proportional
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sample = 0
        while not self._done.wait(self._interval):
            self.peak = max(self.peak, tree_resident_bytes(self._pid))
            self.high_water = max(self.high_water, tree_resident_bytes(self._pid, "VmHWM"))
            if self._proportional and sample % 5 == 0:
                self.pss = max(self.pss, tree_resident_bytes(self._pid, "Pss"))
            sample += 1

    def stop(self) -> tuple[int, int, int]:
        self._done.set()
        self._thread.join()
        return self.high_water, self.peak, self.pss


def run_preprocess(
    config: Path,
    out: Path,
    package_root: Path,
    memory_limit: str | None = None,
    workers: int | None = None,
    options: tuple[str, ...] = (),
) -> dict:
    """``drprep preprocess`` (and its ``options``) in a fresh process: wall seconds, peak RSS
    (of the process, and of its whole tree, sampled), the report."""
    # Import drprep_torch from package_root even where another checkout is installed
    # (an editable install's finder would otherwise win over sys.path).
    launcher = (
        "import sys; sys.meta_path = [f for f in sys.meta_path if 'editable' not in "
        f"type(f).__module__.lower()]; sys.path.insert(0, {str(package_root)!r}); "
        "from drprep_torch.cli import main; sys.exit(main())"
    )
    env = dict(os.environ)
    command = [sys.executable, "-c", launcher, "preprocess", str(config)]
    cluster = workers is not None and workers > 1
    start = time.perf_counter()
    arguments = ["--memory-limit", memory_limit] if memory_limit else []
    arguments += ["--workers", str(workers)] if cluster else []
    arguments += list(options)
    process = subprocess.Popen(
        [*command, "--out", str(out), "--no-progress", *arguments],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    tree = TreePeak(process.pid, proportional=cluster)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    high_water, tree_peak, tree_pss = tree.stop()
    stderr = process.stderr.read()
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        return {"failed": process.returncode, "wall_seconds": wall, "stderr": stderr[-2000:]}
    report = json.loads((out / "report.json").read_text())
    return {
        "wall_seconds": wall,
        "peak_rss_gb": high_water / 2**30,
        "peak_tree_rss_gb": tree_peak / 2**30,
        "peak_tree_pss_gb": tree_pss / 2**30 if cluster else None,
        "ru_maxrss_gb": usage.ru_maxrss / 2**20,
        "report": report,
    }


def measure(
    config: Path,
    cameras: int,
    size: int,
    package_root: Path,
    raw: float,
    memory_limit=None,
    workers: int = 1,
    oidn_prior: bool = False,
) -> dict:
    options = ("--oidn-prior",) if oidn_prior else ()
    with tempfile.TemporaryDirectory(dir=config.parent) as tmp:
        out = Path(tmp) / "out"
        result = run_preprocess(config, out, package_root, memory_limit, workers, options)
        if "failed" in result:
            return {
                "cameras": cameras,
                "oidn_prior": oidn_prior,
                **result,
                "raw_primary_pass_seconds": raw,
            }
        report = result.pop("report")
        points_file = next(out.glob("points.*"))
        disk = points_file.stat().st_size
    observations = report["counts"]["observations"]
    seconds = report["seconds"]
    formation = sum(seconds.get(k, 0.0) for k in ("primary", "direct_light", "visibility"))
    formation += seconds.get("assemble", 0.0) + seconds.get("formation", 0.0)
    return {
        "cameras": cameras,
        "workers": workers,
        "oidn_prior": oidn_prior,
        "oidn_weight": report["config"].get("oidn_weight", 0.0),  # what the run used
        "oidn_device": report["config"].get("oidn_device"),  # and where, with the prior
        "points": report["counts"]["points"],
        "observations": observations,
        "stage_seconds": seconds,
        "formation_seconds": formation,
        "wall_seconds": result["wall_seconds"],
        "raw_primary_pass_seconds": raw,
        "end_to_end_passes": result["wall_seconds"] / raw,
        "memory_limit": memory_limit,
        "peak_rss_gb": result["peak_rss_gb"],
        "peak_tree_rss_gb": result["peak_tree_rss_gb"],
        "peak_tree_pss_gb": result["peak_tree_pss_gb"],
        "ru_maxrss_gb": result["ru_maxrss_gb"],
        "peak_rss_bytes_per_pixel": result["peak_rss_gb"] * 2**30 / (cameras * size * size),
        "spilled_gb": report["config"].get("spilled_bytes", 0) / 2**30,
        "disk_bytes": disk,
        "disk_bytes_per_observation": disk / max(observations, 1),
        "memory_bytes_per_observation": report.get("memory", {}).get("bytes_per_observation"),
    }


def median_run(runs: list[dict]) -> dict:
    """The run of median ``end_to_end_passes`` (the lower of the middle two), with every
    run's passes and peak resident memory beside it (the memory checks take the highest);
    a failed run if any failed; one run as it is."""
    if len(runs) == 1 or any("failed" in r for r in runs):
        return next((r for r in runs if "failed" in r), runs[0])
    ordered = sorted(runs, key=lambda r: r["end_to_end_passes"])
    median = dict(ordered[(len(ordered) - 1) // 2])
    median["runs_end_to_end_passes"] = [r["end_to_end_passes"] for r in runs]
    median["runs_peak_rss_gb"] = [r["peak_rss_gb"] for r in runs]
    return median


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, nargs="*", default=None)
    parser.add_argument("--big", action="store_true", help="also 100 cameras")
    parser.add_argument("--size", type=int, default=800)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--repeat", type=int, default=3, help="raw passes (median)")
    parser.add_argument("--runs", type=int, default=1, help="runs of each measurement (median)")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache/drprep_torch/scale")
    parser.add_argument("--package-root", type=Path, default=ROOT)
    parser.add_argument("--render-only", action="store_true")
    parser.add_argument("--textured", action="store_true", help="the checkered box")
    parser.add_argument(
        "--memory-limit", default=None, help="drprep preprocess --memory-limit, e.g. 8GB"
    )
    parser.add_argument(
        "--workers",
        type=int,
        nargs="*",
        default=[1],
        help="drprep preprocess --workers: each N is measured (1: this process alone)",
    )
    parser.add_argument(
        "--oidn-prior",
        action="store_true",
        help="each N also with drprep preprocess --oidn-prior (needs the 'oidn' extra)",
    )
    args = parser.parse_args()
    counts = args.cameras or ([8, 16, 32, 100] if args.big else [8, 16, 32])
    render_scene(args.cache, max(counts), args.size, args.spp, args.textured)
    if args.render_only:
        return
    results = []
    for n in counts:
        config = render_scene(args.cache, n, args.size, args.spp, args.textured)
        shared = raw_primary_pass(config, args.repeat) if args.runs <= 1 else None
        root = args.package_root.resolve()
        for workers in args.workers:
            for prior in (False, True) if args.oidn_prior else (False,):
                runs = []
                for _ in range(max(args.runs, 1)):
                    raw = shared if shared is not None else raw_primary_pass(config, args.repeat)
                    runs.append(
                        measure(config, n, args.size, root, raw, args.memory_limit, workers, prior)
                    )
                    print(json.dumps(runs[-1]), file=sys.stderr)
                results.append(median_run(runs))
    checks = {}
    for r in results:
        key = f"{r['cameras']}" if r.get("workers", 1) == 1 else f"{r['cameras']}x{r['workers']}"
        key += "_oidn_prior" if r["oidn_prior"] else ""
        if "failed" in r:
            checks[f"{key}_runs"] = False
            continue
        passes = TARGETS["end_to_end_passes"]
        if args.size > 800:  # a capture that spills may take a few passes more
            passes = TARGETS["spilled_passes"]
        checks[f"{key}_passes"] = r["end_to_end_passes"] <= passes
        peak = max(r.get("runs_peak_rss_gb", [r["peak_rss_gb"]]))
        if args.memory_limit:
            limit = memory_size(args.memory_limit) / 2**30
            checks[f"{key}_within_limit"] = peak <= limit
        elif r["cameras"] in TARGETS["peak_rss_gb"]:
            limit = TARGETS["peak_rss_gb"][r["cameras"]]
            checks[f"{key}_peak_rss"] = peak <= limit
        checks[f"{key}_disk"] = r["disk_bytes_per_observation"] <= TARGETS["disk_bytes_per_obs"]
    report = {
        "cpu_count": os.cpu_count(),
        "size": args.size,
        "spp": args.spp,
        "package_root": str(args.package_root),
        "textured": args.textured,
        "oidn_prior": args.oidn_prior,
        "targets": TARGETS,
        "results": results,
        "meets_targets": checks,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
