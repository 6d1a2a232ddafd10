"""Point formation (the paper's steps 1 and 2): from pixels to direct-lit, multi-view DRPoints.

1. A ray through every pixel centre of every camera gives each camera's hit buffers.
2. Cameras are visited in order. Each pixel of the visited camera that hits an object, holds a
   valid radiance and is not yet held by a point gets shadow rays to every light; where any
   light reaches it (:mod:`drprep_torch.tracing.lighting`), it becomes a new point. Unlit
   pixels next to lit ones are sampled a second time, with samples along the light's outline.
3. Each new point is offered to every other camera (:mod:`drprep_torch.tracing.visibility`); a
   camera that sees it gives it the free pixel it lands on, and that pixel holds the observation.

Because step 2 only starts from free pixels, no surface spot becomes two points, and every
direct-lit pixel ends up held by exactly one point.
"""

from __future__ import annotations

import dataclasses
import time
from collections import defaultdict
from dataclasses import dataclass, field

import kornia
import numpy as np
import torch

from .. import spill
from ..cameras import Camera
from ..engine import active_engine
from ..numerics import TINY
from ..points import CameraView, DRPoints
from ..points_info import PointsInfo
from ..progress import progress_bar
from ..scene import Scene
from ..tracing.config import LightSamplingConfig, TracingConfig
from ..tracing.primary import trace_cameras
from ..tracing.raytracing import RayTracer
from ..tracing.worker_rays import WorkerRays
from .formation_kernels import NewPoints, PixelBuffers, order_by_point_kernel
from .visibility import claim_pixels


@dataclass(frozen=True)
class FormationConfig:
    """Parameters of point formation.

    Attributes:
        lighting: shadow-ray sampling (samples per area light, the 0.01 cosine cut-off, seed).
    """

    lighting: LightSamplingConfig = field(default_factory=LightSamplingConfig)


@dataclass
class _Collected:
    """Points and observations gathered camera by camera, assembled at the end.

    What one camera's step adds (its points, and their observations in every camera) is
    joined into one block per field when the step ends, which goes to the spill store when
    one is active: the many small parts of a step never pile up across cameras.
    """

    points: dict[str, list[np.ndarray]] = field(default_factory=dict)
    obs: dict[str, list[np.ndarray]] = field(default_factory=dict)
    count: int = 0
    _sealed: dict[int, int] = field(default_factory=dict)  # id(list) -> parts already joined

    def add(self, store: dict[str, list[np.ndarray]], **arrays: np.ndarray) -> None:
        for key, value in arrays.items():
            store.setdefault(key, []).append(value)

    def seal(self) -> None:
        """Join each field's parts added since the last seal into one block in the spill
        store (without one, the parts are joined once at the end)."""
        if spill.active_store() is None:
            return
        for store in (self.points, self.obs):
            for parts in store.values():
                done = self._sealed.get(id(parts), 0)
                if len(parts) > done:
                    parts[done:] = [spill.concatenate(parts[done:], parts[done])]
                self._sealed[id(parts)] = len(parts)

    def cat(self, store: dict[str, list[np.ndarray]], key: str, empty: np.ndarray) -> np.ndarray:
        return spill.concatenate(store.get(key, []), empty)


class FormPoints:
    """Transform from a :class:`Scene` to :class:`DRPoints` (the paper's steps 1-2).

    Example:
        >>> points = FormPoints(FormationConfig())(scene)   # doctest: +SKIP
    """

    def __init__(
        self,
        config: FormationConfig | None = None,
        *,
        tracing: TracingConfig | None = None,
        progress: bool | None = None,
    ) -> None:
        self.config = config or FormationConfig()
        self.tracing = tracing or TracingConfig()
        self.progress = progress

    def __call__(self, scene: Scene) -> DRPoints:
        return form_points(scene, self.config, self.tracing, progress=self.progress)

    def __repr__(self) -> str:
        return f"FormPoints({self.config})"


