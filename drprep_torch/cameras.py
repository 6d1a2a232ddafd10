"""Pinhole cameras: conventions, intrinsics, pixel rays and projection.

Internally every camera is stored in the OpenCV convention (x right, y down, looking down +z),
so one code path generates rays and projects points. Pixel ``(i, j)`` is column ``i``, row
``j``; its centre is at continuous coordinates ``(i + 0.5, j + 0.5)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, shown

#: Right-multiplying a camera-to-world matrix given in a convention by this flip gives the
#: OpenCV camera-to-world matrix (same centre, axes renamed).
CONVENTION_TO_OPENCV: dict[str, np.ndarray] = {
    "opencv": np.diag([1.0, 1.0, 1.0]),
    "opengl": np.diag([1.0, -1.0, -1.0]),
    "mitsuba": np.diag([-1.0, -1.0, 1.0]),
}

#: Tolerance on ``R^T R = I``, ``det R = 1`` and the last row for a rigid ``to_world``.
RIGID_TOLERANCE = 1e-4

#: Largest coordinate (world units) a camera centre or mesh vertex may have: rays and
#: distances are float32, and squared distances must not overflow it (3.4e38).
MAX_COORDINATE = 1e18

#: Smallest angle (radians) between the rays of neighbouring pixels, at the image centre and at
#: its edge: about 16 float32 ulps of a unit direction's components. A narrower field of view
#: (a longer focal length), or a wider one near 180 degrees that squeezes the edge pixels
#: together, would give neighbouring pixels the same float32 ray.
MIN_PIXEL_ANGLE = 2.0**-20


#: Sub-pixel rays per pixel where a pixel is split (mixed pixels, shadow edges).
SUBPIXEL_SAMPLES = 16


def subpixel_pattern(samples: int = SUBPIXEL_SAMPLES) -> np.ndarray:
    """``(samples, 2)`` offsets in ``[0, 1)^2`` of a pixel: the Hammersley set.

    Every row and every column of ``samples`` strata holds one sample. A square grid would put
    only ``sqrt(samples)`` distinct positions across an axis-aligned edge, and every pixel along
    such an edge would then round its coverage the same way (a bias, not noise).
    """
    i = np.arange(samples, dtype=np.uint64)
    bits = np.zeros(samples, dtype=np.float64)
    scale, rest = 0.5, i.copy()
    while rest.any():
        bits += scale * (rest & 1)
        rest >>= np.uint64(1)
        scale *= 0.5
    return np.stack([(i + 0.5) / samples, bits + 0.5 / samples], axis=1)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with square-pixel-free intrinsics, in the OpenCV convention.

    Attributes:
        name: unique camera name.
        to_world: ``(4, 4) float64`` camera-to-world rigid transform (OpenCV axes).
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in continuous pixel coordinates.
        width, height: image size in pixels.
        image: the observed radiance EXR, if any.
        reference: an optional clean EXR, used only by reports.
    """

    name: str
    to_world: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    image: Path | None = None
    reference: Path | None = field(default=None, compare=False)

    @property
    def center(self) -> np.ndarray:
        """``(3,) float64`` camera centre in world space."""
        return self.to_world[:3, 3]

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3) float64`` camera-to-world rotation (columns: x right, y down, z forward)."""
        return self.to_world[:3, :3]

    @property
    def intrinsics(self) -> np.ndarray:
        """``(3, 3) float64`` pinhole matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def pixel_centers(self, rows: slice | None = None) -> np.ndarray:
        """``(P, 2) float64`` centres of all pixels in raster order (row-major), or of ``rows``."""
        rows = rows or slice(0, self.height)
        j, i = np.mgrid[rows, 0 : self.width]
        return np.stack([i.ravel() + 0.5, j.ravel() + 0.5], axis=-1).astype(np.float64)

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays through continuous pixel coordinates.

        Args:
            pixels: ``(P, 2)`` float, ``(x, y)`` in pixels.

        Returns:
            ``origins: (P, 3) float64`` (the centre) and ``directions: (P, 3) float64``, unit.
        """
        pixels = np.asarray(pixels, dtype=np.float64)
        local = np.empty((pixels.shape[0], 3))
        local[:, 0] = (pixels[:, 0] - self.cx) / self.fx
        local[:, 1] = (pixels[:, 1] - self.cy) / self.fy
        local[:, 2] = 1.0
        directions = local @ self.rotation.T
        directions /= np.sqrt(np.einsum("ij,ij->i", directions, directions))[:, None]
        origins = np.broadcast_to(self.center, directions.shape)
        return origins, directions

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points into the image.

        Args:
            points: ``(N, 3)`` world positions.

        Returns:
            ``pixels: (N, 2) float64`` continuous ``(x, y)`` and ``depth: (N,) float64`` along
            the optical axis (``<= 0`` behind the camera, where ``pixels`` is meaningless).
        """
        import torch  # imported here: the rest of this module needs no torch

        from .projection import project

        world = torch.as_tensor(np.asarray(points, dtype=np.float64))
        n = len(world)
        to_world = torch.as_tensor(self.to_world, dtype=torch.float64).expand(n, 4, 4)
        intrinsics = torch.tensor([self.fx, self.fy, self.cx, self.cy], dtype=torch.float64)
        pixels, depth = project(to_world, intrinsics.expand(n, 4), world)
        return pixels.numpy(), depth.numpy()


