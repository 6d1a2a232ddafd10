"""The ``drprep`` command line.

    drprep preprocess configs/cornell_box.yaml --out out/cornell_box
    drprep report out/cornell_box

Bad input (a scene field, a mesh, an image) is reported as one line naming the file and the
field, with exit status 2; the output folder is written under a temporary name and renamed only
when complete, so a failed run leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ._atomic import atomic_directory
from .denoising import denoised_images, observation_masks
from .errors import InputError
from .formation import FormationConfig
from .imageio import write_exr, write_mask_png
from .lighting import LightSamplingConfig
from .pipeline import PreprocessConfig, preprocess
from .raytracing import DEFAULT_CHUNK_RAYS
from .report import build_report, write_report
from .scene_yaml import load_scene
from .selection import SelectionConfig, selected_mask

POINTS_FILE = "points.pt"


def run_preprocess(
    config_path: str | Path,
    out: str | Path,
    config: PreprocessConfig | None = None,
    progress: bool | None = None,
) -> dict:
    """Load a scene, preprocess it and write ``out/`` (points, masks, report).

    Returns:
        The report that was written to ``out/report.json``.
    """
    start = time.perf_counter()
    scene = load_scene(config_path)
    loaded = time.perf_counter()
    points = preprocess(scene, config, progress=progress)
    processed = time.perf_counter()
    with atomic_directory(out) as tmp:
        points.save(tmp / POINTS_FILE)
        multi_view = config is None or config.multi_view
        images = denoised_images(points) if multi_view else None
        _write_images(tmp, scene, points, images)
        written = time.perf_counter()
        timings = {"load": loaded - start, "write": written - processed, "total": written - start}
        report = build_report(scene, points, timings, images)
        write_report(tmp / "report.json", report)
    return report


def _write_images(folder: Path, scene, points, images) -> None:
    """Masks per camera (direct light; noise and highlights after denoising) and the
    denoised radiance images (``images``, None when the multi-view stages did not run)."""
    for c, (name, view) in enumerate(zip(scene.camera_names, points.views, strict=True)):
        write_mask_png(folder / "masks" / f"direct_{name}.png", view.direct.cpu().numpy())
        if "selection" in points.info:
            write_mask_png(
                folder / "masks" / f"selected_{name}.png", selected_mask(points, c).numpy()
            )
        if images is None:
            continue
        noisy, highlight = observation_masks(points, c)
        # As the paper's Fig. 9: direct-lit pixels white, noisy ones black.
        write_mask_png(folder / "masks" / f"noisy_{name}.png", (view.direct & ~noisy).numpy())
        write_mask_png(folder / "masks" / f"highlight_{name}.png", highlight.numpy())
        write_exr(folder / "denoised" / f"{name}.exr", images[c].cpu().numpy())


def _preprocess_config(args: argparse.Namespace) -> PreprocessConfig:
    lighting = LightSamplingConfig(
        area_samples=args.light_samples,
        penumbra_samples=args.penumbra_samples,
        penumbra_outline_samples=args.penumbra_outline_samples,
        cos_min=args.cos_min,
        seed=args.seed,
    )
    formation = FormationConfig(lighting=lighting, chunk_rays=args.chunk_rays, threads=args.threads)
    selection = None if args.fraction is None else SelectionConfig(fraction=args.fraction)
    return PreprocessConfig(
        formation=formation, multi_view=not args.no_denoise, selection=selection
    )


def format_report(report: dict) -> str:
    """The region statistics of a ``report.json`` as a table: a row per camera, region and
    image (noisy, denoised, reference)."""
    header = f"{'camera':8} {'region':12} {'image':9} {'pixels':>7} {'max':>9} {'min':>9} "
    header += f"{'mean':>9} {'RMSE':>9} {'x':>7} {'y':>7} {'relMSE':>8} {'PSNR':>6}"
    lines = [header, "-" * len(header)]
    for camera, regions in report.get("regions", {}).items():
        for region, images in regions.items():
            for image, st in images.items():
                if not st["pixels"]:
                    continue
                row = f"{camera:8} {region:12} {image:9} {st['pixels']:7d} {st['max']:9.4g} "
                row += f"{st['min']:9.4g} {st['mean']:9.4g} {st['rmse']:9.4g} "
                row += f"{st['x']:7.4f} {st['y']:7.4f}"
                if "relmse" in st:
                    row += f" {st['relmse']:8.4f} {st['psnr']:6.2f}"
                lines.append(row)
    counts = report["counts"]
    lines.append(
        f"{counts['points']} points, {counts['observations']} observations; "
        f"noisy {counts.get('noisy_observations', 0)}, highlight "
        f"{counts.get('highlight_observations', 0)}, mixed {counts.get('mixed_observations', 0)}"
    )
    selection = report.get("selection")
    if selection:
        lines.append(f"selected (fraction {selection['fraction']}):")
        for name, c in selection["objects"].items():
            lines.append(
                f"  {name:12} {c['selected_points']:7d} of {c['points']:7d} points, "
                f"{c['selected_observations']:7d} observations"
            )
    return "\n".join(lines)


def _read_report(folder: Path) -> dict:
    path = Path(folder) / "report.json"
    if not path.is_file():
        raise InputError(path, "", "no report.json here: run `drprep preprocess` first")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(path, "", f"not valid JSON: {exc}") from exc


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drprep", description="Image preprocessing for differentiable rendering."
    )
    commands = parser.add_subparsers(dest="command", required=True)
    pre = commands.add_parser("preprocess", help="form DRPoints from a scene and its images")
    pre.add_argument("config", type=Path, help="scene YAML")
    pre.add_argument("--out", type=Path, required=True, help="output folder")
    defaults = LightSamplingConfig()
    pre.add_argument(
        "--light-samples",
        type=int,
        default=defaults.area_samples,
        help="shadow rays per area light and point, a perfect square (default %(default)s)",
    )
    pre.add_argument(
        "--penumbra-samples",
        type=int,
        default=defaults.penumbra_samples,
        help="area samples again for shadow-boundary points, a perfect square or 0 "
        "(default %(default)s)",
    )
    pre.add_argument(
        "--penumbra-outline-samples",
        type=int,
        default=defaults.penumbra_outline_samples,
        help="samples along the light's outline for shadow-boundary points (default %(default)s)",
    )
    pre.add_argument(
        "--cos-min",
        type=float,
        default=defaults.cos_min,
        help="grazing cut-off on cos(normal, light) (default %(default)s, the paper's)",
    )
    pre.add_argument("--seed", type=int, default=defaults.seed, help="light-sampling seed")
    pre.add_argument("--chunk-rays", type=int, default=DEFAULT_CHUNK_RAYS, help="rays per batch")
    pre.add_argument("--threads", type=int, default=None, help="threads (default: all cores)")
    pre.add_argument(
        "--no-denoise",
        action="store_true",
        help="stop after point formation (no noise, highlight or denoising stages)",
    )
    pre.add_argument(
        "--fraction",
        type=float,
        default=None,
        help="select the brightest fraction of each object's points, e.g. 0.1 (default: all)",
    )
    pre.add_argument("--no-progress", action="store_true", help="never show progress bars")
    rep = commands.add_parser("report", help="print the statistics of a preprocessing output")
    rep.add_argument("folder", type=Path, help="a `drprep preprocess --out` folder")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "report":
            print(format_report(_read_report(args.folder)))
        elif args.command == "preprocess":
            config = _preprocess_config(args)
            progress = False if args.no_progress else None
            report = run_preprocess(args.config, args.out, config, progress=progress)
            counts = report["counts"]
            print(
                f"{counts['points']} points, {counts['observations']} observations from "
                f"{len(report['cameras'])} cameras in {report['seconds']['total']:.2f} s "
                f"-> {args.out}"
            )
    except InputError as exc:
        print(f"drprep: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # bad option values caught by the config dataclasses
        print(f"drprep: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
