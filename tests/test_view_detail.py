"""Per-view detail: textured objects keep their texture, glossy ones each view's gloss, plain
ones their multi-view fit, measured against the fixtures' 1024 spp references."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from drprep_torch import PreprocessConfig, preprocess
from drprep_torch.colour import luminance
from drprep_torch.imageio import read_exr
from drprep_torch.points_info import PLAIN, TEXTURED, VIEW_DEPENDENT
from drprep_torch.region_stats import region_statistics
from drprep_torch.stages.denoising import denoised_images
from drprep_torch.stages.mixed_reconstruction import own_view_objects
from drprep_torch.stages.neighbourhoods import NeighbourTables
from drprep_torch.stages.oidn_prior import denoiser_device
from drprep_torch.stages.surface_kinds import surface_kinds
from drprep_torch.stages.texture_filter import within_own_noise
from drprep_torch.stages.view_detail import ViewDetailConfig, view_detail
from drprep_torch.stages.view_samples import own_view_neighbours


def _per_camera(scene, points, name):
    """``[(denoised, noisy, reference statistics)]`` of one object's direct-lit pixels in every
    camera that sees at least 200 of them."""
    rows = []
    for c, (camera, image) in enumerate(zip(scene.cameras, denoised_images(points), strict=True)):
        view = points.views[c]
        mask = view.direct & (view.object_id == scene.object_names.index(name))
        if mask.sum() < 200:
            continue
        reference = torch.from_numpy(read_exr(camera.reference))[mask]
        rows.append(
            (
                region_statistics(image[mask], reference),
                region_statistics(view.radiance[mask], reference),
                region_statistics(reference),
            )
        )
    return rows


def test_the_textured_fixture_finds_its_textured_objects_and_its_plain_ball(textured_points):
    surfaces = textured_points.info.surfaces
    assert {name: s.kind for name, s in surfaces.items()} == {
        "floor": TEXTURED, "wall": TEXTURED, "box": TEXTURED, "ball": PLAIN,
    }  # fmt: skip
    # Far above the 5 that makes an object textured (the floor's is the lowest, about 47).
    assert min(surfaces[n].texture_z for n in ("floor", "wall", "box")) > 40
    assert abs(surfaces["ball"].texture_z) < 4


@pytest.mark.parametrize("name", ["floor", "wall", "box"])
def test_textured_objects_keep_their_contrast_and_beat_the_noisy_input(
    textured_scene, textured_points, name
):
    """On every camera: relMSE below the noisy input's and the luminance's standard deviation
    over the object (its contrast) within 10 % of the reference's; over the cameras, relMSE at
    most 0.8 of the input's. (The multi-view fit alone blurred them: contrast 0.58-0.73 and
    relMSE 4-40 times the input's.)"""
    rows = _per_camera(textured_scene, textured_points, name)
    assert len(rows) == 5
    for got, noisy, reference in rows:
        assert got["relmse"] < noisy["relmse"]
        assert abs(got["std"] / reference["std"] - 1) < 0.1
    assert np.mean([g["relmse"] for g, _, _ in rows]) < 0.8 * np.mean(
        [n["relmse"] for _, n, _ in rows]
    )


def _open_image_denoise_relmse(scene, points, names):
    """Open Image Denoise colour-only (HDR) on the noisy images, once a camera: per object of
    ``names``, the relMSE of its direct-lit pixels in every camera that sees at least 200 of
    them, as :func:`_per_camera`."""
    pyoidn = pytest.importorskip("pyoidn")
    out: dict[str, list[float]] = {name: [] for name in names}
    for c, camera in enumerate(scene.cameras):
        view = points.views[c]
        reference = torch.from_numpy(read_exr(camera.reference))
        oidn = torch.from_numpy(pyoidn.denoise(scene.images[c], hdr=True))
        for name in names:
            mask = view.direct & (view.object_id == scene.object_names.index(name))
            if mask.sum() >= 200:
                out[name].append(region_statistics(oidn[mask], reference[mask])["relmse"])
    return out


