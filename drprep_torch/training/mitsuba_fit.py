""":meth:`MitsubaRays.fit`: Adam on a Dataset's selected rays as a pure drjit loop.

The selected samples are uploaded to drjit once. A step gathers a batch of them, traces the
primal pass for the residual and then the integrator's adjoint pass with other samples (an
L2 loss's gradient ``2 (L - t) dL/dp`` from one set of samples for both factors is biased),
adds the smoothness priors' gradients, and steps Mitsuba's Adam; no torch round trip. A
texture fitted as a pyramid (:mod:`.texture_pyramid`) is stepped by its own torch Adam from
its texels' gradient instead, a few milliseconds a step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..errors import is_count, require
from ..mitsuba_loader import using_variant
from .parameters import (
    per_key,
    texture_smoothness,
    valid_bounds,
    valid_levels,
    valid_rate,
    valid_weight,
)
from .texture_pyramid import TexturePyramid

if TYPE_CHECKING:
    from .mitsuba_rays import MitsubaRays

#: A key's learning rate and bounds where a mapping does not name it.
DEFAULT_LR = 0.02
DEFAULT_BOUNDS = (0.0, 1.0)


@dataclass(frozen=True)
class _Plan:
    """A fit's settings, checked and by key."""

    rates: dict[str, float]
    decay: dict[str, float]  # each step's factor on the rate
    limits: dict[str, tuple[float, float]]
    priors: dict[str, float]  # the smoothness weight of each texture given one
    levels: dict[str, int]  # the pyramid's levels of each texture fitted as one
    reselect_every: int


def fit_on_rays(
    model: MitsubaRays,
    dataset,
    iterations: int,
    batch_size: int,
    lr: float | Mapping[str, float],
    bounds: tuple[float, float] | Mapping[str, tuple[float, float]],
    callback: Callable[[int, dict[str, torch.Tensor]], bool | None] | None,
    seed: int,
    lr_end: float | Mapping[str, float] | None,
    smoothness: Mapping[str, float] | None,
    hook=None,
    reselect_every: int = 0,
    texture_levels: Mapping[str, int] | None = None,
) -> None:
    """The loop of :meth:`MitsubaRays.fit` (its docstring says what each argument is)."""
    require(is_count(iterations) and iterations >= 0, "iterations", "an integer >= 0", iterations)
    require(is_count(batch_size) and batch_size >= 1, "batch_size", "an integer >= 1", batch_size)
    rates = per_key(lr, model.keys, "lr", valid_rate, "a finite number > 0", DEFAULT_LR)
    limits = per_key(
        bounds, model.keys, "bounds", valid_bounds, "(low, high), finite, low < high",
        DEFAULT_BOUNDS,
    )  # fmt: skip
    ends = per_key(
        lr_end, model.keys, "lr_end", lambda v: v is None or valid_rate(v), "a number > 0",
        None,
    )  # fmt: skip
    span = max(iterations - 1, 1)
    decay = {k: 1.0 if e is None else (e / rates[k]) ** (1.0 / span) for k, e in ends.items()}
    priors = per_key(smoothness or {}, model.keys, "smoothness", valid_weight, ">= 0", 0.0)
    priors = {k: w for k, w in priors.items() if w > 0}
    levels = per_key(
        texture_levels or {}, model.keys, "texture_levels", valid_levels, "an integer >= 1", 1
    )
    levels = {k: n for k, n in levels.items() if n > 1}
    for key in {**priors, **levels}:
        if len(model.shapes[key]) != 3:
            name = "smoothness" if key in priors else "texture_levels"
            raise ValueError(
                f"{name} applies to a texture's texels, an (H, W, C) tensor; {key!r} has "
                f"shape {model.shapes[key]}"
            )
    require(callback is None or callable(callback), "callback", "callable or None", callback)
    ok = is_count(reselect_every) and reselect_every >= 0
    require(ok, "reselect_every", "an integer >= 0", reselect_every)
    if reselect_every and hook is None:
        raise ValueError("reselect_every needs a hook (a ReselectOnPlateau of the Dataset)")
    model.check_dataset(dataset)
    count = len(dataset)
    if count == 0:
        raise ValueError("the Dataset has no selected samples to fit")
    plan = _Plan(rates, decay, limits, priors, levels, reselect_every)
    with using_variant(model.mi, model.variant):
        _loop(model, dataset, iterations, batch_size, plan, callback, seed, hook)


def _upload(model, dataset) -> tuple:
    """The Dataset's selected samples as drjit columns (origin, direction, target, weight),
    and under a box pixel filter, where some target is observed, what :func:`square_rays`
    reads of them (else None)."""
    from .drjit_rays import columns, footprint_columns

    mi = model.mi
    samples = dataset[torch.arange(len(dataset))]
    footprint = None
    if model.pixel_filter == "box":
        footprint = footprint_columns(
            mi, samples["direction"], samples["pixel"], samples["footprint"]
        )
    return (
        columns(mi, samples["origin"], mi.Point3f),
        columns(mi, samples["direction"], mi.Vector3f),
        columns(mi, samples["radiance"], mi.Color3f),
        mi.Float(samples["weight"].to(torch.float32).contiguous()),
        footprint,
    )


