"""Fit reflectances in Mitsuba 3: full images against the selected rays, side by side.

    python scripts/fit_mitsuba.py --json                      # the direct-only fixture's XML
    python scripts/fit_mitsuba.py configs/cornell_box_direct.yaml --json
    python scripts/fit_mitsuba.py scene.xml --images 'images/{name}.exr' --json
    python scripts/fit_mitsuba.py data/cornell_box/scene.xml --integrator prb \
        --images 'data/cornell_box/images/{name}.exr' --batch 16384 --lr-end 0.002 \
        --iterations 300 --methods images_spp4 rays_0.1 --json   # path-traced capture
    python scripts/fit_mitsuba.py --case texture --iterations 150 --json   # bitmaps' texels
    python scripts/fit_mitsuba.py --case texture --iterations 150 --json \
        --methods images_spp4 rays_0.1 images_spp4_levels    # and the images as a pyramid
    python scripts/fit_mitsuba.py --case roughness --iterations 250 --json  # GGX alpha

The scene is preprocessed first (default options). The fitted keys are the reflectances of
the objects with direct-lit points (the others, such as a box's ceiling beside its light,
have no selected ray and keep the scene's values: under a global-illumination integrator
they still light the rest). Every method starts every fitted reflectance at 0.5 and runs
Adam (lr 0.02, falling geometrically to ``--lr-end`` over ``--iterations`` when given) until
all are within 1 % of the truth or its budget runs out. ``--integrator`` (a name, with
``--max-depth``, or a JSON dict) is used by both sides: ``mi.render`` for the images, and
:class:`MitsubaRays` for the rays. Each method first runs a few untimed steps, so that the
times compare the loops, not drjit's one-time kernel compilation:

- ``images_spp4``, ``images_spp16``: Mitsuba's usual loop, ``mi.render`` of every sensor at
  that many samples per pixel (independent gradient samples, ``seed_grad``), L2 against the
  captured images;
- ``rays_0.01``, ``rays_0.1``, ``rays_1.0``: :meth:`MitsubaRays.fit` on the Dataset of that
  selection fraction (a batch of at most ``--batch`` samples a step, 4 samples per ray),
  L2 against the denoised targets, weighted.

The truth is the scene's own BSDFs (an XML's, or a YAML's ``materials.json`` beside its images'
folder). ``--json`` prints one object keyed by method: ``seconds_per_iteration``,
``iterations_to_2pct``, ``seconds_to_2pct``, ``iterations_to_1pct``, ``seconds_to_1pct``
(null when never reached) and ``worst_error``, plus the speed-ups against ``images_spp4``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drprep_torch import DRPointDataset, load_scene, preprocess  # noqa: E402
from drprep_torch.mitsuba_loader import using_variant  # noqa: E402
from drprep_torch.training.choices import PIXEL_FILTERS  # noqa: E402
from drprep_torch.training.mitsuba_rays import MitsubaRays, worst_relative_error  # noqa: E402
from drprep_torch.training.texture_pyramid import TexturePyramid  # noqa: E402

DEFAULT_SCENE = ROOT / "data" / "cornell_box_direct" / "scene.xml"
DEFAULT_IMAGES = str(ROOT / "data" / "cornell_box_direct" / "images" / "{name}.exr")
START, LR = 0.5, 0.02
#: Untimed steps before each method's timed fit.
WARM_UP = 3


def integrator_of(text: str | None, max_depth: int) -> dict:
    """``--integrator``: a JSON dict, a name (``max_depth`` added unless it is ``direct``), or
    none (the one-sample ``direct`` integrator of the direct-only fixtures)."""
    if text is None:
        return {"type": "direct", "emitter_samples": 1, "bsdf_samples": 1}
    if text.lstrip().startswith("{"):
        return json.loads(text)
    return {"type": text} if text.startswith("direct") else {"type": text, "max_depth": max_depth}


def truth_of(scene_path: Path, scene, model: MitsubaRays) -> dict[str, torch.Tensor]:
    if scene_path.suffix.lower() == ".xml":
        return model.named_values()  # the XML's own BSDFs, before any step
    materials = json.loads((Path(scene.cameras[0].image).parents[1] / "materials.json").read_text())
    return {
        f"{name}.bsdf.reflectance.value": torch.tensor(entry["reflectance"])
        for name, entry in materials["objects"].items()
    }


class Tracker:
    """An ``on_step``: records when the worst error first falls within 2 % and 1 %, and
    stops there or at the budget. Its clock starts at :meth:`begin`, when the timed steps do
    (after the warm-up)."""

    def __init__(self, truth: dict[str, torch.Tensor], budget: float = float("inf")) -> None:
        self.truth, self.budget = truth, budget
        self.begin()

    def begin(self) -> None:
        self.start = time.perf_counter()
        self.reached: dict[str, tuple[int, float]] = {}
        self.worst = float("inf")
        self.iterations = 0

    def __call__(self, iteration: int, values: dict[str, torch.Tensor]) -> bool:
        self.iterations = iteration + 1
        self.worst = worst_relative_error(values, self.truth)
        elapsed = time.perf_counter() - self.start
        for name, level in (("2pct", 0.02), ("1pct", 0.01)):
            if self.worst <= level and name not in self.reached:
                self.reached[name] = (self.iterations, elapsed)
        return "1pct" in self.reached or elapsed > self.budget

    def result(self) -> dict:
        seconds = time.perf_counter() - self.start
        out = {"seconds_per_iteration": seconds / max(self.iterations, 1)}
        for name in ("2pct", "1pct"):
            hit = self.reached.get(name)
            out[f"iterations_to_{name}"] = hit[0] if hit else None
            out[f"seconds_to_{name}"] = hit[1] if hit else None
        out["worst_error"] = self.worst
        out["iterations"] = self.iterations
        return out


def fit_images(model: MitsubaRays, images, start, on_step, spp: int, **settings) -> None:
    """Mitsuba's own loop, in the model's variant (the importer may have left another set):
    ``mi.render`` of every sensor at ``spp``, L2 against ``images``, Adam from ``start`` (by
    key, in the keys' shapes) with ``settings`` (``iterations``, ``lr``, ``bounds``,
    ``lr_end``, each by key or one for all; ``texture_levels`` by texture key, fitted as that
    pyramid), calling ``on_step(iteration, values)`` after each timed step until it returns
    True."""
    with using_variant(model.mi, model.variant):
        _fit_images(model, images, start, on_step, spp, **settings)


def _by_key(keys, setting) -> dict:
    return dict(setting) if isinstance(setting, dict) else dict.fromkeys(keys, setting)


def _fit_images(model, images, start, on_step, spp, iterations, lr=LR, bounds=(0.0, 1.0),
                lr_end=None, texture_levels=None) -> None:  # fmt: skip
    mi, dr = model.mi, model.dr
    params, keys = model.params, model.keys
    rates, limits, ends = _by_key(keys, lr), _by_key(keys, bounds), _by_key(keys, lr_end)
    decay = {k: (ends[k] / rates[k]) ** (1 / max(iterations - 1, 1)) if ends[k] else 1.0
             for k in keys}  # fmt: skip
    levels = {k: n for k, n in (texture_levels or {}).items() if n > 1}
    plain = [k for k in keys if k not in levels]
    optimizer = mi.ad.Adam(lr=LR)
    pyramids: dict = {}
    targets = [mi.TensorXf(np.ascontiguousarray(image)) for image in images]
    integrator = model.renderer._integrator

    def tracked(texels) -> object:
        variable = mi.TensorXf(np.ascontiguousarray(texels, np.float32))
        dr.enable_grad(variable)
        return variable

    for it in range(-WARM_UP, iterations):
        if it == -WARM_UP or it == 0:  # again once the warm-up steps compiled the kernels
            for key in plain:
                if it == 0:
                    optimizer.reset(key)
                optimizer[key] = type(params[key])(start[key].reshape(model.shapes[key] or 1))
            params.update(optimizer)
            for key, n in levels.items():
                texels = torch.from_numpy(start[key].reshape(model.shapes[key]))
                pyramids[key] = TexturePyramid(texels, n, rates[key], limits[key])
                params[key] = tracked(start[key].reshape(model.shapes[key]))
            params.update()
            if it == 0:
                on_step.begin()
        rate = {k: rates[k] * decay[k] ** max(it, 0) for k in keys}
        optimizer.set_learning_rate({k: rate[k] for k in plain})
        for c, target in enumerate(targets):
            pass_index = (it + WARM_UP) * len(targets) + c
            image = mi.render(
                model.renderer.mitsuba_scene,
                params,
                sensor=c,
                spp=spp,
                seed=2 * pass_index,
                seed_grad=2 * pass_index + 1,
                integrator=integrator,
            )
            dr.backward(dr.mean(dr.square(image[..., :3] - target), axis=None))
        for key, pyramid in pyramids.items():
            gradient = torch.from_numpy(np.array(dr.grad(params[key]), np.float32))
            params[key] = tracked(pyramid.step(gradient, rate[key]).numpy())
        optimizer.step()
        for key in plain:
            optimizer[key] = dr.clip(optimizer[key], *limits[key])
        params.update(optimizer)
        if it < 0:
            continue
        values = {k: torch.from_numpy(np.array(params[k], np.float32).reshape(-1)) for k in keys}
        if on_step(it, values):
            break


def fit_rays(model: MitsubaRays, dataset, start, on_step, **settings) -> None:
    """:meth:`MitsubaRays.fit` from ``start`` after untimed warm-up steps, calling
    ``on_step(iteration, values)`` after each step until it returns True; ``settings`` are
    ``fit``'s."""

    def restart() -> None:
        for key, value in zip(model.keys, model.values, strict=True):
            value.data.copy_(torch.as_tensor(start[key], dtype=torch.float32).reshape(-1))

    restart()
    warm = {k: v for k, v in settings.items() if k != "iterations"}
    model.fit(dataset, WARM_UP, **warm)  # compiles the kernels
    restart()
    on_step.begin()
    model.fit(dataset, callback=on_step, **settings)


