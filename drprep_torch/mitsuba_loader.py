"""Mitsuba 3, set up and loading scene files the same way for the importer and for training.

Both the XML importer and the training side (:class:`~drprep_torch.MitsubaRays`,
:class:`~drprep_torch.MitsubaRenderer`) load a Mitsuba scene file, and both must agree on
what each shape and sensor is called: the importer names objects, lights, cameras, masks and
report entries after them, and training finds its parameters and renders its cameras by them.
Published scenes often leave shapes and sensors without an ``id`` (Mitsuba's own Cornell box
does), so :func:`load_mitsuba_file` gives every unnamed one a name and sets it as the
element's id, which also makes Mitsuba's ``traverse`` keys stable
(``cbox_floor.bsdf.reflectance.value`` rather than a key made from a memory address):

- a sensor without an id is ``sensor0``, ``sensor1``, … by its place among the sensors, in
  file order;
- a shape without an id takes the stem of its mesh file (``meshes/cbox_floor.obj`` ->
  ``cbox_floor``); a shape with neither is named after its BSDF's id and its place among the
  shapes (``white_3``), or ``shape_3`` when the BSDF has no id either;
- a name already taken gets ``_2``, ``_3``, … appended.
"""

from __future__ import annotations

import contextlib
import functools
import glob
import os
import re
from collections.abc import Iterator, Mapping
from pathlib import Path

#: Suffixes of the mesh files Mitsuba's mesh plugins read; a mesh's name with one of them is
#: the file's name.
MESH_FILE_SUFFIXES = (".obj", ".ply", ".serialized")
#: Ids older Mitsuba versions generate for unnamed elements (treated as no id).
_GENERATED_ID = re.compile(r"^_unnamed_\d+$")
#: Where a mesh's ``to_string`` gives its name: the file it was read from, for file meshes.
_MESH_NAME = re.compile(r'^\s*name = "([^"\n]*)",?\s*$', re.M)


def import_mitsuba(variant: str | None = "llvm_ad_rgb"):
    """Mitsuba 3, with ``variant`` set unless it is None (then the package's own code sets one
    for its calls with :func:`using_variant`); the llvm variants need a recent libLLVM, found
    on the usual Debian paths when ``DRJIT_LIBLLVM_PATH`` is not set.

    Raises:
        ImportError: Mitsuba 3 is not installed (the message says how to install it).
    """
    if (variant is None or variant.startswith("llvm")) and not os.environ.get("DRJIT_LIBLLVM_PATH"):
        found = sorted(
            glob.glob("/usr/lib/*/libLLVM.so.1[6-9]*") + glob.glob("/usr/lib/*/libLLVM-1[6-9]*.so*")
        )
        if found:
            os.environ["DRJIT_LIBLLVM_PATH"] = found[-1]
    try:
        import mitsuba as mi
    except ImportError as exc:
        raise ImportError("Mitsuba 3 is not installed: pip install 'drprep_torch[render]'") from exc
    if variant is not None:
        mi.set_variant(variant)
    return mi


@contextlib.contextmanager
def using_variant(mi, variant: str) -> Iterator[None]:
    """Run the block with Mitsuba's ``variant`` set, and give the caller's back after.

    The variant is process-wide state: the importer needs ``scalar_rgb`` (a mono or spectral
    variant would read colours as grey or as spectra) and training its differentiable one,
    whatever the caller set for its own work. A caller that had none set keeps this one
    (Mitsuba cannot unset a variant).
    """
    previous = mi.variant()
    if previous != variant:
        mi.set_variant(variant)
    try:
        yield
    finally:
        if previous is not None and mi.variant() != previous:
            mi.set_variant(previous)


