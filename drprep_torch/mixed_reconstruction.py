"""Denoised values for mixed observations, as a box-filtered pixel sees its surfaces.

A mixed pixel's clean value is a blend of the surfaces its footprint covers. Sub-pixel rays
find which surfaces those are, and where. Each sub-sample takes the denoised pixel of the other
cameras that see its surface spot (weighted by their view cosine): at grazing angles a pixel's
footprint stretches along the view, where its own camera cannot resolve it. Where no other
camera sees the spot, the nearest pixel of the 3x3 window that holds a point of the same object
lends its value (an unmixed one first); a sub-sample on a light takes the light's radiance, on
nothing zero, and on a surface nobody denoised (an unlit one) the pixel's observed radiance.
The mean over the sub-samples is the mixed observation's value.
"""

from __future__ import annotations

import numpy as np
import torch

from .denoising import denoised_images
from .mixed_pixels import MixedPixelConfig, mixed_pixel_mask
from .points import DRPoints
from .raytracing import HIT_LIGHT, HIT_NONE, RayTracer
from .scene import AreaLight, Scene

#: Sub-pixel rays per mixed pixel.
SUBPIXEL_SAMPLES = 16
#: A mixed window pixel is chosen only when no unmixed one sees the sub-sample's object.
_MIXED_PENALTY = 10.0
#: Normals closer than the mixed-pixel crease angle (30 deg) are on the same face.
_SAME_FACE_COS = float(np.cos(np.radians(30.0)))


def subpixel_pattern(samples: int = SUBPIXEL_SAMPLES) -> np.ndarray:
    """``(samples, 2)`` offsets in ``[0, 1)^2`` of a pixel: the Hammersley set.

    Every row and every column of ``samples`` strata holds one sample. A square grid would put
    only ``sqrt(samples)`` distinct positions across an axis-aligned edge, and every pixel along
    such an edge would then round its coverage the same way (a bias, not noise).
    """
    i = np.arange(samples, dtype=np.uint64)
    bits = np.zeros(samples, dtype=np.float64)
    scale, rest = 0.5, i.copy()
    while rest.any():
        bits += scale * (rest & 1)
        rest >>= np.uint64(1)
        scale *= 0.5
    return np.stack([(i + 0.5) / samples, bits + 0.5 / samples], axis=1)


def reconstruct_mixed(
    points: DRPoints,
    scene: Scene,
    samples: int = SUBPIXEL_SAMPLES,
    mixed_config: MixedPixelConfig | None = None,
) -> DRPoints:
    """Replace ``obs_denoised`` of mixed observations (highlights excepted) by the blend of
    their surfaces' denoised values.

    Args:
        points: denoised DRPoints with ``obs_mixed`` set.
        scene: the scene they were made from (its geometry is traced again).
        samples: sub-pixel rays per mixed pixel (:func:`subpixel_pattern`).
        mixed_config: the mixed-pixel test ``obs_mixed`` was made with; it also judges the
            window pixels that hold no observation.
    """
    targets = torch.nonzero(points.obs_mixed & (points.obs_highlight == 0)).squeeze(1)
    if targets.numel() == 0:
        return points
    denoised = points.obs_denoised.clone()
    images = denoised_images(points)
    sub = subpixel_pattern(samples)  # (S, 2)
    with RayTracer(scene) as tracer:
        for c, camera in enumerate(scene.cameras):
            index, _, _ = points.observations_in(c)
            mine = index[points.obs_mixed[index] & (points.obs_highlight[index] == 0)]
            if mine.numel() == 0:
                continue
            xy = points.obs_pixel[mine].floor().numpy().astype(np.float64)
            pixels = (xy[:, None, :] + sub[None]).reshape(-1, 2)
            origins, directions = camera.rays(pixels)
            hits = tracer.intersect(origins, directions, kind="mixed")
            values = _window_values(
                points,
                scene,
                c,
                images[c],
                xy,
                sub,
                hits,
                directions,
                points.obs_radiance[mine],
                mixed_config,
            )
            # Where another camera sees a sub-sample's surface spot, its denoised pixel there
            # is the better value: at grazing angles this camera's window cannot resolve the
            # footprint's length along the view.
            other, seen = _other_camera_values(points, scene, c, images, hits)
            values = np.where(seen[..., None], other, values).reshape(len(xy), len(sub), 3)
            denoised[mine] = torch.from_numpy(values.mean(axis=1).astype(np.float32))
    return points.replace(obs_denoised=denoised)


