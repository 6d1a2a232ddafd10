"""The packed sample table the Dataset serves from: one row of bytes per observation.

Twelve float32 columns (ray origin and direction, pixel, target RGB, weight) and three int64
ones (camera, point, object), 72 bytes: a batch is one row gather and views into it.

A target is the denoised radiance at the observation's point or, where a denoiser is biased,
the observed radiance of the pixel holding it (:data:`OBSERVED_TARGETS`). An L2 fit averages
a target's noise away over many samples but learns its bias, and two kinds of pixel are
biased after denoising: a highlight changes within a pixel or two, faster than any
neighbourhood averages over, and a view-dependent surface's per-view planes flatten its
gloss. On the glossy sphere, from the brightest tenth of its points, the denoised targets fit
a GGX alpha 10-20 % too wide and a diffuse reflectance 4 % too high; the observed ones fit
alpha within 3.5 % and the reflectance within 1 % (at 4,096 samples a step).

An observed target is its pixel's mean over the pixel's square, a denoised one the radiance at
the point (the multi-view fit is the surface's, even where the pixel's square reaches past
its edge): a sample's footprint (:func:`target_footprints`) says which, for the renderer to
sample the square or the one ray through the point.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import accumulate

import torch

from ..errors import is_real, require
from ..points import DRPoints
from ..points_info import VIEW_DEPENDENT
from .choices import OBSERVED_TARGETS

#: Float columns of a sample row: name -> width (weight is the last, a scalar).
FLOAT_COLUMNS = {"origin": 3, "direction": 3, "pixel": 2, "radiance": 3, "weight": 1}
FLOAT_BYTES = 4 * sum(FLOAT_COLUMNS.values())


def column_slices(widths: dict[str, int]) -> dict[str, slice]:
    ends = list(accumulate(widths.values()))
    return {name: slice(end - w, end) for (name, w), end in zip(widths.items(), ends, strict=True)}


FLOAT_SLICES = column_slices(FLOAT_COLUMNS)
#: Int64 columns of a sample row, after the floats.
INT_COLUMNS = {"camera": 0, "point": 1, "object": 2}


@dataclass(frozen=True)
class SampleWeights:
    """Per-observation training weights.

    Attributes:
        mixed: weight of a mixed-pixel observation (its pixel blends surfaces, so it is no
            target for one point): 0 leaves it out of the loss.
        noisy: weight of an observation flagged noisy (its target is the denoised value, but
            its neighbourhood disagreed with it).
        clean: weight of every other observation (highlights included: they are kept).
    """

    mixed: float = 0.0
    noisy: float = 0.5
    clean: float = 1.0

    def __post_init__(self) -> None:
        for name in ("mixed", "noisy", "clean"):
            value = getattr(self, name)
            require(is_real(value) and value >= 0, name, "a finite weight >= 0", value)


def observed_target_mask(points: DRPoints, observed_targets: str) -> torch.Tensor:
    """``(M,) bool`` the observations whose target is their observed radiance (under
    ``"view_dependent"``, only the highlights of points that carry no surface kinds, such as
    points made without the multi-view stages).

    Raises:
        ValueError: ``observed_targets`` is not one of :data:`OBSERVED_TARGETS`.
    """
    what = "one of " + ", ".join(map(repr, OBSERVED_TARGETS))
    require(observed_targets in OBSERVED_TARGETS, "observed_targets", what, observed_targets)
    if observed_targets in ("none", "all"):
        return torch.full((points.num_observations,), observed_targets == "all")
    observed = points.obs_highlight > 0
    if observed_targets == "view_dependent" and points.info.surfaces:
        surfaces = points.info.surfaces
        kinds = [getattr(surfaces.get(name), "kind", None) for name in points.object_names]
        view_dependent = torch.tensor([k == VIEW_DEPENDENT for k in kinds], dtype=torch.bool)
        observed |= view_dependent[points.object_id.long()][points.obs_point]
    return observed


def sample_table(points: DRPoints, weights: SampleWeights, observed: torch.Tensor) -> torch.Tensor:
    """``(M, 72) uint8`` rows: the bytes of twelve float32 (origin, direction, pixel, target
    RGB, weight), then of three int64 (camera, point, object): one record per row, whatever
    the column types. The target is the observed radiance where ``observed: (M,) bool``
    (:func:`observed_target_mask`), else the denoised one."""
    rotation = points.camera_to_world[:, :3, :3].double()
    centre = points.camera_to_world[:, :3, 3].double()
    fx, fy, cx, cy = points.intrinsics.double().unbind(1)
    cam = points.obs_camera.long()
    pixel = points.obs_pixel.double()
    local = torch.stack(
        [
            (pixel[:, 0] - cx[cam]) / fx[cam],
            (pixel[:, 1] - cy[cam]) / fy[cam],
            torch.ones_like(pixel[:, 0]),
        ],
        dim=1,
    )
    direction = torch.einsum("mij,mj->mi", rotation[cam], local)
    direction = direction / direction.norm(dim=1, keepdim=True)
    target = points.obs_denoised.float()
    target = torch.where(observed[:, None], points.obs_radiance.float(), target)
    finite = torch.isfinite(target).all(dim=1)
    weight = torch.full((points.num_observations,), weights.clean, dtype=torch.float32)
    weight[points.obs_noisy] = weights.noisy
    weight[points.obs_mixed] = weights.mixed
    weight[~finite] = 0.0
    floats = torch.cat(
        [
            centre[cam].float(),
            direction.float(),
            points.obs_pixel.float(),
            torch.where(finite[:, None], target, torch.zeros_like(target)),
            weight[:, None],
        ],
        dim=1,
    )
    obs_point = points.obs_point
    ints = torch.stack([cam, obs_point, points.object_id.long()[obs_point]], dim=1)
    table = torch.cat([floats.contiguous().view(torch.uint8), ints.view(torch.uint8)], dim=1)
    return table.contiguous()


def pixel_axes(camera_to_world: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """``(C, 2, 3) float32``: per camera, the change of its ray's direction, scaled to depth 1
    along the optical axis, per pixel in x and in y (the first two columns of its rotation
    over ``fx`` and ``fy``)."""
    rotation = camera_to_world[:, :3, :3].double()
    fx, fy = intrinsics[:, 0].double(), intrinsics[:, 1].double()
    axes = torch.stack([rotation[:, :, 0] / fx[:, None], rotation[:, :, 1] / fy[:, None]], 1)
    return axes.float()


def target_footprints(
    direction: torch.Tensor,
    camera: torch.Tensor,
    observed: torch.Tensor,
    camera_to_world: torch.Tensor,
    axes: torch.Tensor,
) -> torch.Tensor:
    """``(B, 2, 3) float32`` for unit rays ``direction: (B, 3)`` of cameras ``camera: (B,)``
    whose targets are ``observed: (B,) bool``: where observed, ``direction + dx * f[:, 0] +
    dy * f[:, 1]`` points along the ray through the pixel position moved by ``(dx, dy)``
    (``axes``: :func:`pixel_axes`); zero where the target is the denoised one, a point's."""
    forward = camera_to_world[camera, :3, 2].to(direction.dtype)
    depth = (direction * forward).sum(dim=1) * observed  # along the optical axis
    return axes[camera] * depth[:, None, None]