def form_points(
    scene: Scene,
    config: FormationConfig | None = None,
    tracing: TracingConfig | None = None,
    progress: bool | None = None,
) -> DRPoints:
    """Trace the scene's cameras and form direct-lit points with their observations.

    Args:
        scene: scene with cameras and images.
        config: formation parameters (defaults: the paper's).
        tracing: rays per Embree call and threads.
        progress: show a progress bar (``None``: only on a terminal).

    Returns:
        DRPoints with position, normal, ids, light visibility and irradiance, the observations
        of every camera that sees each point, and every camera's hit buffers. ``info`` holds
        ray counts, Embree time and stage timings.
    """
    config = config or FormationConfig()
    timings: defaultdict[str, float] = defaultdict(float)  # seconds
    total = 2 * len(scene.cameras)
    with (
        RayTracer(scene, tracing) as tracer,
        WorkerRays.shared(tracer, scene, active_engine()) as rays,
        progress_bar(total, "points", "step", progress) as bar,
    ):
        start = time.perf_counter()
        buffers = _trace_cameras(rays, scene)
        timings["primary"] += time.perf_counter() - start
        bar.update(len(scene.cameras))
        collected = _Collected()
        for k, camera in enumerate(scene.cameras):
            bar.set_postfix_str(camera.name)
            _spawn_points(rays, scene, k, buffers, collected, config, timings)
            collected.seal()
            bar.update()
        start = time.perf_counter()
        points = _assemble(scene, buffers, collected)
        timings["assemble"] += time.perf_counter() - start
        materials = {o.name: o.material for o in scene.objects if o.material is not None}
        points.info = PointsInfo(
            rays=dict(tracer.rays),
            embree_seconds=dict(tracer.embree_seconds),
            seconds=dict(timings),
            config={
                "area_samples": config.lighting.area_samples,
                "penumbra_samples": config.lighting.penumbra_samples,
                "penumbra_outline_samples": config.lighting.penumbra_outline_samples,
                "partial_samples": config.lighting.partial_samples,
                "faint_samples": config.lighting.faint_samples,
                "faint_visibility": config.lighting.faint_visibility,
                "cos_min": config.lighting.cos_min,
                "seed": config.lighting.seed,
            },
            # How the run was carried out: the tensors do not depend on it.
            execution={"chunk_rays": tracer.chunk_rays, "threads": tracer.threads},
            # What the scene file says of the materials, to start a fit from.
            materials=materials or None,
        )
    return points


def _trace_cameras(rays: WorkerRays, scene: Scene) -> list[PixelBuffers]:
    """Every camera's hit buffers, from one ray through each pixel centre, on the workers when
    there are any.

    The buffers are allocated first and the pass writes into them, so the hits of all cameras
    are never held twice (as a list of parts and their concatenation).
    """
    buffers = []
    for c, camera in enumerate(scene.cameras):
        pixels = camera.height * camera.width
        owner = spill.empty(pixels, np.int32)
        owner.fill(-1)
        buffers.append(
            PixelBuffers(
                object_id=spill.empty(pixels, np.int32),
                primitive_id=spill.empty(pixels, np.int32),
                position=spill.empty((pixels, 3), np.float32),
                normal=spill.empty((pixels, 3), np.float32),
                owner=owner,
                radiance=scene.images[c].reshape(-1, 3),
                valid=scene.valid[c].reshape(-1),
            )
        )
    trace_cameras(rays, scene, buffers)
    return buffers


