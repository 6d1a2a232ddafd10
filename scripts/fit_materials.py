"""The texture and roughness cases of ``scripts/fit_mitsuba.py --case texture|roughness``.

- ``texture`` (default scene: ``data/textured``, path traced at depth 4, 8 spp): every bitmap's
  texels from 0.5 grey, through ``prb``. The measure is the PSNR of the fitted bitmaps against
  the true ones over the texels the cameras see (those some observed pixel's ray reads:
  where the summed radiance of every observation's ray has a gradient under the ``direct``
  integrator, Mitsuba's own lookup). The full-image fit runs its iterations; the rays (a 10 %
  ``coverage`` selection) run as many, each texture fitted as a pyramid of
  ``--texture-levels`` levels (default: down to one texel) with the smoothness prior
  ``--smoothness`` (default 1): a tenth of the observations reads a small share of the seen
  texels, and the pyramid's coarse levels carry what they read to the others (as the texels
  alone, with the prior only, the rays reached the goal 2.4-3.4x sooner; at a prior of 1e-4
  they stayed at 9.9 dB from 9.7). Reported: the seconds each needs to reach the full-image
  fit's final PSNR minus 1 dB, and their ratio. The method ``images_spp4_levels`` is the
  full-image fit with the same pyramid, for comparison; the goal stays the plain fit's.
- ``roughness`` (``data/glossy_sphere``): the sphere's GGX ``alpha`` and diffuse reflectance
  from alpha 0.3 and reflectance 0.5, through ``prb``, each with its own rate. Reported: the
  seconds each method needs to get both within 5 % of the truth, and their ratio.

The scene's bitmaps are 8-bit PNGs, which Mitsuba keeps as bytes; the fit reads a copy whose
bitmaps hold floats (``format`` ``variant``), the same texels.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from fit_mitsuba import ROOT, fit_images, fit_rays

from drprep_torch import DRPointDataset, load_scene, preprocess
from drprep_torch.mitsuba_loader import import_mitsuba, parse_scene_file, using_variant
from drprep_torch.training.fitted_scene import write_state
from drprep_torch.training.mitsuba_rays import MitsubaRays, worst_relative_error
from drprep_torch.training.texture_pyramid import most_levels

SCENES = {
    "texture": ROOT / "data" / "textured" / "scene.xml",
    "roughness": ROOT / "data" / "glossy_sphere" / "scene.xml",
}
ALPHA, DIFFUSE = "sphere.bsdf.alpha", "sphere.bsdf.diffuse_reflectance.value"


class Trace:
    """An ``on_step``: each timed step's seconds and measure; stops at the budget. The time
    spent measuring is left out of the seconds, so they are the fit's own."""

    def __init__(self, measure, budget: float) -> None:
        self.measure, self.budget = measure, budget
        self.begin()

    def begin(self) -> None:
        self.start, self.measuring, self.rows, self.last = time.perf_counter(), 0.0, [], {}

    def __call__(self, iteration: int, values) -> bool:
        now = time.perf_counter()
        elapsed = now - self.start - self.measuring
        self.rows.append((elapsed, self.measure(values)))
        self.last = values
        self.measuring += time.perf_counter() - now
        return elapsed > self.budget

    def first(self, reached) -> float | None:
        """Seconds to the first step whose measure ``reached`` accepts (None: never)."""
        return next((t for t, m in self.rows if reached(m)), None)


def float_textures(mi, xml: Path, folder: Path) -> Path:
    """A copy of ``xml`` in ``folder`` whose bitmaps hold their texels as floats."""
    state = parse_scene_file(mi, xml)
    for node in state.nodes:
        if node.props.plugin_name() == "bitmap":
            node.props["format"] = "variant"
    copy = folder / xml.name
    write_state(mi, state, copy)
    return copy


def seen_texels(xml: Path, keys, points) -> dict[str, torch.Tensor]:
    """Per texture key, ``(H, W) bool`` the texels some observation's ray reads."""
    probe = MitsubaRays(xml, keys=keys, spp=1, integrator={"type": "direct"})
    every = DRPointDataset(points, fraction=1.0)
    rays = every[torch.arange(len(every))]
    for start in range(0, len(every), 1 << 18):
        chunk = slice(start, start + (1 << 18))
        probe(rays["origin"][chunk], rays["direction"][chunk]).sum().backward()
    return {
        k: v.grad.view(probe.shapes[k]).abs().sum(-1) > 0
        for k, v in zip(probe.keys, probe.values, strict=True)
    }


