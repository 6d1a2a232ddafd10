"""DRPoints: the struct of tensors every stage takes and returns.

N points, M observations grouped by point in CSR form (``obs_offsets``), plus each camera's
per-pixel hit buffers (:class:`CameraView`) that the neighbourhood-based stages read. The
fields and their meaning are listed below.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

from .camera_order import by_camera
from .errors import usable_device
from .points_file import load_points, save_points
from .points_info import PointsInfo
from .spill import spill_tensor

#: obs_highlight codes.
HIGHLIGHT_NONE, HIGHLIGHT_PHONG, HIGHLIGHT_MIRROR = 0, 1, 2


class MissingViewsError(ValueError):
    """A per-pixel stage was given DRPoints without their camera views (loaded from a
    points file saved without them)."""


@dataclass
class CameraView:
    """One camera's per-pixel buffers, ``(H, W)`` in raster order (row ``j``, column ``i``).

    Attributes:
        object_id: ``(H, W) int32`` object hit by the pixel-centre ray; -1 none, -2 a light.
        primitive_id: ``(H, W) int32`` triangle within that object (index in its mesh file).
        normal: ``(H, W, 3) float32`` unit geometric normal, turned toward this camera.
        point: ``(H, W) int32`` the DRPoint that holds this pixel, -1 if none.
        radiance: ``(H, W, 3) float32`` observed linear RGB; 0 where not ``valid``.
        valid: ``(H, W) bool`` False where the image held NaN, ±Inf or a negative value.
    """

    object_id: torch.Tensor
    primitive_id: torch.Tensor
    normal: torch.Tensor
    point: torch.Tensor
    radiance: torch.Tensor
    valid: torch.Tensor

    @property
    def shape(self) -> tuple[int, int]:
        height, width = self.object_id.shape
        return int(height), int(width)

    @property
    def direct(self) -> torch.Tensor:
        """``(H, W) bool``: the pixel belongs to a point with direct illumination."""
        return self.point >= 0

    def to(self, device: torch.device | str) -> CameraView:
        return self.map_tensors(lambda t: t.to(device))

    def map_tensors(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> CameraView:
        """Every buffer passed through ``fn``."""
        return CameraView(**{f.name: fn(getattr(self, f.name)) for f in fields(self)})

    def state(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_POINT_FIELDS = (
    "position",
    "normal",
    "object_id",
    "primitive_id",
    "light_visibility",
    "irradiance",
    "score",
    "selected",
)
_OBS_FIELDS = (
    "obs_camera",
    "obs_pixel",
    "obs_radiance",
    "obs_noisy",
    "obs_highlight",
    "obs_mixed",
    "obs_denoised",
)


#: The cached properties of DRPoints and the fields each is computed from.
_CACHED_FROM = {
    "obs_point": ("obs_offsets",),
    "_by_camera": ("obs_camera", "obs_pixel", "image_sizes", "camera_names"),
}


@dataclass
class DRPoints:
    """Direct-lit scene points and their observations from every camera that sees them.

    Point fields (N = number of points, L = number of lights):
        position: ``(N, 3) float32`` world-space hit point.
        normal: ``(N, 3) float32`` unit geometric normal, on the lit side.
        object_id: ``(N,) int32`` index into ``object_names``.
        primitive_id: ``(N,) int32`` triangle index within the object's mesh file.
        light_visibility: ``(N, L) float32`` unoccluded fraction of each light.
        irradiance: ``(N, L, 3) float32`` direct irradiance from each light.
        score: ``(N,) float32`` selection score (0 until selection runs).
        selected: ``(N,) bool`` current selection (all True until selection runs).

    Observation fields (M observations, those of point n at ``obs_offsets[n]:obs_offsets[n+1]``):
        obs_offsets: ``(N + 1,) int64``.
        obs_camera: ``(M,) int32`` camera index.
        obs_pixel: ``(M, 2) float32`` continuous ``(x, y)`` of the point in that camera.
        obs_radiance: ``(M, 3) float32`` observed RGB of the pixel holding it.
        obs_noisy: ``(M,) bool``; obs_highlight: ``(M,) uint8`` (0, 1 = 20° cone, 2 = 5° cone);
        obs_mixed: ``(M,) bool``; obs_denoised: ``(M, 3) float32`` (a copy of obs_radiance until
        denoising runs).

    Cameras (C) and provenance:
        views: one :class:`CameraView` per camera, or none when loaded from a file saved
            without them (:attr:`has_views`; only the per-pixel stages need them).
        camera_to_world: ``(C, 4, 4) float32`` OpenCV-convention camera-to-world.
        intrinsics: ``(C, 4) float32`` ``fx, fy, cx, cy`` in pixels.
        image_sizes: ``(C, 2) int64`` width and height of each camera's image.
        object_names, camera_names, light_names: names in index order.
        scene_hash: :attr:`Scene.content_hash` of the scene the points were made from.
        geometry_hash: its :attr:`Scene.geometry_hash` (the scene without its images).
        info: how the points were made (:class:`~drprep_torch.points_info.PointsInfo`):
            stage timings, ray counts and configuration, the surface kinds, the selection,
            and where the scene file says so (a Mitsuba scene) per object its material.
    """

    position: torch.Tensor
    normal: torch.Tensor
    object_id: torch.Tensor
    primitive_id: torch.Tensor
    light_visibility: torch.Tensor
    irradiance: torch.Tensor
    obs_offsets: torch.Tensor
    obs_camera: torch.Tensor
    obs_pixel: torch.Tensor
    obs_radiance: torch.Tensor
    obs_noisy: torch.Tensor
    obs_highlight: torch.Tensor
    obs_mixed: torch.Tensor
    obs_denoised: torch.Tensor
    score: torch.Tensor
    selected: torch.Tensor
    views: list[CameraView]
    camera_to_world: torch.Tensor
    intrinsics: torch.Tensor
    image_sizes: torch.Tensor
    object_names: list[str]
    camera_names: list[str]
    light_names: list[str]
    scene_hash: str
    geometry_hash: str = ""
    info: PointsInfo = field(default_factory=PointsInfo)

    @property
    def num_points(self) -> int:
        return int(self.position.shape[0])

    @property
    def num_observations(self) -> int:
        return int(self.obs_camera.shape[0])

    @property
    def num_cameras(self) -> int:
        """C, the cameras the points were formed from (with or without their views)."""
        return len(self.camera_names)

    @property
    def has_views(self) -> bool:
        """Whether every camera's per-pixel buffers are here (a points file saved without
        them loads with ``views == []``: everything but the per-pixel stages works)."""
        return len(self.views) == self.num_cameras

    def require_views(self, needed_by: str) -> None:
        """Raise :class:`MissingViewsError` naming ``needed_by`` unless :attr:`has_views`."""
        if not self.has_views:
            raise MissingViewsError(
                f"{needed_by} reads each camera's per-pixel buffers, which these DRPoints do "
                "not hold: they were loaded from a points file saved without them; run "
                "`drprep preprocess --keep-views` (or DRPoints.save(path, views=True)) to keep "
                "them. The Dataset, the selection and the reselection hook need none."
            )

    @property
    def device(self) -> torch.device:
        return self.position.device

    @property
    def obs_count(self) -> torch.Tensor:
        """``(N,) int64`` number of cameras that observe each point."""
        return self.obs_offsets[1:] - self.obs_offsets[:-1]

    @functools.cached_property
    def obs_point(self) -> torch.Tensor:
        """``(M,) int64`` the point each observation belongs to (computed once per DRPoints:
        stages return new DRPoints rather than changing tensors in place)."""
        idx = torch.arange(self.num_points, device=self.obs_offsets.device)
        return spill_tensor(torch.repeat_interleave(idx, self.obs_count))

    @functools.cached_property
    def _by_camera(self) -> tuple[torch.Tensor, torch.Tensor, list[int]]:
        """Observations sorted by camera (stable), the flat pixel ``row * W + column`` of each
        in that order, and where each camera's run starts (:func:`.camera_order.by_camera`):
        ordered once, so that asking for every camera's observations costs O(M), not O(C M)."""
        return by_camera(
            self.obs_camera, self.obs_pixel, self.image_sizes[:, 0], len(self.camera_names)
        )

    def pixels_of(self, camera: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The observations of one camera and the flat pixel (``row * W + column``) that
        holds each: ``(index, pixel)``, both ``(k,) int64``."""
        order, pixel, starts = self._by_camera
        run = slice(starts[camera], starts[camera + 1])
        return order[run], pixel[run].long()

    def observations_in(self, camera: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The observations of one camera: ``(index, row, column)``, each ``(k,) int64``, with
        the pixel that holds each."""
        index, pixel = self.pixels_of(camera)
        width = int(self.image_sizes[camera, 0])
        return index, pixel // width, pixel % width

    def flag_masks(self, camera: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(H, W) bool`` masks of one camera: the pixels whose observation is noisy, and
        those whose observation is a highlight (either code)."""
        return self.paint(camera, self.obs_noisy), self.paint(camera, self.obs_highlight) > 0

    def paint(
        self, camera: int, values: torch.Tensor, image: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Per-observation ``values: (M, ...)`` written into one camera's image, at the pixel
        that holds each observation of that camera.

        Args:
            image: ``(H, W, ...)`` written in place when contiguous (else a contiguous copy is
                painted and returned); default zeros of ``values``' dtype.
        """
        if image is None:
            width, height = self.image_sizes[camera].tolist()
            shape = (height, width, *values.shape[1:])
            image = torch.zeros(shape, dtype=values.dtype, device=values.device)
        image = image.contiguous()
        index, pixel = self.pixels_of(camera)
        flat = image.view(-1, *image.shape[2:])
        flat.index_copy_(0, pixel.to(image.device), values[index].to(image.device, image.dtype))
        return image

    def memory_bytes(self) -> dict[str, float]:
        """Bytes the tensors hold: per-point and per-observation ones (what the Dataset keeps),
        per observation; the camera views, per pixel."""
        kept = sum(getattr(self, n).nbytes for n in _POINT_FIELDS + _OBS_FIELDS)
        kept += self.obs_offsets.nbytes
        view_bytes = sum(t.nbytes for v in self.views for t in v.state().values())
        pixels = sum(v.object_id.numel() for v in self.views)
        return {
            "points_and_observations": kept,
            "bytes_per_observation": kept / max(self.num_observations, 1),
            "views": view_bytes,
            "view_bytes_per_pixel": view_bytes / max(pixels, 1),
        }

    def replace(self, **changes: Any) -> DRPoints:
        """A shallow copy with some fields replaced (stages return new DRPoints this way).

        What is computed once per DRPoints from the observation tables carries over when the
        tables it is made from are the same objects.
        """
        copy = dataclasses.replace(self, **changes)
        for cached, made_from in _CACHED_FROM.items():
            same = all(getattr(copy, name) is getattr(self, name) for name in made_from)
            if cached in self.__dict__ and same:
                copy.__dict__[cached] = self.__dict__[cached]
        return copy

    def to(self, device: torch.device | str) -> DRPoints:
        """Every tensor, the camera views' included, on ``device``."""
        return self.map_tensors(lambda t: t.to(device))

    def map_tensors(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> DRPoints:
        """Every tensor, the camera views' included, passed through ``fn``."""
        names = (*_POINT_FIELDS, *_OBS_FIELDS, "obs_offsets")
        return self.replace(
            **{name: fn(getattr(self, name)) for name in names},
            views=[v.map_tensors(fn) for v in self.views],
            camera_to_world=fn(self.camera_to_world),
            intrinsics=fn(self.intrinsics),
            image_sizes=fn(self.image_sizes),
        )

    def __repr__(self) -> str:
        return (
            f"DRPoints({self.num_points} points, {self.num_observations} observations, "
            f"{self.num_cameras} cameras{'' if self.has_views else ' (no camera views)'}, "
            f"{len(self.object_names)} objects, {len(self.light_names)} lights, "
            f"device={self.device})"
        )

    # ---------------------------------------------------------------------------------------
    # Persistence
    # ---------------------------------------------------------------------------------------

    def save(self, path: str | Path, views: bool = True) -> Path:
        """Write everything to one safetensors file, atomically (:mod:`drprep_torch.points_file`).

        Args:
            path: the file (``.safetensors``).
            views: include the per-camera pixel buffers (about 25 bytes a pixel; the Dataset
                and reselection need none of them, the multi-view stages do).

        The file records the format version, the scene's content hash and a checksum, so
        :meth:`load` detects a stale, foreign or damaged file. ``info`` is saved without its
        run entries (timings, threads), so the same inputs give the same bytes.
        """
        tensors = {name: getattr(self, name) for name in _POINT_FIELDS + _OBS_FIELDS}
        tensors.update(
            obs_offsets=self.obs_offsets,
            camera_to_world=self.camera_to_world,
            intrinsics=self.intrinsics,
            image_sizes=self.image_sizes,
        )
        meta = {
            "scene_hash": self.scene_hash,
            "geometry_hash": self.geometry_hash,
            "object_names": list(self.object_names),
            "camera_names": list(self.camera_names),
            "light_names": list(self.light_names),
            "info": self.info.to_json(run=False),
        }
        buffers = [v.state() for v in self.views] if views else []
        return save_points(Path(path), tensors, buffers, meta)

    @classmethod
    def load(
        cls,
        path: str | Path,
        scene_hash: str | None = None,
        map_location: torch.device | str = "cpu",
    ) -> DRPoints:
        """Read a file written by :meth:`save`, checking it whole first.

        Args:
            path: the file.
            scene_hash: when given (``scene.content_hash``), the file must have been made from
                that scene.
            map_location: device for the tensors.

        Raises:
            InputError: not a DRPoints file, another format version, another scene, missing
                or inconsistent tensors, or a checksum that does not match.
        """
        tensors, views, meta = load_points(
            Path(path), scene_hash, usable_device(map_location, "map_location")
        )
        meta["info"] = PointsInfo.from_json(meta["info"], path)
        return cls(**tensors, views=[CameraView(**v) for v in views], **meta)
