"""Hard shadow edges: observations whose pixel the edge of a point or directional light's
shadow crosses.

Such a light's shadow has a sharp edge. A pixel it crosses sees its surface partly lit and
partly shadowed, while its point (where the pixel's centre ray lands) is one or the other: the
point's irradiance misstates the pixel's by up to the light's whole share, and a denoiser that
gives the pixel its point's value makes an error of that size. On the still-life fixture (a
point light beside an area light) such pixels are ~3 % of the direct-lit ones and carry about
half of the denoised images' error.

An observation is on an edge when its pixel and an 8-neighbour of the same object differ in
whether a hard light reaches them (a pixel of the object that holds no point is unlit). There,
sub-pixel rays (the mixed-pixel stage's pattern) land on the surface and a shadow ray from each
to every hard light gives the pixel's mean irradiance; :func:`pixel_irradiance` returns it over
the point's, and the denoiser moves the observation's value along its fitted line.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..cameras import SUBPIXEL_SAMPLES, subpixel_pattern
from ..colour import luminance
from ..numerics import TINY
from ..points import DRPoints
from ..scene import AreaLight, Scene
from ..tracing.config import LightSamplingConfig, TracingConfig
from ..tracing.lighting import direct_illumination
from ..tracing.raytracing import RayTracer

#: The object id beyond the image's border: none a pixel holds (objects are >= 0, a miss and a
#: light are HIT_NONE and HIT_LIGHT), so no border neighbour is ever the same object.
_OUTSIDE = -3.0


def hard_lights(scene: Scene) -> list[int]:
    """Indices of the lights whose shadows have sharp edges (point and directional)."""
    return [i for i, light in enumerate(scene.lights) if not isinstance(light, AreaLight)]


def shadow_edge_mask(points: DRPoints, camera: int, lights: list[int]) -> torch.Tensor:
    """``(H, W) bool``: direct-lit pixels of ``camera`` with an 8-neighbour of the same object
    that one of ``lights`` reaches while it does not reach the pixel, or the other way round."""
    view = points.views[camera]
    held = view.point >= 0
    objects = F.pad(view.object_id[None].float(), (1, 1, 1, 1), value=_OUTSIDE)[0]
    height, width = view.shape
    edge = torch.zeros(view.shape, dtype=torch.bool, device=view.point.device)
    for light in lights:
        lit = torch.zeros(view.shape, device=view.point.device)
        lit[held] = points.light_visibility[view.point[held].long(), light]
        padded = F.pad(lit[None], (1, 1, 1, 1))[0]
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                rows, cols = slice(1 + dy, 1 + dy + height), slice(1 + dx, 1 + dx + width)
                same = objects[rows, cols] == view.object_id
                edge |= same & ((padded[rows, cols] - lit).abs() > 0.5)
    return edge & held


def pixel_irradiance(
    points: DRPoints,
    scene: Scene,
    samples: int = SUBPIXEL_SAMPLES,
    lighting: LightSamplingConfig | None = None,
    tracing: TracingConfig | None = None,
) -> torch.Tensor:
    """``(M,) float32`` each observation's pixel-mean direct irradiance over its point's.

    1 except on a hard shadow's edge (:func:`shadow_edge_mask`), where ``samples`` sub-pixel
    rays that land on the point's object average the hard lights' irradiance over the pixel
    (the area lights' part is the point's: smooth across a pixel). A mixed observation's
    rays on its point's object count the same way: the mixed-pixel blend gives its value to
    the sub-samples on the point's face (nearest first) and blends the other surfaces in, so
    that value must be the object's part of the pixel, not its point's.
    """
    lights = hard_lights(scene)
    if not lights:
        return torch.ones(points.num_observations, device=points.device)
    points.require_views("the shadow-edge pass")
    if points.device.type != "cpu":  # Embree traces on the CPU
        moved = pixel_irradiance(points.to("cpu"), scene, samples, lighting, tracing)
        return moved.to(points.device)
    ratio = torch.ones(points.num_observations)
    lighting = lighting or LightSamplingConfig()
    subset = [scene.lights[i] for i in lights]
    total = luminance(points.irradiance.sum(dim=1).double()).numpy()
    soft = total - luminance(points.irradiance[:, lights].sum(dim=1).double()).numpy()
    sub = subpixel_pattern(samples)
    with RayTracer(scene, tracing) as tracer:
        for c, camera in enumerate(scene.cameras):
            edge = shadow_edge_mask(points, c, lights).reshape(-1)
            index, pixel = points.pixels_of(c)
            mine = index[edge[pixel]].numpy()
            if mine.size == 0:
                continue
            xy = points.obs_pixel[mine].floor().numpy().astype(np.float64)
            origins, directions = camera.rays((xy[:, None, :] + sub[None]).reshape(-1, 2))
            hits = tracer.intersect(origins, directions, kind="shadow_edge")
            point = points.obs_point[mine].numpy()
            own = points.object_id[point].numpy().repeat(len(sub))
            on_surface = hits.object_id == own
            normal = hits.normal[on_surface]
            facing = np.einsum("ij,ij->i", normal, directions[on_surface]) > 0
            normal = np.where(facing[:, None], -normal, normal)  # toward the camera
            _, irradiance = direct_illumination(
                tracer, hits.position[on_surface], normal, subset, lighting, stream=c
            )
            hard = np.zeros(on_surface.size)
            hard[on_surface] = luminance(torch.from_numpy(irradiance.sum(axis=1))).numpy()
            count = on_surface.reshape(len(mine), -1).sum(axis=1)
            mean_hard = hard.reshape(len(mine), -1).sum(axis=1) / np.maximum(count, 1)
            moved = (soft[point] + mean_hard) / np.maximum(total[point], TINY)
            ratio[mine] = torch.from_numpy(np.where(count > 0, moved, 1.0).astype(np.float32))
    return ratio
