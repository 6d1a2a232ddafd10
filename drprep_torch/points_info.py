"""What a DRPoints records of how it was made: :class:`PointsInfo`.

Formation writes the rays, the light-sampling settings, the execution and (from a Mitsuba
scene) the materials; the per-view stage writes the surface kinds; selection writes its
settings; the pipeline writes every stage's wall time. The report and the points file read
it back. A points file keeps the entries that describe what was made, not how the run went
(:data:`RUN_ENTRIES`), so the same inputs give the same bytes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import InputError, shown

#: An object's surface kind, as the per-view stage judges it.
PLAIN, TEXTURED, VIEW_DEPENDENT = "plain", "textured", "view-dependent"
SURFACE_KINDS = (PLAIN, TEXTURED, VIEW_DEPENDENT)

#: Entries that describe how a run went rather than what it made (wall times, Embree time,
#: threads and chunk size): kept in memory and in the report, not in the points file.
RUN_ENTRIES = ("seconds", "embree_seconds", "execution")


@dataclass(frozen=True)
class SurfaceRecord:
    """One object's surface kind and the evidence for it.

    Attributes:
        kind: :data:`PLAIN`, :data:`TEXTURED` or :data:`VIEW_DEPENDENT`.
        texture_z: z-score of the residuals' correlation across views at the same spot.
        view_z: z-score of the residuals' coherence in their own camera only.
    """

    kind: str
    texture_z: float
    view_z: float


@dataclass(frozen=True)
class PointsInfo:
    """How a DRPoints was made.

    Attributes:
        rays: rays cast by kind (``primary``, ``shadow``, ``visibility``, ...).
        config: the light-sampling settings formation used (samples, ``cos_min``, seed).
        materials: per object, its BSDF record from a Mitsuba scene (type, parameters,
            textures named); ``None`` for a scene that declares none.
        surfaces: per object, its :class:`SurfaceRecord`; ``None`` before the per-view stage.
        selection: the :class:`~drprep_torch.stages.selection.SelectionConfig` the points were
            selected with, as a dict; ``None`` when never selected.
        seconds: wall time of every stage and of formation's parts.
        embree_seconds: time inside Embree calls, by ray kind.
        execution: ``chunk_rays`` and ``threads`` of the ray tracer.
    """

    rays: dict[str, int] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    materials: dict[str, dict] | None = None
    surfaces: dict[str, SurfaceRecord] | None = None
    selection: dict[str, Any] | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    embree_seconds: dict[str, float] = field(default_factory=dict)
    execution: dict[str, int] = field(default_factory=dict)

    def replace(self, **changes: Any) -> PointsInfo:
        return dataclasses.replace(self, **changes)

    def surface_kind(self, name: str) -> str:
        """The object's kind; :data:`PLAIN` before the per-view stage has judged it."""
        record = (self.surfaces or {}).get(name)
        return PLAIN if record is None else record.kind

    def to_json(self, run: bool = True) -> dict[str, Any]:
        """The record as plain JSON data; without :data:`RUN_ENTRIES` unless ``run``."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None or (not run and f.name in RUN_ENTRIES):
                continue
            if f.name == "surfaces":
                value = {name: dataclasses.asdict(s) for name, s in value.items()}
            out[f.name] = value
        return out

    @classmethod
    def from_json(cls, data: object, path: str | Path | None = None) -> PointsInfo:
        """Read :meth:`to_json`'s data back, each entry's shape checked.

        Raises:
            InputError: an unknown entry, or one of the wrong shape (naming it).
        """
        if not isinstance(data, dict):
            raise InputError(path, "info", f"must be a mapping, got {shown(data)}")
        names = {f.name for f in dataclasses.fields(cls)}
        for key, value in data.items():
            if key not in names:
                raise InputError(path, f"info.{shown(key)}", "is not an entry of PointsInfo")
            if not isinstance(value, dict):
                raise InputError(path, f"info.{key}", f"must be a mapping, got {shown(value)}")
        entries = dict(data)
        if "surfaces" in entries:
            entries["surfaces"] = {
                name: _surface(record, path, f"info.surfaces.{name}")
                for name, record in entries["surfaces"].items()
            }
        return cls(**entries)


def _surface(record: object, path: str | Path | None, where: str) -> SurfaceRecord:
    fields = {f.name for f in dataclasses.fields(SurfaceRecord)}
    if not isinstance(record, dict) or set(record) != fields:
        raise InputError(path, where, f"must hold {sorted(fields)}, got {shown(record)}")
    if record["kind"] not in SURFACE_KINDS:
        raise InputError(path, f"{where}.kind", f"must be one of {SURFACE_KINDS}")
    return SurfaceRecord(**record)