def test_textured_objects_are_at_or_below_open_image_denoise(textured_scene, textured_points):
    """Mean relMSE over the cameras, on the same direct-lit pixels as Open Image Denoise
    colour-only (HDR) on the noisy images: floor 0.023 against 0.030, wall 0.012 against
    0.015, box 0.027 against 0.032."""
    names = ("floor", "wall", "box")
    theirs = _open_image_denoise_relmse(textured_scene, textured_points, names)
    for name in names:
        ours = [got["relmse"] for got, _, _ in _per_camera(textured_scene, textured_points, name)]
        assert len(ours) == len(theirs[name]) == 5  # every camera, as each sees the object
        assert np.mean(ours) <= np.mean(theirs[name]), (name, ours, theirs[name])


@pytest.mark.parametrize("name", ["floor", "wall", "box"])
def test_with_the_oidn_prior_textured_objects_are_below_open_image_denoise_on_every_camera(
    textured_scene, textured_points_with_oidn_prior, name
):
    """With Open Image Denoise's prior blended in, on the same direct-lit pixels as Open Image
    Denoise colour-only on the noisy images, camera by camera: the floor 0.57-0.87 of its
    relMSE, the wall 0.64-0.82, the box 0.60-0.87 (non-local means alone leaves the box
    1.09x it on one camera)."""
    points = textured_points_with_oidn_prior
    ours = [got["relmse"] for got, _, _ in _per_camera(textured_scene, points, name)]
    theirs = _open_image_denoise_relmse(textured_scene, points, [name])[name]
    assert len(ours) == len(theirs) == 5
    for c, (mine, other) in enumerate(zip(ours, theirs, strict=True)):
        assert mine <= other, (name, c, mine, other)


def test_with_the_oidn_prior_the_tiles_textures_are_below_open_image_denoise(
    tiles_with_oidn_prior,
):
    """``data/tiles`` with Open Image Denoise's prior blended in, on the same direct-lit pixels
    as Open Image Denoise colour-only, camera by camera: the tiled floor, whose 1-pixel grout
    lines no other view resolves, 0.77-0.97 of its relMSE (non-local means alone 1.02-1.57);
    the bricks 0.72-0.90; the fine checkerboard, textured with the prior (plain without it),
    0.66-0.92 (its fit alone 0.89-1.04). Their contrast within 10 % and the wall of marks,
    where the prior is kept to the narrow interval, below its noisy input on every camera
    (0.72-0.89 of it)."""
    scene, points = tiles_with_oidn_prior
    assert points.info.config["oidn_weight"] == 8.0  # and the report says so, and where
    where = denoiser_device("auto", torch.device("cpu")).type  # "cpu" here, "cuda" on a GPU
    assert points.info.config["oidn_device"] == where
    assert points.info.surfaces["checker"].kind == TEXTURED
    assert points.info.surfaces["column"].kind == PLAIN
    names = ("floor", "bricks", "checker")
    theirs = _open_image_denoise_relmse(scene, points, names)
    for name in names:
        ours = [got["relmse"] for got, _, _ in _per_camera(scene, points, name)]
        assert len(ours) == len(theirs[name]) == 6
        for c, (mine, other) in enumerate(zip(ours, theirs[name], strict=True)):
            assert mine <= other, (name, c, mine, other)
    for name in ("floor", "wall", "bricks", "checker"):
        for got, noisy, reference in _per_camera(scene, points, name):
            assert abs(got["std"] / reference["std"] - 1) < 0.1, name
            assert got["relmse"] < noisy["relmse"], name


def test_the_aligned_estimates_ask_no_coarser_view_while_the_surface_test_does(
    textured_scene, textured_points
):
    """The aligned estimates asking views up to 1.5x coarser, as the surface test and the
    noise curve do: the same kinds and scores, the plain ball the same but where its
    silhouette blends in its neighbours, and the wood floor and the wall of stripes farther
    from their references over the cameras (0.025 and 0.013 against 0.023 and 0.012): a
    coarser view's tap is the texture averaged wider."""
    coarse = ViewDetailConfig(estimate_footprint_ratio=ViewDetailConfig().footprint_ratio)
    points = preprocess(textured_scene, PreprocessConfig(view_detail=coarse), progress=False)
    assert points.info.surfaces == textured_points.info.surfaces
    ball = points.object_id[points.obs_point] == textured_scene.object_names.index("ball")
    ball &= ~points.obs_mixed
    assert torch.equal(points.obs_denoised[ball], textured_points.obs_denoised[ball])
    for name in ("floor", "wall"):
        fine = [got["relmse"] for got, _, _ in _per_camera(textured_scene, textured_points, name)]
        blurred = [got["relmse"] for got, _, _ in _per_camera(textured_scene, points, name)]
        assert np.mean(fine) < 0.97 * np.mean(blurred), name