def texture_case(args, methods) -> dict:
    images = args.images or str(SCENES["texture"].parent / "images" / "{name}.exr")
    scene = load_scene(args.scene, images)
    points = preprocess(scene, progress=False)
    with tempfile.TemporaryDirectory() as folder:
        mi = import_mitsuba(None)
        with using_variant(mi, "llvm_ad_rgb"):
            xml = float_textures(mi, args.scene, Path(folder))
        integrator = {"type": "prb", "max_depth": args.max_depth}
        keys = [k for k in MitsubaRays(xml, keys=None).params.keys() if k.endswith(".data")]
        model = MitsubaRays(
            xml, keys=keys, spp=args.ray_spp, integrator=integrator,
            pixel_filter=args.pixel_filter,
        )  # fmt: skip
        truth = {k: model.value_of(k).detach().clone() for k in keys}
        seen = seen_texels(xml, keys, points)

        def psnr(values) -> float:
            errors = [
                (values[k].view(model.shapes[k]) - truth[k])[seen[k]].reshape(-1) for k in keys
            ]
            return -10.0 * math.log10(float(torch.cat(errors).square().mean()))

        start = {k: np.full(model.shapes[k], 0.5, np.float32) for k in keys}
        settings = {"iterations": args.iterations, "lr": args.texture_lr, "lr_end": args.lr_end}
        levels = {
            k: args.texture_levels or most_levels(*model.shapes[k][:2]) for k in keys
        }  # fmt: skip
        traces = {}
        for method in methods:
            trace = traces[method] = Trace(psnr, args.budget)
            kind, value, *rest = method.split("_")
            if kind == "images":
                spp = int(value.removeprefix("spp"))
                pyramid = levels if rest == ["levels"] else None
                fit_images(model, scene.images, start, trace, spp, texture_levels=pyramid,
                           **settings)  # fmt: skip
            else:
                dataset = DRPointDataset(points, fraction=float(value), rank_by="coverage")
                smooth = dict.fromkeys(keys, args.smoothness)
                fit_rays(model, dataset, start, trace, batch_size=args.batch, seed=0,
                         smoothness=smooth, texture_levels=levels, **settings)  # fmt: skip
        images = next(m for m in traces if m.startswith("images") and "levels" not in m)
        goal = traces[images].rows[-1][1] - 1.0
        out = {"texels_seen": {k: float(v.float().mean()) for k, v in seen.items()},
               "start_psnr": psnr({k: torch.from_numpy(v) for k, v in start.items()}),
               "goal_psnr": goal, "texture_levels": levels}  # fmt: skip
        for method, trace in traces.items():
            out[method] = {
                "iterations": len(trace.rows),
                "seconds_per_iteration": trace.rows[-1][0] / len(trace.rows),
                "final_psnr": trace.rows[-1][1],
                "best_psnr": max(m for _, m in trace.rows),
                "seconds_to_goal": trace.first(lambda m: m >= goal),
            }
        reference = out[images]["seconds_to_goal"]
        for method in traces:
            mine = out[method]["seconds_to_goal"]
            out[method]["speedup_to_goal"] = reference / mine if reference and mine else None
        return out


def roughness_case(args, methods) -> dict:
    images = args.images or str(SCENES["roughness"].parent / "images" / "{name}.exr")
    scene = load_scene(args.scene, images)
    points = preprocess(scene, progress=False)
    integrator = {"type": "prb", "max_depth": args.max_depth}
    model = MitsubaRays(
        args.scene, keys=[ALPHA, DIFFUSE], spp=args.ray_spp, integrator=integrator,
        pixel_filter=args.pixel_filter,
    )  # fmt: skip
    truth = model.named_values()
    start = {ALPHA: np.full((), 0.3, np.float32), DIFFUSE: np.full(3, 0.5, np.float32)}
    settings = {
        "iterations": args.iterations,
        "lr": {ALPHA: 0.01, DIFFUSE: 0.02},
        "bounds": {ALPHA: (0.01, 1.0), DIFFUSE: (0.0, 1.0)},
        "lr_end": {ALPHA: 0.0005, DIFFUSE: 0.001},
    }
    out: dict = {"truth": {k: v.tolist() for k, v in truth.items()}}
    for method in methods:
        trace = Trace(lambda v: worst_relative_error(v, truth), args.budget)
        kind, _, value = method.partition("_")
        if kind == "images":
            fit_images(model, scene.images, start, trace, int(value.removeprefix("spp")),
                       **settings)  # fmt: skip
        else:
            dataset = DRPointDataset(points, fraction=float(value))
            fit_rays(model, dataset, start, trace, batch_size=args.batch, seed=0, **settings)
        out[method] = {
            "iterations": len(trace.rows),
            "seconds_per_iteration": trace.rows[-1][0] / len(trace.rows),
            "final_worst_error": trace.rows[-1][1],
            "seconds_to_5pct": trace.first(lambda e: e <= 0.05),
            "fitted": {k: v.tolist() for k, v in trace.last.items()},
        }
    images = next(m for m in methods if m.startswith("images"))
    for method in methods:
        a, b = out[images]["seconds_to_5pct"], out[method]["seconds_to_5pct"]
        out[method]["speedup_to_5pct"] = a / b if a and b else None
    return out
