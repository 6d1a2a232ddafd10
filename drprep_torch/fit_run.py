"""One whole run of ``drprep fit``: a Mitsuba scene and a points file in, fitted materials out.

The points file (``drprep preprocess``'s) gives the targets; :class:`MitsubaRays` fits the
chosen ``traverse`` keys on its selected rays through a differentiable integrator, with the
reselection hook stepping during the fit when asked. Every setting is checked, and the keys
placed in the scene file, before the first pass. The output folder is written under a
temporary name and swapped in when complete:

- ``fitted.json``: the fitted values by key (a texture by its file), the settings, the loss;
- ``scene.xml``: the scene with the fitted values, every file it names absolute, fitted
  textures in ``textures/`` beside it as OpenEXR;
- ``loss.csv``: each step's batch loss and the seconds since the fit began.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

from .errors import InputError, resolved

#: The differentiable Mitsuba variant the fit runs in.
VARIANT = "llvm_ad_rgb"

#: A scene's own integrator that cannot be differentiated, and the one that fits its light.
DIFFERENTIABLE_TWIN = {"path": "prb", "volpath": "prbvolpath"}


def add_fit_arguments(fit: argparse.ArgumentParser) -> None:
    """The options of ``drprep fit``."""
    from .cli_arguments import (
        COUNT,
        FRACTION,
        LENGTH,
        POSITIVE,
        RANK_BY,
        TEXTURE_LEVELS,
        WEIGHT,
        definition,
    )
    from .training.choices import OBSERVED_TARGETS, PIXEL_FILTERS

    fit.add_argument("scene", type=Path, help="the Mitsuba XML scene the points were made from")
    fit.add_argument("--points", type=Path, required=True, help="drprep preprocess's points file")
    fit.add_argument(
        "--out", type=Path, required=True, help="output folder (replaced if a drprep one)"
    )
    fit.add_argument(
        "--keys",
        nargs="+",
        default=None,
        help="traverse keys to fit (default: every diffuse reflectance)",
    )
    fit.add_argument(
        "--fraction",
        type=FRACTION,
        default=None,
        help="select this share of each object's points (default: the file's)",
    )
    fit.add_argument(
        "--rank-by",
        choices=RANK_BY,
        default=None,
        help="the selection rule (default: the file's)",
    )
    fit.add_argument(
        "--integrator",
        default=None,
        help="a differentiable integrator, such as prb or direct (default: the scene "
        "file's own, or prb for a path integrator)",
    )
    fit.add_argument(
        "--max-depth",
        type=COUNT,
        default=None,
        help="the integrator's path depth (default: the scene file's, or 8)",
    )
    fit.add_argument(
        "--observed-targets",
        choices=OBSERVED_TARGETS,
        default="view_dependent",
        help="where a target is the observed radiance, not the denoised one (default: "
        "view-dependent objects and highlights, whose denoised values are biased)",
    )
    fit.add_argument(
        "--pixel-filter",
        choices=PIXEL_FILTERS,
        default="box",
        help="an observed target's samples cover its pixel's square (box) or its point",
    )
    fit.add_argument("--iterations", type=COUNT, default=300)
    fit.add_argument("--spp", type=POSITIVE, default=4, help="samples per ray")
    fit.add_argument("--batch", type=POSITIVE, default=8192, help="rays per step")
    fit.add_argument("--lr", type=LENGTH, default=0.02, help="Adam's learning rate")
    fit.add_argument(
        "--lr-end",
        type=LENGTH,
        default=None,
        help="the rate falls geometrically to this over the iterations",
    )
    fit.add_argument(
        "--texture-levels",
        type=TEXTURE_LEVELS,
        default="all",
        help="each fitted texture is fitted as a pyramid of this many levels, or all of them "
        "down to one texel (default): the texels no selected ray reads follow those it does "
        "(1: the texels alone)",
    )
    fit.add_argument(
        "--smoothness",
        type=WEIGHT,
        default=0.0,
        help="weight of each fitted texture's smoothness prior (default 0)",
    )
    fit.add_argument(
        "--reselect-every",
        type=COUNT,
        default=0,
        help="step the reselection hook every N iterations (0: never)",
    )
    fit.add_argument(
        "--define",
        type=definition,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an XML <default> parameter",
    )


def _levels(setting: int | str, shape) -> int:
    """``--texture-levels`` for a texture of ``shape``: the number, or ``all`` of them."""
    from .training.texture_pyramid import most_levels

    return most_levels(*shape[:2]) if setting == "all" else int(setting)


def scene_integrator(mi, state, max_depth: int | None) -> dict:
    """The integrator to fit with when none is named: the scene file's own (in Mitsuba's
    parse of it, ``state``) where it can be differentiated, its differentiable twin where not
    (``path`` -> ``prb``), with the file's settings (its path depth unless ``max_depth`` is
    given)."""
    node = next((n for n in state.nodes if n.type == mi.ObjectType.Integrator), None)
    if node is None:  # Mitsuba's default is a path tracer
        return named_integrator("prb", max_depth)
    name = node.props.plugin_name()
    kinds = (mi.Properties.Type.Integer, mi.Properties.Type.Float, mi.Properties.Type.Bool)
    settings = {k: node.props[k] for k in node.props.keys() if node.props.type(k) in kinds}
    if max_depth is not None:
        settings["max_depth"] = max_depth
    return {"type": DIFFERENTIABLE_TWIN.get(name, name), **settings}


def named_integrator(name: str, max_depth: int | None) -> dict:
    """``{"type": name}`` with a path depth (8 by default) unless it is a direct integrator."""
    if name.startswith("direct"):
        return {"type": name}
    return {"type": name, "max_depth": 8 if max_depth is None else max_depth}


def run_fit(args: argparse.Namespace, progress: bool | None) -> dict:
    """Fit, then write ``args.out`` (module docstring). Returns what ``fitted.json`` holds."""
    from .importers.mitsuba_xml import mitsuba_reason
    from .mitsuba_loader import import_mitsuba, parse_scene_file, scene_files, using_variant
    from .output_folder import check_output_folder, output_folder, sweep_stale
    from .points import DRPoints
    from .progress import progress_bar
    from .training.dataset import DRPointDataset
    from .training.fitted_scene import place_keys, write_fitted_scene
    from .training.mitsuba_rays import MitsubaRays
    from .training.reselection import ReselectOnPlateau

    xml = resolved(args.scene, None, "")
    points_file = resolved(args.points, None, "--points")
    check_output_folder(args.out, [xml, points_file])  # before anything is read
    defines = dict(args.define)
    mi = import_mitsuba(None)
    try:
        with using_variant(mi, VARIANT):
            state = parse_scene_file(mi, xml, defines)
            # Every file the scene reads (its includes, meshes, textures) is an input too.
            check_output_folder(args.out, [*scene_files(mi, xml, state=state), points_file])
            if args.integrator is None:
                integrator = scene_integrator(mi, state, args.max_depth)
        if args.integrator is not None:
            integrator = named_integrator(args.integrator, args.max_depth)
        points = DRPoints.load(args.points)
        model = MitsubaRays(
            xml, keys=args.keys, spp=args.spp, integrator=integrator, variant=VARIANT,
            defines=defines, pixel_filter=args.pixel_filter,
        )  # fmt: skip
    except KeyError as exc:  # a key the scene does not have
        raise InputError(xml, "--keys", str(exc.args[0])) from None
    except RuntimeError as exc:  # Mitsuba cannot read the scene file
        raise InputError(xml, "", mitsuba_reason(exc)) from None
    with using_variant(model.mi, model.variant):
        place_keys(model.mi, xml, model.keys, state=state)  # before any pass: can it be written?
    dataset = DRPointDataset(
        points, fraction=args.fraction, rank_by=args.rank_by,
        observed_targets=args.observed_targets,
    )  # fmt: skip
    model.check_dataset(dataset)
    hook = ReselectOnPlateau(dataset, model.render) if args.reselect_every else None
    levels = {
        k: _levels(args.texture_levels, model.shapes[k])
        for k in model.keys
        if len(model.shapes[k]) == 3  # the textures
    }
    sweep_stale(args.out)
    rows: list[tuple[int, float, float]] = []
    start = time.perf_counter()
    with progress_bar(args.iterations, "fit", "step", progress) as bar:

        def step(iteration: int, _values) -> None:
            rows.append((iteration, model.last_loss, time.perf_counter() - start))
            bar.set_postfix(loss=f"{model.last_loss:.4g}", refresh=False)
            bar.update(1)

        model.fit(
            dataset, args.iterations, batch_size=args.batch, lr=args.lr, lr_end=args.lr_end,
            callback=step, hook=hook, reselect_every=args.reselect_every,
            texture_levels=levels, smoothness=dict.fromkeys(levels, args.smoothness),
        )  # fmt: skip
    seconds = time.perf_counter() - start
    values = {k: v.numpy().reshape(model.shapes[k]) for k, v in model.named_values().items()}
    with output_folder(args.out) as tmp:
        with using_variant(model.mi, model.variant):
            written = write_fitted_scene(model.mi, xml, values, tmp, defines)
        result = {
            "scene": str(xml),
            "points": str(Path(args.points).resolve()),
            "integrator": integrator,
            "observed_targets": args.observed_targets,
            "pixel_filter": args.pixel_filter,
            "texture_levels": levels,
            "smoothness": args.smoothness,
            "iterations": len(rows),
            "seconds": seconds,
            "final_loss": rows[-1][1] if rows else None,
            "samples": len(dataset),
            "reselections": len(hook.history) if hook is not None else 0,
            "values": {
                k: {"file": written[k], "shape": list(v.shape)}
                if written[k] != "scene.xml"
                else np.asarray(v).reshape(-1).tolist()
                for k, v in values.items()
            },
        }
        (tmp / "fitted.json").write_text(json.dumps(result, indent=1) + "\n")
        with open(tmp / "loss.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["iteration", "loss", "seconds"])
            writer.writerows(rows)
    return result
