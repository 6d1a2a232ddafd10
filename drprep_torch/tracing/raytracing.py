"""Batched ray queries through Embree (embreex): closest hit and occlusion.

One Embree scene holds every object and every occluding area light. Queries run in chunks of
``chunk_rays`` rays, so memory stays bounded at any image size, on a small thread pool (embreex
releases the GIL inside ``run``), and every call is counted by kind for the report.

Secondary rays start on a surface. Their origins are pushed off it by a few units in the last
place of each coordinate (Wächter & Binder, "A Fast and Robust Method for Avoiding
Self-Intersection", Ray Tracing Gems, 2019), which works at any scene scale, unlike a fixed
epsilon.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from embreex import mesh_construction, rtcore_scene

from ..scene import AreaLight, Scene
from .config import DEFAULT_CHUNK_RAYS, TracingConfig

#: Embree takes float32 rays.
RAY_DTYPE = np.float32
#: object_id of a primary hit on no geometry.
HIT_NONE = -1
#: object_id of a primary hit on an (occluding) area light.
HIT_LIGHT = -2

# Wächter & Binder's constants, for float32 positions.
_OFFSET_ORIGIN = 1.0 / 32.0
_OFFSET_FLOAT_SCALE = 1.0 / 65536.0
_OFFSET_INT_SCALE = 256.0


class FaceTable(NamedTuple):
    """Every face of the Embree scene's meshes, and a last dummy row for misses, as
    :func:`_resolve_hits` reads them: a hit's row is ``face_offset[geomID] + primID``."""

    geom_object: np.ndarray  # (G + 1,) int32, each mesh's object id (last: HIT_NONE)
    geom_light: np.ndarray  # (G + 1,) int32, each mesh's area light, -1 none
    face_offset: np.ndarray  # (G + 1,) int64, each mesh's first row
    face_id: np.ndarray  # (F + 1,) int32, the face's index in its mesh file
    v0: np.ndarray  # (F + 1, 3) float32, the first corner
    e1: np.ndarray  # (F + 1, 3) float32, the second corner less the first
    e2: np.ndarray  # (F + 1, 3) float32, the third corner less the first
    normal: np.ndarray  # (F + 1, 3) float32, the face normal as wound


@numba.njit(nogil=True, cache=True)
def _resolve_hits(geom, prim, u, v, tfar, faces):
    """:class:`Hits`' fields from Embree's closest-hit records, in one loop that releases the
    GIL: numpy's row gathers of the same fields cost more than the query itself and hold the
    GIL, which would serialise the tracer's threads."""
    n = geom.shape[0]
    object_id = np.empty(n, np.int32)
    light_id = np.empty(n, np.int32)
    primitive_id = np.empty(n, np.int32)
    t = np.empty(n, np.float32)
    position = np.empty((n, 3), np.float32)
    normal = np.empty((n, 3), np.float32)
    miss_geom, miss_row = faces.geom_object.shape[0] - 1, faces.v0.shape[0] - 1
    for i in range(n):
        g = geom[i]
        if g >= 0:
            row = faces.face_offset[g] + prim[i]
            t[i] = tfar[i]
            a, b = u[i], v[i]
            for k in range(3):
                position[i, k] = faces.v0[row, k] + a * faces.e1[row, k] + b * faces.e2[row, k]
        else:
            g, row = miss_geom, miss_row
            t[i] = np.inf
            position[i, :] = 0.0
        object_id[i] = faces.geom_object[g]
        light_id[i] = faces.geom_light[g]
        primitive_id[i] = faces.face_id[row]
        for k in range(3):
            normal[i, k] = faces.normal[row, k]
    return object_id, light_id, primitive_id, t, position, normal


def offset_ray_origin(
    points: np.ndarray, normals: np.ndarray, magnitude: float = 1.0
) -> np.ndarray:
    """Move surface points off their surface, to the side ``normals`` point to.

    Args:
        points: ``(N, 3)`` positions on a surface.
        normals: ``(N, 3)`` unit geometric normals, pointing to the side the ray leaves into.
        magnitude: the scene's largest absolute coordinate. Near the origin, where a few ulps
            are too little, Wächter & Binder fall back to a fixed offset tuned for unit-sized
            scenes; scaling that fallback by the scene's magnitude keeps it scale-invariant.

    Returns:
        ``(N, 3) float32`` origins a few ulps off the surface.
    """
    p = np.ascontiguousarray(points, dtype=RAY_DTYPE)
    n = np.asarray(normals, dtype=RAY_DTYPE)
    of_i = (_OFFSET_INT_SCALE * n).astype(np.int32)
    p_i = (p.view(np.int32) + np.where(p < 0, -of_i, of_i)).view(RAY_DTYPE)
    near_zero = np.abs(p) < RAY_DTYPE(_OFFSET_ORIGIN * magnitude)
    return np.where(near_zero, p + RAY_DTYPE(_OFFSET_FLOAT_SCALE * magnitude) * n, p_i)


