"""Neighbourhoods: the pixels around each point's observations, in every camera that sees it.

For an observation of point ``n`` at pixel ``p`` of camera ``c``, the window is the
``(2w + 1)^2`` pixels around ``p`` in ``c``; a pixel of it is a neighbour when it holds an
observation (every pixel holds at most one) of a point of the same object, that observation is
not mixed (``obs_mixed``, set by :mod:`.mixed_pixels`), and that point lies within
the world radius of ``n``. A neighbour is therefore an observation, and what the stages read of
it (radiance, point, position, normal, irradiance) comes from the observation and point tables:
the only per-pixel buffer is the map from pixel to observation (4 bytes a pixel).

A point's neighbourhood is the union of the windows of its observations, visited best view
first (smallest pixel footprint) until ``max_neighbours`` are gathered: the work per point is
bounded whatever the number of cameras.

Two implementations read the same :class:`NeighbourTables`: compiled kernels on the CPU
(:mod:`drprep_torch.stages.neighbour_kernels`) and plain torch (:func:`gather`) on any device, the
reference the kernels are tested against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .. import spill
from ..errors import is_count, is_real, require
from ..numerics import TINY
from ..points import DRPoints
from ..projection import MAX_FOOTPRINT_STRETCH, CameraArrays, pixel_footprints
from ..spill import empty_tensor, spill_tensor
from .neighbour_kernels import (
    NeighbourArrays,
    NeighbourBounds,
    flat_pixels_kernel,
    visit_order_kernel,
)


@dataclass(frozen=True)
class NeighbourhoodConfig:
    """Which pixels around a point's observations count as its neighbours.

    Attributes:
        window: half-size in pixels of the window searched around each observation.
        radius_footprints: world radius, in pixel footprints at the point (mean over the
            point's cameras): neighbours farther from the point are left out.
        max_neighbours: windows are gathered, best view first, until this many neighbours
            are found (the last window is kept whole). 160 holds three cameras' full 7x7
            windows, so a point seen by up to three cameras keeps its whole neighbourhood.
        chunk_points: points handled at once by the torch implementation, to bound memory.
    """

    window: int = 3
    radius_footprints: float = 2.5
    max_neighbours: int = 160
    chunk_points: int = 1 << 14

    def __post_init__(self) -> None:
        require(is_count(self.window) and self.window >= 0, "window", ">= 0", self.window)
        radius = self.radius_footprints
        require(is_real(radius) and radius > 0, "radius_footprints", "> 0", radius)
        most = self.max_neighbours
        require(is_count(most) and most >= 1, "max_neighbours", "an integer >= 1", most)
        chunk = self.chunk_points
        require(is_count(chunk) and chunk >= 1, "chunk_points", "an integer >= 1", chunk)

    def kernel_bounds(self) -> NeighbourBounds:
        """The bounds as the compiled kernels read them."""
        return NeighbourBounds(
            int(self.window), int(self.max_neighbours), float(self.radius_footprints)
        )


def footprints(points: DRPoints, observations: torch.Tensor | None = None) -> torch.Tensor:
    """``(M,) float32`` world size of a pixel at each observation (depth / f, widened for
    oblique views); ``(k,)`` for the ``observations: (k,) int64`` given."""
    camera = points.obs_camera.long()
    point = points.obs_point
    if observations is not None:
        camera, point = camera[observations], point[observations]
    return pixel_footprints(
        points.position[point],
        points.normal[point],
        points.camera_to_world[camera],
        points.intrinsics[camera, 0],
        MAX_FOOTPRINT_STRETCH,
    )


def observation_map(points: DRPoints) -> tuple[torch.Tensor, torch.Tensor]:
    """Every camera's pixels, camera after camera in raster order, mapped to the observation
    each holds: ``(P,) int32`` (-1: none) and the first pixel of each camera ``(C + 1,)``."""
    sizes = points.image_sizes.long()
    offset = torch.zeros(len(sizes) + 1, dtype=torch.int64, device=points.device)
    offset[1:] = torch.cumsum(sizes[:, 0] * sizes[:, 1], 0)
    flat = observation_pixels(points, offset)
    mapping = empty_tensor((int(offset[-1]),), torch.int32, points.device).fill_(-1)
    mapping[flat] = torch.arange(points.num_observations, dtype=torch.int32, device=points.device)
    return mapping, offset


def observation_pixels(points: DRPoints, offset: torch.Tensor) -> torch.Tensor:
    """``(M,) int64`` flat index (as in :func:`observation_map`) of each observation's pixel."""
    if points.device.type == "cpu":
        flat = flat_pixels_kernel(
            points.obs_camera.numpy(),
            points.obs_pixel.numpy(),
            offset.numpy(),
            np.ascontiguousarray(points.image_sizes[:, 0].numpy()),
        )
        return torch.from_numpy(flat)
    camera = points.obs_camera.long()
    xy = points.obs_pixel.floor().long()
    return offset[camera] + xy[:, 1] * points.image_sizes[camera, 0].long() + xy[:, 0]


def _visit_order(points: DRPoints) -> tuple[torch.Tensor, torch.Tensor]:
    """Every point's observations best view first (smallest :func:`footprints`), and each
    point's mean footprint: compiled on the CPU, two stable sorts elsewhere."""
    if points.device.type == "cpu":
        visit, mean = visit_order_kernel(
            points.obs_offsets.numpy(),
            points.obs_camera.numpy(),
            np.ascontiguousarray(points.position.numpy()),
            np.ascontiguousarray(points.normal.numpy()),
            CameraArrays.of(points.camera_to_world, points.intrinsics),
            MAX_FOOTPRINT_STRETCH,
        )
        return torch.from_numpy(visit), torch.from_numpy(mean)
    footprint = footprints(points)
    point = points.obs_point
    total = torch.zeros(points.num_points, device=points.device).index_add_(0, point, footprint)
    by_footprint = torch.sort(footprint, stable=True).indices
    visit = by_footprint[torch.sort(point[by_footprint], stable=True).indices]
    return visit, total / points.obs_count.clamp(min=1)


#: Bits per axis of the Z-order key: three of them fill 63 of an int64's bits.
Z_ORDER_BITS = 21


def z_order(position: torch.Tensor) -> torch.Tensor:
    """``(N,) int64`` the points ``position: (N, 3)`` along a Z-order (Morton) curve over
    their bounding box, ties in index order: points close along it are close in space.

    The key interleaves the bits of the three coordinates, each quantised to
    :data:`Z_ORDER_BITS` bits, so every aligned cube of the grid is one run of the order.
    """
    if len(position) == 0:
        return torch.zeros(0, dtype=torch.int64, device=position.device)
    low = position.amin(dim=0)
    extent = (position.amax(dim=0) - low).max().clamp(min=TINY)
    most = (1 << Z_ORDER_BITS) - 1
    cells = ((position - low) * (most / extent)).clamp(0, most).long()
    key = torch.zeros(len(position), dtype=torch.int64, device=position.device)
    for axis in range(3):
        key |= _spread_bits(cells[:, axis]) << axis
    return torch.sort(key, stable=True).indices


def _spread_bits(value: torch.Tensor) -> torch.Tensor:
    """Each of the low 21 bits of ``value: int64`` moved to every third bit (bit i to 3i)."""
    for shift, mask in (
        (32, 0x1F00000000FFFF),
        (16, 0x1F0000FF0000FF),
        (8, 0x100F00F00F00F00F),
        (4, 0x10C30C30C30C30C3),
        (2, 0x1249249249249249),
    ):
        value = (value | (value << shift)) & mask
    return value


class SharedTables:
    """Builds :class:`NeighbourTables` once for stages that leave what they read unchanged
    (noise detection, denoising and the mixed-pixel blend change flags and values only).

    A stage calls ``tables(points)``; the tables are rebuilt whenever one of the tensors they
    are made from is another object than last time. They hold no stage's bounds (window,
    radius, number of neighbours are the kernels' arguments), so stages with different
    neighbourhoods share them.
    """

    _READ = ("obs_offsets", "obs_camera", "obs_pixel", "obs_mixed", "position", "normal",
             "object_id", "camera_to_world", "intrinsics", "image_sizes")  # fmt: skip

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._tables: NeighbourTables | None = None

    def __call__(self, points: DRPoints) -> NeighbourTables:
        key = tuple(getattr(points, name) for name in self._READ)
        same = self._key is not None and all(a is b for a, b in zip(key, self._key, strict=True))
        if self._tables is None or not same:
            self._key, self._tables = key, NeighbourTables.of(points)
        return self._tables


@dataclass
class NeighbourTables:
    """What gathering neighbourhoods reads, as flat contiguous tensors on one device.

    ``visit`` lists every point's observations (``offsets[n]:offsets[n + 1]``) best view first;
    ``obs_map`` maps each camera's pixels (from ``cam_offset``) to the observation they hold.
    ``order`` lists the points along :func:`z_order`: the compiled kernels visit them in it,
    so consecutive points share most of their neighbours and find their rows still in cache
    (at 32 cameras x 800^2 the denoising fit takes half the time it takes in index order).
    """

    offsets: torch.Tensor  # (N + 1,) int64
    visit: torch.Tensor  # (M,) int64
    obs_camera: torch.Tensor  # (M,) int32
    obs_x: torch.Tensor  # (M,) int32, pixel column holding the observation
    obs_y: torch.Tensor  # (M,) int32, pixel row
    obs_point: torch.Tensor  # (M,) int64
    obs_usable: torch.Tensor  # (M,) bool, may be a neighbour (not mixed)
    obs_map: torch.Tensor  # (P,) int32
    cam_offset: torch.Tensor  # (C + 1,) int64
    cam_width: torch.Tensor  # (C,) int64
    cam_height: torch.Tensor  # (C,) int64
    position: torch.Tensor  # (N, 3) float32
    object_id: torch.Tensor  # (N,) int32
    footprint: torch.Tensor  # (N,) float32, mean pixel footprint: the radius's unit
    order: torch.Tensor  # (N,) int64, the points in the kernels' visiting order

    @classmethod
    def of(cls, points: DRPoints) -> NeighbourTables:
        # Where a capture spills, so do the tables: each is moved as soon as it is made, so
        # that no two of them are held in ordinary memory at once.
        visit, mean_footprint = _visit_order(points)
        visit = spill_tensor(visit)
        mapping, offset = observation_map(points)
        m, device = points.num_observations, points.device
        obs_x, obs_y = (empty_tensor((m,), torch.int32, device) for _ in range(2))
        obs_x.copy_(points.obs_pixel[:, 0].floor())
        obs_y.copy_(points.obs_pixel[:, 1].floor())
        sizes = points.image_sizes.long()
        return cls(
            offsets=points.obs_offsets,
            visit=visit,
            obs_camera=points.obs_camera,
            obs_x=obs_x,
            obs_y=obs_y,
            obs_point=points.obs_point,
            obs_usable=spill_tensor(~points.obs_mixed),
            obs_map=mapping,
            cam_offset=offset,
            cam_width=sizes[:, 0].contiguous(),
            cam_height=sizes[:, 1].contiguous(),
            position=points.position.contiguous(),
            object_id=points.object_id,
            footprint=mean_footprint,
            order=z_order(points.position),
        )

    def in_point_order(self, rows: np.ndarray) -> np.ndarray:
        """``rows``, a row per point in :attr:`order` (a kernel's joined shards), in point
        order."""
        out = spill.empty(rows.shape, rows.dtype)
        out[self.order.numpy()] = rows
        return out

    def arrays(self) -> NeighbourArrays:
        """The tables as the compiled kernels read them (contiguous numpy views)."""
        return NeighbourArrays(
            *(
                np.ascontiguousarray(getattr(self, name).cpu().numpy())
                for name in NeighbourArrays._fields
            )
        )


@dataclass
class Neighbours:
    """The neighbours of a block of points, flat: R (point, neighbour) pairs.

    Attributes:
        point: ``(R,) int64`` the point. observation: ``(R,) int64`` the neighbour (an
            observation, held in its own camera's window).
        distance: ``(R,) float32`` its point's world distance from the point, over the radius.
        rank: ``(R,) int64`` its place in the point's neighbourhood (0, 1, ...).
    """

    point: torch.Tensor
    observation: torch.Tensor
    distance: torch.Tensor
    rank: torch.Tensor


def gather(tables: NeighbourTables, config: NeighbourhoodConfig, first: int, stop: int):
    """The neighbours of points ``first:stop``, in plain torch (any device), in the order the
    compiled kernels visit them."""
    device = tables.position.device
    w = config.window
    dy, dx = torch.meshgrid(
        torch.arange(-w, w + 1, device=device),
        torch.arange(-w, w + 1, device=device),
        indexing="ij",
    )
    dx, dy = dx.reshape(1, -1), dy.reshape(1, -1)
    lo, hi = int(tables.offsets[first]), int(tables.offsets[stop])
    obs = tables.visit[lo:hi]
    point = tables.obs_point[obs]
    camera = tables.obs_camera[obs].long()
    x, y = tables.obs_x[obs].long()[:, None] + dx, tables.obs_y[obs].long()[:, None] + dy
    width, height = tables.cam_width[camera][:, None], tables.cam_height[camera][:, None]
    inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    pixel = torch.where(inside, tables.cam_offset[camera][:, None] + y * width + x, 0)
    neighbour = tables.obs_map[pixel].long()
    ok = inside & (neighbour >= 0)
    neighbour = neighbour.clamp(min=0)
    ok &= tables.obs_usable[neighbour]
    their_point = tables.obs_point[neighbour]
    ok &= tables.object_id[their_point] == tables.object_id[point][:, None]
    offset = tables.position[their_point] - tables.position[point][:, None]
    radius = tables.footprint[point] * config.radius_footprints
    distance = torch.linalg.norm(offset, dim=-1) / radius[:, None]
    ok &= distance <= 1.0
    # A window is gathered while fewer than max_neighbours were found before it.
    found = ok.sum(dim=1)
    before = torch.cumsum(found, 0) - found
    segment = tables.offsets[point] - lo
    start_of_point = (torch.cumsum(found, 0) - found)[segment]
    ok &= ((before - start_of_point) < config.max_neighbours)[:, None]
    rows, slots = torch.nonzero(ok, as_tuple=True)
    rank_in_block = torch.arange(rows.numel(), device=device)
    counts = torch.bincount(point[rows] - first, minlength=stop - first)
    starts = torch.cumsum(counts, 0) - counts
    return Neighbours(
        point=point[rows],
        observation=neighbour[rows, slots],
        distance=distance[rows, slots],
        rank=rank_in_block - starts[point[rows] - first],
    )
