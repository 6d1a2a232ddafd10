"""The primary pass: one ray through every pixel centre of every camera, into hit buffers.

In this process the rows of every camera are tasks on the tracer's threads, each written
straight into the buffers. On a cluster (:mod:`drprep_torch.engine`) each worker traces blocks
of whole cameras with its own Embree scene, built once per worker from the scene's geometry, and
sends the hits back; each block is written into the buffers as it arrives. A ray's hit is
Embree's answer for that ray alone, so both give the same buffers bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from ..cameras import Camera
from ..engine import split
from ..scene import Scene
from .config import TracingConfig
from .raytracing import RayTracer
from .worker_rays import WorkerRays, counted, worker_tracer

#: Pixels per primary-ray task on the tracer's threads.
TASK_PIXELS = 1 << 15
#: Most pixels in one block of cameras sent to a worker: what a block's hits (32 bytes a
#: pixel) hold in flight, about 256 MB.
BLOCK_PIXELS = 1 << 23


def trace_rows(tracer: RayTracer, camera: Camera, rows: slice) -> tuple[np.ndarray, ...]:
    """The hits of the pixel centres of ``rows``, normals turned to face the camera.

    Returns:
        ``object_id: (n,) int32``, ``primitive_id: (n,) int32``, ``position: (n, 3) float32``
        and ``normal: (n, 3) float32``, ``n = len(rows) * camera.width``.
    """
    origins, directions = camera.rays(camera.pixel_centers(rows))
    hits = tracer.intersect(origins, directions, kind="primary")
    facing = np.sum(hits.normal * directions, axis=1) > 0
    hits.normal[facing] *= -1
    return hits.object_id, hits.primitive_id, hits.position, hits.normal


def _write(buffer, span: slice, hits: tuple[np.ndarray, ...]) -> None:
    buffer.object_id[span], buffer.primitive_id[span] = hits[0], hits[1]
    buffer.position[span], buffer.normal[span] = hits[2], hits[3]


def trace_cameras(rays: WorkerRays, scene: Scene, buffers: list) -> None:
    """Fill every camera's ``object_id``, ``primitive_id``, ``position`` and ``normal``.

    Args:
        rays: this process's tracer (its ray counts include the workers' rays), and the
            workers, when its engine is remote.
        buffers: a ``PixelBuffers`` per camera, allocated.
    """
    if rays.geometry is not None:
        _trace_on_workers(rays, scene, buffers)
        return
    tracer = rays.tracer
    tasks = []
    for c, camera in enumerate(scene.cameras):
        rows = max(1, min(tracer.chunk_rays, TASK_PIXELS) // camera.width)
        tasks += [
            (c, slice(r, min(r + rows, camera.height))) for r in range(0, camera.height, rows)
        ]

    def trace(task: tuple[int, slice]) -> None:
        c, rows = task
        camera = scene.cameras[c]
        span = slice(rows.start * camera.width, rows.stop * camera.width)
        _write(buffers[c], span, trace_rows(tracer, camera, rows))

    tracer.map(trace, tasks)


def _trace_on_workers(rays: WorkerRays, scene: Scene, buffers: list) -> None:
    cameras = scene.cameras
    pixels = sum(c.width * c.height for c in cameras)
    count = max(rays.engine.shards_wanted(), math.ceil(pixels / BLOCK_PIXELS))
    blocks = split(len(cameras), count)
    for index, (hits, cast, seconds) in rays.engine.each(
        primary_block, blocks, rays.geometry, rays.tracing, name="primary"
    ):
        for c, camera_hits in zip(range(*blocks[index]), hits, strict=True):
            _write(buffers[c], slice(None), camera_hits)
        rays.add_counts(cast, seconds)


def primary_block(
    block: tuple[int, int], geometry: Scene, tracing: TracingConfig
) -> tuple[list[tuple[np.ndarray, ...]], dict[str, int], dict[str, float]]:
    """The hits of cameras ``block = (first, stop)``: an engine's task, run on a worker.

    Returns:
        Per camera, :func:`trace_rows`' four arrays over all its pixels; the rays cast and the
        seconds spent in Embree, by kind (:func:`~.worker_rays.counted`).
    """
    tracer = worker_tracer(geometry, tracing)
    rays, seconds = dict(tracer.rays), dict(tracer.embree_seconds)
    out = []
    for camera in geometry.cameras[block[0] : block[1]]:
        rows = max(1, tracer.chunk_rays // camera.width)
        parts = tracer.map(
            lambda r, camera=camera, rows=rows: trace_rows(
                tracer, camera, slice(r, min(r + rows, camera.height))
            ),
            range(0, camera.height, rows),
        )
        out.append(tuple(np.concatenate(field) for field in zip(*parts, strict=True)))
    cast, spent = counted(tracer, rays, seconds)
    return out, cast, spent