def test_an_estimate_stays_within_its_own_pixels_noise():
    own = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [0.5, 1.0, 2.0]], dtype=torch.float64)
    estimate = torch.tensor([[1.1, 1.1, 1.1], [4.0, 8.0, 4.0], [0.0, 0.0, 0.0]])
    floor = torch.zeros(3, dtype=torch.float64)
    deviation = torch.full((3,), float(np.log(2.0)), dtype=torch.float64)
    got = within_own_noise(estimate.double(), own, floor, deviation)
    torch.testing.assert_close(got[0], estimate[0].double())  # inside: unchanged
    assert float(luminance(got[1])) == pytest.approx(2.0)  # at the edge, its own colour kept
    torch.testing.assert_close(got[1] / got[1, 0], estimate[1].double() / 4.0)
    assert float(luminance(got[2])) == pytest.approx(float(luminance(own[2])) / 2.0)
    torch.testing.assert_close(got[2] / got[2, 1], own[2])  # black: the own pixel's colour


def test_bright_texels_and_fireflies_on_diffuse_textures_are_not_highlights(textured_points, tiles):
    """Both scenes are all diffuse. The detector's patch tests compare misaligned texels
    across views; the other views' taps at the same spots clear what they contradict (the
    textured fixture had 132 flags, the tiles 151)."""
    _, tile_points = tiles
    for points in (textured_points, tile_points):
        flagged = int((points.obs_highlight > 0).sum())
        assert flagged / points.num_observations <= 2e-4, flagged


