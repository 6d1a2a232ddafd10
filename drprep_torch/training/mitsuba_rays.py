"""Training on the selected rays inside Mitsuba 3's differentiable renderer.

:class:`MitsubaRays` is a ``torch.nn.Module`` whose parameters are Mitsuba scene parameters
(chosen by their :func:`mitsuba.traverse` keys; every non-emitting shape's reflectance by
default) and whose forward pass is the radiance Mitsuba's integrator computes along a batch of
Dataset rays (``origin``, ``direction``): torch optimisers and ``batch_loader`` work as for any
model. The same Mitsuba scene renders full images for
:class:`~drprep_torch.training.reselection.ReselectOnPlateau` (:meth:`MitsubaRays.render`), and
:meth:`MitsubaRays.fit` is the same fit as a pure drjit loop (no torch round trip per step).

Three choices the fit's accuracy depends on:

- An observed target is its pixel's value, which a box-filtered render integrates over the
  pixel's square. That target's samples cover the square (``pixel_filter="box"``, from the
  batch's ``pixel`` and ``footprint``), not the one ray through the point: a highlight or a
  texel smaller than the pixel is averaged as the image averaged it (on the glossy sphere,
  one ray through each point fitted alpha 0.091 where the pixels' squares fitted 0.084, truth
  0.08). A denoised target is the radiance at the point, and is traced there.
- The gradient pass draws samples independent of the primal pass (as ``mi.render``'s
  ``seed_grad``): with an L2 loss the gradient is ``2 (L - t) dL/dp``, and one set of samples
  for both ``L`` and ``dL/dp`` correlates them, which biases the fitted values (about 5 % low
  on the Cornell box).
- Rays reach drjit as aligned columns (:mod:`.drjit_rays`), so drjit compiles its kernels
  once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import is_count, require, shown
from ..mitsuba_loader import in_own_variant, using_variant
from ..scene import Scene
from .choices import PIXEL_FILTERS
from .drjit_rays import columns, footprint_columns, square_rays
from .mitsuba_render import MitsubaRenderer
from .parameters import texture_smoothness
from .ray_integrators import RayIntegrator


class MitsubaRays(torch.nn.Module):
    """Differentiable radiance of Dataset rays, and full renders, of one Mitsuba scene.

    Args:
        scene: a drprep :class:`Scene` (built as :class:`MitsubaRenderer` builds it: a diffuse
            BSDF per object, keys ``<object>.bsdf.reflectance.value``) or a Mitsuba XML file
            (its own BSDFs, loaded with ``optimize=False``).
        keys: the ``traverse`` keys to fit; default every reflectance of a shape that does
            not emit. Any differentiable key works (a roughness ``...alpha``).
        spp: samples per ray of :meth:`forward` (the gradient pass takes as many).
        pixel_filter: ``"box"`` (default) spreads the samples of a ray whose target is its
            pixel's observed value uniformly over the pixel's square, as a box-filtered image
            integrates it (a Mitsuba ``gaussian`` filter's pixel is close to it); ``"point"``
            traces the one ray through the point for every target.
        render_spp: samples per pixel of :meth:`render`.
        integrator: a Mitsuba integrator dict (default ``direct``, one emitter and one BSDF
            sample: the direct-only fixture's integrator).
        variant: a differentiable RGB Mitsuba variant, set for this module's own calls only
            (the caller's variant is restored after each).
        seed: first seed; every pass takes the next one.
        defines: an XML file's ``<default>`` parameters (``drprep preprocess --define``).
    """

    def __init__(
        self,
        scene: Scene | str | Path,
        keys: Sequence[str] | None = None,
        *,
        spp: int = 1,
        pixel_filter: str = "box",
        render_spp: int = 16,
        integrator: dict | None = None,
        variant: str = "llvm_ad_rgb",
        seed: int = 0,
        defines: Mapping[str, object] | None = None,
    ) -> None:
        super().__init__()
        require(is_count(spp) and spp >= 1, "spp", "an integer >= 1", spp)
        require(
            is_count(render_spp) and render_spp >= 1, "render_spp", "an integer >= 1", render_spp
        )
        require(
            pixel_filter in PIXEL_FILTERS,
            "pixel_filter",
            " or ".join(map(repr, PIXEL_FILTERS)),
            pixel_filter,
        )
        self.pixel_filter = pixel_filter
        require(
            isinstance(variant, str) and "_ad_" in variant,
            "variant",
            "a differentiable (_ad_) Mitsuba variant",
            variant,
        )
        integrator = integrator or {"type": "direct", "emitter_samples": 1, "bsdf_samples": 1}
        self.renderer = MitsubaRenderer(scene, render_spp, integrator, variant, seed, defines)
        self.mi = self.renderer.mi
        self.variant = variant
        self.geometry_hash = self.renderer.geometry_hash
        import drjit

        self.dr = drjit
        with using_variant(self.mi, variant):
            self.params = self.mi.traverse(self.renderer.mitsuba_scene)
            self.keys = self._fitted_keys(keys)
            #: Each key's value as ``traverse`` holds it: ``(H, W, C)`` for a texture's
            #: texels, ``(3,)`` for a colour, ``()`` for a scalar such as a roughness.
            self.shapes = {k: _shape(self.params[k]) for k in self.keys}
            self.values = torch.nn.ParameterList(
                torch.nn.Parameter(
                    torch.from_numpy(np.array(self.params[k], np.float32).reshape(-1))
                )
                for k in self.keys
            )
            self.integrator = RayIntegrator(
                self.mi, self.mi.load_dict(integrator), integrator.get("type", "")
            )
            self.sampler = self.mi.load_dict({"type": "independent"})
        self.spp = spp
        self.seed = seed
        #: The weighted mean squared error of :meth:`fit`'s last batch (NaN before a step).
        self.last_loss = math.nan

    def _fitted_keys(self, keys: Sequence[str] | None) -> list[str]:
        """``keys`` (default: every reflectance), each a differentiable floating-point
        parameter of the scene."""
        if keys is None:
            keys = self.renderer.reflectance_keys()
            if not keys:
                raise ValueError(
                    "the scene has no diffuse reflectance to fit: name the keys to fit"
                )
        if isinstance(keys, str) or not all(isinstance(k, str) for k in keys) or not keys:
            raise ValueError(f"keys must be a non-empty list of parameter names, got {shown(keys)}")
        keys = list(dict.fromkeys(keys))
        missing = [k for k in keys if k not in self.params]
        if missing:
            raise KeyError(
                f"no scene parameter {missing[0]!r}; the scene has {shown(list(self.params))}"
            )
        fixed = self.mi.ParamFlags.NonDifferentiable
        for key in keys:
            value = self.params[key]
            flags = int(self.params.flags(key))
            if not (self.dr.is_diff_v(value) and self.dr.is_float_v(value)) or flags & int(fixed):
                hint = (
                    ' (an 8-bit bitmap: give its texture <string name="format" '
                    'value="variant"/> to hold its texels as floats)'
                    if type(value).__name__.startswith("TensorXu")
                    else ""
                )
                raise ValueError(
                    f"scene parameter {key!r} ({type(value).__name__}) cannot be fitted: it is "
                    f"not a differentiable floating-point value{hint}"
                )
        return keys

    def check_dataset(self, dataset) -> None:
        """Refuse a Dataset whose points were made from another scene than this one (their
        :attr:`~drprep_torch.Scene.geometry_hash` differs: other meshes, lights, cameras or
        image sizes, such as a film resolution the images were not rendered at)."""
        theirs = getattr(dataset, "geometry_hash", None)
        if theirs is None:
            raise TypeError(f"expected a DRPointDataset, got {type(dataset).__name__}")
        if theirs and theirs not in (self.geometry_hash, self.renderer.earlier_geometry_hash):
            raise ValueError(
                f"the Dataset's points were made from another scene (geometry hash "
                f"{theirs[:12]}…) than this renderer's ({self.geometry_hash[:12]}…): other "
                "meshes, lights, cameras or image sizes (a film size set with --define?)"
            )

    # -- parameters -------------------------------------------------------------------------

    def named_values(self) -> dict[str, torch.Tensor]:
        """The current values by ``traverse`` key (detached copies)."""
        return {k: v.detach().clone() for k, v in zip(self.keys, self.values, strict=True)}

    def value_of(self, key: str) -> torch.Tensor:
        """The parameter of ``key`` (differentiable in torch) in its shape
        (:attr:`shapes`): a texture's ``(H, W, C)`` texels, a colour's ``(3,)``."""
        return self.values[self.keys.index(key)].view(self.shapes[key])

    def smoothness_penalty(self, weights: Mapping[str, float]) -> torch.Tensor:
        """``sum(weight * texture_smoothness(texels))`` over the texture keys of
        ``weights``, for a torch loop's loss (:meth:`fit` takes the same weights as
        ``smoothness``)."""
        total = torch.zeros(())
        for key, weight in weights.items():
            if key not in self.keys or len(self.shapes[key]) != 3:
                raise ValueError(f"{key!r} is not a fitted texture (an (H, W, C) tensor)")
            total = total + weight * texture_smoothness(self.value_of(key))
        return total

    def _write(self, values: Sequence[torch.Tensor], grad: bool) -> list:
        written = []
        for key, value in zip(self.keys, values, strict=True):
            kind = type(self.params[key])
            array = value.detach().to("cpu", torch.float32).numpy()
            if self.dr.is_tensor_v(self.params[key]):
                new = kind(array.reshape(self.shapes[key]))
            else:
                new = kind(*array.tolist()) if array.size > 1 else kind(float(array[0]))
            if grad:
                self.dr.enable_grad(new)
            self.params[key] = new
            written.append(new)
        self.params.update()
        return written

    def _next_seed(self) -> int:
        self.seed += 1
        return self.seed

    # -- radiance of rays -------------------------------------------------------------------

    def _rays(self, origin: torch.Tensor, direction: torch.Tensor, square=None, seed: int = 0):
        """``Ray3f`` of ``B * spp`` lanes, each ray's samples side by side; under the box
        filter, given a batch's ``square = (pixel, footprint)``, drawn from ``seed`` over the
        pixel squares of the observed targets."""
        mi, dr = self.mi, self.dr
        corners = None
        if self.pixel_filter == "box" and square is not None:
            corners = footprint_columns(mi, direction, *square)
        if corners is not None:
            lanes = dr.arange(mi.UInt32, len(origin) * self.spp) // self.spp
            return square_rays(mi, dr, columns(mi, origin, mi.Point3f), corners, lanes, seed)
        if self.spp > 1:
            origin = origin.repeat_interleave(self.spp, dim=0)
            direction = direction.repeat_interleave(self.spp, dim=0)
        return mi.Ray3f(columns(mi, origin, mi.Point3f), columns(mi, direction, mi.Vector3f))

    def _trace(self, ray, seed: int):
        """Radiance of ``ray`` (``B * spp`` lanes, each ray's samples side by side), averaged
        over each ray's samples, without a derivative."""
        self.sampler.seed(seed, self.dr.width(ray.o))
        radiance = self.integrator.primal(self.renderer.mitsuba_scene, self.sampler, ray)
        if self.spp == 1:
            return radiance
        # One kernel for the three channels: a block sum evaluates its input per channel.
        self.dr.eval(radiance)
        return self.dr.block_sum(radiance, self.spp) / self.spp

    def _backpropagate(self, ray, seed: int, adjoint) -> None:
        """Accumulate into the parameters' gradients the derivative of
        ``sum(adjoint * radiance)``, with ``adjoint`` a ``Color3f`` per ray and the radiance
        of ``ray`` (``B * spp`` lanes) sampled afresh from ``seed``: each sample carries
        ``1 / spp`` of its ray's adjoint."""
        mi, dr = self.mi, self.dr
        lanes = dr.width(ray.o)
        if self.spp > 1:
            adjoint = (
                dr.gather(mi.Color3f, adjoint, dr.arange(mi.UInt32, lanes) // self.spp) / self.spp
            )
        self.sampler.seed(seed, lanes)
        self.integrator.adjoint(self.renderer.mitsuba_scene, self.sampler, ray, adjoint)

    def forward(
        self,
        origin: torch.Tensor,
        direction: torch.Tensor,
        pixel: torch.Tensor | None = None,
        footprint: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``(B, 3) float32`` radiance along ``origin: (B, 3)``, ``direction: (B, 3)`` (a
        Dataset batch's), differentiable with respect to :attr:`values`. With the batch's
        ``pixel: (B, 2)`` and ``footprint: (B, 2, 3)`` too, what each target averages: under
        the box :attr:`pixel_filter`, an observed target's pixel square; without them, or
        for a denoised target, the ray itself."""
        if (pixel is None) != (footprint is None):
            raise ValueError("give both pixel and footprint (a Dataset batch's), or neither")
        square = None
        if pixel is not None and footprint is not None:
            square = (pixel.reshape(-1, 2), footprint.reshape(-1, 2, 3))
            if len(square[0]) != len(origin) or len(square[1]) != len(origin):
                raise ValueError(
                    f"pixel {tuple(pixel.shape)} and footprint {tuple(footprint.shape)} must "
                    f"have one entry per ray ({len(origin)})"
                )
        return _Radiance.apply(self, origin, direction, square, *self.values)

    # -- full renders -----------------------------------------------------------------------

    @in_own_variant
    def render(self) -> list[torch.Tensor]:
        """``(H, W, 3) float32`` per sensor with the current values: ``render_fn`` for
        :class:`ReselectOnPlateau`."""
        with self.dr.suspend_grad():
            self._write(list(self.values), grad=False)
            return self.renderer.render_sensors()

    # -- the pure drjit loop ----------------------------------------------------------------

    def fit(
        self,
        dataset,
        iterations: int,
        batch_size: int = 8192,
        lr: float | Mapping[str, float] = 0.02,
        bounds: tuple[float, float] | Mapping[str, tuple[float, float]] = (0.0, 1.0),
        callback: Callable[[int, dict[str, torch.Tensor]], bool | None] | None = None,
        seed: int = 0,
        lr_end: float | Mapping[str, float] | None = None,
        smoothness: Mapping[str, float] | None = None,
        hook=None,
        reselect_every: int = 0,
        texture_levels: Mapping[str, int] | None = None,
    ) -> None:
        """Fit :attr:`values` with Mitsuba's Adam on the Dataset's selected rays, in drjit.

        The selected samples are uploaded once; each step draws ``batch_size`` of them (all
        when there are fewer), so a step costs two passes of the integrator and no copy.
        It trains on the selection as it is when called: after a reselection, call again.

        Args:
            dataset: a :class:`~drprep_torch.training.dataset.DRPointDataset` of this scene
                (:meth:`check_dataset`).
            iterations: steps of Adam.
            batch_size: samples a step.
            lr: Adam's learning rate, for every key or by key (the others take 0.02).
            bounds: ``(low, high)`` every value is kept inside, for every key or by key (the
                others take ``(0, 1)``).
            callback: called after each step with the iteration and :meth:`named_values`;
                returning True stops the fit.
            seed: of the batches' draw.
            lr_end: if given (for every key or by key), the rate falls geometrically from
                ``lr`` to this over the ``iterations``: a global-illumination integrator's
                gradients are noisy, and a constant rate leaves the values wandering by
                about its own size.
            smoothness: weight by texture key of its smoothness prior
                (:func:`~drprep_torch.training.parameters.texture_smoothness`), added to the
                loss: it fills the texels no selected ray reads from their neighbours.
            hook: a :class:`~drprep_torch.training.reselection.ReselectOnPlateau` of the
                Dataset (``render_fn`` this model's :meth:`render`), stepped every
                ``reselect_every`` iterations: it renders, compares with every target, and
                on a plateau reselects, after which the fit trains on the new selection.
            texture_levels: by texture key, the levels of the pyramid it is fitted as
                (:mod:`~drprep_torch.training.texture_pyramid`; 1, the default, fits the
                texels themselves): with a small selection, the texels no ray reads follow
                the ones it does within a few steps.

        After each step :attr:`last_loss` is that batch's weighted mean squared error.
        """
        from .mitsuba_fit import fit_on_rays

        fit_on_rays(
            self, dataset, iterations, batch_size, lr, bounds, callback, seed, lr_end,
            smoothness, hook, reselect_every, texture_levels,
        )  # fmt: skip


def _shape(value) -> tuple[int, ...]:
    """A ``traverse`` value's shape: a tensor's own, a colour's ``(3,)``, a scalar's ``()``."""
    array = np.array(value, np.float32)
    if array.ndim == 3:
        return tuple(array.shape)
    return () if array.size == 1 else (array.size,)


class _Radiance(torch.autograd.Function):
    """Primal pass without AD; the backward pass renders again with other samples under AD
    and propagates the incoming gradient to the parameters."""

    @staticmethod
    def forward(ctx, module: MitsubaRays, origin, direction, square, *values):
        ctx.module, ctx.square = module, square
        ctx.save_for_backward(origin, direction, *values)
        with using_variant(module.mi, module.variant), module.dr.suspend_grad():
            module._write(values, grad=False)
            ray = module._rays(origin, direction, square, module._next_seed())
            radiance = module._trace(ray, module._next_seed())
            return torch.from_numpy(np.array(radiance, np.float32).T.copy())

    @staticmethod
    def backward(ctx, grad_output):
        module = ctx.module
        with using_variant(module.mi, module.variant):
            return _Radiance._gradients(module, grad_output, ctx.square, *ctx.saved_tensors)

    @staticmethod
    def _gradients(module: MitsubaRays, grad_output, square, origin, direction, *values):
        mi, dr = module.mi, module.dr
        written = module._write(values, grad=True)
        ray = module._rays(origin, direction, square, module._next_seed())
        module._backpropagate(ray, module._next_seed(), columns(mi, grad_output, mi.Color3f))
        grads = [
            torch.from_numpy(np.array(dr.grad(p), np.float32).reshape(-1)).reshape(v.shape)
            for p, v in zip(written, values, strict=True)
        ]
        return (None, None, None, None, *grads)


@dataclass(frozen=True)
class FitProgress:
    """When a fit first had every fitted value within 2 % and within 1 % of the truth."""

    iterations_to_2pct: int | None = None
    seconds_to_2pct: float | None = None
    iterations_to_1pct: int | None = None
    seconds_to_1pct: float | None = None


def worst_relative_error(values: dict[str, torch.Tensor], truth: dict[str, torch.Tensor]) -> float:
    """Largest ``|value - truth| / truth`` over every channel of every key of ``truth``."""
    worst = 0.0
    for key, expected in truth.items():
        expected = torch.as_tensor(expected, dtype=torch.float32).reshape(-1)
        error = (values[key].reshape(-1) - expected).abs() / expected.abs().clamp_min(1e-6)
        worst = max(worst, float(error.max()))
    return worst if math.isfinite(worst) else math.inf