def _shadow_boundary(
    camera: Camera, owner: np.ndarray, candidates: np.ndarray, visibility: np.ndarray
) -> np.ndarray:
    """Candidates just outside a lit region: unlit, with a lit 8-neighbour in the image.

    That is where a few samples miss a sliver of visible light; partly lit points are lit
    already and are not sampled again.

    Args:
        camera: the camera whose pixels the candidates are.
        owner: ``(H * W,)`` the camera's pixel owners; held pixels hold lit points.
        candidates: ``(n,)`` flat pixel indices of the camera's candidate pixels.
        visibility: ``(n, L)`` their light visibility from the first pass.

    Returns:
        ``(n,) bool``.
    """
    lit = (owner >= 0).astype(np.float32)
    lit[candidates] = (visibility > 0).any(axis=1)
    lit_image = torch.from_numpy(lit.reshape(1, 1, camera.height, camera.width))
    near_lit = kornia.morphology.dilation(lit_image, torch.ones(3, 3)).numpy().reshape(-1)
    return (lit[candidates] == 0) & (near_lit[candidates] > 0)


def _spawn_points(rays, scene, k, buffers, collected, config, timings) -> None:
    """Form the new points of camera ``k`` and offer them to every other camera."""
    tracer = rays.tracer
    src = buffers[k]
    camera = scene.cameras[k]
    candidates = np.flatnonzero((src.object_id >= 0) & src.valid & (src.owner < 0))
    start = time.perf_counter()
    position, normal = src.position[candidates], src.normal[candidates]
    lighting = config.lighting
    visibility, irradiance = rays.direct_illumination(position, normal, lighting, stream=k)
    if lighting.penumbra_samples:
        band = _shadow_boundary(camera, src.owner, candidates, visibility)
        refine = dataclasses.replace(lighting, area_samples=lighting.penumbra_samples)
        visibility[band], irradiance[band] = rays.direct_illumination(
            position[band],
            normal[band],
            refine,
            stream=len(scene.cameras) + k,
            outline_samples=lighting.penumbra_outline_samples,
        )
    cameras = len(scene.cameras)
    # Partly shadowed points again on a finer grid, and the faintly lit among them on a finer
    # one still: the same error in the visible share is a larger part of a smaller irradiance.
    for samples, below, pass_index in (
        (lighting.partial_samples, 1.0, 2),
        (lighting.faint_samples, lighting.faint_visibility, 3),
    ):
        chosen = np.flatnonzero(((visibility > 0) & (visibility < below)).any(axis=1))
        if samples and chosen.size:
            finer = dataclasses.replace(lighting, area_samples=samples)
            stream = pass_index * cameras + k
            vis, irr = rays.direct_illumination(
                position[chosen], normal[chosen], finer, stream=stream
            )
            seen = (vis > 0).any(axis=1)
            visibility[chosen[seen]], irradiance[chosen[seen]] = vis[seen], irr[seen]
            # A point lit through a sliver that the finer grid misses stays lit, at the share
            # that no hit in that many samples allows: what found it was a coarser grid or the
            # light's outline, which a sliver alone touches, and its share overstated the light.
            sliver = chosen[~seen]
            share = visibility[sliver]
            scale = np.minimum(1.0, 1.0 / ((samples + 2) * np.maximum(share, TINY)))
            visibility[sliver] = share * scale
            irradiance[sliver] *= scale[..., None].astype(np.float32)
    timings["direct_light"] += time.perf_counter() - start
    lit = (visibility > 0).any(axis=1)
    pix = candidates[lit]
    if pix.size == 0:
        return
    ids = collected.count + np.arange(pix.size, dtype=np.int64)
    collected.count += pix.size
    src.owner[pix] = ids
    position, normal = src.position[pix], src.normal[pix]
    collected.add(
        collected.points,
        position=position,
        normal=normal,
        object_id=src.object_id[pix],
        primitive_id=src.primitive_id[pix],
        visibility=visibility[lit],
        irradiance=irradiance[lit],
    )
    pixel_xy = np.stack([pix % camera.width, pix // camera.width], axis=-1).astype(np.float32) + 0.5
    collected.add(
        collected.obs,
        point=ids,
        camera=np.full(pix.size, k, np.int32),
        pixel=pixel_xy,
        radiance=src.radiance[pix],
    )
    start = time.perf_counter()
    new = NewPoints(
        ids,
        position,
        normal,
        src.object_id[pix],
        tracer.offset(position, normal),
        np.einsum("ij,ij->i", normal, position),
    )

    # Cameras are independent (each writes only its own buffers), so they run in parallel.
    # Each sees all new points at once, so which point wins a pixel never depends on chunking.
    others = [c for c in range(len(scene.cameras)) if c != k]
    for obs in claim_pixels(rays, scene, others, buffers, new):
        collected.add(collected.obs, **obs)
    timings["visibility"] += time.perf_counter() - start


def _assemble(scene: Scene, buffers: list[PixelBuffers], collected: _Collected) -> DRPoints:
    n_lights = len(scene.lights)
    pts, obs = collected.points, collected.obs
    point = collected.cat(obs, "point", np.zeros(0, np.int64))
    camera = collected.cat(obs, "camera", np.zeros(0, np.int32))
    n = collected.count
    order, offsets = order_by_point_kernel(point.astype(np.int64, copy=False), camera, n)
    del point
    radiance = spill.take(collected.cat(obs, "radiance", np.zeros((0, 3), np.float32)), order)
    pixel = spill.take(collected.cat(obs, "pixel", np.zeros((0, 2), np.float32)), order)
    camera = spill.take(camera, order)
    obs.clear()
    m = len(order)
    del order

    def t(array: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(dtype)

    views = []
    for cam, b in zip(scene.cameras, buffers, strict=True):
        shape = (cam.height, cam.width)
        views.append(
            CameraView(
                object_id=t(b.object_id.reshape(shape), torch.int32),
                primitive_id=t(b.primitive_id.reshape(shape), torch.int32),
                normal=t(b.normal.reshape(*shape, 3), torch.float32),
                point=t(b.owner.reshape(shape), torch.int32),
                radiance=t(b.radiance.reshape(*shape, 3), torch.float32),
                valid=t(b.valid.reshape(shape), torch.bool),
            )
        )
    return DRPoints(
        position=t(collected.cat(pts, "position", np.zeros((0, 3))), torch.float32),
        normal=t(collected.cat(pts, "normal", np.zeros((0, 3))), torch.float32),
        object_id=t(collected.cat(pts, "object_id", np.zeros(0)), torch.int32),
        primitive_id=t(collected.cat(pts, "primitive_id", np.zeros(0)), torch.int32),
        light_visibility=t(
            collected.cat(pts, "visibility", np.zeros((0, n_lights))), torch.float32
        ),
        irradiance=t(collected.cat(pts, "irradiance", np.zeros((0, n_lights, 3))), torch.float32),
        obs_offsets=t(offsets, torch.int64),
        obs_camera=t(camera, torch.int32),
        obs_pixel=t(pixel, torch.float32),
        obs_radiance=t(radiance, torch.float32),
        obs_noisy=torch.zeros(m, dtype=torch.bool),
        obs_highlight=torch.zeros(m, dtype=torch.uint8),
        obs_mixed=torch.zeros(m, dtype=torch.bool),
        obs_denoised=t(spill.copy(radiance), torch.float32),
        score=torch.zeros(n, dtype=torch.float32),
        selected=torch.ones(n, dtype=torch.bool),
        views=views,
        camera_to_world=t(np.stack([c.to_world for c in scene.cameras]), torch.float32),
        intrinsics=t(np.array([[c.fx, c.fy, c.cx, c.cy] for c in scene.cameras]), torch.float32),
        image_sizes=torch.tensor(
            [[c.width, c.height] for c in scene.cameras], dtype=torch.int64
        ).reshape(-1, 2),
        object_names=scene.object_names,
        camera_names=scene.camera_names,
        light_names=scene.light_names,
        scene_hash=scene.content_hash,
        geometry_hash=scene.geometry_hash,
    )
