"""The packed sample table the Dataset serves from: one row of bytes per observation.

Twelve float32 columns (ray origin and direction, pixel, target RGB, weight) and three int64
ones (camera, point, object), 72 bytes: a batch is one row gather and views into it.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import accumulate

import torch

from ..errors import is_real, require
from ..points import DRPoints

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


def sample_table(points: DRPoints, weights: SampleWeights) -> torch.Tensor:
    """``(M, 72) uint8`` rows: the bytes of twelve float32 (origin, direction, pixel, target
    RGB, weight), then of three int64 (camera, point, object): one record per row, whatever
    the column types."""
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
    ints = torch.stack([cam, obs_point, points.object_id.long()[obs_point]], dim=1)
    table = torch.cat([floats.contiguous().view(torch.uint8), ints.view(torch.uint8)], dim=1)
    return table.contiguous()
