"""Denoised values for mixed observations, as a box-filtered pixel sees its surfaces.

A mixed pixel's clean value is a blend of the surfaces its footprint covers. Sub-pixel rays
find which surfaces those are, and where. Each sub-sample takes the denoised pixels of the
cameras that see its surface spot, its own camera's included, weighted by their view cosine and
by how near their point lies to the spot: at grazing angles a pixel's footprint stretches along
the view, where its own camera cannot resolve it, and the own pixel's point is the nearest to
the spots inside it. Where no camera sees the spot, the nearest pixel of the 3x3 window that
holds a point of the same object lends its value (the pixel itself, whose point's value is the
pure surface, or an unmixed neighbour before a mixed one); a sub-sample on a light takes the
light's radiance, on nothing zero, and on a surface nobody denoised (an unlit one) the pixel's
observed radiance. The mean over the sub-samples is the mixed observation's value.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from .. import spill
from ..cameras import SUBPIXEL_SAMPLES, subpixel_pattern
from ..engine import active_engine, sharing, split
from ..errors import is_count, is_real, require
from ..points import DRPoints
from ..points_info import TEXTURED, VIEW_DEPENDENT
from ..projection import MAX_FOOTPRINT_STRETCH, CameraArrays
from ..scene import AreaLight, Scene
from ..tracing.config import TracingConfig
from ..tracing.raytracing import RayTracer
from ..tracing.worker_rays import geometry_only, worker_tracer
from .mixed_pixels import MixedPixelConfig
from .neighbourhoods import NeighbourTables, SharedTables
from .pixel_kernels import (
    AreaLightValues,
    HeldObservations,
    OwnView,
    SubSampleHits,
    camera_values_kernel,
    copy_rows_kernel,
    mixed_pixel_mask_kernel,
    window_values_kernel,
)


@dataclass(frozen=True)
class MixedReconstructionConfig:
    """How a mixed pixel's surfaces are found and valued.

    Attributes:
        samples: sub-pixel rays per mixed pixel (:func:`drprep_torch.cameras.subpixel_pattern`).
        max_other_cameras: cameras asked for a sub-sample's value besides its own: every
            camera up to this many, else the ones that see the observation's point with the
            smallest footprint.
        mixed_penalty: pixels of distance added to a mixed neighbour in the window, so it
            lends its value only where no unmixed one sees the sub-sample's object (the mixed
            pixel itself pays none: its point's value is the pure surface, and the nearest).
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
    textured ones, whose mixed observations keep the per-view stage's value, their aligned
    estimates filtered along their own edge (another camera's nearest pixel shows another
    texel; on the textured fixture the blend left the mixed pixels' relMSE 1.3x the aligned
    estimate's, and above the noisy input's on one camera)."""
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

    Every camera's blend reads the values before the blend, so the cameras are independent:
    on an engine's workers they run per block of cameras, with the same values.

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
    if not chosen.any():
        return points
    denoised = spill.clone(points.obs_denoised)
    inputs = BlendTables.of(points, (tables or SharedTables())(points), chosen)
    cameras = len(scene.cameras)
    engine = active_engine()
    if not engine.remote:
        with RayTracer(scene, tracing) as tracer:
            for c in range(cameras):
                mine, values = blend_camera(inputs, scene, c, tracer, config, mixed)
                denoised[mine] = torch.from_numpy(values)
        return points.replace(obs_denoised=denoised)
    tracing = TracingConfig() if tracing is None else tracing
    with sharing(inputs, geometry_only(scene)) as (shared, geometry):
        for _, blocks in engine.each(
            blend_cameras, split(cameras, engine.shards_wanted()), shared, geometry, tracing,
            config, mixed, name="mixed-blend",
        ):  # fmt: skip
            for mine, values in blocks:
                denoised[mine] = torch.from_numpy(values)
    return points.replace(obs_denoised=denoised)


class BlendTables(NamedTuple):
    """What the blend of any camera's mixed observations reads, as arrays (sent once to an
    engine's workers, which map a local cluster's from files)."""

    held: HeldObservations  # every camera's pixels, holding the values before the blend
    cameras: CameraArrays  # float64
    chosen: np.ndarray  # (M,) bool, the observations blended
    obs_pixel: np.ndarray  # (M, 2) float32
    obs_radiance: np.ndarray  # (M, 3) float32
    obs_mixed: np.ndarray  # (M,) bool
    obs_offsets: np.ndarray  # (N + 1,) int64
    obs_camera: np.ndarray  # (M,) int32
    visit: np.ndarray  # (M,) int64, each point's observations, best view first
    own_view: np.ndarray  # (objects,) bool, :func:`own_view_objects`
    views: tuple  # per camera: object_id, valid, normal (H, W, 3), radiance (H, W, 3)

    @classmethod
    def of(cls, points: DRPoints, tables: NeighbourTables, chosen: torch.Tensor) -> BlendTables:
        return cls(
            held=HeldObservations(
                obs_map=tables.obs_map.numpy(),
                cam_offset=tables.cam_offset.numpy(),
                cam_width=tables.cam_width.numpy(),
                cam_height=tables.cam_height.numpy(),
                obs_point=points.obs_point.numpy(),
                obs_value=points.obs_denoised.numpy(),
                object_id=points.object_id.numpy(),
                position=points.position.numpy(),
                normal=points.normal.numpy(),
            ),
            cameras=CameraArrays.of(points.camera_to_world, points.intrinsics, np.float64),
            chosen=chosen.numpy(),
            obs_pixel=points.obs_pixel.numpy(),
            obs_radiance=points.obs_radiance.numpy(),
            obs_mixed=points.obs_mixed.numpy(),
            obs_offsets=points.obs_offsets.numpy(),
            obs_camera=points.obs_camera.numpy(),
            visit=tables.visit.numpy(),
            own_view=own_view_objects(points),
            views=tuple(
                (v.object_id.numpy(), v.valid.numpy(), v.normal.numpy(), v.radiance.numpy())
                for v in points.views
            ),
        )


def blend_cameras(
    block: tuple[int, int],
    inputs: BlendTables,
    geometry: Scene,
    tracing: TracingConfig,
    config: MixedReconstructionConfig,
    mixed: MixedPixelConfig,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """An engine's task: :func:`blend_camera` of cameras ``block = (first, stop)``."""
    tracer = worker_tracer(geometry, tracing)
    return [blend_camera(inputs, geometry, c, tracer, config, mixed) for c in range(*block)]


