"""A Mitsuba XML scene with fitted values written back: the file a fit hands on.

Mitsuba's own parser reads the scene (includes expanded, ``<default>`` values applied) into
its tree of plugin nodes; each fitted ``traverse`` key is found in that tree by the names
``traverse`` gives (an id, or the name an unnamed shape gets from its mesh file; a nested
object's property name; ``bsdf`` for a shape's BSDF; ``brdf_0``, ``bsdf_1``, … for the
unnamed BSDFs a BSDF nests), its value set, and Mitsuba's writer writes the tree as one
file, with the ids the scene gave its objects. Every file the scene names is written as an
absolute path, so the copy renders from anywhere; a fitted texture's texels go to an OpenEXR
file beside it (linear, float).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from ..imageio import write_exr
from ..mitsuba_loader import own_id, parse_scene_file, shape_name, unique_name

#: A nested object's traverse name for the n-th unnamed child of a kind.
_NUMBERED = re.compile(r"^(brdf|bsdf|nested_bsdf)_(\d+)$")


@dataclass(frozen=True)
class Placement:
    """Where a key's value lives in the parsed scene: a node's property, or (``texture``)
    a bitmap node whose file is replaced."""

    node: int
    prop: str
    texture: bool


def place_keys(mi, xml: str | Path, keys, defines: Mapping[str, object] | None = None, state=None):
    """``(state, {key: Placement})``: Mitsuba's parse of ``xml`` (``state``, unless already
    parsed) and where each key's value is in it.

    Raises:
        ValueError: a key the scene file does not hold where traverse names it (one line,
            naming the key and the file).
    """
    state = state if state is not None else parse_scene_file(mi, xml, defines)
    roots = _roots(mi, state)
    placed = {}
    for key in keys:
        found = _place(mi, state, roots, key)
        if found is None:
            raise ValueError(
                f"{xml}: the fitted key {key!r} is not a value the scene file sets where "
                "traverse names it, so it cannot be written back"
            )
        placed[key] = found
    return state, placed


def write_fitted_scene(
    mi,
    xml: str | Path,
    values: Mapping[str, np.ndarray],
    folder: Path,
    defines: Mapping[str, object] | None = None,
) -> dict[str, str]:
    """Write ``folder/scene.xml``, the scene with ``values`` (by key, in their traverse
    shapes) in place, and a fitted texture's texels to ``folder/textures/<key>.exr``.

    Returns for each key what was written: ``"scene.xml"`` or the texture's file, relative
    to ``folder``.
    """
    state, placed = place_keys(mi, xml, list(values), defines)
    written = {}
    for key, where in placed.items():
        props = state.nodes[where.node].props
        value = np.asarray(values[key], np.float32)
        if where.texture:
            texels = value if value.shape[-1] == 3 else np.repeat(value[..., :1], 3, axis=-1)
            name = f"textures/{key}.exr"
            (folder / "textures").mkdir(exist_ok=True)
            write_exr(folder / name, texels)
            props["filename"] = name
            written[key] = name
        elif value.size == 1:
            props[where.prop] = float(value.reshape(-1)[0])
            written[key] = "scene.xml"
        else:
            props[where.prop] = mi.ScalarColor3f(*value.reshape(-1)[:3].tolist())
            written[key] = "scene.xml"
    write_state(mi, state, folder / "scene.xml")
    return written


def write_state(mi, state, path: Path) -> None:
    """Write Mitsuba's parse of a scene (``state``, maybe edited) to ``path`` as one XML
    file: every file it names absolute (a fitted texture's, already relative to ``path``'s
    folder, stays), and its objects' ids kept."""
    _absolute_files(mi, state)
    # Mitsuba's own file writer reports a full disk as a RuntimeError without the system's
    # error; Python's write raises the OSError the command line reports in one line.
    root = ElementTree.fromstring(mi.parser.write_string(state))
    _restore_ids(state, root)
    ElementTree.ElementTree(root).write(path, encoding="utf-8")