def rays_cross_mesh(
    vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, directions: np.ndarray
) -> np.ndarray:
    """``(N,) bool`` whether each ray, from its origin on, crosses the mesh (either side).

    An Embree scene of this mesh alone (a light's few triangles, say), queried in chunks of
    :data:`DEFAULT_CHUNK_RAYS` rays.

    Args:
        vertices: ``(V, 3)``. faces: ``(F, 3)`` vertex indices. origins, directions:
            ``(N, 3)``.
    """
    embree = rtcore_scene.EmbreeScene(robust=True)
    mesh_construction.TriangleMesh(
        embree,
        np.ascontiguousarray(vertices, dtype=RAY_DTYPE),
        np.ascontiguousarray(faces, dtype=np.int32),
    )
    out = np.empty(len(directions), bool)
    for s in range(0, len(directions), DEFAULT_CHUNK_RAYS):
        e = s + DEFAULT_CHUNK_RAYS
        o = np.ascontiguousarray(origins[s:e], dtype=RAY_DTYPE)
        d = np.ascontiguousarray(directions[s:e], dtype=RAY_DTYPE)
        out[s:e] = embree.run(o, d, query="OCCLUDED") >= 0
    return out


@dataclass
class Hits:
    """Closest hits of a batch of rays.

    Attributes:
        object_id: ``(N,) int32`` object index, :data:`HIT_NONE` or :data:`HIT_LIGHT`.
        light_id: ``(N,) int32`` area-light index where ``object_id == HIT_LIGHT``, else -1.
        primitive_id: ``(N,) int32`` the face's index in the user's mesh file, -1 on a miss.
        t: ``(N,) float32`` hit distance (ray directions are unit), ``inf`` on a miss.
        position: ``(N, 3) float32`` hit point re-evaluated from barycentrics (more accurate
            than ``origin + t * direction`` far from the origin); 0 on a miss.
        normal: ``(N, 3) float32`` unit geometric normal of the face, as wound (not flipped).
    """

    object_id: np.ndarray
    light_id: np.ndarray
    primitive_id: np.ndarray
    t: np.ndarray
    position: np.ndarray
    normal: np.ndarray


