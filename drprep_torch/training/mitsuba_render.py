"""Full images of a scene with given Lambertian albedos, rendered by Mitsuba 3 (``render``
extra), for :class:`~drprep_torch.training.reselection.ReselectOnPlateau`'s ``render_fn``.

    renderer = MitsubaRenderer(scene, spp=64)
    hook = ReselectOnPlateau(ds, render_fn=lambda: renderer.render(model.albedo.detach()))

The Mitsuba scene is built once from the drprep Scene (its meshes, area and point lights,
and pinhole cameras with a box pixel filter, so a pixel is the radiance through its
footprint); a render only updates the objects' reflectances.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from ..errors import is_count, require
from ..mitsuba_loader import (
    import_mitsuba,
    in_own_variant,
    load_mitsuba_file,
    own_id,
    using_variant,
)
from ..scene import AreaLight, PointLight, Scene

#: The ``traverse`` key of a diffuse reflectance, relative to its BSDF.
REFLECTANCE = "reflectance.value"
#: OpenCV camera axes (x right, y down, z forward) to Mitsuba's (x left, y up, z forward).
_OPENCV_TO_MITSUBA = np.diag([-1.0, -1.0, 1.0, 1.0])


class MitsubaRenderer:
    """Renders every camera of a scene, with per-object diffuse albedos or its own BSDFs.

    Args:
        scene: the drprep Scene (pinhole cameras with square pixels; a diffuse BSDF per
            object, fitted by :meth:`render`'s albedos), or a Mitsuba XML file (its own BSDFs
            and sensors; shapes and sensors named as the importer names them:
            :mod:`drprep_torch.mitsuba_loader`).
        spp: samples per pixel of each render.
        integrator: a Mitsuba integrator dict (default: ``direct``, one emitter and one BSDF
            sample per sample, as the fixture's direct-only images).
        variant: the Mitsuba variant, an RGB one; set for the renderer's own calls only (the
            caller's variant is restored after each).
        seed: base seed; every call to :meth:`render` uses the next one.
        defines: an XML file's ``<default>`` parameters, as ``drprep preprocess --define``
            took them (the film's resolution must be the images').
    """

    def __init__(
        self,
        scene: Scene | str | Path,
        spp: int = 64,
        integrator: dict | None = None,
        variant: str = "llvm_ad_rgb",
        seed: int = 0,
        defines: Mapping[str, object] | None = None,
    ) -> None:
        require(is_count(spp) and spp >= 1, "spp", "an integer >= 1", spp)
        require(
            isinstance(variant, str) and variant.endswith("_rgb"),
            "variant",
            "an RGB Mitsuba variant (renders are compared with RGB images)",
            variant,
        )
        self.mi = import_mitsuba(None)
        self.variant = variant
        self.spp = spp
        self.seed = seed
        self._meshes = tempfile.TemporaryDirectory(prefix="drprep_render_")
        integrator = integrator or {"type": "direct", "emitter_samples": 1, "bsdf_samples": 1}
        with using_variant(self.mi, variant):
            self._integrator = self.mi.load_dict(integrator)
            if isinstance(scene, Scene):
                self.object_names = list(scene.object_names)
                self.mitsuba_scene = self.mi.load_dict(self._scene_dict(scene, integrator))
            else:
                self.mitsuba_scene = load_mitsuba_file(self.mi, scene, defines)
                self.object_names = [s.id() for s in self._objects()]
                self._bsdfs: list = []  # an XML scene's BSDFs are set by key, not by albedo
        if not isinstance(scene, Scene):
            from ..importers.mitsuba_xml import load_mitsuba_scene

            scene = load_mitsuba_scene(scene, None, defines=defines)
        #: The scene's geometry hash, and the one a points file of an earlier version holds
        #: (:attr:`Scene.geometry_hashes`): a Dataset with either is of this scene.
        self.geometry_hash, self.earlier_geometry_hash = scene.geometry_hashes

    def _objects(self) -> list:
        """The shapes that do not emit, in scene order (however their emitter is attached,
        inline or by ``<ref>``, an emitting shape is a light)."""
        return [s for s in self.mitsuba_scene.shapes() if s.emitter() is None]

    @in_own_variant
    def reflectance_keys(self) -> list[str]:
        """The ``traverse`` keys of the diffuse ``reflectance`` of every BSDF that a shape
        which does not emit uses (one key per BSDF where shapes share one), in object order.

        A BSDF used only by emitting shapes is left out: a luminaire's reflectance is not
        seen in its own glare and nothing in the images constrains it.
        """
        present = self.mi.traverse(self.mitsuba_scene)
        keys: list[str] = []
        for shape in self._objects():
            bsdf = shape.bsdf()
            if bsdf is None:
                continue
            # traverse names a BSDF's parameters after its id, or, unnamed, after its shape
            # (a BSDF made by load_dict is named after its dict key, "bsdf", and traverse
            # still names it after its shape).
            prefixes = [p for p in (own_id(bsdf), f"{shape.id()}.bsdf") if p]
            for key in self.mi.traverse(bsdf).keys():
                if not (key == REFLECTANCE or key.endswith(f".{REFLECTANCE}")):
                    continue
                full = next((f"{p}.{key}" for p in prefixes if f"{p}.{key}" in present), None)
                if full is not None and full not in keys:
                    keys.append(full)
        return keys

    @in_own_variant
    def render_sensors(self) -> list[torch.Tensor]:
        """``(H, W, 3) float32`` per sensor, with the scene's current parameters."""
        images = []
        for c in range(len(self.mitsuba_scene.sensors())):
            image = self.mi.render(
                self.mitsuba_scene,
                sensor=c,
                spp=self.spp,
                seed=self.seed,
                integrator=self._integrator,
            )
            images.append(torch.from_numpy(np.array(image, dtype=np.float32)[..., :3].copy()))
        self.seed += 1
        return images

    def _mesh(self, name: str, mesh, source: Path | None) -> dict:
        if source is not None and Path(source).suffix.lower() in (".ply", ".obj"):
            path = Path(source)
        else:
            import trimesh

            path = Path(self._meshes.name) / f"{name}.ply"
            trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(path)
        return {"type": path.suffix.lower()[1:], "filename": str(path), "face_normals": True}

    def _scene_dict(self, scene: Scene, integrator: dict) -> dict:
        out: dict = {"type": "scene", "integrator": integrator}
        self._bsdfs = []
        for obj in scene.objects:
            # Each object gets its own BSDF instance: the loader merges identical nested
            # dicts into one object, which would tie the albedos together.
            bsdf = self.mi.load_dict(
                {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5] * 3}}
            )
            self._bsdfs.append(self.mi.traverse(bsdf))
            out[obj.name] = {**self._mesh(obj.name, obj.mesh, obj.source), "bsdf": bsdf}
        for light in scene.lights:
            if isinstance(light, AreaLight):
                emitter = {
                    "type": "area",
                    "radiance": {"type": "rgb", "value": list(map(float, light.radiance))},
                }
                out[light.name] = {
                    **self._mesh(light.name, light.mesh, light.source),
                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0] * 3}},
                    "emitter": emitter,
                }
            elif isinstance(light, PointLight):
                out[light.name] = {
                    "type": "point",
                    "position": list(map(float, light.position)),
                    "intensity": {"type": "rgb", "value": list(map(float, light.intensity))},
                }
            else:
                out[light.name] = {
                    "type": "directional",
                    "direction": list(map(float, light.direction)),
                    "irradiance": {"type": "rgb", "value": list(map(float, light.irradiance))},
                }
        for camera in scene.cameras:
            if not math.isclose(camera.fx, camera.fy, rel_tol=1e-6):
                raise ValueError(
                    f"camera {camera.name}: Mitsuba's perspective sensor needs square pixels"
                )
            fov_y = math.degrees(2 * math.atan(camera.height / (2 * camera.fy)))
            to_world = camera.to_world @ _OPENCV_TO_MITSUBA
            out[camera.name] = {
                "type": "perspective",
                "fov": fov_y,
                "fov_axis": "y",
                # Mitsuba shifts the principal point by a fraction of the film's size.
                "principal_point_offset_x": 0.5 - camera.cx / camera.width,
                "principal_point_offset_y": 0.5 - camera.cy / camera.height,
                "to_world": self.mi.ScalarTransform4f(to_world.tolist()),
                "film": {
                    "type": "hdrfilm",
                    "width": camera.width,
                    "height": camera.height,
                    "pixel_format": "rgb",
                    "component_format": "float32",
                    "rfilter": {"type": "box"},
                },
                "sampler": {"type": "independent"},
            }
        return out

    @in_own_variant
    def render(self, albedo: torch.Tensor | Sequence[Sequence[float]]) -> list[torch.Tensor]:
        """``(H, W, 3) float32`` per camera, with ``albedo: (objects, 3)`` in object order
        (a scene built from a drprep Scene)."""
        if not self._bsdfs:
            raise ValueError("render(albedo) needs a renderer built from a drprep Scene")
        albedo = torch.as_tensor(albedo, dtype=torch.float32).detach().cpu()
        if albedo.shape != (len(self.object_names), 3):
            raise ValueError(
                f"albedo must have shape ({len(self.object_names)}, 3), got {tuple(albedo.shape)}"
            )
        for params, value in zip(self._bsdfs, albedo.tolist(), strict=True):
            params["reflectance.value"] = self.mi.Color3f(*value)
            params.update()
        return self.render_sensors()
