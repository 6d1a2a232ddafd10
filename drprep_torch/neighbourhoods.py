"""Neighbourhoods (issue 3, part 1): the pixels around each observation, in its camera.

For an observation of point ``n`` at pixel ``p`` of camera ``c``, the neighbourhood is the
``(2w + 1)^2`` window around ``p`` in ``c``, kept where a pixel hits the same object, holds a
direct-lit point, has a valid radiance, does not hold a mixed observation (``obs_mixed``, set by
:mod:`drprep_torch.mixed_pixels`)
and lies within a world radius of the point. A point's
neighbourhood is the union over its observations, so it spans every camera that sees it.

Everything is a gather from the per-camera hit buffers, concatenated into one flat table, in
chunks of observations: no per-pixel loop, nothing quadratic in points.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch

from .errors import is_count, is_real, require
from .points import DRPoints

#: Oblique views widen a pixel's footprint by 1 / cos(view angle), capped at this factor.
MAX_FOOTPRINT_STRETCH = 4.0


@dataclass(frozen=True)
class NeighbourhoodConfig:
    """Which pixels around an observation count as its neighbours.

    Attributes:
        window: half-size in pixels of the window searched around each observation.
        radius_footprints: world radius, in pixel footprints at the point (mean over the
            point's cameras): neighbours farther from the point are left out.
        chunk_observations: observations handled at once, to bound memory.
    """

    window: int = 3
    radius_footprints: float = 2.5
    chunk_observations: int = 1 << 15

    def __post_init__(self) -> None:
        require(is_count(self.window) and self.window >= 0, "window", ">= 0", self.window)
        radius = self.radius_footprints
        require(is_real(radius) and radius > 0, "radius_footprints", "> 0", radius)
        chunk = self.chunk_observations
        require(is_count(chunk) and chunk >= 1, "chunk_observations", "an integer >= 1", chunk)


@dataclass
class PixelTable:
    """Every camera's hit buffers as one flat table (camera after camera, row-major)."""

    offset: torch.Tensor  # (C + 1,) int64, first pixel of each camera
    width: torch.Tensor  # (C,) int64
    height: torch.Tensor  # (C,) int64
    object_id: torch.Tensor  # (P,) int32
    position: torch.Tensor  # (P, 3) float32
    normal: torch.Tensor  # (P, 3) float32
    owner: torch.Tensor  # (P,) int64
    radiance: torch.Tensor  # (P, 3) float32
    valid: torch.Tensor  # (P,) bool
    mixed: torch.Tensor  # (P,) bool, the pixel holds a mixed observation
    observation: torch.Tensor  # (M,) int64, the pixel holding each observation

    @property
    def eligible_object(self) -> torch.Tensor:
        """``(P,) int32`` the object a pixel can lend its radiance to as a neighbour (valid,
        unmixed, direct-lit), -1 if none: one gather answers four questions."""
        usable = self.valid & ~self.mixed & (self.owner >= 0)
        return torch.where(usable, self.object_id, -1)

    @classmethod
    def of(cls, points: DRPoints) -> PixelTable:
        views = points.views
        sizes = torch.tensor([v.object_id.numel() for v in views])
        offset = torch.zeros(len(views) + 1, dtype=torch.int64)
        offset[1:] = torch.cumsum(sizes, 0)

        def cat(name: str, width: int | None = None) -> torch.Tensor:
            parts = [
                getattr(v, name).reshape(-1, width) if width else getattr(v, name).reshape(-1)
                for v in views
            ]
            return torch.cat(parts)

        width = torch.tensor([v.shape[1] for v in views])
        camera = points.obs_camera.long()
        xy = points.obs_pixel.floor().long()
        observation = offset[camera] + xy[:, 1] * width[camera] + xy[:, 0]
        # Only pixels holding an observation can be neighbours, so the observations' flags
        # are all the pixel mask needed.
        mixed = torch.zeros(int(offset[-1]), dtype=torch.bool)
        mixed[observation] = points.obs_mixed
        return cls(
            offset=offset,
            width=width,
            height=torch.tensor([v.shape[0] for v in views]),
            object_id=cat("object_id"),
            position=cat("position", 3),
            normal=cat("normal", 3),
            owner=cat("point").long(),
            radiance=cat("radiance", 3),
            valid=cat("valid"),
            mixed=mixed,
            observation=observation,
        )


def footprints(points: DRPoints) -> torch.Tensor:
    """``(M,) float32`` world size of a pixel at each observation (depth / f, widened for
    oblique views)."""
    camera = points.obs_camera.long()
    position = points.position[points.obs_point]
    to_world = points.camera_to_world[camera]
    centre, forward = to_world[:, :3, 3], to_world[:, :3, 2]
    to_camera = centre - position
    depth = (-to_camera * forward).sum(dim=1)
    distance = torch.linalg.norm(to_camera, dim=1)
    normal = points.normal[points.obs_point]
    cos_view = ((normal * to_camera).sum(dim=1) / distance).clamp(min=1.0 / MAX_FOOTPRINT_STRETCH)
    return depth / points.intrinsics[camera, 0] / cos_view


def point_radius(points: DRPoints, config: NeighbourhoodConfig) -> torch.Tensor:
    """``(N,) float32`` world radius of each point's neighbourhood."""
    total = torch.zeros(points.num_points).index_add_(0, points.obs_point, footprints(points))
    return config.radius_footprints * total / points.obs_count.clamp(min=1)


@dataclass
class Neighbours:
    """The neighbourhoods of a chunk of B observations, K = (2w + 1)^2 window slots each.

    Attributes:
        observation: ``(B,) int64`` the observations.
        point: ``(B,) int64`` their points.
        pixel: ``(B, K) int64`` index into the :class:`PixelTable` (0 where ``mask`` is False).
        mask: ``(B, K) bool`` the slot is a neighbour.
        distance: ``(B, K) float32`` world distance from the point, over its radius (<= 1).
    """

    observation: torch.Tensor
    point: torch.Tensor
    pixel: torch.Tensor
    mask: torch.Tensor
    distance: torch.Tensor


def neighbourhoods(
    points: DRPoints,
    table: PixelTable,
    config: NeighbourhoodConfig,
    observations: tuple[int, int] | None = None,
    radius: torch.Tensor | None = None,
) -> Iterator[Neighbours]:
    """The neighbourhoods of all observations (or of ``observations = (first, stop)``), chunk
    by chunk; ``radius`` is :func:`point_radius`, when the caller already has it."""
    radius = point_radius(points, config) if radius is None else radius
    w = config.window
    dy, dx = torch.meshgrid(torch.arange(-w, w + 1), torch.arange(-w, w + 1), indexing="ij")
    dx, dy = dx.reshape(1, -1), dy.reshape(1, -1)
    obs_point = points.obs_point
    eligible = table.eligible_object
    first, stop = observations or (0, points.num_observations)
    for start in range(first, stop, config.chunk_observations):
        obs = torch.arange(start, min(start + config.chunk_observations, stop))
        camera = points.obs_camera[obs].long()
        point = obs_point[obs]
        xy = points.obs_pixel[obs].floor().long()
        x, y = xy[:, :1] + dx, xy[:, 1:] + dy
        width, height = table.width[camera][:, None], table.height[camera][:, None]
        inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
        pixel = torch.where(inside, table.offset[camera][:, None] + y * width + x, 0)
        offset = table.position[pixel] - points.position[point][:, None]
        distance = torch.linalg.norm(offset, dim=-1) / radius[point][:, None]
        mask = inside & (eligible[pixel] == points.object_id[point][:, None]) & (distance <= 1.0)
        yield Neighbours(obs, point, pixel, mask, distance)
