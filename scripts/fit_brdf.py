"""Inverse rendering on the selected points: recover the Cornell box's albedos.

    python scripts/fit_brdf.py [configs/cornell_box_direct.yaml] [--fractions 0.01 0.1 0.3 1]
    python scripts/fit_brdf.py --bad-start      # the reselection hook with Mitsuba renders

A differentiable direct-lighting model, ``L = albedo[object] / pi * E[point]`` with the stored
direct irradiance ``E`` (plus, with ``--specular``, a normalised Blinn-Phong lobe towards each
light's centre), is fitted with Adam to the Dataset's targets on the direct-only images of
``scripts/render_cornell_box.py --integrator direct``. One iteration gathers every selected
sample from the Dataset, predicts, and takes one Adam step on the weighted mean squared error,
as a differentiable renderer would render every selected ray once per step. Prints a table
(standard error) and JSON (standard output): per fraction, seconds per iteration (median),
iterations to converge and each object's albedo against Mitsuba's reflectance
(``materials.json`` beside the images).

``--bad-start`` starts from a deliberately bad selection (each object's dimmest points) and
lets :class:`~drprep_torch.ReselectOnPlateau` watch the loss over every observation: when it
stalls, Mitsuba renders the scene with the current albedos and the brightest points of that
render are selected.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drprep_torch import (  # noqa: E402
    AreaLight,
    DRPointDataset,
    DRPoints,
    ReselectOnPlateau,
    load_scene,
    preprocess,
)
from drprep_torch.colour import luminance  # noqa: E402


class DirectLighting(torch.nn.Module):
    """Radiance of each sample under the stored direct irradiance.

    Args:
        points: DRPoints (their ``irradiance: (N, L, 3)``, positions and normals).
        light_centres: ``(L, 3)`` where the specular lobe looks for each light.
        specular: add a Blinn-Phong lobe ``ks (n+8)/(8 pi) cos^n(h)`` per object.
    """

    def __init__(self, points: DRPoints, light_centres: torch.Tensor, specular: bool = False):
        super().__init__()
        k = len(points.object_names)
        # Log albedo: Adam's steps are then relative, alike for a 0.04 and a 0.9 channel.
        self.log_albedo = torch.nn.Parameter(torch.full((k, 3), math.log(0.5)))
        self.register_buffer("irradiance", points.irradiance.float())
        self.specular = specular
        if specular:
            self.raw_ks = torch.nn.Parameter(torch.full((k,), -6.0))
            self.log_shininess = torch.nn.Parameter(torch.full((k,), math.log(20.0)))
            self.register_buffer("position", points.position.float())
            self.register_buffer("normal", points.normal.float())
            self.register_buffer("light_centres", light_centres.float())

    @property
    def albedo(self) -> torch.Tensor:
        return self.log_albedo.exp()

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        point, obj = batch["point"], batch["object"]
        irradiance = self.irradiance[point]  # (B, L, 3)
        radiance = self.albedo[obj] / math.pi * irradiance.sum(dim=1)
        if self.specular:
            to_light = self.light_centres[None] - self.position[point][:, None]  # (B, L, 3)
            to_light = to_light / to_light.norm(dim=-1, keepdim=True)
            half = to_light - batch["direction"][:, None]
            half = half / half.norm(dim=-1, keepdim=True)
            cos = (half * self.normal[point][:, None]).sum(-1).clamp(min=0)  # (B, L)
            n = self.log_shininess.exp()[obj][:, None]
            lobe = torch.nn.functional.softplus(self.raw_ks)[obj][:, None] * (n + 8) / (8 * math.pi)
            radiance = radiance + ((lobe * cos.pow(n))[..., None] * irradiance).sum(dim=1)
        return radiance


def weighted_mse(prediction: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    weight = batch["weight"][:, None]
    return (weight * (prediction - batch["radiance"]) ** 2).sum() / (3 * weight.sum())


def fit(
    ds: DRPointDataset,
    model: DirectLighting,
    lr: float = 0.05,
    max_iterations: int = 3000,
    tolerance: float = 1e-5,
    patience: int = 10,
    on_iteration=None,
) -> dict:
    """Adam until no albedo moves by more than ``tolerance`` (relative) for ``patience``
    iterations. ``on_iteration(iteration, model)`` may return True to reset the count."""
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    times, calm, previous = [], 0, model.albedo.detach().clone()
    iteration = 0
    for iteration in range(1, max_iterations + 1):
        start = time.perf_counter()
        batch = ds[torch.arange(len(ds))]
        loss = weighted_mse(model(batch), batch)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        times.append(time.perf_counter() - start)
        albedo = model.albedo.detach()
        change = float(((albedo - previous).abs() / previous.clamp(min=1e-6)).max())
        previous = albedo.clone()
        calm = calm + 1 if change < tolerance else 0
        if on_iteration is not None and on_iteration(iteration, model):
            calm = 0
        if calm >= patience:
            break
    return {
        "iterations": iteration,
        "converged": calm >= patience,
        "seconds_per_iteration": statistics.median(times),
        "loss": float(loss.detach()),
    }


def light_centres(scene) -> torch.Tensor:
    centres = []
    for light in scene.lights:
        if isinstance(light, AreaLight):
            centres.append(light.mesh.vertices.mean(axis=0))
        else:
            centres.append(light.position)
    return torch.tensor([list(map(float, c)) for c in centres])


def albedo_table(points: DRPoints, ds: DRPointDataset, model, materials: dict) -> dict:
    out = {}
    selected = torch.bincount(
        ds[torch.arange(len(ds))]["object"], minlength=len(points.object_names)
    )
    for o, name in enumerate(points.object_names):
        row = {"albedo": [round(v, 5) for v in model.albedo[o].tolist()]}
        if model.specular:
            row["specular"] = round(float(torch.nn.functional.softplus(model.raw_ks[o])), 6)
            row["shininess"] = round(float(model.log_shininess[o].exp()), 3)
        row["samples"] = int(selected[o])
        reference = materials.get(name, {}).get("reflectance")
        if reference is not None and row["samples"]:
            row["mitsuba"] = reference
            row["relative_error"] = [
                round(a / r - 1.0, 5) for a, r in zip(row["albedo"], reference, strict=True)
            ]
        out[name] = row
    return out


def bad_start(points, scene, materials, args) -> dict:
    from drprep_torch.training.mitsuba_render import MitsubaRenderer

    ds = DRPointDataset(points, fraction=args.bad_start_fraction)
    ds.reselect(-luminance(ds.observation_targets()))  # each object's dimmest points
    model = DirectLighting(points, light_centres(scene))
    renderer = MitsubaRenderer(scene, spp=args.render_spp)
    hook = ReselectOnPlateau(
        ds,
        lambda: renderer.render(model.albedo.detach()),
        patience=5,
        min_delta=1e-9,
        max_reselections=args.max_reselections,
    )
    everything = DRPointDataset(points, fraction=1.0)
    full = everything[torch.arange(len(everything))]
    losses = []

    def watch(iteration, model):
        if iteration % args.check_every:
            return False
        with torch.no_grad():
            losses.append(float(weighted_mse(model(full), full)))
        return hook.step(losses[-1])

    result = fit(ds, model, lr=args.lr, max_iterations=args.max_iterations, on_iteration=watch)
    return {
        "fraction": args.bad_start_fraction,
        **result,
        "full_loss_first_last": [losses[0], losses[-1]] if losses else [],
        "reselections": [r.__dict__ for r in hook.history],
        "objects": albedo_table(points, ds, model, materials),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "config", nargs="?", default=str(ROOT / "configs" / "cornell_box_direct.yaml")
    )
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.01, 0.1, 0.3, 1.0])
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--max-iterations", type=int, default=3000)
    parser.add_argument("--specular", action="store_true", help="fit a Blinn-Phong lobe too")
    parser.add_argument("--bad-start", action="store_true", help="demonstrate the hook")
    parser.add_argument("--bad-start-fraction", type=float, default=0.1)
    parser.add_argument("--check-every", type=int, default=10, help="iterations per hook.step")
    parser.add_argument("--render-spp", type=int, default=32)
    parser.add_argument("--max-reselections", type=int, default=2)
    args = parser.parse_args()

    torch.manual_seed(0)
    scene = load_scene(args.config)
    materials_path = Path(scene.cameras[0].image).parent.parent / "materials.json"
    materials = (
        json.loads(materials_path.read_text())["objects"] if materials_path.is_file() else {}
    )
    points = preprocess(scene, progress=False)
    if args.bad_start:
        print(
            json.dumps(
                {"scene": args.config, "bad_start": bad_start(points, scene, materials, args)},
                indent=2,
            )
        )
        return
    results = []
    for fraction in args.fractions:
        ds = DRPointDataset(points, fraction=fraction)
        model = DirectLighting(points, light_centres(scene), specular=args.specular)
        result = fit(ds, model, lr=args.lr, max_iterations=args.max_iterations)
        objects = albedo_table(points, ds, model, materials)
        errors = [abs(e) for row in objects.values() for e in row.get("relative_error", [])]
        results.append(
            {
                "fraction": fraction,
                "samples": len(ds),
                **result,
                "worst_relative_error": max(errors) if errors else None,
                "objects": objects,
            }
        )
    full = next((r for r in results if r["fraction"] == 1.0), None)
    if full:
        for r in results:
            r["speedup_per_iteration_vs_100"] = (
                full["seconds_per_iteration"] / r["seconds_per_iteration"]
            )
    print(format_table(results), file=sys.stderr)
    print(json.dumps({"scene": args.config, "fits": results}, indent=2))


def format_table(results: list[dict]) -> str:
    """A row per fraction and object: samples, time per iteration, iterations, the fitted
    albedo, Mitsuba's and the relative error per channel."""
    lines = [
        f"{'fraction':>8} {'object':11} {'samples':>7} {'ms/iter':>8} {'iters':>5} "
        f"{'albedo (R, G, B)':>24} {'mitsuba':>24} {'error %':>20}"
    ]
    for r in results:
        for name, row in r["objects"].items():
            if not row["samples"]:
                continue
            albedo = ", ".join(f"{v:.4f}" for v in row["albedo"])
            reference = ", ".join(f"{v:.4f}" for v in row.get("mitsuba", []))
            error = ", ".join(f"{100 * v:+.2f}" for v in row.get("relative_error", []))
            lines.append(
                f"{r['fraction']:8.2f} {name:11} {row['samples']:7d} "
                f"{1e3 * r['seconds_per_iteration']:8.2f} {r['iterations']:5d} "
                f"{albedo:>24} {reference:>24} {error:>20}"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
