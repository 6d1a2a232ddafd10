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
from ..tracing.lighting import SHADOW_SHORTEN
from ..tracing.raytracing import RayTracer
from .formation_kernels import CameraGeometry, NewPoints, PixelBuffers, free_pixels_kernel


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


def claim_pixels(
    tracer: RayTracer, camera: Camera, c: int, dst: PixelBuffers, new: NewPoints
) -> dict:
    """Give camera ``c``'s free pixels to the new points that it sees.

    Args:
        tracer: the scene's ray tracer.
        camera: the camera the points are offered to, index ``c``.
        dst: that camera's flat hit buffers (``owner``, ``valid``, ``object_id``,
            ``radiance``); ``dst.owner`` is updated in place.
        new: the points just formed from another camera.

    Returns:
        The new observations: ``point (k,) int64``, ``camera (k,) int32``,
        ``pixel (k, 2) float32`` (continuous coordinates), ``radiance (k, 3) float32``.
    """
    geometry = CameraGeometry(
        np.ascontiguousarray(camera.to_world[None], np.float64),
        np.array([[camera.fx, camera.fy, camera.cx, camera.cy]], np.float64),
        int(camera.width),
        int(camera.height),
    )
    xy, landing = free_pixels_kernel(new, geometry, dst)
    cand = np.flatnonzero(landing >= 0)
    q = landing[cand]
    if cand.size:
        # Unnormalised directions to the camera centre: the segment ends at t = 1.
        seg = camera.center.astype(np.float32) - new.origin[cand]
        tmax = np.full(cand.size, 1.0 - SHADOW_SHORTEN, np.float32)
        visible = ~tracer.occluded(new.origin[cand], seg, tmax, kind="visibility")
        cand, q = cand[visible], q[visible]
    if cand.size:
        # Two points on one free pixel: the one nearest the pixel centre wins, then the lower
        # id (a stable sort of candidates already in id order). Only clashing pixels are sorted.
        by_pixel = np.sort(q)
        repeated = by_pixel[1:][by_pixel[1:] == by_pixel[:-1]]
        clash = np.isin(q, repeated)
        if clash.any():
            idx = np.flatnonzero(clash)
            centre = np.stack([q[idx] % camera.width, q[idx] // camera.width], axis=-1) + 0.5
            off_centre = np.sum((xy[cand[idx]] - centre) ** 2, axis=1)  # < 0.5: key stays in q
            order = idx[np.argsort(q[idx] + off_centre, kind="stable")]
            first = np.ones(order.size, bool)
            first[1:] = q[order][1:] != q[order][:-1]
            keep = np.sort(np.concatenate([np.flatnonzero(~clash), order[first]]))
            cand, q = cand[keep], q[keep]
        dst.owner[q] = new.ids[cand]
    return {
        "point": new.ids[cand],
        "camera": np.full(cand.size, c, np.int32),
        "pixel": pixel_in_float32(xy[cand], q % camera.width, q // camera.width),
        "radiance": dst.radiance[q],
    }
