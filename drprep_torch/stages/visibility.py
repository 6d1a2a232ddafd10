"""Multi-view visibility (the paper's step 2): which other cameras see a newly formed point.

A point is offered to every camera but the one it was formed from. The camera takes it when
point, light and camera are on one side of the surface (the point's normal already faces its
light and first camera), the point projects inside the image, the segment to the camera centre
is unoccluded, and the pixel it lands on is free, valid and sees the same object with its own
centre ray. That pixel then holds the point: every pixel serves at most one point. Two new
points landing on one free pixel: the one nearest the pixel centre wins, then the lower id.
"""

from __future__ import annotations

import numpy as np

from ..cameras import Camera
from ..scene import Scene
from ..tracing.worker_rays import WorkerRays, visible_segments
from .formation_kernels import CameraGeometry, NewPoints, PixelBuffers, free_pixels_kernel

#: Visibility rays sent to the workers at most at once, bounding what the landing pixels of a
#: group of cameras hold (about 32 bytes a ray).
QUERY_BLOCK = 1 << 23


def pixel_in_float32(xy: np.ndarray, column: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``(k, 2) float32`` continuous coordinates that still fall in pixel ``(column, row)``:
    a coordinate just below an integer can round up to it in float32 (on the image's far edge
    that is outside the image)."""
    out = xy.astype(np.float32)
    for axis, index in ((0, column), (1, row)):
        low = index.astype(np.float32)
        high = np.nextafter(low + np.float32(1), low)
        out[:, axis] = np.clip(out[:, axis], low, high)
    return out


def claim_pixels(rays: WorkerRays, scene: Scene, cameras: list[int], buffers, new) -> list[dict]:
    """Give each of ``cameras``' free pixels to the new points that camera sees.

    In this process the cameras run in parallel on the tracer's threads, each end to end. With
    workers, the visibility rays of a group of cameras go to them as one batch, between
    finding the landing pixels and taking them here; the pixels taken are the same.

    Args:
        rays: the tracer, and the workers when there are any.
        scene: the scene whose cameras these are.
        cameras: indices of the cameras the points are offered to.
        buffers: every camera's flat hit buffers (``PixelBuffers``); the offered cameras'
            ``owner`` is updated in place.
        new: the points just formed from another camera.

    Returns:
        Per offered camera, the new observations: ``point (k,) int64``, ``camera (k,) int32``,
        ``pixel (k, 2) float32`` (continuous coordinates), ``radiance (k, 3) float32``.
    """
    tracer = rays.tracer
    if rays.geometry is None:

        def claim(c: int) -> dict:
            camera = scene.cameras[c]
            cand, q, xy = landing_pixels(camera, buffers[c], new)
            centre = camera.center.astype(np.float32)[None]
            ok = visible_segments(tracer, new.origin, centre, cand, np.zeros_like(cand))
            return take_pixels(camera, c, buffers[c], new, cand[ok], q[ok], xy[ok])

        return tracer.map(claim, cameras)
    group = max(1, QUERY_BLOCK // max(len(new.ids), 1))
    out = []
    for first in range(0, len(cameras), group):
        out += _claim_on_workers(rays, scene, cameras[first : first + group], buffers, new)
    return out


def _claim_on_workers(rays: WorkerRays, scene: Scene, cameras: list[int], buffers, new):
    """:func:`claim_pixels` with one batch of visibility rays for all ``cameras``."""
    tracer = rays.tracer
    landed = tracer.map(lambda c: landing_pixels(scene.cameras[c], buffers[c], new), cameras)
    counts = [len(cand) for cand, _, _ in landed]
    ends = np.cumsum(counts)
    centres = np.stack([camera.center for camera in scene.cameras]).astype(np.float32)
    clear = rays.visible(
        new.origin,
        centres,
        np.concatenate([cand for cand, _, _ in landed]),
        np.repeat(np.asarray(cameras, np.int64), counts),
    )

    def take(i: int) -> dict:
        cand, q, xy = landed[i]
        ok = clear[ends[i] - counts[i] : ends[i]]
        c = cameras[i]
        return take_pixels(scene.cameras[c], c, buffers[c], new, cand[ok], q[ok], xy[ok])

    return tracer.map(take, range(len(cameras)))


def landing_pixels(
    camera: Camera, dst: PixelBuffers, new: NewPoints
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The new points that would land on a free pixel of ``camera`` were they visible.

    Returns:
        ``cand (k,) int64`` indices into ``new``, the flat pixels ``q (k,) int64`` they land on,
        and their continuous coordinates ``xy (k, 2) float64``.
    """
    geometry = CameraGeometry(
        np.ascontiguousarray(camera.to_world[None], np.float64),
        np.array([[camera.fx, camera.fy, camera.cx, camera.cy]], np.float64),
        int(camera.width),
        int(camera.height),
    )
    xy, landing = free_pixels_kernel(new, geometry, dst)
    cand = np.flatnonzero(landing >= 0)
    return cand, landing[cand], xy[cand]


def take_pixels(
    camera: Camera,
    c: int,
    dst: PixelBuffers,
    new: NewPoints,
    cand: np.ndarray,
    q: np.ndarray,
    xy: np.ndarray,
) -> dict:
    """Camera ``c``'s pixels ``q`` to the visible new points ``cand`` landing on them (in id
    order, with coordinates ``xy``); ``dst.owner`` is updated in place.

    Returns:
        The new observations, as :func:`claim_pixels` gives them.
    """
    if cand.size:
        # Two points on one free pixel: the one nearest the pixel centre wins, then the lower
        # id (a stable sort of candidates already in id order). Only clashing pixels are sorted.
        by_pixel = np.sort(q)
        repeated = by_pixel[1:][by_pixel[1:] == by_pixel[:-1]]
        clash = np.isin(q, repeated)
        if clash.any():
            idx = np.flatnonzero(clash)
            centre = np.stack([q[idx] % camera.width, q[idx] // camera.width], axis=-1) + 0.5
            off_centre = np.sum((xy[idx] - centre) ** 2, axis=1)  # < 0.5: key stays in q
            order = idx[np.argsort(q[idx] + off_centre, kind="stable")]
            first = np.ones(order.size, bool)
            first[1:] = q[order][1:] != q[order][:-1]
            keep = np.sort(np.concatenate([np.flatnonzero(~clash), order[first]]))
            cand, q, xy = cand[keep], q[keep], xy[keep]
        dst.owner[q] = new.ids[cand]
    return {
        "point": new.ids[cand],
        "camera": np.full(cand.size, c, np.int32),
        "pixel": pixel_in_float32(xy, q % camera.width, q // camera.width),
        "radiance": dst.radiance[q],
    }
