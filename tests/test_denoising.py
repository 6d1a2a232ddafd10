"""Multi-view denoising and mixed pixels on tiny scenes with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drprep_torch import form_points, load_scene
from drprep_torch.imageio import read_exr, write_exr
from drprep_torch.points import CameraView
from drprep_torch.region_stats import region_statistics
from drprep_torch.stages.denoising import DenoiseConfig, denoise, denoised_images
from drprep_torch.stages.mixed_pixels import detect_mixed, mixed_pixel_mask
from drprep_torch.stages.neighbourhoods import NeighbourTables, gather

from .scenes import look_at, quad, write_scene

CAMERAS = [
    {"name": "a", "to_world": look_at([0, 2.0, 1.2], [0, 0, 0]), "fov_y": 50.0},
    {"name": "b", "to_world": look_at([1.2, 2.0, -0.6], [0, 0, 0]), "fov_y": 50.0},
    {"name": "c", "to_world": look_at([-1.2, 2.0, -0.4], [0, 0, 0]), "fov_y": 50.0},
]
LIGHT = [{"name": "bulb", "type": "point", "position": [0, 3.0, 0], "intensity": [5, 5, 5]}]


def test_noise_falls_with_the_number_of_samples_and_the_mean_stays(tmp_path, rng):
    path = write_scene(
        tmp_path, {"floor": quad([0, 0, 0], [0, 1, 0], 4.0, up=(0, 0, 1))}, LIGHT, CAMERAS, (64, 48)
    )
    sigma, level = 0.1, 1.0
    for cam in CAMERAS:
        noisy = level + sigma * rng.standard_normal((48, 64, 3))
        write_exr(tmp_path / "images" / f"{cam['name']}.exr", noisy.astype(np.float32))
    points = detect_mixed(form_points(load_scene(path), progress=False))
    config = DenoiseConfig()
    clean = denoise(points, config)
    tables = NeighbourTables.of(points)
    nb = gather(tables, config.neighbourhood, 0, points.num_points)
    counts = torch.bincount(nb.point, minlength=points.num_points).float()
    inner = ~clean.obs_mixed
    before = points.obs_radiance[inner].std(dim=0)
    after = clean.obs_denoised[inner].std(dim=0)
    averaged = counts[clean.obs_point[inner]].median()
    assert averaged >= 100
    # The ideal mean of N equal weights divides the std by sqrt(N); unequal weights and the
    # fitted slope (the bulb's fall-off spreads the irradiance) cost part of that.
    assert (before / after >= torch.sqrt(averaged / 3)).all(), (before / after, averaged)
    torch.testing.assert_close(
        clean.obs_denoised[inner].mean(dim=0), torch.full((3,), level), atol=3e-3, rtol=0
    )


BRIGHT, DARK = 1000.0, 1.0


def _two_quads(folder):
    """Two quads meeting at x = 0, every camera seeing the left one at BRIGHT and the right
    one at DARK, noise-free: returns the scene and its formed points."""
    objects = {
        "left": quad([-0.75, 0, 0], [0, 1, 0], 1.5, up=(0, 0, 1)),
        "right": quad([0.75, 0, 0], [0, 1, 0], 1.5, up=(0, 0, 1)),
    }
    scene = load_scene(write_scene(folder, objects, LIGHT, CAMERAS, (64, 48)))
    points = form_points(scene, progress=False)
    for view in points.views:
        view.radiance[:] = torch.where((view.object_id == 0)[..., None], BRIGHT, DARK)
    constant = torch.where((points.object_id[points.obs_point] == 0)[:, None], BRIGHT, DARK)
    return scene, points.replace(obs_radiance=constant.expand(-1, 3).contiguous())


def test_nothing_bleeds_across_an_edge_between_two_objects(tmp_path):
    bright, dark = BRIGHT, DARK
    _, points = _two_quads(tmp_path)
    clean = denoise(detect_mixed(points))
    for c, image in enumerate(denoised_images(clean)):
        objects_here = points.views[c].object_id
        near_edge = mixed_pixel_mask(points.views[c]) | torch.roll(
            mixed_pixel_mask(points.views[c]), 1, 1
        )
        held = points.views[c].point >= 0
        for index, value in ((0, bright), (1, dark)):
            region = held & (objects_here == index) & ~near_edge
            assert region.sum() > 50
            torch.testing.assert_close(
                image[region], torch.full_like(image[region], value), rtol=0.01, atol=0
            )


def test_nan_and_inf_pixels_never_reach_any_output(tmp_path, rng):
    path = write_scene(
        tmp_path, {"floor": quad([0, 0, 0], [0, 1, 0], 4.0, up=(0, 0, 1))}, LIGHT, CAMERAS, (64, 48)
    )
    image = (1.0 + 0.1 * rng.standard_normal((48, 64, 3))).astype(np.float32)
    image[::7, ::5] = np.nan
    image[3::11, 2::9, 1] = np.inf
    write_exr(tmp_path / "images" / "a.exr", image)
    points = denoise(detect_mixed(form_points(load_scene(path), progress=False)))
    assert torch.isfinite(points.obs_denoised).all()
    for image in denoised_images(points):
        assert torch.isfinite(image).all()


def test_mixed_pixels_are_found_at_object_boundaries_and_creases():
    h, w = 6, 8
    object_id = torch.zeros(h, w, dtype=torch.int32)
    object_id[:, 5:] = 1
    normal = torch.zeros(h, w, 3)
    normal[..., 1] = 1.0
    normal[:2, :5] = torch.tensor([1.0, 0.0, 0.0])  # a crease inside object 0 at row 2
    zeros = torch.zeros(h, w, dtype=torch.int32)
    view = CameraView(
        object_id,
        zeros,
        normal,
        zeros - 1,
        torch.zeros(h, w, 3),
        torch.ones(h, w, dtype=torch.bool),
    )
    mask = mixed_pixel_mask(view)
    assert mask[:, 4:6].all()  # the object boundary, both sides
    assert mask[1:3, :4].all()  # the crease, both sides
    assert not mask[4:, :3].any() and not mask[4:, 7].any()


def test_mixed_pixels_blend_the_surfaces_their_footprint_covers(tmp_path):
    """Constant radiance per object: a mixed pixel's value is the blend of the two radiances by
    the share of its footprint each covers, measured here with 32x32 rays per pixel."""
    from drprep_torch.stages.mixed_reconstruction import reconstruct_mixed
    from drprep_torch.tracing.raytracing import RayTracer

    bright, dark = BRIGHT, DARK
    scene, points = _two_quads(tmp_path)
    blended = reconstruct_mixed(denoise(detect_mixed(points)), scene)
    fine = (np.arange(32) + 0.5) / 32
    sub = np.stack(np.meshgrid(fine, fine, indexing="xy"), -1).reshape(-1, 2)
    errors = []
    with RayTracer(scene) as tracer:
        for c, camera in enumerate(scene.cameras):
            index, _, _ = blended.observations_in(c)
            mixed = index[blended.obs_mixed[index]]
            xy = blended.obs_pixel[mixed].floor().numpy()
            origins, directions = camera.rays((xy[:, None] + sub[None]).reshape(-1, 2))
            objects_hit = tracer.intersect(origins, directions).object_id.reshape(len(xy), -1)
            coverage = (objects_hit == 0).mean(axis=1)
            both = (coverage > 0) & (coverage < 1) & (objects_hit >= 0).all(axis=1)
            expected = coverage * bright + (1 - coverage) * dark
            got = blended.obs_denoised[mixed][:, 0].numpy()
            errors.append((got[both] - expected[both]) / (bright - dark))
    errors = np.concatenate(errors)
    assert len(errors) > 20
    # 16 Hammersley rays: each pixel's coverage to 1/8, and no bias along the edge.
    assert np.abs(errors).max() < 0.125
    assert abs(errors.mean()) < 0.01


REGIONS = ("floor", "back_wall", "green_wall", "red_wall")


@pytest.fixture(scope="module")
def cornell_regions(cornell_scene, cornell_points):
    """Per camera and wall: region statistics of the denoised, noisy and reference pixels."""
    return _regions(cornell_scene, cornell_points, REGIONS)


def test_cornell_box_denoised_walls_keep_the_reference_mean_noise_level_and_colour(
    cornell_regions,
):
    """Against Mitsuba's 1024 spp references (the paper's step 5 acceptance): mean within 0.5 %,
    standard deviation (the paper's RMSE) within 15 % of the reference's, CIE xy within 5e-4,
    relMSE 4x lower than the input's."""
    assert len(cornell_regions) == 3 * len(REGIONS)
    assert all(got["pixels"] > 1000 for got, _, _ in cornell_regions.values())
    _assert_like_the_reference(cornell_regions, mean_within=0.005, relmse_below=4)


@pytest.fixture(scope="module")
def box_regions(cornell_scene, cornell_points):
    return _regions(cornell_scene, cornell_points, ("short_box", "tall_box"))


def _assert_like_the_reference(rows, mean_within: float, relmse_below: float) -> None:
    """Every region of :func:`_regions`: mean within ``mean_within`` of the reference's,
    standard deviation within 15 %, CIE xy within 5e-4, relMSE ``relmse_below`` times lower
    than the input's."""
    for (camera, region), (got, noisy, ref) in rows.items():
        where = f"{camera}/{region}"
        assert abs(got["mean"] / ref["mean"] - 1) < mean_within, where
        assert abs(got["std"] / ref["std"] - 1) < 0.15, where
        assert max(abs(got["x"] - ref["x"]), abs(got["y"] - ref["y"])) < 5e-4, where
        assert got["relmse"] * relmse_below < noisy["relmse"], where


def _regions(scene, points, names):
    """``{(camera, object): (denoised, noisy, reference statistics)}`` over the direct-lit
    pixels of each named object, where a camera sees at least 100 of them."""
    images = denoised_images(points)
    rows = {}
    for c, camera in enumerate(scene.cameras):
        view = points.views[c]
        reference = torch.from_numpy(read_exr(camera.reference))
        for name in names:
            mask = view.direct & (view.object_id == scene.object_names.index(name))
            if mask.sum() >= 100:
                rows[camera.name, name] = (
                    region_statistics(images[c][mask], reference[mask]),
                    region_statistics(view.radiance[mask], reference[mask]),
                    region_statistics(reference[mask]),
                )
    return rows


def test_cornell_box_denoised_boxes_keep_the_reference_mean_noise_level_and_colour(box_regions):
    """The boxes are small and seen edge-on: a larger share of their pixels is mixed, blended
    from sub-pixel rays, so their mean is held to 2 %."""
    assert len(box_regions) >= 5
    _assert_like_the_reference(box_regions, mean_within=0.02, relmse_below=4)


def test_still_life_denoised_floor_and_wall_keep_the_reference_mean_and_colour(
    still_life_scene, still_life_points
):
    rows = _regions(still_life_scene, still_life_points, ("floor", "wall"))
    assert len(rows) == 8
    _assert_like_the_reference(rows, mean_within=0.005, relmse_below=10)


@pytest.mark.parametrize("fixture", ["cornell", "still_life", "mitsuba_cbox"])
def test_no_object_is_worse_than_its_noisy_input_on_any_camera(request, fixture):
    scene = request.getfixturevalue(f"{fixture}_scene")
    points = request.getfixturevalue(f"{fixture}_points")
    for (camera, name), (got, noisy, _) in _regions(scene, points, scene.object_names).items():
        assert got["relmse"] < noisy["relmse"], f"{camera}/{name}"


@pytest.mark.parametrize("fixture", ["cornell", "still_life", "mitsuba_cbox"])
def test_denoised_direct_pixels_are_closer_to_the_reference_than_open_image_denoise(
    request, fixture
):
    """Intel Open Image Denoise (HDR, colour only) on the same noisy images, the same pixels:
    the median over cameras of the direct-lit pixels' relMSE is lower."""
    pyoidn = pytest.importorskip("pyoidn")
    scene = request.getfixturevalue(f"{fixture}_scene")
    points = request.getfixturevalue(f"{fixture}_points")
    ours, theirs = [], []
    for c, (camera, image) in enumerate(zip(scene.cameras, denoised_images(points), strict=True)):
        reference = torch.from_numpy(read_exr(camera.reference))
        direct = points.views[c].direct
        oidn = torch.from_numpy(pyoidn.denoise(scene.images[c], hdr=True))
        ours.append(region_statistics(image[direct], reference[direct])["relmse"])
        theirs.append(region_statistics(oidn[direct], reference[direct])["relmse"])
    assert np.median(ours) < np.median(theirs), (ours, theirs)


@pytest.mark.parametrize("fixture", ["cornell", "still_life"])
def test_every_object_is_closer_to_the_reference_than_open_image_denoise_on_every_camera(
    request, fixture
):
    """Per object and camera (at least 100 direct-lit pixels), against Open Image Denoise on
    the same noisy image (HDR, colour only). The closest: the still life's pillar on camera 0,
    0.987 of it, whose silhouette's sub-samples take the cameras' points nearest them."""
    pyoidn = pytest.importorskip("pyoidn")
    scene = request.getfixturevalue(f"{fixture}_scene")
    points = request.getfixturevalue(f"{fixture}_points")
    ours = _regions(scene, points, scene.object_names)
    for c, camera in enumerate(scene.cameras):
        reference = torch.from_numpy(read_exr(camera.reference))
        oidn = torch.from_numpy(pyoidn.denoise(scene.images[c], hdr=True))
        view = points.views[c]
        for name in scene.object_names:
            if (camera.name, name) not in ours:
                continue
            mask = view.direct & (view.object_id == scene.object_names.index(name))
            theirs = region_statistics(oidn[mask], reference[mask])["relmse"]
            got = ours[camera.name, name][0]["relmse"]
            assert got < theirs, f"{camera.name}/{name}: {got:.5f} against {theirs:.5f}"


def test_a_channel_that_falls_toward_the_point_is_never_fitted_below_zero(cornell_points):
    """Each channel follows its own line. A dim channel that rises only where the light is
    strong (a hinge in the irradiance) has a least-squares line below zero at the hinge's
    dark end; the radiance there is zero, not negative."""
    from drprep_torch.colour import luminance

    irradiance = luminance(cornell_points.irradiance.sum(dim=1))[cornell_points.obs_point]
    knee = irradiance.median()
    bright = torch.full_like(irradiance, 10.0)
    hinge = (irradiance - knee).clamp(min=0) / knee
    points = cornell_points.replace(
        obs_radiance=torch.stack([bright, hinge, bright], dim=1),
        obs_noisy=torch.zeros_like(cornell_points.obs_noisy),
        obs_highlight=torch.zeros_like(cornell_points.obs_highlight),
    )
    denoised = denoise(points).obs_denoised
    assert float(denoised.min()) == 0.0  # reached: the line would cross zero here
    dark = hinge == 0
    assert (denoised[dark, 1] == 0).float().mean() > 0.01
    torch.testing.assert_close(denoised[:, 0], bright, rtol=1e-4, atol=0)


def test_the_compiled_row_copy_is_numpys_fancy_assignment(rng):
    """The mixed-pixel blend paints a camera's pixels from its observations' rows."""
    from drprep_torch.stages.pixel_kernels import copy_rows_kernel

    source = rng.standard_normal((500, 3)).astype(np.float32)
    target_rows = rng.permutation(400)[:300]
    source_rows = rng.integers(0, 500, 300)
    expected = rng.standard_normal((400, 3)).astype(np.float32)
    target = expected.copy()
    expected[target_rows] = source[source_rows]
    copy_rows_kernel(target, target_rows, source, source_rows)
    np.testing.assert_array_equal(target, expected)


def _window_values(
    normals: np.ndarray,
    hit_normal: np.ndarray,
    config,
    image: np.ndarray | None = None,
    mixed: np.ndarray | None = None,
) -> float:
    """The value a sub-sample near the centre pixel's right edge takes from a 3x3 window of one
    object: by default the centre pixel is mixed (value 1) and the others are not (value 2)."""
    from drprep_torch.stages.pixel_kernels import (
        AreaLightValues,
        OwnView,
        SubSampleHits,
        window_values_kernel,
    )

    if image is None:
        image = np.full((3, 3), 2.0)
        image[1, 1] = 1.0
    if mixed is None:
        mixed = np.zeros((3, 3), bool)
        mixed[1, 1] = True
    view = OwnView(
        object_id=np.zeros((3, 3), np.int32),
        valid=np.ones((3, 3), bool),
        normal=np.ascontiguousarray(normals, np.float32),
        image=np.repeat(image[..., None], 3, axis=2).astype(np.float32),
        mixed=mixed,
    )
    hits = SubSampleHits(
        position=np.zeros((1, 3)),
        object_id=np.zeros(1, np.int32),
        light_id=np.full(1, -1, np.int32),
        normal=hit_normal[None].astype(np.float32),
        direction=np.array([[0.0, 0.0, -1.0]]),
        row=np.zeros(1, np.int64),
    )
    lights = AreaLightValues(np.zeros((0, 3)), np.zeros(0, bool))
    values = window_values_kernel(
        np.array([[1, 1]]), np.array([[0.9, 0.5]]), hits, np.zeros((1, 3), np.float32), view,
        lights, math.cos(math.radians(30.0)), float(config.mixed_penalty),
    )  # fmt: skip
    return float(values[0, 0])


def _turned(degrees: float) -> np.ndarray:
    angle = math.radians(degrees)
    return np.array([math.sin(angle), 0.0, math.cos(angle)])


def test_a_sub_sample_on_its_pixels_face_takes_the_pixels_own_point_mixed_or_not():
    """A mixed pixel's own value is its point's, the pure surface, and the nearest: a sub-sample
    on the face the pixel shows takes it before any neighbour, mixed or not. On a face the
    pixel does not show (a crease, 90 degrees), the nearest unmixed neighbour on that face
    lends its value, and a mixed one only where no unmixed one sees the face."""
    from drprep_torch.stages.mixed_reconstruction import MixedReconstructionConfig

    config = MixedReconstructionConfig()
    flat = np.broadcast_to(_turned(60.0), (3, 3, 3)).copy()
    everywhere = np.ones((3, 3), bool)
    assert _window_values(flat, _turned(60.0), config) == 1.0
    assert _window_values(flat, _turned(60.0), config, mixed=everywhere) == 1.0
    creased = flat.copy()
    creased[:, 2] = _turned(-30.0)  # the right column: the other face
    image = np.array([[2.0, 2.0, 4.0], [2.0, 1.0, 3.0], [2.0, 2.0, 4.0]])
    assert _window_values(creased, _turned(-30.0), config, image) == 3.0
    right_mixed = np.zeros((3, 3), bool)
    right_mixed[1, 1:] = True
    assert _window_values(creased, _turned(-30.0), config, image, right_mixed) == 4.0


def test_a_sub_sample_takes_its_own_cameras_point_weighed_by_its_distance(cornell_points):
    """At a pixel's own point its own camera counts, with its view cosine, alone when no other
    camera is asked; a spot farther from the point counts less, and two of its camera's
    footprints away nothing."""
    from drprep_torch.projection import MAX_FOOTPRINT_STRETCH, pixel_footprint
    from drprep_torch.stages.mixed_reconstruction import BlendTables
    from drprep_torch.stages.neighbourhoods import SharedTables
    from drprep_torch.stages.pixel_kernels import SubSampleHits, camera_values_kernel

    points = cornell_points
    inputs = BlendTables.of(points, SharedTables()(points), points.obs_mixed)
    held = inputs.held
    camera = 0
    mine = np.flatnonzero((points.obs_camera.numpy() == camera) & ~points.obs_mixed.numpy())
    q = int(mine[len(mine) // 2])
    p = int(held.obs_point[q])
    position = held.position[p].astype(np.float64)
    origin = points.camera_to_world[camera, :3, 3].double().numpy()

    def values(spot: np.ndarray, others: list[int]) -> tuple[np.ndarray, float]:
        hits = SubSampleHits(
            position=spot[None],
            object_id=np.array([held.object_id[p]], np.int32),
            light_id=np.full(1, -1, np.int32),
            normal=held.normal[p][None].astype(np.float32),
            direction=(spot - origin)[None] / np.linalg.norm(spot - origin),
            row=np.zeros(1, np.int64),
        )
        candidates = np.array([others or [-1]], np.int32)
        cos = math.cos(math.radians(30.0))
        total, weight = camera_values_kernel(
            hits, candidates, camera, inputs.cameras, held, cos, MAX_FOOTPRINT_STRETCH
        )
        return total[0], float(weight[0])

    total, weight = values(position, [])
    to_camera = (origin - position) / np.linalg.norm(origin - position)
    assert weight == pytest.approx(float(held.normal[p] @ to_camera), rel=1e-5)
    np.testing.assert_allclose(total / weight, held.obs_value[q], rtol=1e-6)
    # Along the camera's ray past the point, the spot lands in the same pixel ever farther
    # from its point: the weight falls as 1 - (d / 2f)^2 and is gone at two footprints.
    footprint = pixel_footprint(
        inputs.cameras.to_world, camera, float(inputs.cameras.intrinsics[camera, 0]),
        *position, *held.normal[p].astype(np.float64), MAX_FOOTPRINT_STRETCH,
    )  # fmt: skip
    ray = -to_camera
    weights = [values(position + t * footprint * ray, [])[1] for t in (0.0, 0.5, 1.0, 2.5)]
    assert weights[1] == pytest.approx(weights[0] * (1 - 0.25**2), rel=0.02), weights
    assert weights[2] == pytest.approx(weights[0] * (1 - 0.5**2), rel=0.04), weights
    assert weights[3] == 0.0, weights