def values_at_pixels(
    renders, names: list[str], shapes: list[tuple[int, int]], pixel, camera
) -> torch.Tensor:
    """``(M, 3) float32``: the RGB of ``renders`` (one ``(H, W, 3)`` or ``(H, W, 4)`` image per
    camera, of ``shapes``) at the pixels holding ``pixel: (M, 2)`` in cameras ``camera: (M,)``.

    Raises:
        ValueError: a wrong count, shape or size, or NaN, Inf or negative radiance (the message
            names the camera).
    """
    if len(renders) != len(names):
        raise ValueError(f"expected {len(names)} renders, got {len(renders)}")
    images = []
    for name, expected, image in zip(names, shapes, renders, strict=True):
        image = torch.as_tensor(image, device=pixel.device, dtype=torch.float32)
        if image.ndim != 3 or tuple(image.shape[:2]) != expected or image.shape[2] not in (3, 4):
            raise ValueError(
                f"render of camera {name} has shape {tuple(image.shape)}, expected "
                f"{expected} + (3,): one linear RGB image per camera"
            )
        rgb = image[..., :3]
        if not bool(torch.isfinite(rgb).all()) or bool((rgb < 0).any()):
            bad = int((~torch.isfinite(rgb) | (rgb < 0)).any(dim=2).sum())
            raise ValueError(
                f"render of camera {name} has {bad} pixels with NaN, Inf or negative "
                "radiance: a render must be finite and >= 0"
            )
        images.append(rgb)
    xy = pixel.floor().long()
    out = torch.zeros(len(camera), 3, device=pixel.device)
    for c, rgb in enumerate(images):
        mine = torch.nonzero(camera == c).squeeze(1)
        out[mine] = rgb[xy[mine, 1], xy[mine, 0]]
    return out