class RayTracer:
    """Closest-hit and occlusion queries on the scene's objects and occluding lights.

    Args:
        scene: the scene; transparent lights (``occluder: false``) are not added.
        config: rays per Embree call and worker threads (default: all cores).

    Attributes:
        rays: how many rays were cast, by kind (``primary``, ``shadow``, ``visibility`` ...).
        embree_seconds: time spent inside Embree calls, by kind (summed over threads when
            calls run from :meth:`map`).
    """

    def __init__(self, scene: Scene, config: TracingConfig | None = None) -> None:
        config = config or TracingConfig()
        self.chunk_rays = int(config.chunk_rays)
        self.threads = int(config.threads or os.cpu_count() or 1)
        self.rays: Counter[str] = Counter()
        self.embree_seconds: defaultdict[str, float] = defaultdict(float)
        self._embree = rtcore_scene.EmbreeScene(robust=True)
        meshes, kinds = [], []
        for i, obj in enumerate(scene.objects):
            meshes.append(obj.mesh)
            kinds.append((i, -1))
        for i, light in enumerate(scene.lights):
            if isinstance(light, AreaLight) and light.occluder:
                meshes.append(light.mesh)
                kinds.append((HIT_LIGHT, i))
        for mesh in meshes:
            mesh_construction.TriangleMesh(
                self._embree,
                np.ascontiguousarray(mesh.vertices, dtype=RAY_DTYPE),
                np.ascontiguousarray(mesh.faces, dtype=np.int32),
            )
        # One table of every face of every mesh (plus a dummy row for misses), indexed by
        # face_offset[geomID] + primID.
        tri = np.concatenate([m.triangles for m in meshes] + [np.zeros((1, 3, 3))])
        normals = [m.face_normals for m in meshes] + [np.zeros((1, 3))]
        self._faces = FaceTable(
            geom_object=np.array([k[0] for k in kinds] + [HIT_NONE], dtype=np.int32),
            geom_light=np.array([k[1] for k in kinds] + [-1], dtype=np.int32),
            face_offset=np.cumsum([0] + [len(m.faces) for m in meshes]).astype(np.int64),
            face_id=np.concatenate([m.face_ids for m in meshes] + [[-1]]).astype(np.int32),
            v0=tri[:, 0].astype(RAY_DTYPE),
            e1=(tri[:, 1] - tri[:, 0]).astype(RAY_DTYPE),
            e2=(tri[:, 2] - tri[:, 0]).astype(RAY_DTYPE),
            normal=np.concatenate(normals).astype(RAY_DTYPE),
        )
        #: Largest absolute coordinate of the geometry: the scale of ray-origin offsets.
        self.magnitude = float(max(np.abs(m.vertices).max() for m in meshes))
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self._worker = threading.local()
        self._lock = threading.Lock()

    def offset(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """:func:`offset_ray_origin` at this scene's scale: ``(N, 3) float32`` ray origins."""
        return offset_ray_origin(points, normals, self.magnitude)

    def map(self, fn: Callable, items: Iterable) -> list:
        """``[fn(item) for item in items]`` on the tracer's threads, results in order.

        Inside ``fn`` the tracer's own queries run on the calling thread, so array work in
        ``fn`` (numpy releases the GIL) overlaps with Embree work of the other threads.
        """
        items = list(items)
        if self._pool is None or len(items) < 2 or getattr(self._worker, "active", False):
            return [fn(item) for item in items]

        def run(item):
            self._worker.active = True
            try:
                return fn(item)
            finally:
                self._worker.active = False

        return list(self._pool.map(run, items))

    def close(self) -> None:
        """Stop the worker threads."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> RayTracer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self, kind: str, origins, directions, **kwargs) -> list:
        n = len(directions)
        bounds = [(s, min(s + self.chunk_rays, n)) for s in range(0, n, self.chunk_rays)]
        # Spread work over every thread even when one chunk would hold it all.
        spread = self._pool is not None and not getattr(self._worker, "active", False)
        if spread and len(bounds) < self.threads and n >= 2 * self.threads:
            step = -(-n // self.threads)
            bounds = [(s, min(s + step, n)) for s in range(0, n, step)]
        dists = kwargs.pop("dists", None)

        def call(bound: tuple[int, int]):
            s, e = bound
            o = np.ascontiguousarray(origins[s:e], dtype=RAY_DTYPE)
            d = np.ascontiguousarray(directions[s:e], dtype=RAY_DTYPE)
            extra = {} if dists is None else {"dists": np.ascontiguousarray(dists[s:e], RAY_DTYPE)}
            return self._embree.run(o, d, **extra, **kwargs)

        start = time.perf_counter()
        pool = self._pool
        serial = pool is None or len(bounds) == 1 or getattr(self._worker, "active", False)
        results = (
            [call(b) for b in bounds] if serial or pool is None else list(pool.map(call, bounds))
        )
        elapsed = time.perf_counter() - start
        with self._lock:
            self.embree_seconds[kind] += elapsed
            self.rays[kind] += n
        return results

    def intersect(self, origins: np.ndarray, directions: np.ndarray, kind: str = "primary") -> Hits:
        """Closest hit of each ray.

        Args:
            origins: ``(N, 3)`` ray origins.
            directions: ``(N, 3)`` unit directions.
            kind: the name this batch is counted under.
        """
        n = len(origins)
        results = self._run(kind, origins, directions, output=1) if n else []

        def field(key: str, dtype) -> np.ndarray:
            return np.concatenate([r[key] for r in results]) if results else np.zeros(0, dtype)

        geom, prim = field("geomID", np.int32), field("primID", np.int32)
        u, v, tfar = field("u", RAY_DTYPE), field("v", RAY_DTYPE), field("tfar", RAY_DTYPE)
        object_id, light_id, primitive_id, t, position, normal = _resolve_hits(
            geom, prim, u, v, tfar, self._faces
        )
        return Hits(
            object_id=object_id,
            light_id=light_id,
            primitive_id=primitive_id,
            t=t,
            position=position,
            normal=normal,
        )

    def occluded(
        self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray, kind: str = "shadow"
    ) -> np.ndarray:
        """Whether anything lies on each ray segment ``origin + t * direction, t in [0, tmax)``.

        Args:
            origins: ``(N, 3)`` ray origins (offset off their surface).
            directions: ``(N, 3)`` directions, not necessarily unit: ``tmax`` is in their units.
            tmax: ``(N,)`` segment ends; a negative value marks a ray that is not cast (it is
                reported unoccluded and not counted).
            kind: the name this batch is counted under.

        Returns:
            ``(N,) bool``.
        """
        if len(origins) == 0:
            return np.zeros(0, bool)
        results = self._run(kind, origins, directions, query="OCCLUDED", dists=tmax)
        blocked = np.concatenate(results) != -1
        # Embree marks an occluded ray with a negative tfar, so skipped rays read as blocked.
        skipped = np.asarray(tmax) < 0
        if skipped.any():
            blocked &= ~skipped
            with self._lock:
                self.rays[kind] -= int(np.count_nonzero(skipped))
        return blocked
