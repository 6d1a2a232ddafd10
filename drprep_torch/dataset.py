"""The torch Dataset of selected observations (SPEC "Interfaces users rely on").

Each sample is one observation of a selected point: the ray a differentiable renderer traces
(camera centre, unit direction through the observed continuous pixel coordinates), the pixel,
the camera, the target RGB (the denoised radiance), the point and its object, and a weight.

The Dataset holds every observation in two packed tensors (a float table and an int table),
so a batch is two row gathers. The current selection is an index table in shared memory:
:meth:`DRPointDataset.reselect` rewrites it in place and DataLoader workers, persistent ones
included, read the new selection at their next batch.

Two ways to batch:

- ``DataLoader(ds, batch_size=4096)`` works as for any map-style dataset (``__getitems__``
  gathers once and hands ``default_collate`` a list of samples), but collating 4096 dicts is
  slow.
- ``batch_loader(ds, batch_size=4096)`` (or ``DataLoader(ds, batch_size=None,
  sampler=DRPointBatchSampler(ds, 4096))``) passes whole index batches to ``ds[indices]``,
  which returns a batched dict straight from the gathers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import torch

from .colour import luminance
from .points import DRPoints
from .selection import SelectionConfig, camera_weighted_scores, select, top_fraction_per_object

#: Columns of the float table: name -> (start, stop).
_FLOATS = {"origin": (0, 3), "direction": (3, 6), "pixel": (6, 8), "radiance": (8, 11)}
_WEIGHT = 11
#: Columns of the int table.
_INTS = {"camera": 0, "point": 1, "object": 2, "observation": 3}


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


def _sample_table(points: DRPoints, weights: SampleWeights) -> tuple[torch.Tensor, torch.Tensor]:
    """``(M, 12) float32`` origin, direction, pixel, target RGB, weight and
    ``(M, 4) int32`` camera, point, object, observation index."""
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
    ints = torch.stack(
        [
            cam,
            obs_point,
            points.object_id.long()[obs_point],
            torch.arange(points.num_observations),
        ],
        dim=1,
    )
    if points.num_observations >= 2**31:
        raise ValueError("more than 2^31 observations do not fit the int32 sample table")
    return floats.contiguous(), ints.to(torch.int32).contiguous()


class DRPointDataset(torch.utils.data.Dataset):
    """Map-style Dataset of the selected points' observations.

    Args:
        points: DRPoints after denoising (``obs_denoised`` is the target).
        fraction: select the top ``fraction`` of each object's points now (SPEC step 6);
            ``None`` keeps ``points.selected`` as it is.
        selection: camera weighting and luminance scale of the selection (its ``fraction``
            is overridden by ``fraction`` when that is given).
        weights: the per-observation weights (:class:`SampleWeights`).
        device: where the tables live and batches are gathered. With a CUDA device use
            ``num_workers=0``; on the CPU the selection is shared with workers.

    A sample (``ds[i]``) and a batch (``ds[indices]``, a list or 1-D tensor) are dicts:
        origin ``(..., 3) float32`` camera centre; direction ``(..., 3) float32`` unit ray;
        pixel ``(..., 2) float32`` continuous (x, y); radiance ``(..., 3) float32`` target RGB;
        weight ``(...) float32``; camera, point, object, observation ``(...) int64``
        (observation indexes the DRPoints' observation arrays).
    """

    def __init__(
        self,
        points: DRPoints,
        fraction: float | None = None,
        *,
        selection: SelectionConfig | None = None,
        weights: SampleWeights | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        points = points.to("cpu")
        self.selection = selection or SelectionConfig()
        if fraction is not None:
            self.selection = dataclasses.replace(self.selection, fraction=fraction)
            points = select(points, self.selection)
        self.weights = weights or SampleWeights()
        self.device = torch.device(device)
        self.num_points = points.num_points
        self.num_cameras = len(points.views)
        self.camera_names = list(points.camera_names)
        self.image_shapes = [tuple(view.shape) for view in points.views]
        self.object_names = list(points.object_names)
        floats, ints = _sample_table(points, self.weights)
        self._floats = floats.to(self.device)
        self._ints = ints.to(self.device)
        self._point_object = points.object_id.long().to(self.device)
        self._counted = None if self.selection.count_mixed else ~points.obs_mixed.to(self.device)
        m = points.num_observations
        # Fixed-size tables in shared memory: the first `_count` entries of `_order` are the
        # selected observations, `_point_selected` the selected points.
        self._order = torch.zeros(m, dtype=torch.int64, device=self.device)
        self._count = torch.zeros(1, dtype=torch.int64)
        self._point_selected = torch.zeros(points.num_points, dtype=torch.bool, device=self.device)
        if self.device.type == "cpu":
            for table in (self._order, self._count, self._point_selected):
                table.share_memory_()
        self._apply_selection(points.selected.to(self.device))

    # -- the selection ----------------------------------------------------------------------

    def _apply_selection(self, selected_points: torch.Tensor) -> float:
        previous = self._point_selected.clone()
        chosen = torch.nonzero(selected_points[self._ints[:, _INTS["point"]].long()]).squeeze(1)
        self._order[: chosen.numel()] = chosen
        self._point_selected.copy_(selected_points)
        self._count[0] = chosen.numel()
        kept = (previous & selected_points).sum()
        return 1.0 - float(kept) / max(int(selected_points.sum()), 1)

    @property
    def selected_points(self) -> torch.Tensor:
        """``(N,) bool`` the currently selected points."""
        return self._point_selected

    def observation_values(self, renders: Sequence[torch.Tensor]) -> torch.Tensor:
        """``(M,) float32`` luminance of full renders (one ``(H, W, 3)`` image per camera) at
        every observation's pixel."""
        return luminance(self.render_at_observations(renders), self.selection.luminance_scale)

    def render_at_observations(self, renders: Sequence[torch.Tensor]) -> torch.Tensor:
        """``(M, 3) float32``: the RGB of per-camera images at every observation's pixel."""
        if len(renders) != self.num_cameras:
            raise ValueError(f"expected {self.num_cameras} renders, got {len(renders)}")
        pixel = self._floats[:, 6:8].floor().long()
        camera = self._ints[:, _INTS["camera"]].long()
        out = torch.zeros(len(camera), 3, device=self.device)
        for c, image in enumerate(renders):
            image = torch.as_tensor(image, device=self.device, dtype=torch.float32)
            if image.ndim != 3 or tuple(image.shape[:2]) != self.image_shapes[c]:
                raise ValueError(
                    f"render of camera {self.camera_names[c]} has shape {tuple(image.shape)}, "
                    f"expected {self.image_shapes[c]} + (3,)"
                )
            mine = torch.nonzero(camera == c).squeeze(1)
            out[mine] = image[pixel[mine, 1], pixel[mine, 0], :3]
        return out

    def observation_targets(self) -> torch.Tensor:
        """``(M, 3) float32`` the target RGB of every observation (selected or not)."""
        a, b = _FLOATS["radiance"]
        return self._floats[:, a:b]

    def reselect(self, observation_values: torch.Tensor, fraction: float | None = None) -> float:
        """Select again, ranking points by ``observation_values: (M,)`` (with the camera
        weighting of the selection config) and keeping the top ``fraction`` per object.

        Returns the share of the newly selected points that were not selected before.
        """
        fraction = self.selection.fraction if fraction is None else fraction
        scores = camera_weighted_scores(
            observation_values.to(self.device),
            self._ints[:, _INTS["point"]].long(),
            self.num_points,
            self.num_cameras,
            self.selection.camera_weight,
            self._counted,
        )
        return self._apply_selection(top_fraction_per_object(scores, self._point_object, fraction))

    # -- samples ----------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._count[0])

    def fetch(self, indices: torch.Tensor) -> dict[str, torch.Tensor]:
        """The batch of samples ``indices: (B,) int64`` as one dict of ``(B, ...)`` tensors.

        Indices wrap around (negative ones count from the end, and a batch drawn just before
        a reselection that shrank the set still gets valid samples).
        """
        count = self._count[0].item()
        if count == 0:
            raise IndexError("DRPointDataset has no selected observations")
        indices = torch.as_tensor(indices, dtype=torch.int64, device=self.device)
        if indices.numel():
            low, high = torch.aminmax(indices)
            if int(high) >= count or int(low) < 0:
                indices = indices.remainder(count)
        rows = torch.index_select(self._order, 0, indices)
        floats = torch.index_select(self._floats, 0, rows)
        ints = torch.index_select(self._ints, 0, rows).long()
        batch = {name: floats[:, a:b] for name, (a, b) in _FLOATS.items()}
        batch["weight"] = floats[:, _WEIGHT]
        batch.update({name: ints[:, column] for name, column in _INTS.items()})
        return batch

    def __getitem__(self, index):
        if isinstance(index, int) or (torch.is_tensor(index) and index.ndim == 0):
            index = int(index)
            if not -len(self) <= index < len(self):
                raise IndexError(f"index {index} out of range for {len(self)} samples")
            batch = self.fetch(torch.tensor([index % len(self)]))
            return {name: value[0] for name, value in batch.items()}
        return self.fetch(torch.as_tensor(index))

    def __getitems__(self, indices: list[int]) -> list[dict[str, torch.Tensor]]:
        """What ``DataLoader(ds, batch_size=B)`` calls: one gather, then a list of samples
        for ``default_collate``."""
        batch = self.fetch(torch.as_tensor(indices))
        names = list(batch)
        columns = [batch[name].unbind(0) for name in names]
        return [dict(zip(names, sample, strict=True)) for sample in zip(*columns, strict=True)]

    def camera_samples(self, camera: int) -> dict[str, torch.Tensor]:
        """Every selected sample of one camera, as one batch (a renderer that renders one
        sensor at a time trains on these together)."""
        rows = self._order[: len(self)]
        mine = torch.nonzero(self._ints[rows, _INTS["camera"]] == camera).squeeze(1)
        return self.fetch(mine)

    def per_camera(self) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        """``(camera, batch)`` for each camera with selected samples."""
        for c in range(self.num_cameras):
            batch = self.camera_samples(c)
            if batch["camera"].numel():
                yield c, batch

    def nbytes(self) -> int:
        """Bytes of the tables the Dataset holds."""
        tables = [self._floats, self._ints, self._order, self._point_selected, self._point_object]
        if self._counted is not None:
            tables.append(self._counted)
        return sum(t.numel() * t.element_size() for t in tables)

    def __repr__(self) -> str:
        return (
            f"DRPointDataset({len(self)} samples of {self._floats.shape[0]} observations, "
            f"{int(self._point_selected.sum())}/{self.num_points} points, "
            f"fraction={self.selection.fraction}, device={self.device})"
        )
