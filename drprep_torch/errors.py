"""The one error type users see for bad input, and a bounded way to show a bad value.

Every problem found in a scene file, a mesh, an image or a saved DRPoints file is raised as
:class:`InputError`, a ``ValueError`` that names the file and the field, so the CLI can print it
as one line and exit with status 2.
"""

from __future__ import annotations

import math
import os
import reprlib
from pathlib import Path

import numpy as np

#: Longest text of a value quoted in an error message: YAML aliases can make a value of a few
#: bytes on disk expand to gigabytes when printed, so nothing is quoted whole.
MAX_SHOWN = 80

_repr = reprlib.Repr()
_repr.maxlevel = 2
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 4
_repr.maxstring = _repr.maxother = _repr.maxlong = MAX_SHOWN


def shown(value: object) -> str:
    """``repr(value)`` cut to about :data:`MAX_SHOWN` characters, nested containers elided,
    on one line; its cost does not grow with the value's size."""
    text = _one_line(_repr.repr(value))
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


class InputError(ValueError):
    """Bad input: names the file, the field inside it and what was wrong.

    Args:
        file: the file the problem was found in (scene YAML, mesh, EXR, points file).
        field: dotted path of the offending field (``cameras.list[1].fov_y``), or ``""``.
        message: what was wrong, with the offending value (quote it with :func:`shown`).
    """

    def __init__(self, file: str | Path | None, field: str, message: str) -> None:
        self.file = str(file) if file is not None else None
        self.field = field
        self.message = message
        where = ": ".join(part for part in (self.file, field) if part)
        super().__init__(_one_line(f"{where}: {message}" if where else message))


def _one_line(text: str) -> str:
    """``text`` with line breaks and other control characters escaped (a file name may hold
    them), so an error is always one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def require(ok: bool, name: str, what: str, value: object) -> None:
    """Raise ``ValueError("<name> must be <what>, got <value>")`` unless ``ok``.

    Write ``ok`` as the condition a good value meets (``value > 0``), so NaN fails it.
    """
    if not ok:
        raise ValueError(f"{name} must be {what}, got {shown(value)}")


def is_real(value: object) -> bool:
    """A finite int or float, not a bool."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def is_count(value: object) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


#: Longest file or folder name, in bytes, that common file systems allow (ext4, XFS, APFS,
#: NTFS): a longer one makes every ``stat`` fail with an OSError rather than "not found".
NAME_MAX = 255


def usable_device(device: object, name: str):
    """``torch.device(device)``, refused as ``ValueError`` naming ``name`` when torch cannot
    name it or this machine has no such device (a CUDA device without CUDA)."""
    import torch

    try:
        out = torch.device(device)  # type: ignore[call-overload]  # checked here, any object
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"{name} must be a torch device, got {shown(device)}") from exc
    if out.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"{name} is {shown(str(device))}, but torch has no CUDA device here")
    return out


def resolved(path: Path, file: str | Path | None, field: str) -> Path:
    """``path.resolve()``, with a symlink loop (or an unreadable link) or a name no file system
    holds as an InputError naming ``file`` (default: ``path``) and ``field``."""
    try:
        out = Path(path).resolve()
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop before Python 3.13
        raise InputError(file or path, field, f"cannot resolve {path}: {shown(str(exc))}") from exc
    for part in out.parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise InputError(
                file,
                field,
                f"{shown(str(path))} names {shown(part)}, {len(os.fsencode(part))} bytes long: "
                f"a file or folder name has at most {NAME_MAX}",
            )
    return out
