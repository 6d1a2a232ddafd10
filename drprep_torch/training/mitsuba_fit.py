""":meth:`MitsubaRays.fit`: Adam on a Dataset's selected rays as a pure drjit loop.

The selected samples are uploaded to drjit once. A step gathers a batch of them, traces the
primal pass for the residual and then the integrator's adjoint pass with other samples (an
L2 loss's gradient ``2 (L - t) dL/dp`` from one set of samples for both factors is biased),
adds the smoothness priors' gradients, and steps Mitsuba's Adam; no torch round trip.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..errors import is_count, require
from ..mitsuba_loader import using_variant
from .parameters import (
    per_key,
    texture_smoothness,
    valid_bounds,
    valid_rate,
    valid_weight,
)

if TYPE_CHECKING:
    from .mitsuba_rays import MitsubaRays

#: A key's learning rate and bounds where a mapping does not name it.
DEFAULT_LR = 0.02
DEFAULT_BOUNDS = (0.0, 1.0)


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
    for key in priors:
        if len(model.shapes[key]) != 3:
            raise ValueError(
                f"smoothness applies to a texture's texels, an (H, W, C) tensor; {key!r} has "
                f"shape {model.shapes[key]}"
            )
    require(callback is None or callable(callback), "callback", "callable or None", callback)
    model.check_dataset(dataset)
    count = len(dataset)
    if count == 0:
        raise ValueError("the Dataset has no selected samples to fit")
    with using_variant(model.mi, model.variant):
        _loop(model, dataset, iterations, batch_size, rates, decay, limits, callback, seed,
              priors)  # fmt: skip


def _loop(model, dataset, iterations, batch_size, rates, decay, limits, callback, seed, priors):
    from .mitsuba_rays import _columns

    mi, dr = model.mi, model.dr
    count = len(dataset)
    samples = dataset[torch.arange(count)]
    origin = _columns(mi, samples["origin"], mi.Point3f)
    direction = _columns(mi, samples["direction"], mi.Vector3f)
    target = _columns(mi, samples["radiance"], mi.Color3f)
    weight = mi.Float(samples["weight"].to(torch.float32).contiguous())
    size = min(batch_size, count)
    draw = np.random.default_rng(seed)
    optimizer = mi.ad.Adam(lr=DEFAULT_LR)
    model._write(list(model.values), grad=False)
    for key in model.keys:
        optimizer[key] = model.params[key]
    model.params.update(optimizer)
    every = np.arange(count, dtype=np.uint32)
    for iteration in range(iterations):
        optimizer.set_learning_rate({k: r * decay[k] ** iteration for k, r in rates.items()})
        chosen = every if size == count else draw.integers(0, count, size, dtype=np.uint32)
        rows = mi.UInt32(chosen)
        lanes = mi.UInt32(np.repeat(chosen, model.spp)) if model.spp > 1 else rows
        ray = mi.Ray3f(
            dr.gather(mi.Point3f, origin, lanes), dr.gather(mi.Vector3f, direction, lanes)
        )
        w = dr.gather(mi.Float, weight, rows)
        residual = model._trace(ray, model._next_seed()) - dr.gather(mi.Color3f, target, rows)
        # d/dp of sum w |L - t|^2 / sum w, with L and dL/dp from independent samples.
        model._backpropagate(ray, model._next_seed(), dr.detach(2.0 * w * residual / dr.sum(w)))
        for key, strength in priors.items():
            _add_smoothness_gradient(mi, dr, optimizer, key, model.shapes[key], strength)
        optimizer.step()
        for key in model.keys:
            optimizer[key] = dr.clip(optimizer[key], *limits[key])
        model.params.update(optimizer)
        for key, value in zip(model.keys, model.values, strict=True):
            value.data.copy_(torch.from_numpy(np.array(optimizer[key], np.float32).reshape(-1)))
        if callback is not None and callback(iteration, model.named_values()):
            break


def _add_smoothness_gradient(mi, dr, optimizer, key: str, shape, strength: float) -> None:
    """Accumulate ``strength * texture_smoothness(texels)``'s gradient into the key's."""
    texels = torch.from_numpy(np.array(optimizer[key], np.float32).reshape(shape))
    texels.requires_grad_(True)
    (gradient,) = torch.autograd.grad(strength * texture_smoothness(texels), texels)
    dr.accum_grad(optimizer[key], type(optimizer[key])(gradient.numpy()))
