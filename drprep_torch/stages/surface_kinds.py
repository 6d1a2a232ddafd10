"""Which objects are plain, textured or view-dependent, from the residuals of the multi-view fit.

An observation's residual is ``r = L / fit - 1`` (luminance), its point's multi-view fit
(:mod:`.denoising`) being the reference. Noise is independent between pixels and between
cameras; what a surface adds to the fit is not:

- **texture** is seen alike from every camera, so an observation's residual and the other
  views' residual at the same spot (:mod:`.view_samples`) are correlated: ``mean(r r_other)``
  is the texture's energy, and noise averages out of the product;
- **view dependence** (gloss) is coherent in space but differs between cameras: the residual's
  correlation with the 8 pixels around it in its own camera, less its correlation with the
  other views, is the view-dependent energy.

Both are measured per object on a fixed subset of its points (the cost does not grow with the
capture) and judged twice: by a z-score, so that noise alone never passes, and by an effect
size, the energy against the noise its correction would add, so that a negligible but
significant bias (which any large capture makes significant) does not either.
"""

from __future__ import annotations

import torch

from ..colour import luminance
from ..numerics import TINY
from ..points import DRPoints
from ..points_info import PLAIN, TEXTURED, VIEW_DEPENDENT
from .noise_curve import fit_noise_curve, median_by_group
from .view_samples import TAP_WEIGHT, other_view_taps, own_view_neighbours, tap_means


def fit_donors(points: DRPoints) -> torch.Tensor | None:
    """``(N,) int64`` per point one of its observations that is not a highlight (-1: none),
    or None when no observation is a highlight. A highlight observation keeps its observed
    radiance in ``obs_denoised``; its point's fit is that of the donor."""
    highlight = points.obs_highlight > 0
    if not highlight.any():
        return None
    plain = torch.nonzero(~highlight).squeeze(1)
    donor = torch.full((points.num_points,), -1, dtype=torch.int64, device=plain.device)
    donor[points.obs_point[plain]] = plain
    return donor