def reflectance_case(model, scene, points, truth, method: str, args) -> dict:
    """Every fitted reflectance from 0.5 until all are within 1 % (or the budget)."""
    tracker = Tracker(truth, args.budget)
    start = {k: np.full(3, START, np.float32) for k in model.keys}
    settings = {"iterations": args.iterations, "lr": LR, "lr_end": args.lr_end}
    kind, _, value = method.partition("_")
    if kind == "images":
        spp = int(value.removeprefix("spp"))
        fit_images(model, scene.images, start, tracker, spp, **settings)
        return tracker.result()
    dataset = DRPointDataset(points, fraction=float(value))
    fit_rays(model, dataset, start, tracker, batch_size=args.batch, seed=0, **settings)
    return {**tracker.result(), "samples": len(dataset), "batch": min(args.batch, len(dataset))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", type=Path, default=DEFAULT_SCENE)
    parser.add_argument("--images", default=None, help="an XML scene's image pattern")
    parser.add_argument("--batch", type=int, default=4096, help="ray samples per step")
    parser.add_argument("--ray-spp", type=int, default=4, help="samples per ray")
    parser.add_argument(
        "--pixel-filter", choices=PIXEL_FILTERS, default="box",
        help="how the rays' samples cover their pixels (MitsubaRays' pixel_filter)",
    )  # fmt: skip
    parser.add_argument("--iterations", type=int, default=2000)
    parser.add_argument("--budget", type=float, default=240.0, help="seconds per method")
    parser.add_argument("--methods", nargs="*", default=None)
    parser.add_argument(
        "--integrator", default=None, help="an integrator name (prb, direct, ...) or a JSON dict"
    )
    parser.add_argument(
        "--max-depth", type=int, default=None, help="of a named integrator (8; 4 for the cases)"
    )
    parser.add_argument("--lr-end", type=float, default=None, help="the learning rate's end")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--case", choices=["reflectance", "texture", "roughness"], default="reflectance",
        help="what is fitted (texture, roughness: scripts/fit_materials.py)",
    )  # fmt: skip
    parser.add_argument("--texture-lr", type=float, default=0.05, help="texture case's rate")
    parser.add_argument("--smoothness", type=float, default=1.0, help="the rays' texture prior")
    parser.add_argument(
        "--texture-levels", type=int, default=None,
        help="levels of the texture pyramid the rays fit (default: down to one texel; 1: the "
        "texels alone)",
    )  # fmt: skip
    args = parser.parse_args()
    if args.case != "reflectance":
        import fit_materials

        if args.scene == DEFAULT_SCENE:
            args.scene = fit_materials.SCENES[args.case]
        if args.max_depth is None:
            args.max_depth = 4  # as the fixtures were rendered
        case = (
            fit_materials.texture_case if args.case == "texture" else fit_materials.roughness_case
        )
        methods = args.methods or ["images_spp4", "rays_0.1"]
        out = {"scene": str(args.scene), "case": args.case, **case(args, methods)}
        print(json.dumps(out, indent=1 if args.json else None))
        return
    args.max_depth = 8 if args.max_depth is None else args.max_depth
    images = args.images or (DEFAULT_IMAGES if args.scene == DEFAULT_SCENE else None)
    start = time.perf_counter()
    scene = (
        load_scene(args.scene, images) if args.scene.suffix == ".xml" else load_scene(args.scene)
    )
    points = preprocess(scene, progress=False)
    preprocessing = time.perf_counter() - start
    target = args.scene if args.scene.suffix.lower() == ".xml" else scene
    integrator = integrator_of(args.integrator, args.max_depth)
    model = MitsubaRays(
        target, spp=args.ray_spp, integrator=integrator, pixel_filter=args.pixel_filter
    )
    truth = truth_of(args.scene, scene, model)
    # An object with no direct-lit point (the box's ceiling, beside its light) has no target:
    # it is not fitted, and keeps the scene's value (a drprep Scene's is 0.5).
    lit = {points.object_names[i] for i in torch.unique(points.object_id).tolist()}
    truth = {k: v for k, v in truth.items() if k.split(".")[0] in lit}
    if set(truth) != set(model.keys):
        model = MitsubaRays(
            target, keys=list(truth), spp=args.ray_spp, integrator=integrator,
            pixel_filter=args.pixel_filter,
        )  # fmt: skip
    methods = args.methods or ["images_spp4", "images_spp16", "rays_0.01", "rays_0.1", "rays_1.0"]
    results: dict = {}
    for method in methods:
        results[method] = reflectance_case(model, scene, points, truth, method, args)
        print(json.dumps({method: results[method]}), file=sys.stderr, flush=True)
    base = results.get("images_spp4", {})
    for result in results.values():
        for level in ("2pct", "1pct"):
            a, b = base.get(f"seconds_to_{level}"), result.get(f"seconds_to_{level}")
            result[f"speedup_to_{level}"] = a / b if a and b else None
    out = {
        "scene": str(args.scene),
        "integrator": integrator,
        "preprocessing_seconds": preprocessing,
        "points": points.num_points,
        "observations": points.num_observations,
        "truth": {k: v.tolist() for k, v in truth.items()},
        **results,
    }
    print(json.dumps(out, indent=1 if args.json else None))


if __name__ == "__main__":
    main()
