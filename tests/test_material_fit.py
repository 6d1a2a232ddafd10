"""Textures and roughness fitted through MitsubaRays, against the values Mitsuba rendered."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from drprep_torch import DRPointDataset, load_scene, preprocess
from drprep_torch.training.mitsuba_rays import MitsubaRays

from .conftest import TEXTURED_QUAD_TEXELS as TEXELS

KEY = "floor.bsdf.reflectance.data"


def _seen_texels(model, points, side: int = TEXELS) -> torch.Tensor:
    """``(H, W) bool`` the texels some observation's ray reads: where the summed radiance of
    every observed pixel's ray has a gradient (Mitsuba's own texture lookup decides)."""
    batch = DRPointDataset(points, fraction=1.0)[torch.arange(points.num_observations)]
    model.values[0].grad = None
    model(batch["origin"], batch["direction"]).sum().backward()
    return model.values[0].grad.view(side, side, 3).abs().sum(-1) > 0


def _psnr(texels: torch.Tensor, truth: np.ndarray, seen: torch.Tensor) -> float:
    error = (texels - torch.from_numpy(truth))[seen]
    return 10.0 * math.log10(1.0 / float(error.square().mean()))


def test_a_texture_fitted_from_the_coverage_selection_gains_10_db_on_the_seen_texels(
    textured_quad,
):
    xml, points, truth = textured_quad
    model = MitsubaRays(xml, keys=[KEY], spp=4)
    assert model.shapes[KEY] == (TEXELS, TEXELS, 3)
    torch.testing.assert_close(model.value_of(KEY).detach(), torch.from_numpy(truth))
    seen = _seen_texels(model, points)
    assert 0.3 < float(seen.float().mean()) <= 1.0
    model.values[0].data.fill_(0.5)
    start = _psnr(model.value_of(KEY).detach(), truth, seen)
    ds = DRPointDataset(points, fraction=0.3, rank_by="coverage")
    model.fit(ds, 200, batch_size=4096, lr=0.05, lr_end=0.005, smoothness={KEY: 1e-4})
    fitted = _psnr(model.value_of(KEY).detach(), truth, seen)
    assert fitted > start + 10.0, (start, fitted)


def test_a_texture_fitted_as_a_pyramid_fills_the_texels_a_small_selection_leaves(
    smooth_textured_quad,
):
    """A tenth of the points reads some of a smooth texture's texels. Fitted as the texels
    alone, the others stay at their start; as a pyramid, they follow the texels the rays
    read, and the whole seen texture gains more in the same steps."""
    from drprep_torch.training.texture_pyramid import most_levels

    xml, points, truth = smooth_textured_quad
    side = truth.shape[0]
    model = MitsubaRays(xml, keys=[KEY], spp=4)
    seen = _seen_texels(model, points, side)
    ds = DRPointDataset(points, fraction=0.1, rank_by="coverage")
    start = torch.full((side, side, 3), 0.5)
    fitted = {}
    for levels in (1, most_levels(side, side)):
        model.values[0].data.fill_(0.5)
        model.fit(ds, 40, batch_size=4096, lr=0.05, texture_levels={KEY: levels})
        fitted[levels] = model.value_of(KEY).detach().clone()
    unread = seen & (fitted[1] == 0.5).all(-1)  # no selected ray moved them
    assert float(unread.float().mean()) > 0.2
    pyramid = fitted[most_levels(side, side)]
    assert _psnr(pyramid, truth, unread) > _psnr(start, truth, unread) + 3.0
    assert _psnr(pyramid, truth, seen) > _psnr(fitted[1], truth, seen) + 2.0


def test_a_rays_samples_cover_its_pixel_as_mitsubas_box_filtered_render_does(mi, textured_quad):
    """Under the default box filter, the samples of a ray whose target is its pixel's observed
    value cover that pixel's square: their mean is the pixel Mitsuba renders, where the one ray
    through the point misses what the rest of the pixel sees (texels about two pixels wide)."""
    xml, points, _ = textured_quad
    ds = DRPointDataset(points, fraction=1.0, observed_targets="all")
    batch = ds[torch.arange(points.num_observations)]
    box = MitsubaRays(xml, keys=[KEY], spp=256)
    point = MitsubaRays(xml, keys=[KEY], spp=256, pixel_filter="point")
    footprint = (batch["pixel"], batch["footprint"])
    with torch.no_grad():
        spread = box(batch["origin"], batch["direction"], *footprint)
        through = point(batch["origin"], batch["direction"], *footprint)
    scene = mi.load_file(str(xml))
    rendered = [
        torch.from_numpy(np.array(mi.render(scene, sensor=k, spp=1024, seed=99))[..., :3])
        for k in range(len(scene.sensors()))
    ]
    xy = batch["pixel"].floor().long()
    pixels = torch.stack(rendered)[batch["camera"], xy[:, 1], xy[:, 0]]
    box_error = float((spread - pixels).square().mean())
    point_error = float((through - pixels).square().mean())
    assert box_error < 0.3 * point_error, (box_error, point_error)
    torch.testing.assert_close(spread.mean(0), pixels.mean(0), rtol=0.01, atol=0.0)
    with pytest.raises(ValueError, match="give both pixel and footprint"):
        box(batch["origin"], batch["direction"], batch["pixel"])
    with pytest.raises(ValueError, match="pixel_filter must be 'box' or 'point'"):
        MitsubaRays(xml, keys=[KEY], pixel_filter="gaussian")


def test_an_8_bit_bitmap_is_refused_with_the_format_that_fits_it(mi, textured_quad, tmp_path):
    xml, _, _ = textured_quad
    text = xml.read_text().replace('value="variant"', 'value="uint8"')
    (xml.parent / "scene_u8.xml").write_text(text)
    with pytest.raises(ValueError, match=r"format.*variant") as error:
        MitsubaRays(xml.parent / "scene_u8.xml", keys=[KEY])
    assert "\n" not in str(error.value)


def test_per_key_rates_and_bounds_are_checked_by_key(textured_quad):
    xml, points, _ = textured_quad
    model = MitsubaRays(xml, keys=[KEY], spp=1)
    ds = DRPointDataset(points, fraction=0.1)
    with pytest.raises(ValueError, match=re.escape(f"lr of {KEY!r} must be")):
        model.fit(ds, 1, lr={KEY: -1.0})
    with pytest.raises(ValueError, match=re.escape("names 'ball.alpha', which is not a fitted")):
        model.fit(ds, 1, bounds={"ball.alpha": (0.0, 1.0)})
    model.fit(ds, 3, lr={KEY: 0.5}, bounds={KEY: (0.2, 0.3)})
    values = model.value_of(KEY).detach()
    assert float(values.min()) >= 0.2 - 1e-6 and float(values.max()) <= 0.3 + 1e-6


def test_the_smoothness_penalty_is_the_mean_squared_neighbour_difference(textured_quad):
    xml, _, truth = textured_quad
    model = MitsubaRays(xml, keys=[KEY], spp=1)
    t = torch.from_numpy(truth).double()
    expected = (t[1:] - t[:-1]).square().mean() + (t[:, 1:] - t[:, :-1]).square().mean()
    penalty = model.smoothness_penalty({KEY: 2.0})
    torch.testing.assert_close(penalty.double(), 2.0 * expected, rtol=1e-5, atol=0.0)
    penalty.backward()
    assert model.values[0].grad is not None and model.values[0].grad.abs().sum() > 0


GLOSSY_XML = Path(__file__).resolve().parents[1] / "data" / "glossy_sphere" / "scene.xml"
ALPHA, DIFFUSE = "sphere.bsdf.alpha", "sphere.bsdf.diffuse_reflectance.value"


def test_a_roughness_and_a_reflectance_are_fitted_with_their_own_rates_and_bounds(mi):
    """The glossy sphere's GGX alpha (0.08) and diffuse reflectance, from alpha 0.3 and
    reflectance 0.5, to within 5 %, from the brightest 10 % of its points with the Dataset's
    own targets (the observed radiance on this view-dependent object) and rays over their
    pixels' squares."""
    points = preprocess(load_scene(GLOSSY_XML, str(GLOSSY_XML.parent / "images" / "{name}.exr")),
                        progress=False)  # fmt: skip
    assert points.info.surfaces["sphere"].kind == "view-dependent"
    integrator = {"type": "prb", "max_depth": 4}
    model = MitsubaRays(GLOSSY_XML, keys=[ALPHA, DIFFUSE], spp=4, integrator=integrator)
    truth = model.named_values()
    ds = DRPointDataset(points, fraction=0.1)
    model.values[0].data.fill_(0.3)
    model.values[1].data.fill_(0.5)
    model.fit(
        ds,
        150,
        batch_size=4096,
        lr={ALPHA: 0.01, DIFFUSE: 0.02},
        bounds={ALPHA: (0.01, 1.0)},
        lr_end={ALPHA: 0.0005, DIFFUSE: 0.001},
    )
    fitted = model.named_values()
    assert abs(float(fitted[ALPHA]) - 0.08) < 0.05 * 0.08, fitted[ALPHA]
    torch.testing.assert_close(fitted[DIFFUSE], truth[DIFFUSE], rtol=0.05, atol=0.0)
