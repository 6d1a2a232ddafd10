"""The scene: triangle-mesh objects, lights, cameras and their images.

:mod:`drprep_torch.importers` build a :class:`Scene` from a scene file; this module holds the
data classes, mesh loading and the content hash that ties a DRPoints file to its scene.
"""

from __future__ import annotations

import functools
import hashlib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from .cameras import MAX_COORDINATE, Camera
from .errors import InputError, shown
from .imageio import InvalidPixelCounts

#: A triangle whose area is below this fraction of the squared bounding-box diagonal of its
#: mesh is degenerate: its normal is undefined, so it is dropped with a warning.
DEGENERATE_AREA_FRACTION = 1e-14


@dataclass(frozen=True)
class TriangleMesh:
    """A triangle mesh in world space.

    Attributes:
        vertices: ``(V, 3) float64`` world positions.
        faces: ``(F, 3) int64`` vertex indices, counter-clockwise around the face normal.
        face_ids: ``(F,) int64`` index of each kept face in the file (after triangulation), so
            ``primitive_id`` refers to the user's own mesh even when degenerate faces were dropped.
        dropped_faces: how many degenerate faces were dropped on loading.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_ids: np.ndarray
    dropped_faces: int = 0

    @property
    def triangles(self) -> np.ndarray:
        """``(F, 3, 3) float64`` corner positions."""
        return self.vertices[self.faces]

    @property
    def face_normals(self) -> np.ndarray:
        """``(F, 3) float64`` unit normals, right-handed in the winding order."""
        t = self.triangles
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @property
    def face_areas(self) -> np.ndarray:
        """``(F,) float64`` triangle areas."""
        t = self.triangles
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


@dataclass(frozen=True)
class SceneObject:
    """One named object of the scene (its BRDF is what users recover).

    Attributes:
        material: what the scene file says of its surface, when it says anything (a Mitsuba
            scene: ``{"type", "id", "parameters", "bsdfs", "textures"}``,
            :mod:`~drprep_torch.importers.mitsuba_materials`), as a start for a fit.
    """

    name: str
    mesh: TriangleMesh
    source: Path | None = None
    material: dict | None = field(default=None, compare=False)


@dataclass(frozen=True)
class AreaLight:
    """An emitting triangle mesh of constant radiance.

    Attributes:
        radiance: ``(3,)`` emitted RGB radiance, on the side the face normals point to.
        two_sided: emits on both sides.
        occluder: blocks rays (the light is geometry); ``False`` makes it transparent.
    """

    name: str
    mesh: TriangleMesh
    radiance: np.ndarray
    two_sided: bool = False
    occluder: bool = True
    source: Path | None = None


@dataclass(frozen=True)
class PointLight:
    """An isotropic point light of RGB ``intensity`` (radiant intensity, W/sr or any unit)."""

    name: str
    position: np.ndarray
    intensity: np.ndarray


@dataclass(frozen=True)
class DirectionalLight:
    """A light at infinity: parallel rays travelling along ``direction`` (unit ``(3,)``), of RGB
    ``irradiance`` on a surface facing them (W/m^2 or any unit)."""

    name: str
    direction: np.ndarray
    irradiance: np.ndarray


Light = AreaLight | PointLight | DirectionalLight


@dataclass
class Scene:
    """Everything preprocessing needs: geometry, lights, cameras and the observed images.

    Attributes:
        objects: the scene's objects; their index is ``object_id``.
        lights: area and point lights; their index is the light axis of DRPoints.
        cameras: cameras, each with its image size taken from its EXR.
        images: ``(H, W, 3) float32`` observed radiance per camera, invalid pixels set to 0.
        valid: ``(H, W) bool`` per camera: False where the file held NaN, ±Inf or negatives.
        invalid_counts: why pixels were excluded, per camera.
        luminance_scale: factor from ``Y`` of linear RGB to the reported luminance unit.
        path: the YAML file, if loaded from one.
        files: every file the scene was read from (the YAML, camera files, meshes, images,
            references), resolved: what an output folder must never replace.
    """

    objects: list[SceneObject]
    lights: list[Light]
    cameras: list[Camera]
    images: list[np.ndarray]
    valid: list[np.ndarray]
    invalid_counts: list[InvalidPixelCounts] = field(default_factory=list)
    luminance_scale: float = 1.0
    path: Path | None = None
    files: list[Path] = field(default_factory=list)
    _hash: str | None = field(default=None, init=False, repr=False, compare=False)
    _geometry_hash: str | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def light_names(self) -> list[str]:
        return [light.name for light in self.lights]

    @property
    def bounds(self) -> np.ndarray:
        """``(2, 3) float64`` axis-aligned bounds of the objects and area lights."""
        vertices = [o.mesh.vertices for o in self.objects]
        vertices += [light.mesh.vertices for light in self.lights if isinstance(light, AreaLight)]
        stacked = np.concatenate(vertices)
        return np.stack([stacked.min(axis=0), stacked.max(axis=0)])

    @property
    def scale(self) -> float:
        """Length of the bounding-box diagonal: the scene's size, for scale-aware tolerances."""
        lo, hi = self.bounds
        return float(np.linalg.norm(hi - lo))

    @property
    def content_hash(self) -> str:
        """SHA-256 over geometry, lights, cameras and image pixels (not over file paths)."""
        if self._hash is None:
            h = hashlib.sha256(self.geometry_hash.encode())
            _add(h, "luminance_scale", float(self.luminance_scale))
            for image in self.images:
                _add(h, image)
            self._hash = h.hexdigest()
        return self._hash

    @property
    def geometry_hash(self) -> str:
        """SHA-256 over what a renderer needs of the scene: geometry, lights and cameras
        (poses, intrinsics, image sizes), not the images. A renderer built from the same
        scene file has the same one, so a training loop can check that its Dataset's points
        were made from its scene."""
        if self._geometry_hash is None:
            self._geometry_hash = _geometry_hash(self)
        return self._geometry_hash

    @property
    def geometry_hashes(self) -> tuple[str, str]:
        """:attr:`geometry_hash`, and the same hash over the exact bytes of the real numbers,
        which points files written by earlier versions carry: a renderer accepts both."""
        return self.geometry_hash, _geometry_hash(self, decimals=None)

    def __repr__(self) -> str:
        sizes = sorted({f"{c.width}x{c.height}" for c in self.cameras})
        return (
            f"Scene({len(self.objects)} objects, {len(self.lights)} lights, "
            f"{len(self.cameras)} cameras at {', '.join(sizes)}, path={self.path})"
        )


