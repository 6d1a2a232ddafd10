"""The primary pass: one ray through every pixel centre of every camera, into hit buffers.

In this process the rows of every camera are tasks on the tracer's threads, each written
straight into the buffers. On a cluster (:mod:`drprep_torch.engine`) each worker traces blocks
of whole cameras with its own Embree scene, built once per worker from the scene's geometry, and
sends the hits back; each block is written into the buffers as it arrives. A ray's hit is
Embree's answer for that ray alone, so both give the same buffers bit for bit.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..cameras import Camera
from ..engine import Engine, split
from ..scene import Scene
from .config import TracingConfig
from .raytracing import RayTracer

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


def trace_cameras(tracer: RayTracer, scene: Scene, buffers: list, engine: Engine) -> None:
    """Fill every camera's ``object_id``, ``primitive_id``, ``position`` and ``normal``.

    Args:
        tracer: this process's tracer (its ray counts include the workers' rays).
        buffers: a ``PixelBuffers`` per camera, allocated.
        engine: where the cameras are traced.
    """
    if engine.remote:
        _trace_on_workers(tracer, scene, buffers, engine)
        return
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


def _trace_on_workers(tracer: RayTracer, scene: Scene, buffers: list, engine: Engine) -> None:
    cameras = scene.cameras
    pixels = sum(c.width * c.height for c in cameras)
    count = max(engine.shards_wanted(), math.ceil(pixels / BLOCK_PIXELS))
    geometry = engine.share(dataclasses.replace(scene, images=[], valid=[], invalid_counts=[]))
    config = TracingConfig(chunk_rays=tracer.chunk_rays)
    blocks = split(len(cameras), count)
    try:
        for index, (hits, rays, seconds) in engine.each(
            primary_block, blocks, geometry, config, name="primary"
        ):
            for c, camera_hits in zip(range(*blocks[index]), hits, strict=True):
                _write(buffers[c], slice(None), camera_hits)
            tracer.rays["primary"] += rays
            tracer.embree_seconds["primary"] += seconds
    finally:
        engine.release(geometry)


_TRACERS: dict[str, RayTracer] = {}


def primary_block(
    block: tuple[int, int], geometry: Scene, tracing: TracingConfig
) -> tuple[list[tuple[np.ndarray, ...]], int, float]:
    """The hits of cameras ``block = (first, stop)``: an engine's task, run on a worker.

    The worker keeps the Embree scene of the last geometry it saw, so a run builds it once per
    worker.

    Returns:
        Per camera, :func:`trace_rows`' four arrays over all its pixels; the rays cast; the
        seconds spent in Embree.
    """
    tracer = _TRACERS.get(geometry.geometry_hash)
    if tracer is None:
        for old in _TRACERS.values():
            old.close()
        _TRACERS.clear()
        tracer = _TRACERS[geometry.geometry_hash] = RayTracer(geometry, tracing)
    rays, seconds = tracer.rays["primary"], tracer.embree_seconds["primary"]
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
    return out, tracer.rays["primary"] - rays, tracer.embree_seconds["primary"] - seconds
