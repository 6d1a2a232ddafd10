"""Mitsuba integrators run on given rays: a primal pass and an adjoint pass per kind.

``mi.render`` differentiates an integrator through its ``render_backward``, which generates
the sensor's own rays. Training on selected rays needs the same two passes on rays it brings,
so each kind of integrator gets the passes its own ``render_backward`` makes:

- **Replay** (``prb``, ``prb_basic``, ``prbvolpath``, ``prb_projective``: radiative
  backpropagation). A primal pass returns each path's radiance as its state; the adjoint
  pass walks the same paths again (the same seed) carrying the adjoint radiance ``δL`` and
  accumulates it into the parameters' gradients. No AD graph of the path loop is built, which
  is why these integrators can follow light over many bounces.
- **Attached** (``direct_projective``). Its radiance is computed with the AD graph attached
  and differentiated backward from ``δL``. Projective integrators also have a boundary term
  (visibility discontinuities) that needs the sensor's image-space sampling; it matters for
  geometry, not for reflectance or roughness, and is not computed on rays.
- **Traced** (``direct``, C++). A loop-free integrator: AD through its ``sample`` is exact.

Anything else (``path``, ``volpath``: C++ loops that drjit cannot differentiate in reverse
mode) is refused when the model is made, with the list of those that work.
"""

from __future__ import annotations

#: Integrators that train on rays, by kind (the names Mitsuba registers them under).
REPLAYED = ("prb", "prb_basic", "prbvolpath", "prb_projective")
ATTACHED = ("direct_projective",)
TRACED = ("direct",)
DIFFERENTIABLE = TRACED + REPLAYED + ATTACHED


class RayIntegrator:
    """A loaded Mitsuba integrator's primal and adjoint passes on rays.

    Args:
        mi: the ``mitsuba`` module, its differentiable variant set.
        integrator: the loaded integrator.
        name: its plugin name, for the error (``"path"``).

    Raises:
        ValueError: the integrator cannot be differentiated on rays (one line naming those
            that can).
    """

    def __init__(self, mi, integrator, name: str) -> None:
        import drjit

        self.mi, self.dr, self.integrator = mi, drjit, integrator
        if isinstance(integrator, mi.CppADIntegrator):
            # Projective integrators say whether they backpropagate radiatively; the
            # RBIntegrators always do.
            rb = getattr(integrator, "radiative_backprop", True)
            self.kind = "replay" if rb else "attached"
        elif integrator.class_name() == "DirectIntegrator":
            self.kind = "traced"
        else:
            raise ValueError(
                f"integrator {name!r} cannot be differentiated on rays (Mitsuba differentiates "
                "its AD integrators and direct; a C++ path loop has no reverse-mode "
                f"derivative): use one of: {', '.join(DIFFERENTIABLE)}"
            )

    def _sample(self, mode, scene, sampler, ray, δL=None, state_in=None, **extra):
        return self.integrator.sample(
            mode=mode,
            scene=scene,
            sampler=sampler,
            ray=ray,
            depth=self.mi.UInt32(0),
            δL=δL,
            δaovs=None,
            state_in=state_in,
            active=self.mi.Bool(True),
            **extra,
        )

    def primal(self, scene, sampler, ray):
        """Radiance along ``ray``, one ``Color3f`` lane per ray, without a derivative."""
        with self.dr.suspend_grad():
            if self.kind == "traced":
                return self.integrator.sample(scene, sampler, ray)[0]
            return self._sample(self.dr.ADMode.Primal, scene, sampler, ray)[0]

    def adjoint(self, scene, sampler, ray, δL) -> None:
        """Accumulate ``sum(δL * L(ray))``'s derivative into the gradients of the scene
        parameters that have gradients enabled. ``δL``: ``Color3f``, one lane per ray; the
        radiance is sampled afresh with ``sampler`` (seeded by the caller)."""
        dr = self.dr
        if self.kind == "traced":
            radiance = self.integrator.sample(scene, sampler, ray)[0]
            dr.backward(dr.sum(dr.sum(radiance * δL)))
        elif self.kind == "attached":
            with dr.resume_grad():
                radiance = self._sample(dr.ADMode.Backward, scene, sampler, ray, project=False)[0]
                dr.backward(dr.sum(dr.sum(radiance * δL)))
        else:
            with dr.suspend_grad():
                # The same seed for both passes: the adjoint pass replays the primal's paths.
                primal = self._sample(dr.ADMode.Primal, scene, sampler.clone(), ray)
                self._sample(dr.ADMode.Backward, scene, sampler, ray, δL=δL, state_in=primal[3])
            dr.eval()