def check_rigid(matrix: object, file: str | Path | None, field_name: str) -> np.ndarray:
    """Parse a row-major 4x4 camera-to-world matrix and require it to be rigid.

    Returns:
        ``(4, 4) float64`` with its rotation snapped to the nearest orthonormal matrix.

    Raises:
        InputError: wrong shape, non-numbers, non-finite or too large values, scale/shear, a
            reflection, or a last row other than ``[0, 0, 0, 1]``; the message shows the
            offending numbers.
    """
    # The shape is checked on the nested lists before numpy sees them: a YAML alias can make a
    # row stand for gigabytes of nested lists, which np.asarray would expand.
    rows = matrix.tolist() if isinstance(matrix, np.ndarray) else matrix
    if not (
        isinstance(rows, list | tuple)
        and len(rows) == 4
        and all(isinstance(row, list | tuple) and len(row) == 4 for row in rows)
    ):
        raise InputError(file, field_name, f"must be a 4x4 list of numbers, got {shown(matrix)}")
    for i, row in enumerate(rows):
        for j, value in enumerate(row):
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise InputError(
                    file, f"{field_name}[{i}][{j}]", f"must be a number, got {shown(value)}"
                )
    m = np.array(rows, dtype=np.float64)
    if not np.isfinite(m).all():
        raise InputError(file, field_name, "contains NaN or Inf")
    if np.abs(m[:3, 3]).max() > MAX_COORDINATE:
        raise InputError(
            file,
            field_name,
            f"translation {shown(m[:3, 3].tolist())} is beyond {MAX_COORDINATE:g}: too large to "
            "trace in float32",
        )
    if not np.allclose(m[3], [0, 0, 0, 1], atol=RIGID_TOLERANCE):
        raise InputError(file, field_name, f"last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    gram_error = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if gram_error > RIGID_TOLERANCE or det < 0:
        raise InputError(
            file,
            field_name,
            "is not a rigid transform (rotation + translation): "
            f"max |R^T R - I| = {gram_error:.3g}, det R = {det:.4g}",
        )
    # Snap to the nearest rotation, so rays and projection are exact inverses even when the
    # file rounded the matrix.
    u, _, vt = np.linalg.svd(r)
    m[:3, :3] = u @ vt
    m[3] = [0, 0, 0, 1]
    return m


def to_opencv(to_world: np.ndarray, convention: str) -> np.ndarray:
    """Convert a camera-to-world matrix from ``convention`` to the OpenCV convention."""
    out = to_world.copy()
    out[:3, :3] = to_world[:3, :3] @ CONVENTION_TO_OPENCV[convention]
    return out


def focal_from_fov(fov_degrees: float, size_pixels: int) -> float:
    """Focal length in pixels for a full field of view spanning ``size_pixels``."""
    return 0.5 * size_pixels / math.tan(math.radians(fov_degrees) / 2.0)


def check_intrinsics(
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    file,
    field_name: str,
    centred: bool = True,
) -> None:
    """Require positive finite focal lengths, a field of view that float32 rays can resolve
    (:data:`MIN_PIXEL_ANGLE`) and, when ``centred``, a principal point inside the image.

    ``centred`` is for intrinsics written beside an image, where a principal point outside
    it means the two disagree; a crop of a larger film, or a shifted lens, may have its
    principal point anywhere (as Mitsuba renders it).
    """
    values = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    for key, value in values.items():
        if not math.isfinite(value):
            raise InputError(file, f"{field_name}.{key}", f"must be finite, got {value}")
    for key in ("fx", "fy"):
        if values[key] <= 0:
            raise InputError(file, f"{field_name}.{key}", f"must be > 0, got {values[key]}")
    if centred and not (0 <= cx <= width and 0 <= cy <= height):
        raise InputError(
            file,
            field_name,
            f"principal point ({cx}, {cy}) lies outside the {width}x{height} image "
            "the EXR has: intrinsics and image size disagree",
        )
    reach_x = max(abs(cx), abs(width - cx))
    reach_y = max(abs(cy), abs(height - cy))
    for key, focal, reach in (("fx", fx, reach_x), ("fy", fy, reach_y)):
        # d(angle)/d(pixel) is 1/f on the axis and f / (f^2 + x^2) at x pixels off it.
        step = min(1.0 / focal, focal / (focal * focal + reach * reach))
        if step < MIN_PIXEL_ANGLE:
            narrow = focal >= reach  # a long focal length: the centre's step is the smaller
            kind, where = ("narrow", "centre") if narrow else ("wide", "edge")
            raise InputError(
                file,
                field_name,
                f"field of view too {kind} to trace in float32 ({key} = {focal:.6g} px): "
                f"neighbouring pixels' rays at the image {where} differ by "
                f"{step:.2g} rad, less than float32 resolves "
                f"({MIN_PIXEL_ANGLE:.2g} rad)",
            )