def fit_at(
    points: DRPoints, donors: torch.Tensor | None, observations: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The multi-view fit at ``observations: (k,) int64``: ``(k, 3) float32``, and ``(k,) bool``
    where it is one (every observation but a highlight whose point has no donor)."""
    fit = points.obs_denoised[observations]
    has = torch.ones(len(observations), dtype=torch.bool, device=fit.device)
    if donors is None:
        return fit, has
    highlight = points.obs_highlight[observations] > 0
    donor = donors[points.obs_point[observations]]
    lent = highlight & (donor >= 0)
    fit = torch.where(lent[:, None], points.obs_denoised[donor.clamp(min=0)], fit)
    return fit, ~highlight | lent


def _residual_at(points, donors, observations) -> torch.Tensor:
    """``(k,) float64`` the luminance residual ``L / fit - 1``, the fit floored at 1e-3 of
    ``L`` (a fit near zero under a lit pixel would otherwise outweigh a whole object)."""
    fit, _ = fit_at(points, donors, observations)
    y = luminance(points.obs_radiance[observations]).double()
    fitted = torch.maximum(luminance(fit).double(), 1e-3 * y).clamp(min=TINY)
    return y / fitted - 1


#: Multiplier of Knuth's multiplicative hash: a fixed, well spread subset at any size.
_HASH = 2654435761


def _gate_sample(points: DRPoints, usable: torch.Tensor, per_object: int) -> torch.Tensor:
    """The usable observations of a fixed hash subset of the points, about ``per_object``
    observations of each object: work in points, not in the capture's observations."""
    obj = points.object_id.long()
    count = points.obs_count
    per = torch.zeros(len(points.object_names), dtype=torch.float64, device=obj.device)
    per.index_add_(0, obj, count.double())
    keep = (per_object / per.clamp(min=1)).clamp(max=1.0)
    index = torch.arange(points.num_points, device=obj.device)
    spread = ((index * _HASH) % (1 << 32)).double() / float(1 << 32)
    chosen = torch.nonzero(spread < keep[obj]).squeeze(1)
    first, take = points.obs_offsets[chosen], count[chosen]
    start = torch.repeat_interleave(first - (torch.cumsum(take, 0) - take), take)
    observations = start + torch.arange(int(take.sum()), device=obj.device)
    return observations[usable[observations]]


def _own_view_mean(points, tables, donors, usable, observations) -> tuple[torch.Tensor, ...]:
    """Mean residual over the usable same-object pixels around each observation in its own
    camera (3x3 less the centre), and how many there were."""
    owner, neighbour = own_view_neighbours(tables, observations, usable)
    total = torch.zeros(len(observations), dtype=torch.float64, device=observations.device)
    total.index_add_(0, owner, _residual_at(points, donors, neighbour))
    count = torch.bincount(owner, minlength=len(observations)).double()
    return total / count.clamp(min=1), count


def surface_statistics(
    points: DRPoints,
    donors: torch.Tensor | None,
    tables,
    samples_per_object: int = 20_000,
    max_views: int = 4,
    footprint_ratio: float = 1.5,
    noise_bins: int = 8,
    share: torch.Tensor | None = None,
    share_bins: int = 4,
) -> dict:
    """Per object, what its residuals say about it.

    Returns a dict of ``(objects,)`` float64 tensors: ``texture`` (mean of ``r r_other``,
    the texture's energy relative to the fit), ``view`` (mean of ``r r_around - r r_other``),
    ``noise`` (mean of ``r^2 - r r_around``, one pixel's relative noise variance), their
    z-scores ``texture_z`` and ``view_z``, ``taps`` (mean tap weight of an observation),
    ``samples``, ``log_noise`` (one pixel's noise variance in the log domain), and under
    ``noise_curve`` that variance by direct irradiance and by ``share: (N,)``, each point's
    share of it from sampled lights (:class:`.noise_curve.NoiseCurve`, ``noise_bins`` by
    ``share_bins``; one share bin's worth where ``share`` is None).
    """
    usable = ~points.obs_mixed & ~points.obs_noisy & (points.obs_highlight == 0)
    sample = _gate_sample(points, usable, samples_per_object)
    taps = other_view_taps(points, tables, sample, max_views, footprint_ratio)
    other_y, tap_weight = tap_means(taps, luminance(points.obs_radiance), len(sample))
    seen = tap_weight >= 0.5
    own_y = luminance(points.obs_radiance[sample]).double()
    fit_y = torch.maximum(luminance(points.obs_denoised[sample]).double(), 1e-3 * own_y)
    r_other = torch.where(seen, other_y / fit_y.clamp(min=TINY) - 1, 0.0)
    r_around, around = _own_view_mean(points, tables, donors, usable, sample)
    keep = seen & (around > 0)
    obj = points.object_id[points.obs_point[sample[keep]]].long()
    rs = _residual_at(points, donors, sample[keep])
    ro, ra = r_other[keep], r_around[keep]
    n_obj = len(points.object_names)

    def mean_and_z(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = torch.bincount(obj, minlength=n_obj).double()
        s1 = torch.zeros(n_obj, dtype=torch.float64, device=values.device).index_add_(
            0, obj, values
        )
        s2 = torch.zeros_like(s1).index_add_(0, obj, values * values)
        mean = s1 / n.clamp(min=1)
        std = (s2 / n.clamp(min=1) - mean**2).clamp(min=0).sqrt()
        z = mean / (std / n.clamp(min=1).sqrt()).clamp(min=TINY)
        return mean, torch.where(n >= 30, z, 0.0)

    texture, texture_z = mean_and_z(rs * ro)
    view, view_z = mean_and_z(rs * ra - rs * ro)
    noise, _ = mean_and_z(rs * rs - rs * ra)
    taps_mean, _ = mean_and_z(tap_weight[keep])
    samples = torch.bincount(obj, minlength=n_obj).double()
    # The same noise, robustly and in the log domain, from the own pixel against the other
    # views' taps (the texture mostly cancels there, fireflies do not weigh).
    ratio = luminance(points.obs_radiance[sample[keep]]).double().clamp(min=TINY)
    log_diff = torch.log(ratio / other_y[keep].clamp(min=TINY))
    centre = median_by_group(log_diff, obj, n_obj)[obj]
    spread = median_by_group((log_diff - centre).abs(), obj, n_obj)
    # A pixel's variance from that of its difference with the tap mean (which has 1/taps of
    # one pixel's, TAP_WEIGHT per unit of tap weight).
    per_pixel = 1.0 / (1.0 + 1.0 / (TAP_WEIGHT * taps_mean.clamp(min=1e-3)))
    log_noise = ((spread / 0.6745) ** 2 * per_pixel).clamp(min=1e-8)
    sample_point = points.obs_point[sample]
    irradiance = luminance(points.irradiance.sum(dim=1)).double().clamp(min=TINY)
    curve = fit_noise_curve(
        points.object_id[sample_point].long(),
        torch.log(irradiance[sample_point]),
        torch.zeros_like(irradiance[sample_point]) if share is None else share[sample_point],
        keep,
        (log_diff - centre).abs(),
        log_noise,
        per_pixel,
        noise_bins,
        share_bins,
    )
    return dict(texture=texture, texture_z=texture_z, view=view, view_z=view_z,
                noise=noise.clamp(min=1e-8), log_noise=log_noise, noise_curve=curve,
                taps=taps_mean, samples=samples)  # fmt: skip


def surface_kinds(
    stats: dict, significance: float = 5.0, plane_pixels: float = 81.0, effect: float = 1.0
) -> list[str]:
    """Each object's kind from :func:`surface_statistics`: textured where the texture's
    energy has a z-score above ``significance`` and exceeds ``effect`` times the noise its
    aligned estimate keeps (one pixel's over the views it averages; less than 1 where the
    filter after it removes much of that); else view-dependent where the view-dependent
    energy is significant and exceeds the noise a local plane keeps that averages
    ``plane_pixels`` pixels (about half their worth, :func:`.image_filters.effective_pixels`);
    else plain."""
    kinds = []
    for k in range(len(stats["texture"])):
        kept = effect * stats["noise"][k] / (1.0 + 2.0 * stats["taps"][k])
        plane = stats["noise"][k] / (plane_pixels / 2)
        if stats["texture_z"][k] > significance and stats["texture"][k] > kept:
            kinds.append(TEXTURED)
        elif stats["view_z"][k] > significance and stats["view"][k] > plane:
            kinds.append(VIEW_DEPENDENT)
        else:
            kinds.append(PLAIN)
    return kinds
