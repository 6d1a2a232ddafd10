"""One pixel's noise on an object, as a function of how the point is lit.

Path-traced noise is not one level per object. Two things about a point's direct light set
it, and both are known without noise:

- **how much** there is: where the direct light is weak the indirect light, the noisier
  part, dominates (on the textured fixture's box a face at a sixth of the irradiance has 4x
  the relative variance);
- **which lights** give it: a point or directional light's contribution is exact, an area
  light's is sampled. At one irradiance a point lit mostly by the area light is noisier
  than one lit mostly by the point light: on ``data/tiles``' floor the true variance goes
  from 0.006 where the area light gives half the direct light to 0.07-0.11 where it gives
  more than 0.8, and a curve in the irradiance alone told the quarter of its pixels lit
  most by the area light 0.37 of their noise.

So per object the curve is a variance over quantile bins of the log irradiance times a
factor over quantile bins of the area lights' share, both measured robustly from the own
pixels against the other views' taps (:func:`fit_noise_curve`), kept as a table of the two
and read by interpolating linearly in log irradiance, share and log variance.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..colour import luminance
from ..numerics import TINY

#: Points whose noise is interpolated at once.
_CHUNK = 1 << 20

#: Observations a bin of the curve needs; a sparser bin takes its nearest neighbour's.
MIN_BIN_SAMPLES = 30


class NoiseCurve(NamedTuple):
    """Per object, one pixel's log-domain noise variance by direct irradiance and share.

    ``levels: (objects, bins)`` the bins' centres in log irradiance, ``shares: (objects,
    share_bins)`` their centres in the sampled share, ``values: (objects, share_bins,
    bins)`` the variance there (all float64)."""

    levels: torch.Tensor
    shares: torch.Tensor
    values: torch.Tensor


def sampled_share(irradiance: torch.Tensor, sampled: torch.Tensor) -> torch.Tensor:
    """``(N,) float64`` the share of each point's direct irradiance (luminance) that comes
    from the lights marked ``sampled: (L,) bool`` (area lights; a delta light's is exact).

    Args:
        irradiance: ``(N, L, 3)`` each point's direct irradiance per light.
    """
    per_light = luminance(irradiance.double())
    total = per_light.sum(dim=1)
    mine = (per_light * sampled.to(per_light.device, torch.float64)).sum(dim=1)
    return torch.where(total > TINY, mine / total.clamp(min=TINY), 0.0)


def median_by_group(values: torch.Tensor, group: torch.Tensor, groups: int) -> torch.Tensor:
    """``(groups,)`` the median of ``values`` in each group (0 for an empty one)."""
    by_value = torch.sort(values, stable=True).indices
    order = by_value[torch.sort(group[by_value], stable=True).indices]
    counts = torch.bincount(group, minlength=groups)
    start = torch.cumsum(counts, 0) - counts
    middle = start + (counts - 1).clamp(min=0) // 2
    sorted_values = values[order]
    out = torch.zeros(groups, dtype=values.dtype, device=values.device)
    has = counts > 0
    out[has] = sorted_values[middle[has]]
    return out


def fit_noise_curve(
    obj: torch.Tensor,
    level: torch.Tensor,
    share: torch.Tensor,
    seen: torch.Tensor,
    deviation: torch.Tensor,
    fallback: torch.Tensor,
    per_pixel: torch.Tensor,
    bins: int = 8,
    share_bins: int = 4,
) -> NoiseCurve:
    """The curve from a sample of observations: a curve in the irradiance times a factor in
    the share.

    The bins are quantiles of all the sampled observations' log irradiance and share, and
    each bin's variance is measured on those of them that another view sees, so a face that
    only one camera sees well still has its own bin. The share's factor is measured on the
    deviations over the irradiance curve's at theirs, not in a cell of both: on one object
    the two go together (a face turned from the point light is darker and lit by the area
    light), so most cells of a table in both would be empty and filled from cells lit
    otherwise.

    Args:
        obj, level, share: ``(k,)`` the sampled observations' object, log direct irradiance
            and sampled share.
        seen: ``(k,) bool`` those another view sees; deviation: ``(s,)`` for those,
            ``|log(own / taps) - centre|``.
        fallback: ``(objects,)`` each object's single level, for an object with no bin to
            measure; per_pixel: ``(objects,)`` one pixel's share of the variance of its
            difference with the tap mean.
    """
    objects = len(fallback)
    device = level.device
    levels = torch.zeros(objects, bins, dtype=torch.float64, device=device)
    shares = torch.zeros(objects, share_bins, dtype=torch.float64, device=device)
    values = fallback[:, None, None].repeat(1, share_bins, bins)
    seen_obj, seen_level, seen_share = obj[seen], level[seen], share[seen]
    for k in range(objects):
        mine = obj == k
        if not mine.any():
            continue
        level_edges, levels[k] = _quantile_bins(level[mine], bins)
        share_edges, shares[k] = _quantile_bins(share[mine], share_bins)
        here = seen_obj == k
        spread = deviation[here]
        by_level = _binned_variance(
            spread, torch.bucketize(seen_level[here], level_edges[1:-1]), bins
        )
        if by_level is None:
            continue
        lower, upper, t = _bracket(levels[k], seen_level[here])
        log_by_level = torch.log(by_level.clamp(min=TINY))
        expected = torch.exp(
            0.5 * (log_by_level[lower] + t * (log_by_level[upper] - log_by_level[lower]))
        )
        relative = spread / expected
        cell = torch.bucketize(seen_share[here], share_edges[1:-1])
        by_share = _binned_variance(relative, cell, share_bins)
        factor = torch.ones(share_bins, dtype=torch.float64, device=device)
        if by_share is not None:
            # torch's median is the lower middle one, as median_by_group's
            overall = (relative.median() / 0.6745) ** 2
            factor = by_share / overall.clamp(min=TINY)
        values[k] = (factor[:, None] * by_level[None, :] * per_pixel[k]).clamp(min=1e-8)
    return NoiseCurve(levels, shares, values)


def _quantile_bins(values: torch.Tensor, bins: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(bins + 1,)`` edges and ``(bins,)`` centres at the quantiles of ``values``."""
    quantiles = torch.arange(2 * bins + 1, dtype=torch.float64, device=values.device)
    q = torch.quantile(values, quantiles / (2 * bins))
    return q[0::2].contiguous(), q[1::2].contiguous()


def _binned_variance(
    deviation: torch.Tensor, which: torch.Tensor, bins: int
) -> torch.Tensor | None:
    """``(bins,)`` the variance of a normal deviate whose absolute values in each bin have the
    median of ``deviation`` there (a bin with fewer than ``MIN_BIN_SAMPLES`` takes its
    nearest measured neighbour's), or None where no bin is measured."""
    count = torch.bincount(which, minlength=bins)
    valid = count >= MIN_BIN_SAMPLES
    if not valid.any():
        return None
    measured = (median_by_group(deviation, which, bins) / 0.6745) ** 2
    good = torch.nonzero(valid).squeeze(1)
    index = torch.arange(bins, device=deviation.device)
    return measured[good[(index[:, None] - good).abs().argmin(dim=1)]]


def log_noise_at(
    curve: NoiseCurve, obj: torch.Tensor, irradiance: torch.Tensor, share: torch.Tensor
) -> torch.Tensor:
    """``(k,) float64`` one pixel's log-domain noise variance at observations of objects
    ``obj: (k,)`` under direct irradiance ``irradiance: (k,)`` (luminance) with the sampled
    share ``share: (k,)``: linear in log irradiance, share and log variance between the
    curve's bins, constant beyond them."""
    x = torch.log(irradiance.double().clamp(min=TINY))
    s = share.double()
    out = torch.empty(len(obj), dtype=torch.float64, device=x.device)
    log_values = torch.log(curve.values)
    for k in torch.unique(obj).tolist():
        mine = obj == k
        lower, upper, t = _bracket(curve.levels[k], x[mine])
        row_lower, row_upper, u = _bracket(curve.shares[k], s[mine])
        low = _along(log_values[k], row_lower, lower, upper, t)
        high = _along(log_values[k], row_upper, lower, upper, t)
        out[mine] = torch.exp(low + u * (high - low))
    return out


def point_noise(
    curve: NoiseCurve, object_id: torch.Tensor, irradiance: torch.Tensor, share: torch.Tensor
) -> torch.Tensor:
    """``(N,) float64`` one pixel's log-domain noise variance at each point
    (:func:`log_noise_at` of its object at its direct irradiance ``(N,)`` and
    area-light share ``(N,)``). It depends on the point alone, so every observation of it
    reads one value; in chunks, as the interpolation's temporaries are a dozen per point."""
    out = torch.empty(len(object_id), dtype=torch.float64, device=irradiance.device)
    for start in range(0, len(object_id), _CHUNK):
        span = slice(start, start + _CHUNK)
        out[span] = log_noise_at(curve, object_id[span].long(), irradiance[span], share[span])
    return out


def _along(table: torch.Tensor, row, lower, upper, t) -> torch.Tensor:
    """``table: (share_bins, bins)`` read in ``row`` between ``lower`` and ``upper``."""
    return table[row, lower] + t * (table[row, upper] - table[row, lower])


def _bracket(
    centres: torch.Tensor, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The bins ``(lower, upper)`` around each of ``x`` and its place between them in
    [0, 1] (clamped beyond the outer centres; both 0 for a single bin)."""
    if len(centres) == 1:
        zero = torch.zeros(len(x), dtype=torch.int64, device=x.device)
        return zero, zero, torch.zeros(len(x), dtype=torch.float64, device=x.device)
    upper = torch.searchsorted(centres, x.contiguous()).clamp(1, len(centres) - 1)
    lower = upper - 1
    span = (centres[upper] - centres[lower]).clamp(min=TINY)
    return lower, upper, ((x - centres[lower]) / span).clamp(0.0, 1.0)
