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

from dataclasses import dataclass

import numpy as np
import torch

from ..points import DRPoints
from ..scene import AreaLight, Scene
from ..tracing.raytracing import RayTracer
from . import pixel_kernels
from .mixed_pixels import MixedPixelConfig, mixed_pixel_mask
from .neighbourhoods import (
    MAX_FOOTPRINT_STRETCH,
    NeighbourTables,
    SharedTables,
)


def _surface_kinds(points: DRPoints) -> list[str]:
    surfaces = points.info.get("surfaces", {})
    return [surfaces.get(name, {}).get("kind", "plain") for name in points.object_names]


def own_view_objects(points: DRPoints) -> np.ndarray:
    """``(objects,) bool`` the objects whose sub-samples read only their own camera: those the
    per-view stage found view-dependent (``info["surfaces"]``), which another camera sees with
    another gloss."""
    return np.array([kind == "view-dependent" for kind in _surface_kinds(points)], dtype=bool)


def blended_objects(points: DRPoints) -> torch.Tensor:
    """``(objects,) bool`` the objects whose mixed observations are blended here: all but the
    textured ones, whose mixed observations keep the per-view stage's aligned estimate
    (another camera's nearest pixel shows another texel; on the textured fixture the blend
    left the mixed pixels' relMSE 1.3x the aligned estimate's, and above the noisy input's on
    one camera)."""
    kinds = _surface_kinds(points)
    return torch.tensor([kind != "textured" for kind in kinds], dtype=torch.bool)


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
    tables: SharedTables | None = None,
) -> DRPoints:
    """Replace ``obs_denoised`` of mixed observations (highlights and textured objects'
    excepted, :func:`blended_objects`) by the blend of their surfaces' denoised values.

    Args:
        points: denoised DRPoints with ``obs_mixed`` set.
        scene: the scene they were made from (its geometry is traced again).
        samples: sub-pixel rays per mixed pixel (:func:`subpixel_pattern`).
        mixed_config: the mixed-pixel test ``obs_mixed`` was made with; it also judges the
            window pixels that hold no observation.
        tables: the neighbourhood tables (their observation map), shared with earlier stages.
    """
    points.require_views("the mixed-pixel blend")
    blended = blended_objects(points).to(points.device)[points.object_id.long()][points.obs_point]
    chosen = points.obs_mixed & (points.obs_highlight == 0) & blended
    targets = torch.nonzero(chosen).squeeze(1)
    if targets.numel() == 0:
        return points
    denoised = points.obs_denoised.clone()
    sub = subpixel_pattern(samples)  # (S, 2)
    lookup = _OtherCameras.of(points, (tables or SharedTables())(points))
    own_view = own_view_objects(points)
    with RayTracer(scene) as tracer:
        for c, camera in enumerate(scene.cameras):
            index, _ = points.pixels_of(c)
            mine = index[chosen[index]]
            if mine.numel() == 0:
                continue
            image = points.paint(c, points.obs_denoised, points.views[c].radiance.clone())
            xy = points.obs_pixel[mine].floor().numpy().astype(np.float64)
            pixels = (xy[:, None, :] + sub[None]).reshape(-1, 2)
            origins, directions = camera.rays(pixels)
            hits = tracer.intersect(origins, directions, kind="mixed")
            values = _window_values(
                points,
                scene,
                c,
                image,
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
            other, seen = lookup.values(points, c, mine, hits, len(sub))
            seen &= ~own_view[np.maximum(hits.object_id, 0)] | (hits.object_id < 0)
            values = np.where(seen[..., None], other, values).reshape(len(xy), len(sub), 3)
            denoised[mine] = torch.from_numpy(values.mean(axis=1).astype(np.float32))
    return points.replace(obs_denoised=denoised)


#: Other cameras asked for a sub-sample's value: every camera up to this many, else the ones
#: that see the observation's point with the smallest footprint.
MAX_OTHER_CAMERAS = 8


@dataclass
class _OtherCameras:
    """The tables the other-camera lookup reads (the observation map and the cameras)."""

    obs_map: np.ndarray
    cam_offset: np.ndarray
    rotation: np.ndarray
    centre: np.ndarray
    intrinsics: np.ndarray
    width: np.ndarray
    height: np.ndarray
    visit: torch.Tensor

    @classmethod
    def of(cls, points: DRPoints, tables: NeighbourTables) -> _OtherCameras:
        to_world = points.camera_to_world.double().numpy()
        return cls(
            obs_map=tables.obs_map.numpy(),
            cam_offset=tables.cam_offset.numpy(),
            rotation=np.ascontiguousarray(to_world[:, :3, :3]),
            centre=np.ascontiguousarray(to_world[:, :3, 3]),
            intrinsics=points.intrinsics.double().numpy(),
            width=tables.cam_width.numpy(),
            height=tables.cam_height.numpy(),
            visit=tables.visit,
        )

    def candidates(self, points: DRPoints, observations: torch.Tensor) -> np.ndarray:
        """``(n, K) int32`` the cameras asked for each observation's sub-samples, -1 padded."""
        cameras = len(points.camera_names)
        if cameras <= MAX_OTHER_CAMERAS:
            return np.tile(np.arange(cameras, dtype=np.int32), (len(observations), 1))
        point = points.obs_point[observations]
        first, stop = points.obs_offsets[point], points.obs_offsets[point + 1]
        slot = first[:, None] + torch.arange(MAX_OTHER_CAMERAS)[None]
        inside = slot < stop[:, None]
        camera = points.obs_camera[self.visit[torch.where(inside, slot, first[:, None])]]
        return torch.where(inside, camera, -1).int().numpy()

    def values(self, points: DRPoints, c: int, observations: torch.Tensor, hits, samples: int):
        """``(R, 3)`` the view-cosine-weighted mean of the denoised pixels of other cameras that
        see each hit's surface spot, and ``(R,) bool`` where at least one does."""
        rows = np.repeat(np.arange(len(observations), dtype=np.int64), samples)
        total, weight = pixel_kernels.other_camera_values(
            np.ascontiguousarray(hits.position, np.float64),
            hits.object_id.astype(np.int32),
            np.ascontiguousarray(hits.normal, np.float32),
            rows,
            self.candidates(points, observations),
            c,
            self.rotation,
            self.centre,
            self.intrinsics,
            self.width,
            self.height,
            self.cam_offset,
            self.obs_map,
            points.obs_point.numpy(),
            points.object_id.numpy(),
            points.position.numpy(),
            points.normal.numpy(),
            points.obs_denoised.numpy(),
            _SAME_FACE_COS,
            MAX_FOOTPRINT_STRETCH,
        )
        seen = weight > 0
        return total / np.where(seen, weight, 1.0)[:, None], seen


def _window_values(points, scene, c, image, xy, sub, hits, directions, observed, mixed_config):
    """``(n * S, 3)`` each sub-sample's value from camera ``c``'s own window
    (:func:`pixel_kernels.window_values`)."""
    view = points.views[c]
    # Pixels without an observation have no obs_mixed flag: the geometric test decides there.
    mixed_image = points.paint(c, points.obs_mixed, mixed_pixel_mask(view, mixed_config))
    # A pixel shows its observation's point, which at a crease seen edge-on may lie on the
    # other face than the pixel's centre ray: the face test reads the point's normal there.
    index, pixel = points.pixels_of(c)
    shown = view.normal.clone()
    shown.view(-1, 3)[pixel] = points.normal[points.obs_point[index]]
    radiance = np.zeros((len(scene.lights), 3))
    two_sided = np.zeros(len(scene.lights), bool)
    for i, light in enumerate(scene.lights):
        if isinstance(light, AreaLight):
            radiance[i], two_sided[i] = light.radiance, light.two_sided
    return pixel_kernels.window_values(
        xy.astype(np.int64),
        np.ascontiguousarray(sub, np.float64),
        hits.object_id.astype(np.int32),
        hits.light_id.astype(np.int32),
        np.ascontiguousarray(hits.normal, np.float32),
        np.ascontiguousarray(directions, np.float64),
        np.ascontiguousarray(observed.numpy(), np.float32),
        view.object_id.numpy(),
        view.valid.numpy(),
        np.ascontiguousarray(shown.numpy(), np.float32),
        np.ascontiguousarray(image.numpy(), np.float32),
        mixed_image.numpy(),
        radiance,
        two_sided,
        _SAME_FACE_COS,
        _MIXED_PENALTY,
    )


class ReconstructMixed:
    """Transform: :func:`reconstruct_mixed` for a scene."""

    def __init__(
        self,
        scene: Scene,
        samples: int = SUBPIXEL_SAMPLES,
        mixed_config: MixedPixelConfig | None = None,
        tables: SharedTables | None = None,
    ) -> None:
        self.scene = scene
        self.samples = samples
        self.mixed_config = mixed_config
        self.tables = tables

    def __call__(self, points: DRPoints) -> DRPoints:
        return reconstruct_mixed(points, self.scene, self.samples, self.mixed_config, self.tables)

    def __repr__(self) -> str:
        return f"ReconstructMixed(samples={self.samples})"
