"""Dataset rays as drjit values: aligned columns, and samples over their pixels' squares.

Rays reach drjit as contiguous, 64-byte aligned float32 columns (torch's buffers, read in
place), so drjit compiles its kernels once: it compiles aligned and unaligned loads apart, and
columns that numpy had aligned by chance cost a new kernel for many a batch. A ray whose
target is its pixel's observed value is sampled over the pixel's square from the Dataset's
``footprint`` (:mod:`.sample_table`), on drjit's side, so that the samples are drawn inside
the integrator's kernel.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch


def pixel_corners(direction: torch.Tensor, pixel: torch.Tensor, axes: torch.Tensor):
    """``(B, 3) float32``: for unit rays ``direction: (B, 3)`` through ``pixel: (B, 2)`` with
    ``axes: (B, 2, 3)`` (a Dataset batch's ``footprint``), the direction to the corner of the
    pixel holding each (its lowest x and y); ``corner + u * axes[:, 0] + v * axes[:, 1]`` for
    ``u, v`` in [0, 1) covers the pixel's square (the ray itself where the axes are zero)."""
    offset = (pixel.floor() - pixel).to(torch.float32)  # in (-1, 0]
    axes = axes.to(torch.float32)
    return direction.to(torch.float32) + offset[:, :1] * axes[:, 0] + offset[:, 1:] * axes[:, 1]


def lane_rays(mi, dr, origin, direction, square, lanes, next_seed: Callable[[], int]):
    """``Ray3f`` of a lane per entry of ``lanes`` (row indices into the columns ``origin`` and
    ``direction``): over the rows' pixel squares (:func:`square_rays`, from a seed of
    ``next_seed()``) where ``square`` is given, else along the rows' own rays."""
    if square is not None:
        return square_rays(mi, dr, origin, square, lanes, next_seed())
    return mi.Ray3f(dr.gather(mi.Point3f, origin, lanes), dr.gather(mi.Vector3f, direction, lanes))


def square_rays(mi, dr, origin, square: tuple[Any, Any, Any], lanes, seed: int):
    """``Ray3f`` of a lane per entry of ``lanes`` (row indices into the columns ``origin`` and
    ``square = (corner, axis_x, axis_y)``: :func:`footprint_columns`), each from its row's
    origin through a uniform point of its row's pixel square."""
    corner, axis_x, axis_y = square
    # An opaque seed keeps one compiled kernel for every step's seed.
    rng = mi.PCG32(dr.width(lanes), dr.opaque(mi.UInt64, seed))
    u, v = rng.next_float32(), rng.next_float32()
    d = dr.gather(mi.Vector3f, corner, lanes)
    d += u * dr.gather(mi.Vector3f, axis_x, lanes) + v * dr.gather(mi.Vector3f, axis_y, lanes)
    return mi.Ray3f(dr.gather(mi.Point3f, origin, lanes), dr.normalize(d))


def footprint_columns(mi, direction, pixel, axes) -> tuple[Any, Any, Any] | None:
    """What :func:`square_rays` reads of rays ``direction: (B, 3)`` through ``pixel: (B, 2)``
    with ``axes: (B, 2, 3)`` (a batch's ``footprint``), as drjit columns: the corners and the
    two axes; None where every footprint is zero (no target is observed, so every ray is its
    point's)."""
    if not bool(axes.any()):
        return None
    axes = axes.detach().to("cpu", torch.float32)
    corner = pixel_corners(direction.detach().cpu(), pixel.detach().cpu(), axes)
    vector = mi.Vector3f
    return (
        columns(mi, corner, vector),
        columns(mi, axes[:, 0], vector),
        columns(mi, axes[:, 1], vector),
    )


def columns(mi, points: torch.Tensor, kind):
    """``(B, 3)`` as a drjit 3-vector of ``kind``, one contiguous float32 column each.

    The columns are torch's own allocations (64-byte aligned), which drjit reads in place:
    drjit compiles aligned and unaligned loads into different kernels, so numpy's buffers,
    aligned to 16 or 32 bytes by chance, made a new kernel for many a batch.
    """
    array = points.detach().to("cpu", torch.float32)
    return kind(*(mi.Float(array[:, i].contiguous()) for i in range(3)))
