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

from .. import spill
from ..cameras import SUBPIXEL_SAMPLES, subpixel_pattern
from ..errors import is_count, is_real, require
from ..points import DRPoints
from ..points_info import TEXTURED, VIEW_DEPENDENT
from ..projection import MAX_FOOTPRINT_STRETCH, CameraArrays
from ..scene import AreaLight, Scene
from ..tracing.config import TracingConfig
from ..tracing.raytracing import RayTracer
from .mixed_pixels import MixedPixelConfig, mixed_pixel_mask
from .neighbourhoods import NeighbourTables, SharedTables
from .pixel_kernels import (
    AreaLightValues,
    HeldObservations,
    OwnView,
    SubSampleHits,
    other_camera_values_kernel,
    window_values_kernel,
)


@dataclass(frozen=True)
class MixedReconstructionConfig:
    """How a mixed pixel's surfaces are found and valued.

    Attributes:
        samples: sub-pixel rays per mixed pixel (:func:`drprep_torch.cameras.subpixel_pattern`).
        max_other_cameras: other cameras asked for a sub-sample's value: every camera up to
            this many, else the ones that see the observation's point with the smallest
            footprint.
        mixed_penalty: pixels of distance added to a mixed window pixel, so it lends its value
            only where no unmixed one sees the sub-sample's object.
    """

    samples: int = SUBPIXEL_SAMPLES
    max_other_cameras: int = 8
    mixed_penalty: float = 10.0

    def __post_init__(self) -> None:
        require(is_count(self.samples) and self.samples >= 1, "samples", ">= 1", self.samples)
        most = self.max_other_cameras
        require(is_count(most) and most >= 1, "max_other_cameras", "an integer >= 1", most)
        penalty = self.mixed_penalty
        require(is_real(penalty) and penalty >= 0, "mixed_penalty", ">= 0", penalty)


def _surface_kinds(points: DRPoints) -> list[str]:
    return [points.info.surface_kind(name) for name in points.object_names]


def own_view_objects(points: DRPoints) -> np.ndarray:
    """``(objects,) bool`` the objects whose sub-samples read only their own camera: those the
    per-view stage found view-dependent (``info.surfaces``), which another camera sees with
    another gloss."""
    return np.array([kind == VIEW_DEPENDENT for kind in _surface_kinds(points)], dtype=bool)


def blended_objects(points: DRPoints) -> torch.Tensor:
    """``(objects,) bool`` the objects whose mixed observations are blended here: all but the
    textured ones, whose mixed observations keep the per-view stage's aligned estimate
    (another camera's nearest pixel shows another texel; on the textured fixture the blend
    left the mixed pixels' relMSE 1.3x the aligned estimate's, and above the noisy input's on
    one camera)."""
    kinds = _surface_kinds(points)
    return torch.tensor([kind != TEXTURED for kind in kinds], dtype=torch.bool)


def reconstruct_mixed(
    points: DRPoints,
    scene: Scene,
    config: MixedReconstructionConfig | None = None,
    tables: SharedTables | None = None,
    tracing: TracingConfig | None = None,
    mixed: MixedPixelConfig | None = None,
) -> DRPoints:
    """Replace ``obs_denoised`` of mixed observations (highlights and textured objects'
    excepted, :func:`blended_objects`) by the blend of their surfaces' denoised values.

    Args:
        points: denoised DRPoints with ``obs_mixed`` set.
        scene: the scene they were made from (its geometry is traced again).
        config: sub-pixel rays, the cameras asked, the mixed penalty (defaults documented
            on :class:`MixedReconstructionConfig`).
        tables: the neighbourhood tables (their observation map), shared with earlier stages.
        tracing: rays per Embree call and threads.
        mixed: the mixed-pixel test ``obs_mixed`` was made with; it also judges the window
            pixels that hold no observation, and its crease angle tells two faces apart.
    """
    config = config or MixedReconstructionConfig()
    mixed = mixed or MixedPixelConfig()
    points.require_views("the mixed-pixel blend")
    blended = blended_objects(points).to(points.device)[points.object_id.long()][points.obs_point]
    chosen = points.obs_mixed & (points.obs_highlight == 0) & blended
    targets = torch.nonzero(chosen).squeeze(1)
    if targets.numel() == 0:
        return points
    denoised = spill.clone(points.obs_denoised)
    sub = subpixel_pattern(config.samples)  # (S, 2)
    lookup = _OtherCameras.of(points, (tables or SharedTables())(points), config, mixed)
    own_view = own_view_objects(points)
    with RayTracer(scene, tracing) as tracer:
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
            sub_hits = SubSampleHits(
                position=np.ascontiguousarray(hits.position, np.float64),
                object_id=hits.object_id.astype(np.int32),
                light_id=hits.light_id.astype(np.int32),
                normal=np.ascontiguousarray(hits.normal, np.float32),
                direction=np.ascontiguousarray(directions, np.float64),
                row=np.repeat(np.arange(len(mine), dtype=np.int64), len(sub)),
            )
            observed = points.obs_radiance[mine]
            values = _window_values(
                points, scene, c, image, xy, sub, sub_hits, observed, config, mixed
            )
            # Where another camera sees a sub-sample's surface spot, its denoised pixel there
            # is the better value: at grazing angles this camera's window cannot resolve the
            # footprint's length along the view.
            other, seen = lookup.values(points, c, mine, sub_hits)
            seen &= ~own_view[np.maximum(hits.object_id, 0)] | (hits.object_id < 0)
            values = np.where(seen[..., None], other, values).reshape(len(xy), len(sub), 3)
            denoised[mine] = torch.from_numpy(values.mean(axis=1).astype(np.float32))
    return points.replace(obs_denoised=denoised)


