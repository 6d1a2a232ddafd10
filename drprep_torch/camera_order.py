"""The observations grouped by camera, as :meth:`.points.DRPoints.pixels_of` serves them.

Observations are stored by point (CSR), and what is done camera by camera (painting and
writing a camera's images, its regions' statistics) needs them by camera. A camera is a
small integer, so on the CPU one stable counting pass orders them and computes each one's
flat pixel at once: for 34 M observations (100 cameras x 800^2) about a second, where the
chunked sort and a gather per camera take several. On other devices the chunked sort does.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

from .compiled import NUMBA_OPTIONS
from .spill import empty_tensor

#: Observations sorted at once by :func:`stable_order` (its temporaries are a few times this).
_ORDER_CHUNK = 1 << 22


def by_camera(
    obs_camera: torch.Tensor, obs_pixel: torch.Tensor, widths: torch.Tensor, cameras: int
) -> tuple[torch.Tensor, torch.Tensor, list[int]]:
    """The observations in camera order, stable (within a camera in index order).

    Args:
        obs_camera: ``(M,) int32`` each observation's camera, below ``cameras``.
        obs_pixel: ``(M, 2) float32`` its continuous pixel ``(x, y)``, inside its image.
        widths: ``(C,)`` each camera's image width in pixels.

    Raises:
        ValueError: a camera index is ``cameras`` or more.

    Returns:
        ``order: (M,) int64`` the observations by camera, ``pixel: (M,) int32`` the flat
        pixel ``row * W + column`` of each in that order, and ``starts`` (``C + 1`` ints):
        camera ``c``'s run is ``order[starts[c]:starts[c + 1]]``.
    """
    counts = torch.bincount(obs_camera.long(), minlength=cameras)
    if len(counts) > cameras:  # the compiled pass would write past its runs
        raise ValueError(f"obs_camera holds camera {len(counts) - 1}; there are {cameras}")
    starts = [0, *torch.cumsum(counts, 0).tolist()]
    if obs_camera.device.type != "cpu":
        return (*by_camera_torch(obs_camera, obs_pixel, widths, starts), starts)
    order = empty_tensor((len(obs_camera),), torch.int64, "cpu")
    pixel = empty_tensor((len(obs_camera),), torch.int32, "cpu")
    _counting_order_kernel(
        obs_camera.numpy(),
        obs_pixel.numpy(),
        np.ascontiguousarray(widths.numpy(), dtype=np.int64),
        np.asarray(starts, dtype=np.int64),
        order.numpy(),
        pixel.numpy(),
    )
    return order, pixel, starts


def by_camera_torch(
    obs_camera: torch.Tensor, obs_pixel: torch.Tensor, widths: torch.Tensor, starts: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`by_camera`'s ``order`` and ``pixel`` in torch (any device), given its
    ``starts``."""
    order = stable_order(obs_camera, starts)
    pixel = empty_tensor((len(order),), torch.int32, order.device)
    for c, width in enumerate(widths.tolist()):  # camera by camera: small temporaries
        xy = obs_pixel[order[starts[c] : starts[c + 1]]].floor_()
        pixel[starts[c] : starts[c + 1]] = (xy[:, 1].long() * width + xy[:, 0].long()).int()
    return order, pixel


def stable_order(keys: torch.Tensor, starts: list[int]) -> torch.Tensor:
    """``(M,) int64`` what ``torch.sort(keys, stable=True).indices`` gives, for small integer
    keys whose runs start at ``starts`` in that order (``starts[k]``: how many keys are below
    ``k``), sorted a chunk at a time into the output: a whole sort's temporaries would be
    several times the capture's observations."""
    order = empty_tensor((len(keys),), torch.int64, keys.device)
    fill = torch.tensor(starts[:-1], dtype=torch.int64, device=keys.device)
    for first in range(0, len(keys), _ORDER_CHUNK):
        chunk = keys[first : first + _ORDER_CHUNK].long()
        sorted_keys, index = torch.sort(chunk, stable=True)
        counts = torch.bincount(chunk, minlength=len(fill))
        within = (
            torch.arange(len(chunk), device=keys.device)
            - (torch.cumsum(counts, 0) - counts)[sorted_keys]
        )
        order[fill[sorted_keys] + within] = index + first
        fill += counts
    return order


@numba.njit(**NUMBA_OPTIONS)
def _counting_order_kernel(obs_camera, obs_pixel, widths, starts, order, pixel):
    """:func:`by_camera` into ``order: (M,) int64`` and ``pixel: (M,) int32``: each
    observation, in index order, takes the next place of its camera's run. One thread, so
    that the order within a run is the index order."""
    fill = starts[:-1].copy()
    for o in range(obs_camera.shape[0]):
        c = obs_camera[o]
        k = fill[c]
        fill[c] = k + 1
        order[k] = o
        pixel[k] = math.floor(obs_pixel[o, 1]) * widths[c] + math.floor(obs_pixel[o, 0])
