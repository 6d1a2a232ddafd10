"""The torch Dataset of selected observations (what a training loop reads).

Each sample is one observation of a selected point: the ray a differentiable renderer traces
(camera centre, unit direction through the observed continuous pixel coordinates), the pixel,
the camera, the target RGB (the denoised radiance at the point, or the pixel's observed
radiance where the denoised one is biased: :mod:`.sample_table`), the point and its object,
and a weight.

The Dataset holds every observation in one packed table, a row of twelve float32 columns and
three int64 ones (72 bytes), so a batch is one row gather and views into it. The current
selection is an index table in shared memory: :meth:`DRPointDataset.reselect` rewrites it in
place and DataLoader workers, persistent ones included, read the new selection at their next
batch.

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

import numpy as np
import torch

from ..colour import luminance
from ..errors import is_count, is_real, require, shown, usable_device
from ..points import DRPoints
from ..stages.selection import (
    SelectionConfig,
    camera_weighted_scores,
    point_groups,
    radiance_scores,
    select,
    selection_of,
    top_fraction_per_object,
)
from .sample_table import (
    FLOAT_BYTES,
    FLOAT_COLUMNS,
    FLOAT_SLICES,
    INT_COLUMNS,
    SampleWeights,
    observed_target_mask,
    pixel_axes,
    sample_table,
    target_footprints,
    values_at_pixels,
)


class DRPointDataset(torch.utils.data.Dataset):
    """Map-style Dataset of the selected points' observations.

    Args:
        points: DRPoints after denoising (``obs_denoised`` is the target; ``obs_radiance``
            where ``observed_targets`` says).
        fraction: select the top ``fraction`` of each object's points now (the paper's step 6);
            ``None`` keeps ``points.selected`` as it is.
        rank_by: select now by this rule (``"luminance"``, ``"irradiance"`` or
            ``"coverage"``: :mod:`~drprep_torch.stages.selection`), at ``fraction`` or the
            selection's; ``None`` keeps the selection's. Reselections rank within the same
            groups (under ``coverage``, each object's cells).
        selection: the selection's settings, for ``fraction`` and :meth:`reselect` (default:
            those ``points`` were selected with, as a points file keeps them; its ``fraction``
            is overridden by ``fraction`` when that is given).
        weights: the per-observation weights (:class:`SampleWeights`).
        observed_targets: where the target is the observed radiance, not the denoised value
            (:data:`~.choices.OBSERVED_TARGETS`): by default on view-dependent objects
            and highlights, whose denoised values are biased, and a fit learns bias where it
            averages noise away.
        device: where the tables live and batches are gathered. With a CUDA device use
            ``num_workers=0``; on the CPU the selection is shared with workers.

    A sample (``ds[i]``) and a batch (``ds[indices]``, a list or 1-D tensor) are dicts:
        origin ``(..., 3) float32`` camera centre; direction ``(..., 3) float32`` unit ray;
        pixel ``(..., 2) float32`` continuous (x, y); radiance ``(..., 3) float32`` target RGB
        (``observed_targets``); footprint ``(..., 2, 3) float32``, what the target averages
        over: for an observed target ``direction + dx * footprint[..., 0, :] + dy *
        footprint[..., 1, :]`` points through ``pixel + (dx, dy)`` (its pixel's square, which
        :class:`MitsubaRays` samples), for a denoised one, a point's value, zero;
        weight ``(...) float32``; camera, point, object, observation ``(...) int64``
        (observation indexes the DRPoints' observation arrays); the point's position
        ``(..., 3)`` and unit normal ``(..., 3)`` (turned toward the camera that formed it),
        and its direct irradiance: ``irradiance (..., 3)`` summed over the lights and
        ``light_irradiance (..., L, 3)`` per light, in the lights' units times steradians
        (a Lambertian surface of albedo ``a`` reflects ``a / pi * irradiance``; for a
        path-traced capture the target radiance also holds indirect light, which this does
        not).
    """

    def __init__(
        self,
        points: DRPoints,
        fraction: float | None = None,
        *,
        rank_by: str | None = None,
        selection: SelectionConfig | None = None,
        weights: SampleWeights | None = None,
        observed_targets: str = "view_dependent",
        device: torch.device | str = "cpu",
    ) -> None:
        self.device = usable_device(device, "device")
        points = points.to("cpu")
        self.selection = selection or selection_of(points)
        if fraction is not None or rank_by is not None:
            self.selection = dataclasses.replace(
                self.selection,
                fraction=self.selection.fraction if fraction is None else fraction,
                rank_by=self.selection.rank_by if rank_by is None else rank_by,
            )
            points = select(points, self.selection)
        self.weights = weights or SampleWeights()
        self.num_points = points.num_points
        self.num_cameras = points.num_cameras
        self.camera_names = list(points.camera_names)
        self.image_shapes = [(h, w) for w, h in points.image_sizes.tolist()]
        self.object_names = list(points.object_names)
        # What a renderer checks the Dataset against: made from its scene.
        self.scene_hash, self.geometry_hash = points.scene_hash, points.geometry_hash
        self.observed_targets = observed_targets
        observed = observed_target_mask(points, observed_targets)
        self._table = sample_table(points, self.weights, observed).to(self.device)
        self._observed = observed.to(self.device)
        self._camera_to_world = points.camera_to_world.to(self.device, torch.float32)
        self._pixel_axes = pixel_axes(points.camera_to_world, points.intrinsics).to(self.device)
        # Views of the one table, no copies.
        self._floats = self._table[:, :FLOAT_BYTES].view(torch.float32)
        self._ints = self._table[:, FLOAT_BYTES:].view(torch.int64)
        # What a reselection ranks within: the object, or under coverage its cells.
        groups = point_groups(points, self.selection)
        self._point_group = groups.to(self.device)
        # Per point, gathered by a batch's points: position, normal, irradiance per light.
        self.num_lights = points.irradiance.shape[1]
        self._point_floats = torch.cat(
            [points.position, points.normal, points.irradiance.reshape(points.num_points, -1)], 1
        ).to(self.device, torch.float32)
        self._obs_mixed = points.obs_mixed.to(self.device)
        m = self.num_observations = points.num_observations
        # Fixed-size tables in shared memory: the first `_count` entries of `_order` are the
        # selected observations, repeated cyclically to the end (so any index below M reads
        # entry `index % count` with no check); `_point_selected` the selected points.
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
        chosen = torch.nonzero(selected_points[self._ints[:, INT_COLUMNS["point"]]]).squeeze(1)
        if chosen.numel():
            m = self._order.numel()
            self._order.copy_(chosen.repeat(-(-m // chosen.numel()))[:m])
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
        """``(M, 3) float32``: the RGB of per-camera images at every observation's pixel.

        Args:
            renders: one ``(H, W, 3)`` (or ``(H, W, 4)``, alpha ignored) linear RGB image per
                camera, each of its camera's size.

        Raises:
            ValueError: a wrong count, shape or size, or NaN, Inf or negative radiance.
        """
        pixel = self._floats[:, FLOAT_SLICES["pixel"]]
        camera = self._ints[:, INT_COLUMNS["camera"]]
        return values_at_pixels(renders, self.camera_names, self.image_shapes, pixel, camera)

    def observation_weights(self) -> torch.Tensor:
        """``(M,) float32`` the sample weight of every observation (selected or not)."""
        return self._floats[:, FLOAT_SLICES["weight"]].squeeze(1)

    def observation_targets(self) -> torch.Tensor:
        """``(M, 3) float32`` the target RGB of every observation (selected or not)."""
        return self._floats[:, FLOAT_SLICES["radiance"]]

    def reselect(self, observation_values: torch.Tensor, fraction: float | None = None) -> float:
        """Select again, ranking points by ``observation_values: (M,)`` (with the camera
        weighting of the selection config) and keeping the top ``fraction`` per object.

        Returns the share of the newly selected points that were not selected before.

        Raises:
            ValueError: values of another shape than ``(M,)``, non-finite values, or a
                fraction outside ``(0, 1]``; the selection stays as it was.
        """
        fraction = self._fraction(fraction)
        values = self._per_observation(observation_values, (), "observation_values")
        scores = camera_weighted_scores(
            values,
            self._point_of_observation,
            self.num_points,
            self.num_cameras,
            self.selection.camera_weight,
            None if self.selection.count_mixed else ~self._obs_mixed,
        )
        return self._apply_selection(top_fraction_per_object(scores, self._point_group, fraction))

    def reselect_by_radiance(self, radiance: torch.Tensor, fraction: float | None = None) -> float:
        """Select again by per-observation RGB, ``radiance: (M, 3)`` (a render read at every
        observation's pixel: :meth:`render_at_observations`), scored as the selection stage
        scores the denoised targets (:func:`~drprep_torch.stages.selection.radiance_scores`):
        the same radiance gives the same selection as ``select(points, radiance=...)``.

        Returns the share of the newly selected points that were not selected before.

        Raises:
            ValueError: as :meth:`reselect`, for ``(M, 3)`` values.
        """
        fraction = self._fraction(fraction)
        radiance = self._per_observation(radiance, (3,), "radiance")
        scores = radiance_scores(
            radiance,
            self._point_of_observation,
            self._obs_mixed,
            self.num_points,
            self.num_cameras,
            self.selection,
        )
        return self._apply_selection(top_fraction_per_object(scores, self._point_group, fraction))

    def _fraction(self, fraction: float | None) -> float:
        fraction = self.selection.fraction if fraction is None else fraction
        require(is_real(fraction) and 0.0 < fraction <= 1.0, "fraction", "in (0, 1]", fraction)
        return fraction

    def _per_observation(self, values, trailing: tuple, name: str) -> torch.Tensor:
        values = torch.as_tensor(values)
        shape = (self.num_observations, *trailing)
        if tuple(values.shape) != shape:
            raise ValueError(
                f"{name} must have shape {shape}, one per observation, got {tuple(values.shape)}"
            )
        if values.dtype == torch.bool or not bool(torch.isfinite(values.double()).all()):
            raise ValueError(f"{name} must be finite numbers (no NaN or Inf)")
        return values.to(self.device)

    @property
    def _point_of_observation(self) -> torch.Tensor:
        return self._ints[:, INT_COLUMNS["point"]]

    # -- samples ----------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._count[0])

    def _index_tensor(self, indices) -> torch.Tensor:
        """``(B,) int64`` on the Dataset's device from a list, array or tensor of integers;
        floats, NaN and bools are refused, not truncated or read as a mask."""
        tensor = indices if torch.is_tensor(indices) else torch.as_tensor(indices)
        if tensor.dtype == torch.bool or tensor.is_floating_point() or tensor.is_complex():
            raise TypeError(
                f"DRPointDataset indices must be integers, got a {tensor.dtype} batch "
                f"({shown(indices)}): use ds[list_of_ints] or an int64 tensor"
            )
        if tensor.ndim != 1:
            raise IndexError(
                f"DRPointDataset takes an int or a 1-D batch of indices, got shape "
                f"{tuple(tensor.shape)}"
            )
        return tensor.to(device=self.device, dtype=torch.int64)

    def fetch(self, indices: torch.Tensor | Sequence[int]) -> dict[str, torch.Tensor]:
        """The batch of samples ``indices: (B,) int64`` (or a list of ints) as one dict of
        ``(B, ...)`` tensors.

        Indices wrap around (negative ones count from the end, and a batch drawn just before
        a reselection that shrank the set still gets valid samples).

        Raises:
            TypeError: float or bool indices. IndexError: not 1-D, or nothing is selected.
        """
        count = self._count.item()
        if count == 0:
            raise IndexError("DRPointDataset has no selected observations")
        indices = self._index_tensor(indices)
        try:
            rows = torch.index_select(self._order, 0, indices)
        except IndexError:  # negative or past the table: wrap explicitly
            rows = torch.index_select(self._order, 0, indices.remainder(count))
        packed = torch.index_select(self._table, 0, rows)
        floats = packed[:, :FLOAT_BYTES].view(torch.float32).split(list(FLOAT_COLUMNS.values()), 1)
        batch = dict(zip(FLOAT_COLUMNS, floats, strict=True))
        batch["weight"] = batch["weight"].squeeze(1)
        batch.update(
            zip(INT_COLUMNS, packed[:, FLOAT_BYTES:].view(torch.int64).unbind(1), strict=True)
        )
        batch["observation"] = rows
        batch["footprint"] = target_footprints(
            batch["direction"],
            batch["camera"],
            torch.index_select(self._observed, 0, rows),
            self._camera_to_world,
            self._pixel_axes,
        )
        geometry = torch.index_select(self._point_floats, 0, batch["point"])
        batch["position"], batch["normal"] = geometry[:, :3], geometry[:, 3:6]
        per_light = geometry[:, 6:].reshape(-1, self.num_lights, 3)
        batch["light_irradiance"], batch["irradiance"] = per_light, per_light.sum(dim=1)
        return batch

    def __getitem__(self, index):
        if isinstance(index, bool | float) or (torch.is_tensor(index) and index.ndim == 0):
            if torch.is_tensor(index) and not (
                index.is_floating_point() or index.dtype == torch.bool
            ):
                index = int(index)
            else:
                raise TypeError(f"DRPointDataset indices must be integers, got {shown(index)}")
        if isinstance(index, int | np.integer):
            index = int(index)
            if not -len(self) <= index < len(self):
                raise IndexError(f"index {index} out of range for {len(self)} samples")
            batch = self.fetch(torch.tensor([index % len(self)]))
            return {name: value[0] for name, value in batch.items()}
        return self.fetch(index)

    def __getitems__(self, indices: list[int]) -> list[dict[str, torch.Tensor]]:
        """What ``DataLoader(ds, batch_size=B)`` calls: one gather, then a list of samples
        for ``default_collate``."""
        batch = self.fetch(indices)
        names = list(batch)
        columns = [batch[name].unbind(0) for name in names]
        return [dict(zip(names, sample, strict=True)) for sample in zip(*columns, strict=True)]

    def camera_samples(self, camera: int) -> dict[str, torch.Tensor]:
        """Every selected sample of one camera, as one batch (a renderer that renders one
        sensor at a time trains on these together).

        Raises:
            IndexError: ``camera`` is not in ``range(num_cameras)``.
        """
        if not is_count(camera) or not 0 <= camera < self.num_cameras:
            raise IndexError(
                f"camera must be an index in [0, {self.num_cameras}) (cameras "
                f"{shown(self.camera_names)}), got {shown(camera)}"
            )
        rows = self._order[: len(self)]
        mine = torch.nonzero(self._ints[rows, INT_COLUMNS["camera"]] == camera).squeeze(1)
        return self.fetch(mine)

    def per_camera(self) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        """``(camera, batch)`` for each camera with selected samples."""
        for c in range(self.num_cameras):
            batch = self.camera_samples(c)
            if batch["camera"].numel():
                yield c, batch

    def state_dict(self) -> dict:
        """The current selection, so that a resumed run trains on the points it left off with
        (with :meth:`ReselectOnPlateau.state_dict`)."""
        return {
            "selected_points": self._point_selected.cpu().clone(),
            "num_observations": self.num_observations,
            "fraction": self.selection.fraction,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a selection saved by :meth:`state_dict` from a Dataset of the same points.

        Raises:
            ValueError: the state is of a Dataset with other points or observations.
        """
        selected = torch.as_tensor(state["selected_points"])
        if selected.dtype != torch.bool or tuple(selected.shape) != (self.num_points,):
            raise ValueError(
                f"selected_points must be ({self.num_points},) bool, got "
                f"{tuple(selected.shape)} {selected.dtype}: a state of another Dataset"
            )
        if state.get("num_observations") != self.num_observations:
            raise ValueError(
                f"the state is of a Dataset of {state.get('num_observations')} observations, "
                f"this one has {self.num_observations}"
            )
        self._apply_selection(selected.to(self.device))

    def nbytes(self) -> int:
        """Bytes of the tables the Dataset holds."""
        tables = [self._table, self._order, self._point_selected, self._point_group]
        tables.append(self._point_floats)
        tables += [self._obs_mixed, self._observed]
        return sum(t.numel() * t.element_size() for t in tables)

    def __repr__(self) -> str:
        return (
            f"DRPointDataset({len(self)} samples of {self._floats.shape[0]} observations, "
            f"{int(self._point_selected.sum())}/{self.num_points} points, "
            f"fraction={self.selection.fraction}, device={self.device})"
        )