def test_where_only_its_camera_sees_a_flag_its_surroundings_fit_judges_it(cornell_points):
    """Two flags on spots no other camera sees, so no other view can judge their patch: a lone
    bright pixel, whose surroundings are what the multi-view fit says, is a firefly; a pixel
    whose surroundings are lit too is a highlight. The firefly's point has no other
    observation, so it takes its surroundings' fit."""
    points = cornell_points
    tables = NeighbourTables.of(points)
    lone = (points.obs_count[points.obs_point] == 1) & ~points.obs_mixed
    candidates = torch.nonzero(lone).squeeze(1)
    owner, neighbour = own_view_neighbours(tables, candidates, tables.obs_usable)
    lone_ring = torch.bincount(owner[lone[neighbour]], minlength=len(candidates)) == 8
    ringed = candidates[lone_ring]
    assert len(ringed) > 100
    firefly, patch = int(ringed[0]), int(ringed[len(ringed) // 2])
    radiance = points.obs_radiance.clone()
    radiance[firefly] *= 6.0
    around_patch = neighbour[owner == int(torch.nonzero(candidates == patch))]
    radiance[patch] *= 3.0
    radiance[around_patch] *= 2.0
    highlight = torch.zeros_like(points.obs_highlight)
    highlight[[firefly, patch]] = 1
    flagged = points.replace(obs_radiance=radiance, obs_highlight=highlight)
    out = view_detail(flagged)
    assert out.obs_highlight[firefly] == 0 and out.obs_highlight[patch] == 1
    ring = neighbour[owner == int(torch.nonzero(candidates == firefly))]
    expected = points.obs_denoised[ring].double().mean(0)
    torch.testing.assert_close(out.obs_denoised[firefly].double(), expected, rtol=1e-5, atol=0)


def test_a_textured_scene_rendered_after_the_thresholds_were_fixed(tiles):
    """``data/tiles`` was made after the stage's first thresholds were set. The objects it
    finds textured keep their contrast within 10 % on every camera (the bricks 0.99-1.09, the
    rest within 5 %), and every object beats the noisy input on every camera: the wall of
    small dark marks too (0.77-0.91 of the input's relMSE; Open Image Denoise 1.2-4.1x),
    which no other view resolves and which therefore stay within their own pixel's noise."""
    scene, points = tiles
    kinds = {name: s.kind for name, s in points.info.surfaces.items()}
    assert kinds["floor"] == kinds["wall"] == kinds["bricks"] == TEXTURED
    # The fine checkerboard is worth the per-view filter only with the prior's help.
    assert kinds["column"] == kinds["checker"] == PLAIN
    for name in ("floor", "wall", "bricks"):
        for got, _, reference in _per_camera(scene, points, name):
            assert abs(got["std"] / reference["std"] - 1) < 0.1, name
    for name in ("floor", "wall", "bricks", "column", "checker"):
        rows = _per_camera(scene, points, name)
        assert len(rows) >= 5
        for got, noisy, _ in rows:
            assert got["relmse"] < noisy["relmse"], name


def test_the_glossy_sphere_follows_each_view_and_the_floor_keeps_its_fit(
    glossy_scene, glossy_points
):
    """The sphere (rough plastic) is found view-dependent; its mean is within 1 % of the
    reference on every camera (one value per point was 4-6 % off; 0.85 % at most now), its
    silhouette's mixed pixels within 10 % (they were 10-21 % bright when they took the pixel
    inside), and its relMSE at most 0.25 of the multi-view fit's (0.21). The diffuse floor is
    plain and keeps the fit bit for bit."""
    assert glossy_points.info.surfaces["sphere"].kind == VIEW_DEPENDENT
    assert glossy_points.info.surfaces["floor"].kind == PLAIN
    fit_only = dataclasses.replace(PreprocessConfig().view_detail, significance=1e9)
    plain = preprocess(glossy_scene, PreprocessConfig(view_detail=fit_only), progress=False)
    ours = _per_camera(glossy_scene, glossy_points, "sphere")
    before = _per_camera(glossy_scene, plain, "sphere")
    assert len(ours) == 4
    for got, _, reference in ours:
        assert abs(got["mean"] / reference["mean"] - 1) < 0.01
    assert np.mean([g["relmse"] for g, _, _ in ours]) < 0.25 * np.mean(
        [f["relmse"] for f, _, _ in before]
    )
    sphere = glossy_scene.object_names.index("sphere")
    for c, (camera, image) in enumerate(
        zip(glossy_scene.cameras, denoised_images(glossy_points), strict=True)
    ):
        view = glossy_points.views[c]
        mixed = glossy_points.paint(c, glossy_points.obs_mixed)
        silhouette = view.direct & (view.object_id == sphere) & mixed
        reference = torch.from_numpy(read_exr(camera.reference))[silhouette]
        ratio = luminance(image[silhouette].double()).mean() / luminance(reference).mean()
        assert abs(float(ratio) - 1) < 0.1, (camera.name, float(ratio))
    floor = glossy_points.object_id[glossy_points.obs_point] == 1
    mixed = glossy_points.obs_mixed
    torch.testing.assert_close(
        glossy_points.obs_denoised[floor & ~mixed], plain.obs_denoised[floor & ~mixed]
    )


def test_the_glossy_sphere_is_at_or_below_open_image_denoise(glossy_scene, glossy_points):
    """Mean relMSE over the cameras on the sphere's direct-lit pixels, against Open Image
    Denoise colour-only (HDR) on the same noisy images: 0.0058 against 0.0059 (per-view planes
    without the lobe and the view factor: 0.0077)."""
    pyoidn = pytest.importorskip("pyoidn")
    sphere = glossy_scene.object_names.index("sphere")
    ours, theirs = [], []
    for c, (camera, image) in enumerate(
        zip(glossy_scene.cameras, denoised_images(glossy_points), strict=True)
    ):
        view = glossy_points.views[c]
        mask = view.direct & (view.object_id == sphere)
        reference = torch.from_numpy(read_exr(camera.reference))[mask]
        oidn = torch.from_numpy(pyoidn.denoise(glossy_scene.images[c], hdr=True))
        ours.append(region_statistics(image[mask], reference)["relmse"])
        theirs.append(region_statistics(oidn[mask], reference)["relmse"])
    assert np.mean(ours) <= np.mean(theirs), (ours, theirs)


@pytest.mark.parametrize("fixture", ["cornell", "still_life"])
def test_plain_scenes_keep_their_multi_view_fit_bit_for_bit(request, fixture):
    points = request.getfixturevalue(f"{fixture}_points")
    assert {s.kind for s in points.info.surfaces.values()} == {PLAIN}
    again = view_detail(points)
    assert again.obs_denoised is points.obs_denoised


def test_kinds_need_both_significance_and_an_effect_larger_than_the_noise_kept():
    def stats(**values):
        base = dict(texture=0.0, texture_z=0.0, view=0.0, view_z=0.0, noise=0.1, taps=2.0)
        return {k: torch.tensor([v], dtype=torch.float64) for k, v in {**base, **values}.items()}

    assert surface_kinds(stats(texture=0.05, texture_z=50.0)) == [TEXTURED]
    # Significant but smaller than the noise the texture estimate keeps (0.1 / 5): plain.
    assert surface_kinds(stats(texture=0.01, texture_z=50.0)) == [PLAIN]
    # Large but not significant: plain.
    assert surface_kinds(stats(texture=0.05, texture_z=3.0)) == [PLAIN]
    assert surface_kinds(stats(view=0.01, view_z=12.0)) == [VIEW_DEPENDENT]
    assert surface_kinds(stats(view=0.001, view_z=12.0)) == [PLAIN]
    # Texture first: a textured surface's residuals are coherent in space too.
    both = stats(texture=0.05, texture_z=50.0, view=0.01, view_z=12.0)
    assert surface_kinds(both) == [TEXTURED]
    # A filter that removes half the estimate's noise lowers the bar by half, not the z-score.
    fine = stats(texture=0.015, texture_z=50.0)
    assert surface_kinds(fine) == [PLAIN]
    assert surface_kinds(fine, effect=0.5) == [TEXTURED]
    assert surface_kinds(stats(texture=0.015, texture_z=3.0), effect=0.5) == [PLAIN]


def test_only_view_dependent_objects_keep_their_mixed_pixels_to_their_own_camera(
    textured_points, glossy_points
):
    assert not own_view_objects(textured_points).any()
    assert own_view_objects(glossy_points).tolist() == [True, False]


@pytest.mark.parametrize(
    "field, value",
    [
        ("patch", 4),
        ("search", 0),
        ("significance", 0.0),
        ("max_views", 0),
        ("estimate_footprint_ratio", 0.0),
        ("similarity", -1),
        ("oidn_weight", -1.0),
        ("oidn_interval", 0.0),
        ("oidn_wide_interval", -1.0),
        ("oidn_wide_interval", 1.0),  # narrower than oidn_interval
        ("oidn_sidedness", 0.0),
        ("oidn_texture_effect", 0.0),
        ("oidn_device", "gpu"),
    ],
)
def test_the_configuration_refuses_what_the_filters_cannot_use(field, value):
    with pytest.raises(ValueError, match=field):
        ViewDetailConfig(**{field: value})


def test_the_oidn_prior_without_pyoidn_is_refused_when_configured(monkeypatch):
    """Said before any image is read, in one line naming the setting and the extra."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "pyoidn" else real(name, *a)
    )
    with pytest.raises(
        ValueError, match=r"oidn_weight must be 0 without pyoidn \(the 'oidn' extra\)"
    ):
        ViewDetailConfig(oidn_weight=8.0)
    ViewDetailConfig()  # the default needs no pyoidn


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_the_oidn_prior_on_a_cuda_device_that_is_not_there_is_refused_when_configured():
    with pytest.raises(
        ValueError,
        match="oidn_device must be auto or cpu where torch and Open Image Denoise see no",
    ):
        ViewDetailConfig(oidn_weight=8.0, oidn_device="cuda")
    ViewDetailConfig(oidn_device="cuda")  # without the prior it names nothing that runs
