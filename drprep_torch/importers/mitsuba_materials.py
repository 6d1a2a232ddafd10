"""A Mitsuba BSDF as a plain record: its type, its parameters, its nested BSDFs and textures.

The record is what :attr:`SceneObject.material` holds for a Mitsuba scene and what a points
file keeps (JSON), a start for a fit and a description for a person:

    {"type": "twosided", "id": "floor_material",
     "parameters": {"brdf_0.alpha": 0.1, ...},          # numbers and small vectors
     "bsdfs": {"brdf_0": "roughplastic"},               # nested BSDFs by traverse prefix
     "textures": {"brdf_0.diffuse_reflectance": {       # spatially varying inputs
         "type": "bitmap", "file": "wood.png", "resolution": [512, 512],
         "filter": "bilinear", "parameters": {"to_uv": [[2, 0, 0], [0, 2, 0], [0, 0, 1]]}}}}

Keys are Mitsuba's own ``traverse`` keys, so a record's parameter is the key a fit sets. A
texture is named, never dumped: its file, resolution and filtering for a bitmap, its
attribute for a mesh attribute, its own parameters (colours, ``to_uv``) for a procedural one.
Any value ``traverse`` returns becomes a number, a list, a matrix or, for what has no plain
form, its type's name.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..mitsuba_loader import own_id

#: Mitsuba's classes by the plugin name a scene file uses (others keep the class name).
PLUGIN_NAMES = {
    "SmoothDiffuse": "diffuse",
    "RoughPlastic": "roughplastic",
    "SmoothPlastic": "plastic",
    "RoughConductor": "roughconductor",
    "SmoothConductor": "conductor",
    "RoughDielectric": "roughdielectric",
    "SmoothDielectric": "dielectric",
    "ThinDielectric": "thindielectric",
    "TwoSidedBRDF": "twosided",
    "Principled": "principled",
    "PrincipledThin": "principledthin",
    "BlendBSDF": "blendbsdf",
    "MaskBSDF": "mask",
    "BumpMap": "bumpmap",
    "NormalMap": "normalmap",
    "BitmapTexture": "bitmap",
    "Checkerboard": "checkerboard",
    "MeshAttribute": "mesh_attribute",
}
#: Largest parameter (number of values) recorded as numbers; a larger one is described.
MAX_PARAMETER_VALUES = 16
#: How a texture's ``to_string`` names its file (a bitmap) or its attribute (a mesh attribute).
_QUOTED = re.compile(r'^\s*(name|resolution) = "([^"\n]*)",?\s*$', re.M)


def plugin_name(thing) -> str:
    """The plugin name of a Mitsuba object (``diffuse``, ``bitmap``), from its class."""
    kind = thing.class_name().split("[")[0].removesuffix("Impl")
    return PLUGIN_NAMES.get(kind, kind)


def bitmap_declarations(mi, state) -> dict[str, list[dict]]:
    """Per bitmap file name (without folder), the ``filter_type`` and ``wrap_mode`` each
    ``bitmap`` of a parsed scene (:func:`mitsuba.parser.parse_file`) declares (Mitsuba's
    defaults where it declares none): what a loaded texture no longer says."""
    declared: dict[str, list[dict]] = {}
    for node in state.nodes:
        props = node.props
        if node.type != mi.ObjectType.Texture or props.plugin_name() != "bitmap":
            continue
        if "filename" not in props.keys():
            continue
        settings = {
            "filter": str(props["filter_type"]) if "filter_type" in props.keys() else "bilinear",
            "wrap": str(props["wrap_mode"]) if "wrap_mode" in props.keys() else "repeat",
        }
        declared.setdefault(Path(str(props["filename"])).name, []).append(settings)
    return declared


def material_record(mi, bsdf, bitmaps: Mapping[str, list[dict]] | None = None) -> dict:
    """The record of ``bsdf`` (module doc).

    Args:
        mi: the ``mitsuba`` module, in the variant ``bsdf`` was loaded in.
        bsdf: a Mitsuba BSDF.
        bitmaps: :func:`bitmap_declarations` of the scene file, for the bitmaps' filtering
            (left out of a bitmap's record where the file's declarations disagree).
    """
    descendants = _descendants(mi, bsdf)
    textures = {
        prefix: _texture_record(mi, thing, bitmaps or {})
        for prefix, thing in descendants
        if _varies(mi, thing)
    }
    nested = {
        prefix: plugin_name(thing) for prefix, thing in descendants if isinstance(thing, mi.BSDF)
    }
    parameters = {
        key: _plain(value)
        for key, value in mi.traverse(bsdf).items()
        if not any(key.startswith(f"{prefix}.") for prefix in textures)
    }
    record: dict = {"type": plugin_name(bsdf), "id": own_id(bsdf), "parameters": parameters}
    if nested:
        record["bsdfs"] = nested
    if textures:
        record["textures"] = textures
    return record


def add_texel_sizes(record: dict, world_area: float, uv_area: float) -> dict:
    """``record`` with each bitmap texture's ``texel_size``: the world length of a texel's edge
    on a mesh of ``world_area`` whose texture coordinates cover ``uv_area`` (before the
    texture's ``to_uv``), ``sqrt(world area / texels covered)``. A mesh without texture
    coordinates (``uv_area`` 0) gets none."""
    for texture in record.get("textures", {}).values():
        if texture["type"] != "bitmap" or uv_area <= 0 or world_area <= 0:
            continue
        to_uv = np.array(texture.get("parameters", {}).get("to_uv", np.eye(3)), np.float64)
        stretch = abs(float(np.linalg.det(to_uv[:2, :2])))
        texels = uv_area * stretch * float(np.prod(texture["resolution"]))
        if texels > 0:
            texture["texel_size"] = float(np.sqrt(world_area / texels))
    return record


def _varies(mi, thing) -> bool:
    """A texture whose value changes over the surface (a uniform colour or spectrum does not;
    a mesh attribute does, though Mitsuba reports it as not spatially varying)."""
    if not isinstance(thing, mi.Texture):
        return False
    return thing.is_spatially_varying() or plugin_name(thing) == "mesh_attribute"


def _descendants(mi, root) -> list[tuple[str, object]]:
    """Every object below ``root`` with its ``traverse`` prefix (``brdf_0.reflectance``)."""
    found: list[tuple[str, object]] = []

    class Children(mi.TraversalCallback):
        def __init__(self) -> None:
            super().__init__()
            self.children: list[tuple[str, object]] = []

        def put(self, name, value, flags, *rest) -> None:
            if isinstance(value, mi.Object):
                self.children.append((name, value))

    pending = [("", root)]
    while pending:
        prefix, thing = pending.pop()
        visitor = Children()
        thing.traverse(visitor)
        for name, child in visitor.children:
            path = f"{prefix}.{name}" if prefix else name
            found.append((path, child))
            pending.append((path, child))
    return sorted(found, key=lambda item: item[0])


def _texture_record(mi, texture, bitmaps: Mapping[str, list[dict]]) -> dict:
    kind = plugin_name(texture)
    record: dict = {"type": kind}
    quoted = dict(_QUOTED.findall(str(texture)))
    if kind == "bitmap":
        record["file"] = quoted.get("name", "")
        record["resolution"] = [int(v) for v in texture.resolution()]
        settings = bitmaps.get(record["file"], [])
        if settings and all(s == settings[0] for s in settings):
            record.update(settings[0])
    elif kind == "mesh_attribute":
        record["attribute"] = quoted.get("name", "")
    params = {k: _plain(v) for k, v in mi.traverse(texture).items() if k != "data"}
    if params:
        record["parameters"] = params
    return record


def _plain(value) -> object:
    """A ``traverse`` value as JSON: a number, a list of up to :data:`MAX_PARAMETER_VALUES`
    numbers, a transform's matrix, or a description of what it is."""
    transform = "Transform" in type(value).__name__  # (Affine/Scalar)Transform3f, 4f
    try:
        array = np.array(value.matrix if transform else value, np.float64)
    except (TypeError, ValueError):
        return type(value).__name__
    if array.size > MAX_PARAMETER_VALUES:
        return f"{type(value).__name__} ({array.size} values)"
    if array.ndim >= 2 and array.shape[-1] == 1:  # a JIT variant's value: one lane
        array = array[..., 0]
    if array.ndim == 0 or array.size == 1:
        return float(array.reshape(-1)[0]) if array.size else []
    return array.tolist() if transform else array.reshape(-1).tolist()
