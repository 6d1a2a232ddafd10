"""A view-dependent object's view factor and lobe, fitted over all its views: known factors
come back, and on the glossy sphere the lobe explains its residuals and the factor its dark
grazing views."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from drprep_torch import PreprocessConfig, preprocess
from drprep_torch.colour import luminance
from drprep_torch.stages.gloss_guide import lobe_guide, view_cosines, view_factor
from drprep_torch.stages.surface_kinds import fit_at, fit_donors


def test_the_view_factor_of_a_known_fall_off_comes_back(rng):
    cosine = torch.from_numpy(rng.uniform(0.1, 1.0, 5000))
    fit = torch.from_numpy(rng.uniform(0.2, 2.0, (5000, 3)))
    factor = 0.7 + 0.5 * cosine - 0.2 * cosine**2
    noise = torch.from_numpy(rng.normal(1.0, 0.05, (5000, 1)))
    observed = fit * factor[:, None] * noise
    usable = torch.ones(5000, dtype=torch.bool)
    got = view_factor(fit, observed, cosine, usable)
    torch.testing.assert_close(got, torch.tensor([0.7, 0.5, -0.2], dtype=torch.float64), atol=0.03,
                               rtol=0)  # fmt: skip


def test_a_view_factor_without_enough_views_is_one():
    fit = torch.ones(4, 3)
    cosine = torch.full((4,), 0.5, dtype=torch.float64)  # one cosine: nothing to fit
    got = view_factor(fit, 2 * fit, cosine, torch.ones(4, dtype=torch.bool))
    assert got.tolist() == [1.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def glossy_fit(glossy_scene):
    """The glossy fixture's points with every observation's multi-view fit (no object is
    taken for textured or view-dependent)."""
    fit_only = dataclasses.replace(PreprocessConfig().view_detail, significance=1e9)
    return preprocess(glossy_scene, PreprocessConfig(view_detail=fit_only), progress=False)


def _sphere_residuals(scene, points):
    """The sphere's usable observations, their fit, residual luminance and view cosines."""
    sphere = scene.object_names.index("sphere")
    observations = torch.nonzero(points.object_id[points.obs_point] == sphere).squeeze(1)
    fit, has_fit = fit_at(points, fit_donors(points), observations)
    usable = has_fit & ~points.obs_mixed[observations] & ~points.obs_noisy[observations]
    residual = luminance(points.obs_radiance[observations].double() - fit.double())
    return observations, fit, usable, residual


def test_the_glossy_spheres_lobe_explains_half_its_residual(glossy_scene, glossy_fit):
    """The lobe, fitted per light from the half-vector angle, explains about half the variance
    of the sphere's noisy residuals from the multi-view fit (0.50 measured; the rest is mostly
    the 8 spp noise). Without lights there is no lobe."""
    observations, _, usable, residual = _sphere_residuals(glossy_scene, glossy_fit)
    guide = lobe_guide(
        glossy_fit, observations, residual, usable, list(glossy_scene.lights), 40, 16
    )
    left = residual[usable] - guide[usable]
    explained = 1 - float(left.var() / residual[usable].var())
    assert explained > 0.4, explained
    none = lobe_guide(glossy_fit, observations, residual, usable, [], 40, 16)
    assert not none.any()


def test_grazing_views_of_the_glossy_sphere_see_less_than_its_fit(glossy_scene, glossy_fit):
    """Rough plastic lets less light out at grazing angles: the fitted factor is below 0.9 at
    a view cosine of 0.25 and about 1 head-on."""
    observations, fit, usable, _ = _sphere_residuals(glossy_scene, glossy_fit)
    usable &= glossy_fit.obs_highlight[observations] == 0
    cosine = view_cosines(glossy_fit, observations)
    f0, f1, f2 = view_factor(fit, glossy_fit.obs_radiance[observations], cosine, usable)
    at = lambda c: float(f0 + f1 * c + f2 * c * c)  # noqa: E731
    assert at(0.25) < 0.9
    assert abs(at(1.0) - 1) < 0.06
