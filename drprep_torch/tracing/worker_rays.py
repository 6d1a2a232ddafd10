"""Ray queries on an engine's workers: the scene's geometry shared once, an Embree scene built
once per worker, and large batches of shadow and visibility rays cut into shards.

A shard's answer is the one this process would give for the same rays: Embree answers each
ray alone, and light sampling draws its jitter per block of points, with shards starting on
block boundaries. Batches too small to be worth a round trip stay in this process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from .. import engine as engines
from ..engine import Engine, split
from ..scene import Scene
from .config import LightSamplingConfig, TracingConfig
from .light_geometry import LightGeometry
from .lighting import SHADOW_SHORTEN, direct_illumination, light_block_points, light_geometries
from .raytracing import RayTracer


def geometry_only(scene: Scene) -> Scene:
    """``scene`` without its images: what a worker needs to trace it."""
    return dataclasses.replace(scene, images=[], valid=[], invalid_counts=[])


#: The last geometry a worker saw: its tracer and its lights' sampling layouts.
_WORKER_SCENE: dict[str, tuple[RayTracer, dict[int, LightGeometry]]] = {}


def worker_tracer(geometry: Scene, tracing: TracingConfig) -> RayTracer:
    """The tracer of ``geometry`` on this worker, built the first time a task needs it (a
    worker keeps only the last geometry it saw)."""
    return _worker_scene(geometry, tracing)[0]


def _worker_scene(
    geometry: Scene, tracing: TracingConfig
) -> tuple[RayTracer, dict[int, LightGeometry]]:
    cached = _WORKER_SCENE.get(geometry.geometry_hash)
    if cached is None:
        for old, _ in _WORKER_SCENE.values():
            old.close()
        _WORKER_SCENE.clear()
        cached = (RayTracer(geometry, tracing), light_geometries(geometry.lights))
        _WORKER_SCENE[geometry.geometry_hash] = cached
    return cached


def counted(
    tracer: RayTracer, rays: dict[str, int], seconds: dict[str, float]
) -> tuple[dict[str, int], dict[str, float]]:
    """What ``tracer`` cast and spent in Embree since it held ``rays`` and ``seconds``.

    A worker runs one task at a time (:meth:`~drprep_torch.dask_engine.DaskEngine.local`), so the
    difference is the task's own.
    """
    cast = {k: v - rays.get(k, 0) for k, v in tracer.rays.items() if v != rays.get(k, 0)}
    spent = {
        k: v - seconds.get(k, 0.0)
        for k, v in tracer.embree_seconds.items()
        if v != seconds.get(k, 0.0)
    }
    return cast, spent


class WorkerRays:
    """This process's tracer, and the engine's workers holding the same scene.

    Build it with :meth:`shared`. Its queries give the same answers as the tracer's own; it
    sends a batch to the workers when the engine is remote and the batch is large enough.

    Attributes:
        tracer: this process's tracer; its ray counts and Embree seconds include the workers'.
        engine: where large batches run.
        geometry: the engine's handle of :func:`geometry_only` (``None`` in this process).
    """

    def __init__(
        self, tracer: RayTracer, scene: Scene, engine: Engine, geometry: Any = None
    ) -> None:
        self.tracer = tracer
        self.lights = scene.lights
        self.light_tables = light_geometries(scene.lights)
        self.engine = engine
        self.geometry = geometry
        self.tracing = TracingConfig(chunk_rays=tracer.chunk_rays)

    @classmethod
    @contextlib.contextmanager
    def shared(cls, tracer: RayTracer, scene: Scene, engine: Engine) -> Iterator[WorkerRays]:
        """The scene's geometry on the engine's workers for the block's duration."""
        handle = engine.share(geometry_only(scene)) if engine.remote else None
        try:
            yield cls(tracer, scene, engine, handle)
        finally:
            if handle is not None:
                engine.release(handle)

    def _on_workers(self, count: int) -> bool:
        return self.geometry is not None and count >= engines.SMALLEST_POINT_SHARD

    def add_counts(self, rays: dict[str, int], seconds: dict[str, float]) -> None:
        """Count a task's rays and Embree seconds (:func:`counted`) as this tracer's."""
        for kind, n in rays.items():
            self.tracer.rays[kind] += n
        for kind, s in seconds.items():
            self.tracer.embree_seconds[kind] += s

    def direct_illumination(
        self,
        positions: np.ndarray,
        normals: np.ndarray,
        config: LightSamplingConfig,
        stream: int = 0,
        outline_samples: int = 0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:func:`~drprep_torch.tracing.lighting.direct_illumination` of the scene's lights,
        a shard of whole sampling blocks per task on the workers."""
        n, lights = len(positions), self.lights
        if not self._on_workers(n):
            return direct_illumination(
                self.tracer, positions, normals, lights, config, stream, outline_samples,
                self.light_tables,
            )  # fmt: skip
        block_points = light_block_points(n, lights, config, outline_samples)
        shards = split(math.ceil(n / block_points), self.engine.shards_wanted())
        tasks = [
            (
                first,
                positions[first * block_points : stop * block_points],
                normals[first * block_points : stop * block_points],
            )
            for first, stop in shards
        ]
        visibility = np.empty((n, len(lights)), np.float32)
        irradiance = np.empty((n, len(lights), 3), np.float32)
        for i, (vis, irr, rays, seconds) in self.engine.each(
            illumination_shard,
            tasks,
            self.geometry,
            self.tracing,
            config,
            stream,
            outline_samples,
            block_points,
            name="direct-light",
        ):
            span = slice(shards[i][0] * block_points, shards[i][0] * block_points + len(vis))
            visibility[span], irradiance[span] = vis, irr
            self.add_counts(rays, seconds)
        return visibility, irradiance

    def visible(
        self,
        origins: np.ndarray,
        centers: np.ndarray,
        point: np.ndarray,
        camera: np.ndarray,
    ) -> np.ndarray:
        """Whether camera ``camera[i]``'s centre sees ``origins[point[i]]`` unoccluded.

        Args:
            origins: ``(n, 3) float32`` points, offset off their surface.
            centers: ``(C, 3) float32`` camera centres.
            point, camera: ``(q,)`` int indices of the queries.

        Returns:
            ``(q,) bool``, the segment from point to centre is clear (cast as ``visibility``).
        """
        if not self._on_workers(len(point)):
            return visible_segments(self.tracer, origins, centers, point, camera)
        shared = self.engine.share(origins)
        try:
            shards = split(len(point), self.engine.shards_wanted(), engines.SMALLEST_POINT_SHARD)
            tasks = [(point[a:b], camera[a:b]) for a, b in shards]
            out = np.empty(len(point), bool)
            for i, (clear, rays, seconds) in self.engine.each(
                visibility_shard,
                tasks,
                self.geometry,
                self.tracing,
                shared,
                centers,
                name="visibility",
            ):
                out[shards[i][0] : shards[i][1]] = clear
                self.add_counts(rays, seconds)
        finally:
            self.engine.release(shared)
        return out


def visible_segments(
    tracer: RayTracer,
    origins: np.ndarray,
    centers: np.ndarray,
    point: np.ndarray,
    camera: np.ndarray,
) -> np.ndarray:
    """:meth:`WorkerRays.visible` on ``tracer``."""
    start = origins[point]
    # Unnormalised directions to the camera centre: the segment ends at t = 1.
    segment = centers[camera] - start
    tmax = np.full(len(point), 1.0 - SHADOW_SHORTEN, np.float32)
    return ~tracer.occluded(start, segment, tmax, kind="visibility")


def illumination_shard(
    task: tuple[int, np.ndarray, np.ndarray],
    geometry: Scene,
    tracing: TracingConfig,
    config: LightSamplingConfig,
    stream: int,
    outline_samples: int,
    block_points: int,
) -> tuple:
    """An engine's task: direct illumination of ``task = (first_block, positions, normals)``.

    Returns:
        ``visibility``, ``irradiance``, the rays cast and the Embree seconds by kind.
    """
    first, positions, normals = task
    tracer, tables = _worker_scene(geometry, tracing)
    rays, seconds = dict(tracer.rays), dict(tracer.embree_seconds)
    vis, irr = direct_illumination(
        tracer,
        positions,
        normals,
        geometry.lights,
        config,
        stream,
        outline_samples,
        tables,
        blocks=(block_points, first),
    )
    return (vis, irr, *counted(tracer, rays, seconds))


def visibility_shard(
    task: tuple[np.ndarray, np.ndarray],
    geometry: Scene,
    tracing: TracingConfig,
    origins: np.ndarray,
    centers: np.ndarray,
) -> tuple:
    """An engine's task: :func:`visible_segments` of ``task = (point, camera)``.

    Returns:
        ``(q,) bool``, the rays cast and the Embree seconds by kind.
    """
    tracer = worker_tracer(geometry, tracing)
    rays, seconds = dict(tracer.rays), dict(tracer.embree_seconds)
    clear = visible_segments(tracer, origins, centers, *task)
    return (clear, *counted(tracer, rays, seconds))