def _window_values(points, scene, c, image, xy, sub, hits, directions, observed, mixed_config):
    view = points.views[c]
    h, w = view.shape
    n, s = len(xy), len(sub)
    dy, dx = np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij")
    col = np.clip(xy[:, 0:1].astype(int) + dx.reshape(1, -1), 0, w - 1)  # (n, 9)
    row = np.clip(xy[:, 1:2].astype(int) + dy.reshape(1, -1), 0, h - 1)
    # Pixels without an observation have no obs_mixed flag: the geometric test decides there.
    mixed_image = points.paint(c, points.obs_mixed, mixed_pixel_mask(view, mixed_config)).numpy()
    window_value = image.numpy()[row, col]  # (n, 9, 3)
    sub_object = hits.object_id.reshape(n, s)
    # Distance of each sub-sample to each window pixel's centre, in pixels.
    sub_xy = sub[None, :, :] - 0.5  # relative to the pixel centre
    centre = np.stack([dx.reshape(-1), dy.reshape(-1)], -1)  # (9, 2)
    distance = np.linalg.norm(sub_xy[:, :, None, :] - centre[None, None], axis=-1)  # (1, s, 9)
    score = distance + _MIXED_PENALTY * mixed_image[row, col][:, None, :]
    # A window pixel lends its value to a sub-sample on the same face: same object, and a
    # normal within the crease angle (the two faces of a box edge differ in light). Pixels
    # without a point are unlit and lend their observed radiance, which is what they output.
    cos = np.einsum("nsd,nwd->nsw", hits.normal.reshape(n, s, 3), view.normal.numpy()[row, col])
    same_face = np.abs(cos) > _SAME_FACE_COS
    match = (
        (view.object_id.numpy()[row, col][:, None, :] == sub_object[:, :, None])
        & view.valid.numpy()[row, col][:, None, :]
        & same_face
    )
    score = np.where(match, score, np.inf)
    chosen = score.argmin(axis=2)  # (n, s)
    found = np.isfinite(score.min(axis=2))
    value = np.take_along_axis(window_value, chosen[..., None], axis=1)  # (n, s, 3)
    fallback = np.broadcast_to(observed.numpy()[:, None, :], value.shape).copy()
    fallback[sub_object == HIT_NONE] = 0.0
    light = sub_object == HIT_LIGHT
    if light.any():
        light_id = hits.light_id.reshape(n, s)
        facing = (hits.normal.reshape(n, s, 3) * directions.reshape(n, s, 3)).sum(-1) < 0
        for i, source in enumerate(scene.lights):
            if isinstance(source, AreaLight):
                lit = light & (light_id == i) & (facing | source.two_sided)
                fallback[lit] = source.radiance
                fallback[light & (light_id == i) & ~lit] = 0.0
    value = np.where((found & (sub_object >= 0))[..., None], value, fallback)
    return value.reshape(n * s, 3)


def _other_camera_values(points, scene, c, images, hits):
    """``(R, 3)`` the view-cosine-weighted mean of the denoised pixels of other cameras that
    see each hit's surface spot (held pixel, same face, surface within two of its pixel
    footprints), and ``(R,) bool`` where at least one does."""
    position = hits.position.astype(np.float64)
    total = np.zeros((len(position), 3))
    weight = np.zeros(len(position))
    for k, camera in enumerate(scene.cameras):
        if k == c:
            continue
        view = points.views[k]
        xy, depth = camera.project(position)
        h, w = view.shape
        inside = (depth > 0) & (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
        col = np.clip(np.floor(xy[:, 0]).astype(int), 0, w - 1)
        row = np.clip(np.floor(xy[:, 1]).astype(int), 0, h - 1)
        owner = view.point.numpy()[row, col]
        same = view.object_id.numpy()[row, col] == hits.object_id
        surface = view.position.numpy()[row, col]
        near = np.linalg.norm(surface - position, axis=1) < 2.0 * np.maximum(depth, 0) / camera.fx
        normal = view.normal.numpy()[row, col]
        same &= np.abs(np.sum(normal * hits.normal, axis=1)) > _SAME_FACE_COS
        to_camera = camera.center - position
        cos = np.sum(normal * to_camera, axis=1) / np.linalg.norm(to_camera, axis=1)
        ok = inside & (owner >= 0) & same & near & (hits.object_id >= 0) & (cos > 0)
        wk = np.where(ok, cos, 0.0)
        total += wk[:, None] * images[k].numpy()[row, col]
        weight += wk
    seen = weight > 0
    return total / np.where(seen, weight, 1.0)[:, None], seen


class ReconstructMixed:
    """Transform: :func:`reconstruct_mixed` for a scene."""

    def __init__(
        self,
        scene: Scene,
        samples: int = SUBPIXEL_SAMPLES,
        mixed_config: MixedPixelConfig | None = None,
    ) -> None:
        self.scene = scene
        self.samples = samples
        self.mixed_config = mixed_config

    def __call__(self, points: DRPoints) -> DRPoints:
        return reconstruct_mixed(points, self.scene, self.samples, self.mixed_config)

    def __repr__(self) -> str:
        return f"ReconstructMixed(samples={self.samples})"