def _loop(model, dataset, iterations, batch_size, plan: _Plan, callback, seed, hook) -> None:
    from .drjit_rays import lane_rays

    mi, dr = model.mi, model.dr
    origin, direction, target, weight, footprint = _upload(model, dataset)
    count = len(dataset)
    draw = np.random.default_rng(seed)
    optimizer = mi.ad.Adam(lr=DEFAULT_LR)
    model._write(list(model.values), grad=False)
    pyramids = {
        key: TexturePyramid(
            value.detach().view(model.shapes[key]), plan.levels[key], plan.rates[key],
            plan.limits[key],
        )
        for key, value in zip(model.keys, model.values, strict=True)
        if key in plan.levels
    }  # fmt: skip
    stepped = {key: p.texels().detach() for key, p in pyramids.items()}  # (H, W, C) each
    texels = {key: _tracked(mi, dr, t.numpy()) for key, t in stepped.items()}
    for key in model.keys:
        if key not in pyramids:
            optimizer[key] = model.params[key]

    def put_back() -> None:  # the variables the next step differentiates
        for key, variable in texels.items():
            model.params[key] = variable
        model.params.update(optimizer)

    put_back()
    for iteration in range(iterations):
        rates = {k: r * plan.decay[k] ** iteration for k, r in plan.rates.items()}
        optimizer.set_learning_rate({k: r for k, r in rates.items() if k not in pyramids})
        size = min(batch_size, count)
        if size == count:
            chosen = np.arange(count, dtype=np.uint32)
        else:
            chosen = draw.integers(0, count, size, dtype=np.uint32)
        rows = mi.UInt32(chosen)
        lanes = mi.UInt32(np.repeat(chosen, model.spp)) if model.spp > 1 else rows
        ray = lane_rays(mi, dr, origin, direction, footprint, lanes, model._next_seed)
        w = dr.gather(mi.Float, weight, rows)
        residual = model._trace(ray, model._next_seed()) - dr.gather(mi.Color3f, target, rows)
        total = dr.sum(w)
        model.last_loss = float((dr.sum(w * dr.sum(dr.square(residual))) / total).numpy()[0])
        # d/dp of sum w |L - t|^2 / sum w, with L and dL/dp from independent samples (of the
        # pixels' squares too).
        ray = lane_rays(mi, dr, origin, direction, footprint, lanes, model._next_seed)
        model._backpropagate(ray, model._next_seed(), dr.detach(2.0 * w * residual / total))
        for key, strength in plan.priors.items():
            if key not in pyramids:
                _add_smoothness_gradient(mi, dr, optimizer, key, model.shapes[key], strength)
        for key, pyramid in pyramids.items():
            gradient = torch.from_numpy(np.array(dr.grad(texels[key]), np.float32))
            stepped[key] = pyramid.step(gradient, rates[key], plan.priors.get(key, 0.0))
            texels[key] = _tracked(mi, dr, stepped[key].numpy())
        optimizer.step()
        for key in model.keys:
            if key not in pyramids:
                optimizer[key] = dr.clip(optimizer[key], *plan.limits[key])
        put_back()
        for key, value in zip(model.keys, model.values, strict=True):
            if key in pyramids:
                value.data.copy_(stepped[key].reshape(-1))
            else:
                value.data.copy_(torch.from_numpy(np.array(optimizer[key], np.float32).reshape(-1)))
        if plan.reselect_every and (iteration + 1) % plan.reselect_every == 0:
            reselections = len(hook.history)
            hook.step()  # renders with the current values, which replaces the parameters
            put_back()  # so the fit's own variables go back in
            if len(hook.history) > reselections:  # a new selection: train on it
                origin, direction, target, weight, footprint = _upload(model, dataset)
                count = len(dataset)
        if callback is not None and callback(iteration, model.named_values()):
            break


def _tracked(mi, dr, texels: np.ndarray):
    """``texels: (H, W, C) float32`` as a ``TensorXf`` whose gradient drjit tracks."""
    tensor = mi.TensorXf(texels)
    dr.enable_grad(tensor)
    return tensor


def _add_smoothness_gradient(mi, dr, optimizer, key: str, shape, strength: float) -> None:
    """Accumulate ``strength * texture_smoothness(texels)``'s gradient into the key's."""
    texels = torch.from_numpy(np.array(optimizer[key], np.float32).reshape(shape))
    texels.requires_grad_(True)
    (gradient,) = torch.autograd.grad(strength * texture_smoothness(texels), texels)
    dr.accum_grad(optimizer[key], type(optimizer[key])(gradient.numpy()))
