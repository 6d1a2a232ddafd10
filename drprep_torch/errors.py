"""The one error type users see for bad input.

Every problem found in a scene file, a mesh, an image or a saved DRPoints file is raised as
:class:`InputError`, a ``ValueError`` that names the file and the field, so the CLI can print it
as one line and exit with status 2.
"""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad input: names the file, the field inside it and what was wrong.

    Args:
        file: the file the problem was found in (scene YAML, mesh, EXR, points file).
        field: dotted path of the offending field (``cameras.list[1].fov_y``), or ``""``.
        message: what was wrong, with the offending value.
    """

    def __init__(self, file: str | Path | None, field: str, message: str) -> None:
        self.file = str(file) if file is not None else None
        self.field = field
        self.message = message
        where = ": ".join(part for part in (self.file, field) if part)
        super().__init__(f"{where}: {message}" if where else message)
