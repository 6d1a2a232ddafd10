"""Point formation (the paper's steps 1-2) against Mitsuba's ray queries; the masks' invariants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from drprep_torch import FormationConfig, LightSamplingConfig, form_points, load_scene
from drprep_torch.scene import AreaLight, SceneObject, TriangleMesh
from drprep_torch.tracing.config import TracingConfig
from drprep_torch.tracing.lighting import direct_illumination
from drprep_torch.tracing.raytracing import RayTracer

from .conftest import MITSUBA_CBOX
from .scenes import floor_under_point_light, look_at, quad, write_scene


def _mitsuba_scene(mi, scene, with_lights=True):
    shapes = {"type": "scene"}
    for obj in scene.objects:
        shapes[obj.name] = {"type": "ply", "filename": str(obj.source), "face_normals": True}
    for light in scene.lights if with_lights else []:
        shapes[light.name] = {
            "type": "ply",
            "filename": str(light.source),
            "face_normals": True,
            "emitter": {
                "type": "area",
                "radiance": {"type": "rgb", "value": light.radiance.tolist()},
            },
        }
    return mi.load_dict(shapes)


def _rays(mi, origins, directions):
    f32 = np.float32
    return mi.Ray3f(mi.Point3f(*origins.T.astype(f32)), mi.Vector3f(*directions.T.astype(f32)))


def _mitsuba_direct_mask(mi, mscene, shadows, camera, light, samples=1024, batch=64, seed=7):
    """Per-pixel direct light by Mitsuba's ray_intersect (on ``mscene``) and ray_test (on
    ``shadows``, the scene without the light: a planar light cannot shadow itself, and leaving
    it out spares grazing shadow rays a false hit on their own target), ``samples`` uniform
    light points per pixel, the same points for every pixel. Returns (lit, visible fraction),
    both (H, W).

    A pixel stops being sampled once it is settled: off every object; behind the light's
    plane or turned from it at each of its corners (no point of a face can then be lit); or
    lit by every one of the first quarter of the samples, where it reads 1 (a share under
    0.95 gives that with probability 0.95^256 < 1e-5). ``lit`` is therefore exactly the full
    count's, and ``fraction`` is too below 0.95."""
    origins, directions = camera.rays(camera.pixel_centers())
    si = mscene.ray_intersect(_rays(mi, origins, directions))
    on_object = np.array(si.is_valid()) & ~np.array(si.shape.is_emitter())
    n = np.array(si.n).reshape(3, -1).T
    n *= -np.sign(np.sum(n * directions, axis=1))[:, None]
    # Mitsuba's own offset: spawn rays from the interaction, repeated for a batch of samples.
    offset = np.array(si.spawn_ray(mi.Vector3f(*n.T.astype(np.float32))).o).reshape(3, -1).T
    tri, areas = light.mesh.triangles, light.mesh.face_areas
    corner = tri[None] - offset[:, None, None]  # (P, F, 3, 3)
    faces = np.einsum("pfvc,pc->pfv", corner, n) > 0
    emits = -np.einsum("pfvc,fc->pfv", corner, light.mesh.face_normals) > 0
    reachable = (faces.any(axis=2) & emits.any(axis=2)).any(axis=1)
    active = np.flatnonzero(on_object & reachable)
    seen = np.zeros(len(offset))
    tried = np.zeros(len(offset))
    rng = np.random.default_rng(seed)
    for k in range(samples // batch):
        face = rng.choice(len(tri), size=batch, p=areas / areas.sum())
        a, b = rng.random((2, batch))
        flip = a + b > 1
        a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
        v0, v1, v2 = tri[face, 0], tri[face, 1], tri[face, 2]
        target = v0 + a[:, None] * (v1 - v0) + b[:, None] * (v2 - v0)  # (batch, 3)
        o = offset[active]
        seg = target[None] - o[:, None]  # (A, batch, 3)
        d = seg / np.linalg.norm(seg, axis=-1, keepdims=True)
        emitted = -np.einsum("pbc,bc->pb", d, light.mesh.face_normals[face]) > 0
        faces_light = np.einsum("pbc,pc->pb", d, n[active]) > 0.01
        ray = mi.Ray3f(
            mi.Point3f(*np.repeat(o, batch, axis=0).T.astype(np.float32)),
            mi.Vector3f(*seg.reshape(-1, 3).T.astype(np.float32)),
        )
        ray.maxt = mi.Float(np.full(len(o) * batch, 1.0 - 1e-4, np.float32))
        blocked = np.array(shadows.ray_test(ray)).reshape(len(o), batch)
        seen[active] += (~blocked & faces_light & emitted).sum(axis=1)
        tried[active] += batch
        if (k + 1) * batch == samples // 4:
            active = active[seen[active] < tried[active]]
    shape = (camera.height, camera.width)
    fraction = seen / np.maximum(tried, 1)
    return (seen > 0).reshape(shape), fraction.reshape(shape)


@pytest.fixture(scope="module")
def mitsuba_light_fractions(mi, cornell_scene):
    """Each Cornell box camera's (lit, visible fraction) by :func:`_mitsuba_direct_mask`."""
    mscene = _mitsuba_scene(mi, cornell_scene)
    shadows = _mitsuba_scene(mi, cornell_scene, with_lights=False)
    light = cornell_scene.lights[0]
    return [
        _mitsuba_direct_mask(mi, mscene, shadows, camera, light) for camera in cornell_scene.cameras
    ]


def _held_through_other_camera(points, view, camera):
    """(H, W) bool: the pixel holds a point whose observation here is not the pixel centre,
    i.e. a point formed from another camera."""
    owner = view.point.numpy()
    held = np.zeros(owner.shape, bool)
    mine = np.flatnonzero(points.obs_camera.numpy() == points.camera_names.index(camera.name))
    xy = points.obs_pixel.numpy()[mine]
    centred = np.all(np.abs(xy - np.floor(xy) - 0.5) < 1e-6, axis=1)
    j, i = np.floor(xy[~centred, 1]).astype(int), np.floor(xy[~centred, 0]).astype(int)
    held[j, i] = True
    return held


@pytest.mark.mitsuba
def test_direct_mask_agrees_with_mitsuba_ray_queries(
    cornell_scene, cornell_points, mitsuba_light_fractions
):
    views = zip(cornell_scene.cameras, cornell_points.views, mitsuba_light_fractions, strict=True)
    for camera, view, (theirs, fraction) in views:
        ours = view.direct.numpy()
        differ = ours != theirs
        agreement = 1.0 - differ.mean()
        penumbra = differ & (fraction < 0.25)
        objects = view.object_id.numpy()
        edge = np.zeros_like(differ)
        edge[1:-1, 1:-1] = (
            (objects[1:-1, 1:-1] != objects[:-2, 1:-1])
            | (objects[1:-1, 1:-1] != objects[2:, 1:-1])
            | (objects[1:-1, 1:-1] != objects[1:-1, :-2])
            | (objects[1:-1, 1:-1] != objects[1:-1, 2:])
        )
        # A pixel held through another camera's point holds a lit spot of its footprint
        # while its centre may be in shadow: such pixels straddle a shadow edge.
        held_through_other = _held_through_other_camera(cornell_points, view, camera)
        only_ours, only_theirs = differ & ~theirs, differ & theirs
        print(
            f"{camera.name}: agreement {agreement:.5f}; {differ.sum()} pixels differ. "
            f"Only ours lit: {only_ours.sum()} ({(only_ours & held_through_other).sum()} held "
            f"through another camera's point, {(only_ours & edge).sum()} on object edges); "
            f"only Mitsuba's lit: {only_theirs.sum()} ({(only_theirs & penumbra).sum()} in "
            f"penumbra, under 25% of the light visible; {(only_theirs & edge).sum()} on edges)"
        )
        assert agreement >= 0.995


@pytest.mark.mitsuba
@pytest.mark.slow
def test_partly_shadowed_points_see_the_share_of_the_light_mitsuba_sees(
    cornell_scene, cornell_points, mitsuba_light_fractions
):
    """In a penumbra the visible share of the light, counted by Mitsuba's ray tests with 1024
    samples a pixel, against each pixel's own point: the finer second pass (64 samples) about
    halves the error of the first pass's 16 (0.034 against 0.066 on camera 0), and the faint
    pass (256 samples where a point sees under half the light) cuts the error relative to
    the share where the point sees 5-40 % of it (0.10 against 0.20; Mitsuba's own is about
    0.04-0.14 there)."""
    camera = cornell_scene.cameras[0]
    _, fraction = mitsuba_light_fractions[0]
    formed = {"fine": cornell_points}
    for name, partial, faint in (("coarse", 0, 0), ("no faint pass", 64, 0)):
        config = FormationConfig(LightSamplingConfig(partial_samples=partial, faint_samples=faint))
        formed[name] = form_points(cornell_scene, config, progress=False)
    errors, relative = {}, {}
    for name, points in formed.items():
        owner = points.views[0].point.numpy()
        own = ~_held_through_other_camera(points, points.views[0], camera) & (owner >= 0)
        penumbra = own & (fraction > 0.05) & (fraction < 0.95)
        ours = points.light_visibility.numpy()[owner[penumbra], 0]
        errors[name] = np.abs(ours - fraction[penumbra])
        faint = own & (fraction > 0.05) & (fraction < 0.4)
        ours = points.light_visibility.numpy()[owner[faint], 0]
        relative[name] = np.abs(ours / fraction[faint] - 1)
    assert len(errors["fine"]) > 1000 and len(relative["fine"]) > 200
    # Mitsuba's own 1024 random samples are off by ~0.012 on average.
    assert errors["fine"].mean() < 0.045, errors["fine"].mean()
    assert errors["no faint pass"].mean() < 0.6 * errors["coarse"].mean(), {
        k: v.mean() for k, v in errors.items()
    }
    assert relative["fine"].mean() < 0.65 * relative["no faint pass"].mean(), {
        k: v.mean() for k, v in relative.items()
    }


@pytest.mark.mitsuba
def test_a_point_lit_through_a_sliver_does_not_overstate_its_share_of_the_light(
    mi, mitsuba_cbox_scene, mitsuba_cbox_points
):
    """On Mitsuba's Cornell box, the points that see under a tenth of the light, against the
    light's cosine-weighted share that Mitsuba's ray tests find from each point (4096 samples
    of the luminaire): a point that only the outline samples found lit keeps the share that
    the finer grid's misses allow, so no point overstates its share by 0.04 and under 5 % of
    them by 0.02 (measured: 0.035 and 7 of 233; keeping the outline's share, 0.061 and 39)."""
    points = mitsuba_cbox_points
    theirs_scene = mi.load_file(str(MITSUBA_CBOX / "cbox.xml"), res=96)
    luminaire = next(shape for shape in theirs_scene.shapes() if shape.is_emitter())
    area = float(np.array(luminaire.surface_area()).ravel()[0])
    visibility = points.light_visibility.numpy()[:, 0]
    faint = np.flatnonzero((visibility > 0) & (visibility < 0.1))
    assert len(faint) > 100
    samples = 4096
    position = np.repeat(points.position.numpy()[faint].astype(np.float64), samples, axis=0)
    normal = np.repeat(points.normal.numpy()[faint].astype(np.float64), samples, axis=0)
    u = np.random.default_rng(0).random((len(position), 2)).astype(np.float32)
    sampled = luminaire.sample_position(0.0, mi.Point2f(u[:, 0], u[:, 1]))
    on_light, light_normal = np.array(sampled.p).T, np.array(sampled.n).T
    origins = position + 1e-2 * normal  # millimetres
    segment = on_light - origins
    distance = np.linalg.norm(segment, axis=1)
    direction = segment / distance[:, None]
    rays = _rays(mi, origins, direction)
    rays.maxt = mi.Float((distance * (1 - 1e-4)).astype(np.float32))
    blocked = np.array(theirs_scene.ray_test(rays))
    cosines = np.clip((direction * normal).sum(1), 0, None) * np.abs(
        (direction * light_normal).sum(1)
    )
    weight = (cosines / distance**2).reshape(-1, samples)
    unshadowed = weight.mean(axis=1)
    theirs = (weight * ~blocked.reshape(-1, samples)).mean(axis=1)
    green = float(mitsuba_cbox_scene.lights[0].radiance[1])
    ours = points.irradiance.numpy()[faint, 0, 1].astype(np.float64) / (green * area)
    excess = (ours - theirs) / unshadowed
    print(f"{len(faint)} faint points; share overstated by at most {excess.max():.4f}")
    assert excess.max() < 0.04 and (excess > 0.02).mean() < 0.05, np.sort(excess)[-10:]


@pytest.mark.mitsuba
def test_every_observation_retraced_hits_its_own_point(mi, cornell_scene, cornell_points):
    """Mitsuba traces each observation's camera ray through its pixel coordinates."""
    mscene = _mitsuba_scene(mi, cornell_scene)
    points = cornell_points
    obs_point = points.obs_point.numpy()
    worst, missed = 0.0, 0
    for c, camera in enumerate(cornell_scene.cameras):
        mine = np.flatnonzero(points.obs_camera.numpy() == c)
        origins, directions = camera.rays(points.obs_pixel.numpy()[mine].astype(np.float64))
        si = mscene.ray_intersect(_rays(mi, origins, directions))
        # Mitsuba is not watertight across two shapes: a ray exactly through the seam where
        # two objects meet may slip between them.
        valid = np.array(si.is_valid())
        missed += int((~valid).sum())
        hit = np.array(si.p).reshape(3, -1).T[valid]
        own = points.position.numpy()[obs_point[mine][valid]]
        worst = max(worst, np.linalg.norm(hit - own, axis=1).max() / cornell_scene.scale)
    print(f"worst re-traced distance: {worst:.2e} of the scene size; {missed} seam rays missed")
    assert worst < 1e-4
    assert missed <= 1e-4 * points.num_observations


def test_no_pixel_holds_two_points_and_buffers_match_observations(cornell_scene, cornell_points):
    points = cornell_points
    obs_point = points.obs_point.numpy()
    for c, (camera, view) in enumerate(zip(cornell_scene.cameras, points.views, strict=True)):
        mine = np.flatnonzero(points.obs_camera.numpy() == c)
        xy = points.obs_pixel.numpy()[mine]
        flat = np.floor(xy[:, 1]).astype(int) * camera.width + np.floor(xy[:, 0]).astype(int)
        assert len(np.unique(flat)) == len(flat), "a pixel serves two observations"
        owner = view.point.numpy().ravel()
        np.testing.assert_array_equal(owner[flat], obs_point[mine])
        assert (owner >= 0).sum() == len(mine)
        # The pixel's own surface is the point's object.
        np.testing.assert_array_equal(
            view.object_id.numpy().ravel()[flat], points.object_id.numpy()[obs_point[mine]]
        )
    offsets = points.obs_offsets.numpy()
    assert offsets[0] == 0 and offsets[-1] == points.num_observations
    assert (np.diff(offsets) >= 1).all()
    # Grouped by point, cameras in order, at most one observation per camera.
    cameras = points.obs_camera.numpy()
    for n in np.random.default_rng(0).integers(0, points.num_points, 200):
        own = cameras[offsets[n] : offsets[n + 1]]
        assert (np.diff(own) > 0).all()


def _blocker_scene(tmp_path):
    box = quad([0.2, 0.4, 0.1], [0, 1, 0], 0.5, up=(0, 0, 1))
    return write_scene(
        tmp_path,
        {"floor": quad([0, 0, 0], [0, 1, 0], 2.0, up=(0, 0, 1)), "blocker": box},
        [{"name": "bulb", "type": "point", "position": [0.3, 1.2, 0.2], "intensity": [2, 2, 2]}],
        [
            {"name": "a", "to_world": look_at([0, 2.0, 2.0], [0, 0, 0]), "fov_y": 55.0},
            {"name": "b", "to_world": look_at([1.8, 1.6, -1.2], [0, 0, 0]), "fov_y": 50.0},
            {"name": "c", "to_world": look_at([-1.5, 2.2, 0.5], [0, 0, 0]), "fov_y": 50.0},
        ],
        size=(64, 48),
    )


def test_every_direct_lit_pixel_belongs_to_exactly_one_point(tmp_path):
    """With a point light, direct light is exact; each pixel's own surface point is checked."""
    scene = load_scene(_blocker_scene(tmp_path))
    points = form_points(scene, progress=False)
    config = LightSamplingConfig()
    with RayTracer(scene) as tracer:
        for camera, view in zip(scene.cameras, points.views, strict=True):
            origins, directions = camera.rays(camera.pixel_centers())
            hits = tracer.intersect(origins, directions)
            normals = hits.normal * -np.sign(np.sum(hits.normal * directions, 1))[:, None]
            vis, _ = direct_illumination(tracer, hits.position, normals, scene.lights, config)
            lit = (hits.object_id >= 0) & (vis[:, 0] > 0)
            owner = view.point.numpy().ravel()
            assert lit.sum() > 500
            assert (owner[lit] >= 0).all(), "a direct-lit pixel belongs to no point"
            # Pixels held but not lit by their own centre ray lie on shadow edges only.
            assert ((owner >= 0) & ~lit).sum() <= 0.02 * lit.sum()
    assert (points.light_visibility.numpy() > 0).all()


def test_results_do_not_depend_on_threads_or_chunk_size_and_repeat_bit_for_bit(cornell_scene):
    a = form_points(cornell_scene, progress=False)
    b = form_points(
        cornell_scene, tracing=TracingConfig(chunk_rays=5000, threads=1), progress=False
    )
    c = form_points(cornell_scene, progress=False)
    for other in (b, c):
        for name in (
            "position",
            "normal",
            "irradiance",
            "light_visibility",
            "obs_camera",
            "obs_pixel",
        ):
            assert torch.equal(getattr(a, name), getattr(other, name)), name
    other_seed = form_points(
        cornell_scene, FormationConfig(LightSamplingConfig(seed=5)), progress=False
    )
    assert not torch.equal(a.irradiance, other_seed.irradiance)


@pytest.mark.parametrize("scale", [1e-3, 1e4])
def test_no_self_intersection_at_any_scene_scale(cornell_scene, cornell_points, scale):
    """The same scene scaled (and moved away from the origin) gives the same direct masks."""
    shift = np.array([3.0, -2.0, 5.0]) * scale

    def moved(mesh: TriangleMesh) -> TriangleMesh:
        return dataclasses.replace(mesh, vertices=mesh.vertices * scale + shift)

    objects = [SceneObject(o.name, moved(o.mesh), o.source) for o in cornell_scene.objects]
    lights = [dataclasses.replace(light, mesh=moved(light.mesh)) for light in cornell_scene.lights]
    assert all(isinstance(light, AreaLight) for light in lights)
    cameras = []
    for cam in cornell_scene.cameras:
        to_world = cam.to_world.copy()
        to_world[:3, 3] = to_world[:3, 3] * scale + shift
        cameras.append(dataclasses.replace(cam, to_world=to_world))
    scaled = dataclasses.replace(cornell_scene, objects=objects, lights=lights, cameras=cameras)
    points = form_points(scaled, progress=False)

    def visibility_image(pts, view):
        owner = view.point.numpy()
        return np.where(owner >= 0, pts.light_visibility.numpy()[owner, 0], 0.0)

    for view, reference in zip(points.views, cornell_points.views, strict=True):
        agreement = (view.direct == reference.direct).float().mean().item()
        assert agreement > 0.998, f"scale {scale}: masks agree on {agreement:.4f}"
        # Self-intersection shows as shadow where the light is fully visible, inside fully
        # lit regions too; rounding moves a few shadow-boundary pixels in or out of penumbra
        # (where the random jitter decides), so the test keeps pixels whose 8 neighbours are
        # fully lit as well.
        lit = torch.from_numpy(visibility_image(cornell_points, reference) == 1.0).float()
        inner = -torch.nn.functional.max_pool2d(-lit[None, None], 3, stride=1, padding=1)
        fully = inner[0, 0].numpy() == 1.0
        still = visibility_image(points, view)[fully] == 1.0
        assert still.mean() > 0.998, f"scale {scale}: {(~still).sum()} fully lit pixels shadowed"
    # Irradiance from an area light is radiance times a projected solid angle: scale-free.
    ratio = points.irradiance.sum().item() / cornell_points.irradiance.sum().item()
    assert ratio == pytest.approx(1.0, rel=2e-3)


def test_invalid_pixels_are_excluded_and_counted(tmp_path):
    image = np.full((40, 48, 3), 0.5, np.float32)
    image[5, 5] = np.nan
    image[6, 7, 1] = np.inf
    image[20, 30] = -1.0
    image[21, 30, 2] = -np.inf
    path = floor_under_point_light(tmp_path)
    import yaml

    from drprep_torch.imageio import write_exr

    write_exr(tmp_path / "images" / "a.exr", image)
    scene = load_scene(path)
    counts = scene.invalid_counts[0]
    assert (counts.nan, counts.inf, counts.negative) == (1, 2, 1)
    points = form_points(scene, progress=False)
    owner = points.views[0].point.numpy()
    for j, i in [(5, 5), (6, 7), (20, 30), (21, 30)]:
        assert owner[j, i] == -1
        assert not points.views[0].valid[j, i]
    assert torch.isfinite(points.obs_radiance).all() and (points.obs_radiance >= 0).all()
    assert yaml  # the scene file itself is untouched


def test_observations_on_the_far_image_border_stay_inside_their_pixel():
    """float32 rounds a coordinate just below the image's width up to the width itself."""
    from drprep_torch.stages.visibility import pixel_in_float32

    width = 800
    xy = np.array([[width - 1e-9, 3.5], [0.0, width - 2e-8], [12.999999999, 7.0]])
    column, row = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    assert (xy.astype(np.float32)[:, 0] == [width, 0, 13]).all()  # the rounding at issue
    out = pixel_in_float32(xy, column, row)
    assert out.dtype == np.float32
    assert (np.floor(out[:, 0]) == column).all() and (np.floor(out[:, 1]) == row).all()
    np.testing.assert_allclose(out, xy, atol=1e-4)


def test_many_cameras_keep_every_observation_inside_its_image(tmp_path, rng):
    """Twenty cameras around a floor: every stage runs and every observation's pixel is
    inside its image, however the borders fall."""
    from drprep_torch import preprocess

    cameras = []
    for k in range(20):
        angle = 2 * np.pi * k / 20
        origin = [1.6 * np.cos(angle), 1.2 + 0.3 * rng.random(), 1.6 * np.sin(angle)]
        cameras.append({"name": f"c{k}", "to_world": look_at(origin, [0, 0, 0]), "fov_y": 55})
    path = write_scene(
        tmp_path,
        {"floor": quad([0, 0, 0], [0, 1, 0], 2.0, up=(0, 0, 1))},
        [{"name": "bulb", "type": "point", "position": [0, 1.5, 0], "intensity": [3, 3, 3]}],
        cameras,
        size=(33, 25),
    )
    points = preprocess(load_scene(path), progress=False)
    size = points.image_sizes[points.obs_camera.long()].float()
    assert (points.obs_pixel >= 0).all() and (points.obs_pixel < size).all()
    assert torch.isfinite(points.obs_denoised).all()
