"""What a view-dependent object's radiance owes to the view, fitted once over all its views.

The per-view planes (:func:`.view_filters.view_planes`) fit each camera's residual from the
multi-view fit in that camera's image alone, so they keep the noise of a window's pixels and
cannot follow what changes faster than a plane across it. Two things about gloss are the
same in every view, though, and each is fitted here by linear least squares over all the
object's usable observations:

- the view factor, the observed radiance over the point's multi-view fit, quadratic in the
  view cosine ``n . v``. A glossy coat passes less light out at grazing angles (its Fresnel
  transmittance), so on the glossy fixture an observation at cosine 0.25 is 0.88 of its
  point's fit and one at 0.85 is 1.0. Inside the object the planes follow that; at the
  silhouette they could only extrapolate, and its pixels came out 10-20 % bright;
- the lobe: per light, a function of the angle between the normal and the half vector,
  binned, times the point's direct irradiance from that light. An area light is sampled at a
  fixed pattern of points, so its lobe is the mean over them. Read at every observation it is
  a guide for the planes: they fit ``a + b lobe + plane`` and can then take a wider window
  (:func:`.image_filters.local_guided_fit`).

Both are per object and cost a pass over its observations in chunks: nothing per point, and
memory bounded by the chunk.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch.nn.functional import normalize

from ..cameras import subpixel_pattern
from ..colour import luminance
from ..points import DRPoints
from ..scene import AreaLight, DirectionalLight, Light, PointLight
from ..tracing.light_geometry import LightGeometry

#: Observations whose lobe basis is built at once (``bins x lights`` float64 each).
CHUNK = 1 << 16

#: The half-vector angles the lobe is binned over, up to this many radians; beyond it the last
#: bin holds (a gloss lobe of GGX alpha 0.3 has fallen to a few percent there).
LOBE_REACH = math.pi / 4


def view_cosines(points: DRPoints, observations: torch.Tensor) -> torch.Tensor:
    """``(k,) float64`` the cosine between each observation's point normal and its view."""
    _, normal, view = _view_geometry(points, observations)
    return (normal * view).sum(dim=1).clamp(0, 1)


def _view_geometry(points: DRPoints, observations: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Each observation's point position, unit normal and unit direction toward its camera,
    ``(k, 3) float64`` each."""
    point = points.obs_point[observations].long()
    position = points.position[point].double()
    centre = points.camera_to_world[points.obs_camera[observations].long(), :3, 3].double()
    normal = normalize(points.normal[point].double(), dim=1)
    return position, normal, normalize(centre - position, dim=1)


def view_factor(
    fit: torch.Tensor, observed: torch.Tensor, cosine: torch.Tensor, usable: torch.Tensor
) -> torch.Tensor:
    """``(3,) float64`` the factor ``f0 + f1 cos + f2 cos^2`` that best scales the multi-view
    fit to the observations (luminance, least squares over the ``usable`` ones); ``(1, 0, 0)``
    where fewer than 3 are usable or they do not determine it.

    Args:
        fit, observed: ``(k, 3)`` the multi-view fit and the observed radiance.
        cosine: ``(k,) float64`` :func:`view_cosines`. usable: ``(k,) bool``.
    """
    y = luminance(fit.double())[usable]
    c = cosine[usable]
    design = torch.stack([y, y * c, y * c * c], 1)
    target = luminance(observed.double())[usable]
    gram = design.T @ design
    identity = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64, device=fit.device)
    if len(y) < 3 or torch.linalg.matrix_rank(gram) < 3:
        return identity
    return torch.linalg.solve(gram, design.T @ target)


def lobe_guide(
    points: DRPoints,
    observations: torch.Tensor,
    residual: torch.Tensor,
    usable: torch.Tensor,
    lights: list[Light],
    bins: int,
    light_samples: int,
) -> torch.Tensor:
    """``(k,) float64`` the lobe each observation's residual is predicted to hold, fitted over
    the ``usable`` ones; zeros without lights.

    Args:
        points: the DRPoints the observations belong to (one object's).
        observations: ``(k,)`` their indices. residual: ``(k,) float64`` luminance of the
            radiance less the (scaled) fit. usable: ``(k,) bool``.
        lights: the scene's lights, in the order of ``points.light_names``.
        bins: bins of the half-vector angle, per light. light_samples: points an area light
            is sampled at.
    """
    guide = torch.zeros(len(observations), dtype=torch.float64, device=observations.device)
    if not lights:
        return guide
    targets = [_light_targets(light, light_samples) for light in lights]
    size = bins * len(lights)
    gram = torch.zeros(size, size, dtype=torch.float64, device=observations.device)
    moment = torch.zeros(size, dtype=torch.float64, device=observations.device)
    spans = [slice(start, start + CHUNK) for start in range(0, len(observations), CHUNK)]
    for span in spans:
        basis = _lobe_basis(points, observations[span], targets, bins)[usable[span]]
        gram += basis.T @ basis
        moment += basis.T @ residual[span][usable[span]]
    # A bin no usable observation falls in has no say: the ridge, a millionth of the mean
    # diagonal, keeps it at zero instead of making the system singular.
    ridge = 1e-6 * gram.diagonal().mean().clamp(min=1e-300)
    eye = torch.eye(size, dtype=torch.float64, device=gram.device)
    coefficients = torch.linalg.solve(gram + ridge * eye, moment)
    # The basis is made again rather than kept: kept, it would be bins x lights values per
    # observation for the whole object at once.
    for span in spans:
        guide[span] = _lobe_basis(points, observations[span], targets, bins) @ coefficients
    return guide


def _light_targets(light: Light, samples: int) -> tuple[str, torch.Tensor]:
    """``("point", (S, 3))`` positions the light is seen at, or ``("direction", (1, 3))`` the
    direction toward a light at infinity."""
    if isinstance(light, PointLight):
        return "point", torch.as_tensor(light.position, dtype=torch.float64)[None]
    if isinstance(light, DirectionalLight):
        return "direction", -torch.as_tensor(light.direction, dtype=torch.float64)[None]
    assert isinstance(light, AreaLight)
    pattern = subpixel_pattern(samples)
    positions, _ = LightGeometry.of(light).sample(pattern[:, 0], pattern[:, 1])
    return "point", torch.as_tensor(np.stack(positions, 1), dtype=torch.float64)


def _lobe_basis(points, observations, targets, bins) -> torch.Tensor:
    """``(k, bins x lights) float64``: per light, the observation's direct irradiance
    (luminance) spread over the bins of its half-vector angle, one share per light sample."""
    position, normal, view = _view_geometry(points, observations)
    point = points.obs_point[observations].long()
    irradiance = luminance(points.irradiance[point].double())  # (k, lights)
    rows = torch.arange(len(observations), device=observations.device)
    basis = torch.zeros(len(observations), bins * len(targets), dtype=torch.float64,
                        device=observations.device)  # fmt: skip
    for i, (kind, where) in enumerate(targets):
        where = where.to(position.device)
        share = irradiance[:, i] / len(where)
        for target in where:
            to_light = normalize(target - position if kind == "point" else target[None], dim=1)
            cos = (normal * normalize(to_light + view, dim=1)).sum(dim=1).clamp(-1, 1)
            angle = torch.arccos(cos)
            b = (angle / LOBE_REACH * bins).long().clamp(0, bins - 1)
            basis.index_put_((rows, i * bins + b), share, accumulate=True)
    return basis