@dataclass
class _OtherCameras:
    """The tables the other-camera lookup reads (the observation map and the cameras)."""

    cameras: CameraArrays
    obs_map: np.ndarray
    cam_offset: np.ndarray
    width: np.ndarray
    height: np.ndarray
    visit: torch.Tensor
    config: MixedReconstructionConfig
    mixed: MixedPixelConfig

    @classmethod
    def of(
        cls,
        points: DRPoints,
        tables: NeighbourTables,
        config: MixedReconstructionConfig,
        mixed: MixedPixelConfig,
    ) -> _OtherCameras:
        return cls(
            cameras=CameraArrays.of(points.camera_to_world, points.intrinsics, np.float64),
            obs_map=tables.obs_map.numpy(),
            cam_offset=tables.cam_offset.numpy(),
            width=tables.cam_width.numpy(),
            height=tables.cam_height.numpy(),
            visit=tables.visit,
            config=config,
            mixed=mixed,
        )

    def candidates(self, points: DRPoints, observations: torch.Tensor) -> np.ndarray:
        """``(n, K) int32`` the cameras asked for each observation's sub-samples, -1 padded."""
        cameras, most = len(points.camera_names), self.config.max_other_cameras
        if cameras <= most:
            return np.tile(np.arange(cameras, dtype=np.int32), (len(observations), 1))
        point = points.obs_point[observations]
        first, stop = points.obs_offsets[point], points.obs_offsets[point + 1]
        slot = first[:, None] + torch.arange(most)[None]
        inside = slot < stop[:, None]
        camera = points.obs_camera[self.visit[torch.where(inside, slot, first[:, None])]]
        return torch.where(inside, camera, -1).int().numpy()

    def values(
        self, points: DRPoints, c: int, observations: torch.Tensor, hits: SubSampleHits
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(R, 3)`` the view-cosine-weighted mean of the denoised pixels of other cameras that
        see each hit's surface spot, and ``(R,) bool`` where at least one does."""
        held = HeldObservations(
            obs_map=self.obs_map,
            cam_offset=self.cam_offset,
            cam_width=self.width,
            cam_height=self.height,
            obs_point=points.obs_point.numpy(),
            obs_value=points.obs_denoised.numpy(),
            object_id=points.object_id.numpy(),
            position=points.position.numpy(),
            normal=points.normal.numpy(),
        )
        total, weight = other_camera_values_kernel(
            hits,
            self.candidates(points, observations),
            c,
            self.cameras,
            held,
            self.mixed.cos_crease,
            MAX_FOOTPRINT_STRETCH,
        )
        seen = weight > 0
        return total / np.where(seen, weight, 1.0)[:, None], seen


def _window_values(points, scene, c, image, xy, sub, hits, observed, config, mixed):
    """``(n * S, 3)`` each sub-sample's value from camera ``c``'s own window
    (:func:`.pixel_kernels.window_values_kernel`)."""
    view = points.views[c]
    # Pixels without an observation have no obs_mixed flag: the geometric test decides there.
    mixed_image = points.paint(c, points.obs_mixed, mixed_pixel_mask(view, mixed))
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
    own = OwnView(
        object_id=view.object_id.numpy(),
        valid=view.valid.numpy(),
        normal=np.ascontiguousarray(shown.numpy(), np.float32),
        image=np.ascontiguousarray(image.numpy(), np.float32),
        mixed=mixed_image.numpy(),
    )
    return window_values_kernel(
        xy.astype(np.int64),
        np.ascontiguousarray(sub, np.float64),
        hits,
        np.ascontiguousarray(observed.numpy(), np.float32),
        own,
        AreaLightValues(radiance, two_sided),
        mixed.cos_crease,
        float(config.mixed_penalty),
    )


class ReconstructMixed:
    """Transform: :func:`reconstruct_mixed` for a scene."""

    def __init__(
        self,
        config: MixedReconstructionConfig | None = None,
        *,
        scene: Scene,
        tables: SharedTables | None = None,
        tracing: TracingConfig | None = None,
        mixed: MixedPixelConfig | None = None,
    ) -> None:
        self.config = config or MixedReconstructionConfig()
        self.scene = scene
        self.tables = tables
        self.tracing = tracing
        self.mixed = mixed

    def __call__(self, points: DRPoints) -> DRPoints:
        return reconstruct_mixed(
            points, self.scene, self.config, self.tables, self.tracing, self.mixed
        )

    def __repr__(self) -> str:
        return f"ReconstructMixed({self.config})"
