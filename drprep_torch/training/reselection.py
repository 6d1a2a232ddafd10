"""Reselection when the optimisation stalls (the paper's step 7).

The loss on the selected points can converge while full images still differ from the
originals: the optimisation sits in a local minimum fitted to the wrong points. The hook
watches the full-image loss like ``ReduceLROnPlateau`` watches a metric; after ``patience``
losses without an improvement of ``min_delta`` it renders full images with the current
parameters and reselects, by the render's luminance (the paper) or by the render's error
against the targets (where the model is most wrong).

The full-image loss is the caller's, or the hook's own: called without a loss, ``step``
renders every camera every ``check_every`` calls and compares the renders with the targets of
all observations, selected or not (the paper's check). A render is noisy, so by default an
improvement must be relative (1 % of the best loss): a loss that only fluctuates by the
render's noise does not count as progress. A plateau after a reselection that brought no
improvement is the fit's floor, not a wrong selection: it does not reselect again.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import torch

from ..errors import is_count, is_real, require, shown
from ..numerics import TINY
from .dataset import DRPointDataset

RANK_BY = ("luminance", "error")
DELTA_MODES = ("rel", "abs")


@dataclass(frozen=True)
class Reselection:
    """One reselection: the step it happened at, why, the loss then, and how much changed
    (``changed``: share of the newly selected points that were not selected before)."""

    step: int
    reason: str
    loss: float
    best_loss: float
    changed: float
    samples: int


class ReselectOnPlateau:
    """Calls ``render_fn`` and reselects ``dataset`` when the full-image loss plateaus.

    Args:
        dataset: the :class:`DRPointDataset` a loader reads (its workers see the new
            selection at their next batch).
        render_fn: ``() -> sequence of (H, W, 3) tensors``, one full render per camera with
            the current parameters.
        patience: full-image losses without improvement before reselecting.
        min_delta: an improvement is a loss below ``best * (1 - min_delta)`` (``delta_mode``
            ``"rel"``, the default: 1 %, above a render's noise) or below
            ``best - min_delta`` (``"abs"``).
        delta_mode: ``"rel"`` or ``"abs"``.
        check_every: when :meth:`step` is called without a loss, it renders and computes the
            full-image loss itself on every ``check_every``-th call.
        rank_by: ``"luminance"`` (rank points by the render's luminance, the paper) or
            ``"error"`` (by the luminance of ``|render - target|``), within the groups of
            the Dataset's selection rule: its objects, or under ``coverage`` each object's
            cells, so a texture's selection stays spread over it.
        fraction: share per object to keep (default: the dataset's).
        cooldown: steps after a reselection during which no plateau is counted.
        max_reselections: stop reselecting after this many (``None``: never stop). Once the
            fit has converged every plateau would re-render for a change of a few percent
            (the render's own noise), which a training loop rarely wants.
    """

    def __init__(
        self,
        dataset: DRPointDataset,
        render_fn: Callable[[], Sequence[torch.Tensor]],
        patience: int = 5,
        min_delta: float = 0.01,
        rank_by: str = "luminance",
        fraction: float | None = None,
        cooldown: int = 0,
        max_reselections: int | None = None,
        delta_mode: str = "rel",
        check_every: int = 1,
    ) -> None:
        if rank_by not in RANK_BY:
            raise ValueError(f"rank_by must be one of {RANK_BY}, got {shown(rank_by)}")
        if delta_mode not in DELTA_MODES:
            raise ValueError(f"delta_mode must be one of {DELTA_MODES}, got {shown(delta_mode)}")
        ok = is_count(check_every) and check_every >= 1
        require(ok, "check_every", "an integer >= 1", check_every)
        require(is_count(patience) and patience >= 1, "patience", "an integer >= 1", patience)
        require(
            is_real(min_delta) and min_delta >= 0, "min_delta", "a finite number >= 0", min_delta
        )
        require(is_count(cooldown) and cooldown >= 0, "cooldown", "an integer >= 0", cooldown)
        ok = fraction is None or (is_real(fraction) and 0.0 < fraction <= 1.0)
        require(ok, "fraction", "None or in (0, 1]", fraction)
        ok = max_reselections is None or (is_count(max_reselections) and max_reselections >= 0)
        require(ok, "max_reselections", "None or an integer >= 0", max_reselections)
        if not callable(render_fn):
            raise TypeError(f"render_fn must be callable, got {shown(render_fn)}")
        self.dataset = dataset
        self.render_fn = render_fn
        self.patience = patience
        self.min_delta = min_delta
        self.rank_by = rank_by
        self.fraction = fraction
        self.cooldown = cooldown
        self.max_reselections = max_reselections
        self.delta_mode = delta_mode
        self.check_every = check_every
        self.calls = 0
        self.last_loss = math.nan
        self.best = math.inf
        self.bad_steps = 0
        self.cooldown_left = 0
        self.steps = 0
        self.history: list[Reselection] = []

    def full_image_loss(self, renders: Sequence[torch.Tensor]) -> float:
        """Weighted mean squared error of full renders (one per camera) against the targets of
        every observation, selected or not, with the Dataset's sample weights."""
        rendered = self.dataset.render_at_observations(renders)
        weight = self.dataset.observation_weights()
        error = ((rendered - self.dataset.observation_targets()) ** 2).sum(dim=1)
        return float((weight * error).sum() / weight.sum().clamp_min(TINY))

    def step(self, loss: float | torch.Tensor | None = None) -> bool:
        """Record one full-image loss; returns True when it reselected.

        Without ``loss``, every ``check_every``-th call renders all cameras with
        ``render_fn`` and uses :meth:`full_image_loss` (the renders then also rank the
        reselection); the other calls do nothing.
        """
        renders = None
        if loss is None:
            self.calls += 1
            if self.calls % self.check_every:
                return False
            renders = self.render_fn()
            loss = self.full_image_loss(renders)
        loss = float(loss)
        if not math.isfinite(loss):
            raise ValueError(f"ReselectOnPlateau.step got a non-finite loss {loss}")
        self.steps += 1
        self.last_loss = loss
        if self.delta_mode == "rel":
            improved = loss < self.best * (1.0 - self.min_delta)
        else:
            improved = loss < self.best - self.min_delta
        if improved:
            self.best = loss
            self.bad_steps = 0
        elif self.cooldown_left > 0:
            self.cooldown_left -= 1
        else:
            self.bad_steps += 1
        if self.bad_steps < self.patience or self.exhausted:
            return False
        if self.history and self.best >= self.history[-1].best_loss:
            # The last reselection brought no improvement: the fit sits at its floor (the
            # targets' and renders' noise), where another selection changes nothing.
            self.bad_steps = 0
            return False
        by = f"{self.min_delta:.0%}" if self.delta_mode == "rel" else f"{self.min_delta:g}"
        reason = (
            f"full-image loss has not improved by {by} on {self.best:.6g} "
            f"for {self.patience} losses"
        )
        self.reselect(reason, loss, renders)
        return True

    @property
    def exhausted(self) -> bool:
        """True once ``max_reselections`` reselections have happened."""
        return self.max_reselections is not None and len(self.history) >= self.max_reselections

    def reselect(
        self,
        reason: str = "requested",
        loss: float = math.nan,
        renders: Sequence[torch.Tensor] | None = None,
    ) -> Reselection:
        """Rank and reselect now, by ``renders`` (default: a new ``render_fn()``)."""
        renders = self.render_fn() if renders is None else renders
        rendered = self.dataset.render_at_observations(renders)
        if self.rank_by == "error":
            rendered = (rendered - self.dataset.observation_targets()).abs()
        changed = self.dataset.reselect_by_radiance(rendered, self.fraction)
        record = Reselection(self.steps, reason, loss, self.best, changed, len(self.dataset))
        self.history.append(record)
        self.bad_steps = 0
        self.cooldown_left = self.cooldown
        return record

    def state_dict(self) -> dict:
        """The counters and history (the dataset and render function are not included)."""
        return {
            "best": self.best,
            "bad_steps": self.bad_steps,
            "cooldown_left": self.cooldown_left,
            "steps": self.steps,
            "calls": self.calls,
            "last_loss": self.last_loss,
            "history": [asdict(r) for r in self.history],
        }

    def load_state_dict(self, state: dict) -> None:
        self.best = state["best"]
        self.bad_steps = state["bad_steps"]
        self.cooldown_left = state["cooldown_left"]
        self.steps = state["steps"]
        self.calls = state.get("calls", 0)
        self.last_loss = state.get("last_loss", math.nan)
        self.history = [Reselection(**r) for r in state["history"]]
