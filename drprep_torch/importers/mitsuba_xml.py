"""A :class:`~drprep_torch.scene.Scene` from a Mitsuba 3 XML scene, loaded by Mitsuba itself.

Mitsuba parses the file (``optimize=False``: otherwise it merges the shapes that share a BSDF,
and the per-object identity is lost), and the scene is read from its own objects:

- objects: its triangle-mesh shapes, with their world-space vertices (Mitsuba has applied
  ``to_world``) and their BSDF's record: type, parameters, nested BSDFs and textures named
  (:attr:`SceneObject.material`, :mod:`~drprep_torch.importers.mitsuba_materials`);
- lights: ``area`` emitters on meshes (one-sided, uniform radiance; attached inline or by
  ``<ref>``), ``point`` and ``directional`` emitters;
- cameras: ``perspective`` sensors, with the film's crop window as the image.

Shapes and sensors are named by ``id``, and those without one as
:mod:`drprep_torch.mitsuba_loader` names them (``cbox_floor`` after its mesh file,
``sensor0``), the names training finds them by.

Anything else that changes what the cameras see (analytic shapes, instances, environment,
spot or projector lights, textured emitters, other sensors) is refused with one line naming
the element: dropping it silently would train against images the scene cannot explain.

The file is read in an RGB variant of Mitsuba: the caller's if it has one set, else
``scalar_rgb`` (and the caller's mono or spectral variant is set again after). The Scene
lists every file loading it read, the includes, meshes and textures too
(:func:`~drprep_torch.mitsuba_loader.scene_files`), so that no output folder may replace one.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..cameras import Camera, check_intrinsics, check_rigid, to_opencv
from ..errors import InputError, resolved, shown
from ..imageio import exr_size
from ..mitsuba_loader import (
    import_mitsuba,
    load_mitsuba_file,
    parse_scene_file,
    scene_files,
    using_variant,
)
from ..scene import (
    AreaLight,
    DirectionalLight,
    Light,
    PointLight,
    Scene,
    SceneObject,
    mesh_from_arrays,
)
from .mitsuba_materials import add_texel_sizes, bitmap_declarations, material_record
from .readers import assemble_scene, check_file_name

#: The variant scenes are read in when the caller has no RGB variant set (a mono or spectral
#: one reads colours as grey or as spectra; its own is restored after). An RGB variant the
#: caller has set is used as it is: it reads the same values, and each switch of variant
#: costs Mitsuba ~0.1 s.
IMPORT_VARIANT = "scalar_rgb"
#: Mitsuba class names of the elements the importer understands.
PERSPECTIVE = "PerspectiveCamera"
AREA, POINT, DIRECTIONAL = "AreaLight", "PointLight", "DirectionalEmitter"
#: What names each sensor's image: a ``{name}`` pattern or one file (a single sensor), a list
#: in sensor order, or a mapping from sensor name.
ImageSpec = str | Path | Sequence[str | Path] | Mapping[str, str | Path]


def load_mitsuba_scene(
    xml: str | Path,
    images: ImageSpec | None,
    references: ImageSpec | None = None,
    luminance_scale: float = 1.0,
    base: Path | None = None,
    named_in: Path | None = None,
    defines: Mapping[str, object] | None = None,
) -> Scene:
    """Load a Mitsuba XML scene and the image of each of its sensors.

    Args:
        xml: the scene file.
        images: the image of each sensor: a pattern with ``{name}`` (the sensor's name), one
            file when the scene has one sensor, a list of files in sensor order, or a mapping
            from sensor name to file; relative paths resolve against ``base``. ``None`` reads
            no image: the scene has cameras but no images (:attr:`Scene.geometry_hash`).
        references: clean images for reports, the same way; optional.
        luminance_scale: as the YAML's.
        base: folder relative image paths start from (default: the working folder).
        named_in: the scene YAML that gave ``images``, for error messages (default: they
            came from the command line's ``--images``).
        defines: values for the file's ``<default>`` parameters (``--define res=128``).

    Raises:
        InputError: a file Mitsuba cannot load, an element drprep cannot represent, or a
            missing or mis-sized image, naming the file and the element.
    """
    xml = resolved(Path(xml), named_in, "mitsuba")
    if not xml.is_file():
        what = "is a folder, not a scene file" if xml.is_dir() else "scene file not found"
        raise InputError(xml, "", what)
    try:
        mi = import_mitsuba(None)
    except ImportError as exc:
        raise InputError(xml, "", f"{exc} (needed to read a Mitsuba scene)") from exc
    current = mi.variant()
    rgb = current if current is not None and current.endswith("_rgb") else IMPORT_VARIANT
    with using_variant(mi, rgb):
        try:
            mitsuba_scene = load_mitsuba_file(mi, xml, defines)
            state = parse_scene_file(mi, xml, defines)
        except Exception as exc:  # Mitsuba raises RuntimeError with the parser's message
            raise InputError(xml, "", f"Mitsuba cannot load it: {mitsuba_reason(exc)}") from exc
        inputs = scene_files(mi, xml, defines, state)
        objects, lights = _shapes(mi, mitsuba_scene, xml, bitmap_declarations(mi, state))
        lights += _emitters(mi, mitsuba_scene, xml)
        if not lights:
            raise InputError(xml, "emitter", "the scene has no area, point or directional light")
        field = "images" if named_in is not None else "--images"  # the YAML's key, or the option
        base = base or Path.cwd()
        cameras = _sensors(mi, mitsuba_scene, xml, images, references, base, named_in, field)
    if images is None:
        return Scene(objects, lights, cameras, [], [], path=xml, files=inputs)
    where_of = [(named_in, field)] * len(cameras)
    files = [f for f in (named_in, *inputs) if f is not None]
    return assemble_scene(objects, lights, cameras, where_of, luminance_scale, xml, files)


def mitsuba_geometry_hash(xml: str | Path, defines: Mapping[str, object] | None = None) -> str:
    """:attr:`Scene.geometry_hash` of a Mitsuba XML scene, as :func:`load_mitsuba_scene`
    would load it with ``defines``, without its images."""
    return load_mitsuba_scene(xml, None, defines=defines).geometry_hash


#: A directional emitter's frame axis shorter than this gives no direction.
_NO_DIRECTION = 1e-12

#: Longest reason quoted from a Mitsuba error: its start says where, its end says why.
MAX_REASON = 400
_SOURCE_LOCATION = re.compile(r"\[[\w.]+:\d+\]\s*")


def mitsuba_reason(exc: Exception) -> str:
    """Mitsuba's error text on one line, without its C++ source locations (``[parser.cpp:451]``)
    and cut in the middle, not at the end, when it is long."""
    text = _SOURCE_LOCATION.sub("", " ".join(str(exc).split())) or type(exc).__name__
    if len(text) > MAX_REASON:
        text = f"{text[: MAX_REASON // 3]} … {text[-(2 * MAX_REASON) // 3 :]}"
    return text


def _element(kind: str, index: int, thing) -> str:
    name = thing.id()
    return f"{kind} {shown(name)}" if name else f"{kind} #{index}"


def _shapes(mi, scene, xml: Path, bitmaps) -> tuple[list[SceneObject], list[Light]]:
    objects: list[SceneObject] = []
    lights: list[Light] = []
    names: set[str] = set()
    for index, shape in enumerate(scene.shapes()):
        where = _element("shape", index, shape)
        if not shape.is_mesh():
            raise InputError(
                xml,
                where,
                f"{shape.class_name()} is not a triangle mesh (analytic shapes and instances "
                "are not traced): export it as a mesh (ply, obj)",
            )
        name = shape.id()
        if name in names:
            raise InputError(xml, where, f"two shapes have the id {shown(name)}")
        names.add(name)
        vertices = np.array(shape.vertex_positions_buffer(), np.float64).reshape(-1, 3)
        faces = np.array(shape.faces_buffer(), np.int64).reshape(-1, 3)
        if shape.has_flipped_normals():
            faces = faces[:, [0, 2, 1]]  # the winding gives the normal, and emission's side
        mesh = mesh_from_arrays(vertices, faces, xml, where, where)
        emitter = shape.emitter()
        if emitter is None:
            material = material_record(mi, shape.bsdf(), bitmaps)
            add_texel_sizes(material, float(mesh.face_areas.sum()), _uv_area(shape, faces))
            objects.append(SceneObject(name, mesh, None, material))
            continue
        radiance = _uniform(mi, emitter, "radiance", xml, f"{where} emitter")
        lights.append(AreaLight(name, mesh, radiance, two_sided=False, occluder=True))
    if not objects:
        raise InputError(xml, "shape", "the scene has no shape that is not a light")
    return objects, lights


def _uv_area(shape, faces: np.ndarray) -> float:
    """Area the mesh's triangles cover in its texture coordinates (0 without them)."""
    if not shape.has_vertex_texcoords():
        return 0.0
    uv = np.array(shape.vertex_texcoords_buffer(), np.float64).reshape(-1, 2)[faces]
    a, b = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    return float(0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum())


def _uniform(mi, emitter, key: str, xml: Path, where: str) -> np.ndarray:
    """An emitter's RGB ``key`` (``radiance``, ``intensity``, ``irradiance``), which must be
    one value over the emitter, not a texture."""
    params = mi.traverse(emitter)
    if f"{key}.value" not in params:
        raise InputError(
            xml, where, f"its {key} is a texture: only uniform (rgb or spectrum) emitters"
        )
    value = np.array(params[f"{key}.value"], np.float64).reshape(-1)
    value = np.broadcast_to(value, 3).copy() if value.size == 1 else value[:3]
    if not np.isfinite(value).all() or (value < 0).any() or not (value > 0).any():
        raise InputError(xml, where, f"{key} must be finite, >= 0 and > 0 somewhere")
    return value


def _emitters(mi, scene, xml: Path) -> list[Light]:
    lights: list[Light] = []
    for index, emitter in enumerate(scene.emitters()):
        kind = emitter.class_name()
        where = _element("emitter", index, emitter)
        name = emitter.id() or f"emitter_{index}"
        if kind == AREA:
            continue  # read with its shape, whose name it takes
        if kind == POINT:
            position = np.array(mi.traverse(emitter)["position"], np.float64).reshape(3)
            if not np.isfinite(position).all():
                raise InputError(
                    xml, f"{where} position", f"must be finite, got {shown(position.tolist())}"
                )
            intensity = _uniform(mi, emitter, "intensity", xml, where)
            lights.append(PointLight(name, position, intensity))
        elif kind == DIRECTIONAL:
            to_world = np.array(mi.traverse(emitter)["to_world"].matrix, np.float64).reshape(4, 4)
            axis = to_world[:3, 2]  # the frame's z: the direction light travels
            length = np.linalg.norm(axis)
            if not (np.isfinite(axis).all() and length > _NO_DIRECTION):
                raise InputError(
                    xml,
                    f"{where} direction",
                    f"must be a finite, non-zero vector, got {shown(axis.tolist())}",
                )
            direction = axis / length
            irradiance = _uniform(mi, emitter, "irradiance", xml, where)
            lights.append(DirectionalLight(name, direction, irradiance))
        else:
            raise InputError(
                xml,
                where,
                f"{kind} is not supported: drprep models area emitters on meshes, point and "
                "directional lights (an environment, spot or projector light would light the "
                "images in a way the points cannot explain)",
            )
    return lights


def _sensor_images(
    spec: ImageSpec | None, names: list[str], base: Path, named_in: Path | None, field: str
) -> list[Path | None]:
    """The file each sensor's image is in, in sensor order (all None without ``spec``)."""
    if spec is None:
        return [None] * len(names)
    if isinstance(spec, Mapping):
        unknown = sorted(str(k) for k in spec if k not in names)
        if unknown:
            raise InputError(
                named_in,
                f"{field}.{unknown[0]}",
                f"no sensor has this name; the sensors are {', '.join(names)}",
            )
        missing = [n for n in names if n not in spec]
        if missing:
            raise InputError(named_in, f"{field}.{missing[0]}", "no image for this sensor")
        files = [spec[n] for n in names]
    elif isinstance(spec, str | Path) and "{" in str(spec):
        pattern = str(spec)
        if "{name}" not in pattern:
            raise InputError(
                named_in,
                field,
                f"pattern {shown(pattern)} must hold {{name}} (the sensor's name)",
            )
        try:
            files = [pattern.format(name=n) for n in names]
        except (KeyError, IndexError, ValueError, AttributeError) as exc:
            raise InputError(
                named_in, field, f"pattern {shown(pattern)}: only {{name}} may be replaced"
            ) from exc
    elif isinstance(spec, str | Path):
        if len(names) != 1:
            raise InputError(
                named_in,
                field,
                f"names one file, {shown(str(spec))}, but the scene has {len(names)} sensors "
                f"({', '.join(names)}): give a {{name}} pattern or one file per sensor, in "
                "sensor order",
            )
        files = [spec]
    elif isinstance(spec, Sequence):
        if len(spec) != len(names):
            raise InputError(
                named_in,
                field,
                f"lists {len(spec)} files but the scene has {len(names)} sensors "
                f"({', '.join(names)}): one file per sensor, in sensor order",
            )
        files = list(spec)
    else:
        raise InputError(
            named_in,
            field,
            f"must be a {{name}} pattern, a file, a list or a mapping, got {shown(spec)}",
        )
    for name, file in zip(names, files, strict=True):
        if not isinstance(file, str | Path) or not str(file):
            raise InputError(named_in, f"{field} ({name})", f"must be a file, got {shown(file)}")
    return [resolved(base / str(f), named_in, field) for f in files]


def _scalar(value) -> float:
    """A number from a Mitsuba parameter (a Python float, or a drjit array of one value)."""
    return float(np.array(value, np.float64).reshape(-1)[0])


def _sensors(mi, scene, xml, images, references, base, named_in, field) -> list[Camera]:
    sensors = list(scene.sensors())
    if not sensors:
        raise InputError(xml, "sensor", "the scene has no sensor")
    names = [sensor.id() for sensor in sensors]
    ref_field = field.replace("images", "references")
    image_files = _sensor_images(images, names, base, named_in, field)
    reference_files = _sensor_images(references, names, base, named_in, ref_field)
    cameras = []
    seen: dict[str, str] = {}
    for index, sensor in enumerate(sensors):
        where = _element("sensor", index, sensor)
        if sensor.class_name() != PERSPECTIVE:
            raise InputError(
                xml,
                where,
                f"{sensor.class_name()} is not supported: drprep's cameras are pinholes "
                "(perspective sensors)",
            )
        name = names[index]
        check_file_name(name, xml, where)
        if name.casefold() in seen:
            raise InputError(xml, where, f"two sensors are named {shown(name)} (in any case)")
        seen[name.casefold()] = name
        params = mi.traverse(sensor)
        film = sensor.film()
        full_w, full_h = (int(v) for v in film.size())
        width, height = (int(v) for v in film.crop_size())
        offset_x, offset_y = (int(v) for v in film.crop_offset())
        # Mitsuba's perspective projection: the horizontal field of view spans the full film,
        # square pixels, the principal point shifted by a fraction of the film's size.
        fx = 0.5 * full_w / math.tan(math.radians(_scalar(params["x_fov"])) / 2.0)
        cx = full_w * (0.5 - _scalar(params["principal_point_offset_x"])) - offset_x
        cy = full_h * (0.5 - _scalar(params["principal_point_offset_y"])) - offset_y
        check_intrinsics(fx, fx, cx, cy, width, height, xml, where, centred=False)
        matrix = np.array(params["to_world"].matrix, np.float64).reshape(4, 4)
        to_world = to_opencv(check_rigid(matrix.tolist(), xml, f"{where} to_world"), "mitsuba")
        image = image_files[index]
        size = exr_size(image, f"{field} ({name})") if image is not None else (width, height)
        if size != (width, height):
            raise InputError(
                image,
                f"{field} ({name})",
                f"is {size[0]}x{size[1]} pixels but sensor {shown(name)}'s film (crop) is "
                f"{width}x{height} (a film size given by a <default> parameter is set with "
                "--define, e.g. --define res=128)",
            )
        reference = reference_files[index]
        if reference is not None and exr_size(reference, f"{ref_field} ({name})") != size:
            raise InputError(reference, f"{ref_field} ({name})", "is not the image's size")
        cameras.append(Camera(name, to_world, fx, fx, cx, cy, width, height, image, reference))
    return cameras