def _add(h, *parts: object, decimals: int | None = None) -> None:
    """Hash ``parts``; real numbers rounded to ``decimals`` decimals where given."""
    for part in parts:
        if isinstance(part, np.ndarray):
            if decimals is not None and np.issubdtype(part.dtype, np.floating):
                part = np.round(part.astype(np.float64), decimals) + 0.0  # no -0.0
            h.update(str(part.dtype).encode() + str(part.shape).encode())
            h.update(np.ascontiguousarray(part).tobytes())
        elif decimals is not None and isinstance(part, float):
            h.update(repr(round(part, decimals) + 0.0).encode())
        else:
            h.update(repr(part).encode())


#: Decimals the geometry hash rounds a real number to: far below float32's step at any scene
#: scale, far above a text round trip's error (a camera's ``lookat`` written as a matrix and
#: read back moves an entry by 1e-16, and a 0 to -7e-16), so a scene Mitsuba writes back
#: keeps its hash.
_HASH_DECIMALS = 9


def _geometry_hash(scene: Scene, decimals: int | None = _HASH_DECIMALS) -> str:
    h = hashlib.sha256()
    add = functools.partial(_add, h, decimals=decimals)

    for obj in scene.objects:
        add("object", obj.name, obj.mesh.vertices, obj.mesh.faces)
    for light in scene.lights:
        if isinstance(light, AreaLight):
            add("area", light.name, light.mesh.vertices, light.mesh.faces, light.radiance)
            add(light.two_sided, light.occluder)
        elif isinstance(light, PointLight):
            add("point", light.name, light.position, light.intensity)
        else:
            add("directional", light.name, light.direction, light.irradiance)
    for cam in scene.cameras:
        add("camera", cam.name, cam.to_world, cam.fx, cam.fy, cam.cx, cam.cy)
        add(cam.width, cam.height)
    return h.hexdigest()


def load_mesh(path: Path, file: Path | None = None, field_name: str = "mesh") -> TriangleMesh:
    """Load a triangle mesh with trimesh, dropping degenerate faces with a warning.

    Args:
        path: any format trimesh reads (PLY, OBJ, STL, ...); polygons are triangulated.
        file, field_name: where the path came from, for error messages.

    Raises:
        InputError: missing or unreadable file, no faces, faces that index no vertex,
            non-finite vertices or vertices too far out to trace in float32.
    """
    where = file if file is not None else path
    if not path.is_file():
        what = "is a folder, not a mesh file" if path.is_dir() else "mesh file not found"
        raise InputError(where, field_name, f"{what}: {path}")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
        faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
        vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
        faces, vertices = faces.reshape(-1, 3), vertices.reshape(-1, 3)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise InputError(where, field_name, f"cannot read mesh {path}: {shown(str(exc))}") from exc
    return mesh_from_arrays(vertices, faces, where, field_name, f"mesh {path}")


def mesh_from_arrays(
    vertices: np.ndarray, faces: np.ndarray, where: Path, field_name: str, what: str
) -> TriangleMesh:
    """A checked :class:`TriangleMesh` from ``vertices: (V, 3)`` and ``faces: (F, 3)``, dropping
    degenerate faces with a warning.

    Args:
        where, field_name: the file and field the mesh came from, for error messages.
        what: how messages name the mesh (``mesh meshes/floor.ply``, ``shape 'floor'``).
    """
    vertices = np.asarray(vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise InputError(where, field_name, f"{what} has no faces")
    bad = np.flatnonzero((faces < 0).any(axis=1) | (faces >= len(vertices)).any(axis=1))
    if bad.size:
        raise InputError(
            where,
            field_name,
            f"{what}: face {int(bad[0])} has vertex indices {faces[bad[0]].tolist()}, but "
            f"the mesh has {len(vertices)} vertices (indices 0 to {len(vertices) - 1}); "
            f"{bad.size} face(s) index no vertex",
        )
    if not np.isfinite(vertices).all():
        raise InputError(where, field_name, f"{what} has NaN or Inf vertex positions")
    if np.abs(vertices).max() > MAX_COORDINATE:
        raise InputError(
            where,
            field_name,
            f"{what} has vertices beyond {MAX_COORDINATE:g} (largest "
            f"{np.abs(vertices).max():.3g}): too large to trace in float32",
        )
    t = vertices[faces]
    areas = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    diagonal2 = float(np.sum((vertices.max(0) - vertices.min(0)) ** 2))
    keep = areas > DEGENERATE_AREA_FRACTION * max(diagonal2, np.finfo(float).tiny)
    dropped = int((~keep).sum())
    if dropped == len(faces):
        raise InputError(where, field_name, f"{what} has no faces of non-zero area")
    if dropped:
        warnings.warn(
            f"{what}: dropped {dropped} degenerate triangle(s) of {len(faces)}",
            stacklevel=2,
        )
    return TriangleMesh(vertices, faces[keep], np.flatnonzero(keep).astype(np.int64), dropped)
