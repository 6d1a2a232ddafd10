"""The output folder of ``drprep preprocess``: what it may replace, and how it is written.

A drprep output is recognised positively, by its marker file (:data:`MARKER`, holding the
format and its version). ``--out`` may name a new path, an empty folder or a previous drprep
output; never a file, a symbolic link, a mount point, a folder of the user's, or a folder that
holds one of the scene's inputs (the scene file's folder, or any folder above an input).

The new output is written into a temporary folder beside it and swapped in by renames, with
SIGINT and SIGTERM held back between them, so an existing output is replaced whole or not at
all. A temporary folder's name carries its host and process id, so a later run sweeps what a
killed run left behind: temporaries of a dead process, holding nothing but drprep output.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import tempfile
import threading
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .errors import InputError, resolved

#: Written into every output folder; its presence is what makes a folder replaceable.
MARKER = ".drprep-output"
OUTPUT_FORMAT = "drprep_torch.output"
#: Bumped whenever the output folder's layout changes.
OUTPUT_VERSION = 1

_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-")


def is_output_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder that a drprep run wrote (it holds a valid marker)."""
    path = Path(path)
    marker = path / MARKER
    if path.is_symlink() or not path.is_dir() or not marker.is_file():
        return False
    try:
        data = json.loads(marker.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("format") == OUTPUT_FORMAT


def write_marker(folder: Path) -> None:
    """Mark ``folder`` as a drprep output."""
    from . import __version__

    data = {"format": OUTPUT_FORMAT, "version": OUTPUT_VERSION, "drprep_torch": __version__}
    (folder / MARKER).write_text(json.dumps(data) + "\n")


def check_output_folder(out: str | Path, inputs: Iterable[Path]) -> None:
    """Refuse an ``--out`` that a run could not write or must not replace.

    Args:
        out: the output folder as the user named it.
        inputs: every file the run reads (:attr:`Scene.files`), resolved.

    Raises:
        InputError: naming ``out`` and what is wrong, before any work is done.
    """
    out = Path(out)

    def refuse(message: str) -> InputError:
        return InputError(out, "--out", message)

    if out.is_symlink():
        raise refuse("is a symbolic link: name the folder it points to, or a new one")
    if out.exists() and not out.is_dir():
        raise refuse("is an existing file: drprep writes a folder there and replaces no file")
    if out.is_dir() and os.path.ismount(out):
        raise refuse(
            "is a mount point (a volume): an output is swapped in by renaming its folder, which "
            f"a mount point cannot be; name a folder inside it, such as {out / 'drprep'}"
        )
    target = resolved(out, out, "--out")
    lexical = Path(os.path.abspath(out))
    for file in inputs:
        for named in (file, Path(os.path.abspath(file))):
            if named.is_relative_to(target) or named.is_relative_to(lexical):
                raise refuse(
                    f"holds the scene's input {file} (it is the scene's folder or a folder "
                    "above an input): choose a folder that holds none of the inputs"
                )
    if out.is_dir() and any(out.iterdir()) and not is_output_folder(out):
        raise refuse(
            f"is a non-empty folder that no drprep run wrote (it has no {MARKER}): choose a new "
            "or empty folder, or a previous drprep output"
        )
    ancestor = target.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise refuse(f"cannot be created: {ancestor} is a file")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise refuse(f"cannot be written: {ancestor} is not writable")


def _prefix(out: Path, kind: str) -> str:
    return f".{out.name}.{kind}-{_HOST}-{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def sweep_stale(out: str | Path) -> list[Path]:
    """Remove the temporaries that killed runs left beside ``out``.

    A temporary is swept when its name says it was made on this host for ``out`` by a process
    that no longer runs, and it holds only drprep output. A previous output that a run had
    moved aside when it was killed is moved back if ``out`` is missing.

    Returns:
        The paths removed.
    """
    out = Path(out)
    if not out.parent.is_dir():
        return []
    removed = []
    for entry in out.parent.iterdir():
        match = _TEMPORARY.match(entry.name)
        if not match or match["name"] != out.name or match["host"] != _HOST:
            continue
        if entry.is_symlink() or not entry.is_dir() or _alive(int(match["pid"])):
            continue
        if match["kind"] == "old":
            aside = entry / out.name
            if is_output_folder(aside) and not os.path.lexists(out):
                os.replace(aside, out)
            if any(
                child.name != out.name or not is_output_folder(child) for child in entry.iterdir()
            ):
                continue
        elif any(entry.iterdir()) and not (entry / MARKER).is_file():
            continue  # a temporary holds the marker from its start (killed mid-write: empty)
        shutil.rmtree(entry, ignore_errors=True)
        removed.append(entry)
    return removed


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for the block, then deliver the first that came.

    A Python-level hold: the handlers only record the signal, whatever thread the operating
    system delivered it to, and the previous handlers see it once the block is done.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if caught:
            signal.raise_signal(caught[0])


class _WriterPool(ThreadPoolExecutor):
    def submit(self, fn, /, *args, **kwargs):
        # A signal raised inside would leave a started thread the pool does not know of (it
        # starts threads on submit), which no shutdown then waits for.
        with signals_held():
            return super().submit(fn, *args, **kwargs)


@contextlib.contextmanager
def writer_pool(threads: int) -> Iterator[ThreadPoolExecutor]:
    """A thread pool for writing into an output folder, whose threads have all stopped when the
    block is left, however it is left: a temporary folder is removed only once nothing writes
    into it. Tasks not yet started are cancelled on an error; a signal that comes while a task
    is submitted or while the pool is waited for is held until that is over."""
    pool = _WriterPool(threads)
    try:
        yield pool
    finally:
        with signals_held():
            pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def output_folder(out: str | Path) -> Iterator[Path]:
    """Yield a temporary folder, marked as a drprep output, that becomes ``out`` on success.

    An existing ``out`` is replaced only once the new folder is complete, by two renames
    during which SIGINT and SIGTERM wait; on any error or interruption the temporary folder is
    removed and ``out`` is left as it was. Call :func:`check_output_folder` first.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = aside = None
    try:
        with signals_held():  # a signal between making the folder and naming it would leave it
            tmp = Path(tempfile.mkdtemp(prefix=_prefix(out, "tmp"), dir=out.parent))
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)  # mkdtemp makes 0700; an ordinary folder is wanted
        write_marker(tmp)
        yield tmp
        with signals_held():
            if os.path.lexists(out):
                aside = Path(tempfile.mkdtemp(prefix=_prefix(out, "old"), dir=out.parent))
                os.replace(out, aside / out.name)
                try:
                    os.replace(tmp, out)
                except BaseException:
                    os.replace(aside / out.name, out)
                    raise
            else:
                os.replace(tmp, out)
    finally:
        with signals_held():  # a second Ctrl-C must not stop the clean-up half-way
            for leftover in (tmp, aside):
                if leftover is not None and os.path.lexists(leftover):
                    shutil.rmtree(leftover, ignore_errors=True)
