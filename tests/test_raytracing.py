"""Ray queries: closest hits against Mitsuba's, origin offsets at any scale, chunking."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drprep_torch.tracing.config import TracingConfig
from drprep_torch.tracing.raytracing import HIT_LIGHT, HIT_NONE, RayTracer, offset_ray_origin

from .scenes import memory_scene, quad
from .test_formation import _mitsuba_scene, _rays


@pytest.mark.mitsuba
def test_closest_hits_match_mitsuba(mi, cornell_scene, rng):
    mscene = _mitsuba_scene(mi, cornell_scene)
    origins = rng.uniform(-0.9, 0.9, size=(20000, 3))
    directions = rng.normal(size=(20000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    with RayTracer(cornell_scene, TracingConfig(chunk_rays=3000)) as tracer:
        hits = tracer.intersect(origins, directions)
    si = mscene.ray_intersect(_rays(mi, origins, directions))
    valid = np.array(si.is_valid())
    assert (hits.object_id != HIT_NONE).mean() > 0.7  # the box is open only at the front
    np.testing.assert_array_equal(valid, hits.object_id != HIT_NONE)
    t = np.array(si.t)[valid]
    np.testing.assert_allclose(hits.t[valid], t, rtol=1e-5, atol=1e-6)
    hit_point = np.array(si.p).reshape(3, -1).T[valid]
    np.testing.assert_allclose(hits.position[valid], hit_point, atol=1e-5)
    emitter = np.array(si.shape.is_emitter())[valid]
    np.testing.assert_array_equal(hits.object_id[valid] == HIT_LIGHT, emitter)


def test_results_do_not_depend_on_chunk_size_or_threads(cornell_scene, rng):
    origins = rng.uniform(-0.5, 0.5, size=(5000, 3))
    directions = rng.normal(size=(5000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    results = []
    for chunk, threads in [(5000, 1), (777, 2)]:
        with RayTracer(cornell_scene, TracingConfig(chunk_rays=chunk, threads=threads)) as tracer:
            hits = tracer.intersect(origins, directions)
            blocked = tracer.occluded(origins, directions, np.full(5000, 0.5))
            results.append((hits.object_id, hits.t, blocked, dict(tracer.rays)))
    for a, b in zip(results[0][:3], results[1][:3], strict=True):
        np.testing.assert_array_equal(a, b)
    assert results[0][3] == results[1][3] == {"primary": 5000, "shadow": 5000}


def test_negative_tmax_rays_are_not_cast_or_counted(cornell_scene):
    with RayTracer(cornell_scene) as tracer:
        blocked = tracer.occluded(
            np.zeros((4, 3)), np.tile([1.0, 0, 0], (4, 1)), np.array([5.0, -1, 5.0, -1])
        )
        assert blocked.tolist() == [True, False, True, False]
        assert tracer.rays["shadow"] == 2


@settings(max_examples=200, deadline=None)
@given(
    position=st.tuples(*[st.floats(-1e5, 1e5, allow_nan=False)] * 3),
    normal=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    magnitude=st.sampled_from([1e-3, 1.0, 1e5]),
)
def test_offset_moves_to_the_normal_side_by_a_scale_aware_amount(position, normal, magnitude):
    p = np.array([position], np.float32)
    n = np.array([normal], np.float64)
    n /= np.linalg.norm(n)
    moved = offset_ray_origin(p, n, magnitude).astype(np.float64)
    step = moved[0] - p[0].astype(np.float64)
    assert step @ n[0] > 0
    # At most a few hundred ulps of the coordinate, or the near-origin fallback.
    bound = 512 * np.spacing(np.abs(p[0]).max().astype(np.float32)) + 1e-4 * magnitude
    assert np.linalg.norm(step) <= bound


@pytest.mark.parametrize("scale", [1e-4, 1.0, 1e4])
def test_rays_leaving_a_surface_do_not_hit_it(scale, rng):
    """No acne: rays from offset points on a tilted quad, into its front half-space."""
    normal = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    center = np.array([7.0, -3.0, 5.0]) * scale
    scene = memory_scene({"q": quad(center, normal, 2.0 * scale)}, [])
    u = np.cross(normal, [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    a, b = rng.uniform(-0.9, 0.9, size=(2, 20000, 1)) * scale
    points = center + a * u + b * v
    with RayTracer(scene) as tracer:
        origins = tracer.offset(points, np.tile(normal, (20000, 1)))
        directions = rng.normal(size=(20000, 3))
        directions[directions @ normal < 0] *= -1
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        hits = tracer.intersect(origins.astype(np.float64), directions)
    assert (hits.object_id == HIT_NONE).all()