def in_own_variant(method):
    """Run a method of an object that holds ``mi`` and ``variant`` in that variant
    (:func:`using_variant`)."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with using_variant(self.mi, self.variant):
            return method(self, *args, **kwargs)

    return wrapper


def parse_scene_file(mi, xml: str | Path, defines: Mapping[str, object] | None = None):
    """Mitsuba's parse of ``xml`` with ``defines`` (a ``mitsuba.parser.ParserState``): its
    files and the declared plugins and properties, nothing instantiated. Mitsuba's errors
    (``RuntimeError``) pass through."""
    values = {str(k): str(v) for k, v in (defines or {}).items()}
    return mi.parser.parse_file(mi.parser.ParserConfig(mi.variant()), str(xml), **values)


def scene_files(
    mi, xml: str | Path, defines: Mapping[str, object] | None = None, state=None
) -> list[Path]:
    """Every file loading ``xml`` reads, resolved: the file itself, the files it
    ``<include>``s, and every file a plugin is given by name (meshes, bitmaps, spectra,
    volumes), wherever Mitsuba might find it (beside the file that names it, beside ``xml``,
    on its file resolver's paths). A path found in more than one place is listed for each.

    Mitsuba's own parser reads the file (with ``defines``, as :func:`load_mitsuba_file`),
    unless ``state`` is its :func:`parse_scene_file` already; its errors (``RuntimeError``)
    pass through.
    """
    state = state if state is not None else parse_scene_file(mi, xml, defines)
    sources = [Path(str(f)) for f in state.files]
    bases = [*(f.parent for f in sources), Path(xml).parent]
    bases += [Path(str(p)) for p in mi.file_resolver()]
    found = [*sources]
    string = mi.Properties.Type.String
    for node in state.nodes:
        props = node.props
        for key in props.keys():
            if props.type(key) != string or not props[key]:
                continue
            named = Path(props[key])
            for base in [sources[node.file_index].parent, *bases]:
                candidate = named if named.is_absolute() else base / named
                if _is_file(candidate):
                    found.append(candidate)
    return list(dict.fromkeys(f.resolve() for f in found))


def load_mitsuba_file(mi, xml: str | Path, defines: Mapping[str, object] | None = None):
    """A Mitsuba scene loaded from ``xml`` with every shape and sensor named (module doc).

    Args:
        mi: the ``mitsuba`` module with a variant set (:func:`import_mitsuba`).
        xml: the scene file.
        defines: values for the file's ``<default name=... value=.../>`` parameters, as
            Mitsuba's ``-D name=value`` sets them.

    Loaded with ``optimize=False``: otherwise Mitsuba merges the shapes that share a BSDF,
    and the per-object identity is lost. Mitsuba's own errors (``RuntimeError``) pass through.
    """
    values = {str(k): str(v) for k, v in (defines or {}).items()}
    scene = mi.load_file(str(xml), optimize=False, **values)
    name_elements(scene)
    return scene


def name_elements(scene) -> None:
    """Give every unnamed shape and sensor of a loaded Mitsuba scene its name (module doc),
    as its id."""
    sensors = list(scene.sensors())
    taken = {own_id(s) for s in sensors} - {""}
    for index, sensor in enumerate(sensors):
        if not own_id(sensor):
            sensor.set_id(unique_name(f"sensor{index}", taken))
    shapes = list(scene.shapes())
    taken = {own_id(s) for s in shapes} - {""}
    for index, shape in enumerate(shapes):
        if not own_id(shape):
            shape.set_id(unique_name(_shape_name(shape, index), taken))


def own_id(element) -> str:
    """The id a scene file gave ``element`` (``""`` for none, or for one Mitsuba made up)."""
    name = element.id()
    return "" if _GENERATED_ID.match(name) else name


def _is_file(path: Path) -> bool:
    """``path.is_file()``, False for any string no file system could name (too long)."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def _shape_name(shape, index: int) -> str:
    found = _MESH_NAME.search(str(shape)) if shape.is_mesh() else None
    bsdf = shape.bsdf()
    bsdf_id = own_id(bsdf) if bsdf is not None else ""
    return shape_name(found.group(1) if found else None, bsdf_id, index)


def shape_name(filename: str | None, bsdf_id: str, index: int) -> str:
    """The name an unnamed shape gets (module doc): its mesh file's stem, else its BSDF's id
    and its index among the scene's shapes, else ``shape_<index>``."""
    if filename and filename.lower().endswith(MESH_FILE_SUFFIXES) and Path(filename).stem:
        return Path(filename).stem
    return f"{bsdf_id}_{index}" if bsdf_id else f"shape_{index}"


def unique_name(name: str, taken: set[str]) -> str:
    """``name``, or ``name_2``, ``name_3``, … whichever is first not in ``taken`` (which
    gains it)."""
    candidate, n = name, 1
    while candidate in taken:
        n += 1
        candidate = f"{name}_{n}"
    taken.add(candidate)
    return candidate