def blend_camera(
    inputs: BlendTables,
    scene: Scene,
    c: int,
    tracer: RayTracer,
    config: MixedReconstructionConfig,
    mixed: MixedPixelConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """The blended values of camera ``c``'s chosen observations.

    Returns:
        ``mine (k,) int64`` the observations and their values
        ``(k, 3) float32``.
    """
    held = inputs.held
    index, pixel = _held_by(held, c)
    take = inputs.chosen[index]
    mine = index[take]
    if len(mine) == 0:
        return mine, np.zeros((0, 3), np.float32)
    object_id, valid, normal, radiance = inputs.views[c]
    image = np.array(radiance, np.float32, copy=True)
    copy_rows_kernel(image.reshape(-1, 3), pixel, held.obs_value, index)
    sub = subpixel_pattern(config.samples)  # (S, 2)
    xy = np.floor(inputs.obs_pixel[mine]).astype(np.float64)
    pixels = (xy[:, None, :] + sub[None]).reshape(-1, 2)
    origins, directions = scene.cameras[c].rays(pixels)
    hits = tracer.intersect(origins, directions, kind="mixed")
    sub_hits = SubSampleHits(
        position=np.ascontiguousarray(hits.position, np.float64),
        object_id=hits.object_id.astype(np.int32),
        light_id=hits.light_id.astype(np.int32),
        normal=np.ascontiguousarray(hits.normal, np.float32),
        direction=np.ascontiguousarray(directions, np.float64),
        row=np.repeat(np.arange(len(mine), dtype=np.int64), len(sub)),
    )
    # Pixels without an observation have no obs_mixed flag: the geometric test decides there.
    normal = np.ascontiguousarray(normal, np.float32)
    mixed_image = mixed_pixel_mask_kernel(object_id, normal, mixed.cos_crease)
    mixed_image.reshape(-1)[pixel] = inputs.obs_mixed[index]
    # A view-dependent object's mixed pixel lends its own value as readily as an unmixed one:
    # it is its camera's planes read at the silhouette's point, where the pixel inside, lit
    # and seen at another angle, was 8-21 % brighter than the silhouette on the glossy sphere.
    mixed_image &= ~inputs.own_view[np.maximum(object_id, 0)] | (object_id < 0)
    # A pixel shows its observation's point, which at a crease seen edge-on may lie on the
    # other face than the pixel's centre ray: the face test reads the point's normal there.
    shown = normal.copy()
    copy_rows_kernel(shown.reshape(-1, 3), pixel, held.normal, held.obs_point[index])
    own = OwnView(object_id=object_id, valid=valid, normal=shown, image=image, mixed=mixed_image)
    values = window_values_kernel(
        xy.astype(np.int64),
        np.ascontiguousarray(sub, np.float64),
        sub_hits,
        np.ascontiguousarray(inputs.obs_radiance[mine], np.float32),
        own,
        _light_values(scene),
        mixed.cos_crease,
        float(config.mixed_penalty),
    )
    # Where the cameras see a sub-sample's surface spot, their denoised pixels there, nearest
    # first, are the better value: at grazing angles this camera's window cannot resolve the
    # footprint's length along the view, and beside a shadow's edge a pixel further off is lit
    # otherwise.
    total, weight = camera_values_kernel(
        sub_hits,
        _asked(inputs, mine, config.max_other_cameras),
        c,
        inputs.cameras,
        held,
        mixed.cos_crease,
        MAX_FOOTPRINT_STRETCH,
    )
    seen = weight > 0
    other = total / np.where(seen, weight, 1.0)[:, None]
    seen &= ~inputs.own_view[np.maximum(hits.object_id, 0)] | (hits.object_id < 0)
    values = np.where(seen[..., None], other, values).reshape(len(xy), len(sub), 3)
    return mine, values.mean(axis=1).astype(np.float32)


def _held_by(held: HeldObservations, c: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera ``c``'s observations in pixel order and the flat pixel holding each (every
    value below is made per observation, so their order changes none)."""
    pixel = np.flatnonzero(held.obs_map[held.cam_offset[c] : held.cam_offset[c + 1]] >= 0)
    return held.obs_map[held.cam_offset[c] + pixel].astype(np.int64), pixel


def _asked(inputs: BlendTables, observations: np.ndarray, most: int) -> np.ndarray:
    """``(n, K) int32`` the cameras asked for each observation's sub-samples, -1 padded: every
    camera up to ``most``, else the point's best views."""
    cameras = len(inputs.views)
    if cameras <= most:
        return np.tile(np.arange(cameras, dtype=np.int32), (len(observations), 1))
    point = inputs.held.obs_point[observations]
    first, stop = inputs.obs_offsets[point], inputs.obs_offsets[point + 1]
    slot = first[:, None] + np.arange(most)[None]
    inside = slot < stop[:, None]
    camera = inputs.obs_camera[inputs.visit[np.where(inside, slot, first[:, None])]]
    return np.where(inside, camera, -1).astype(np.int32)


def _light_values(scene: Scene) -> AreaLightValues:
    radiance = np.zeros((len(scene.lights), 3))
    two_sided = np.zeros(len(scene.lights), bool)
    for i, light in enumerate(scene.lights):
        if isinstance(light, AreaLight):
            radiance[i], two_sided[i] = light.radiance, light.two_sided
    return AreaLightValues(radiance, two_sided)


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