def _restore_ids(state, root: ElementTree.Element) -> None:
    """Give the written scene's objects the ids the scene gave them: Mitsuba's writer keeps
    only those a ``<ref>`` needs, and the shapes' and sensors' names are the fit's keys and the
    points' cameras. The writer writes the parsed nodes in their order, so the XML's object
    elements (all but ``<ref>``, ``<default>`` and values) pair with them one to one."""
    objects = [e for e in root.iter() if "type" in e.attrib or e.tag == "scene"]
    if len(objects) != len(state.nodes):
        raise RuntimeError(f"{len(objects)} objects written for {len(state.nodes)} parsed")
    for element, node in zip(objects, state.nodes, strict=True):
        name = node.props.id()
        if name and "id" not in element.attrib:
            element.set("id", name)


def _roots(mi, state) -> dict[str, int]:
    """The node a key's first name means: a node's id, or an unnamed shape's name as
    :func:`~drprep_torch.mitsuba_loader.name_elements` gives it (in scene order)."""
    shape = mi.ObjectType.Shape
    roots = {n.props.id(): i for i, n in enumerate(state.nodes) if n.props.id()}
    shapes = [i for i, n in enumerate(state.nodes) if n.type == shape]
    taken = {state.nodes[i].props.id() for i in shapes} - {""}
    for index, i in enumerate(shapes):
        props = state.nodes[i].props
        if props.id():
            continue
        filename = props["filename"] if "filename" in props.keys() else None
        bsdf = _children(mi, state, i, mi.ObjectType.BSDF)
        bsdf_id = own_id(state.nodes[bsdf[0]].props) if bsdf else ""
        roots.setdefault(unique_name(shape_name(filename, bsdf_id, index), taken), i)
    return roots


def _children(mi, state, node: int, kind=None) -> list[int]:
    """The nodes ``node``'s unnamed references point to (``_arg_<n>``, in order), of
    ``kind`` if given."""
    props = state.nodes[node].props
    out = []
    for key in props.keys():
        if key.startswith("_arg_") and props.type(key) == mi.Properties.Type.ResolvedReference:
            child = props[key].index()
            if kind is None or state.nodes[child].type == kind:
                out.append(child)
    return out


def _place(mi, state, roots, key: str) -> Placement | None:
    names = key.split(".")
    node = roots.get(names[0])
    if node is None:
        return None
    reference = mi.Properties.Type.ResolvedReference
    for i, name in enumerate(names[1:], start=1):
        props = state.nodes[node].props
        last = i == len(names) - 1
        if last and name == "data" and props.plugin_name() == "bitmap":
            return Placement(node, "filename", texture=True)
        if name in props.keys() and props.type(name) != reference:
            # A value: the key ends here, or in ``.value`` (an rgb or a float of a texture).
            if last or (i == len(names) - 2 and names[-1] == "value"):
                return Placement(node, name, texture=False)
            return None
        if name in props.keys():
            node = props[name].index()
            continue
        numbered = _NUMBERED.match(name)
        if name in ("bsdf", "emitter") or numbered:
            kind = mi.ObjectType.Emitter if name == "emitter" else mi.ObjectType.BSDF
            children = _children(mi, state, node, kind)
            k = int(numbered.group(2)) if numbered else 0
            if k >= len(children):
                return None
            node = children[k]
            continue
        return None
    return None


def _absolute_files(mi, state) -> None:
    """Every ``filename`` property made absolute where Mitsuba would find the file: beside
    the file that declares it, beside the scene file (an included fragment's meshes are
    usually named from there), or on Mitsuba's file resolver's paths."""
    string = mi.Properties.Type.String
    main = Path(str(state.files[0])).parent
    resolver = [Path(str(p)) for p in mi.file_resolver()]
    for node in state.nodes:
        props = node.props
        if "filename" not in props.keys() or props.type("filename") != string:
            continue
        named = Path(props["filename"])
        if named.is_absolute():
            continue
        declared = Path(str(state.files[node.file_index])).parent
        for base in (declared, main, *resolver):
            if (base / named).is_file():
                props["filename"] = str((base / named).resolve())
                break
