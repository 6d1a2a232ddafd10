"""Large arrays in memory-mapped files, and the resident memory kept under a limit.

When a capture would need more memory than its limit, the images, the per-pixel buffers, the
observation and point tables and the neighbourhood tables are allocated in files mapped into
memory (a :class:`SpillStore`): the kernels and torch read and write them as ordinary arrays,
and the operating system pages them in and out. A mapped file's pages count in the process's
resident set for as long as they stay mapped, and on a machine with memory to spare the system
never takes them back, so a governor thread watches the resident set and, above the limit's
high-water mark, drops every mapping's pages (``MADV_DONTNEED``: a shared file mapping's data
stays in the page cache and the file, and the next access maps it again). What a stage
allocates for itself (its temporaries) stays ordinary memory; the pipeline moves a stage's
large outputs into the store when the stage returns.

A store's files are unlinked as soon as they are mapped: the disk space is returned when the
last array on a file is freed, and a killed run leaves nothing behind but its empty folder.
The numbers are the same either way: only where the bytes live changes.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import tempfile
import threading
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .memory import PIPELINE_BYTES_PER_PIXEL, release_free_memory, total_memory

if TYPE_CHECKING:
    import torch

#: Arrays smaller than this stay in ordinary memory (a file per small array costs more than
#: it saves).
MIN_SPILL_BYTES = 1 << 20
#: The governor drops the mappings' pages when the resident set passes this share of the
#: limit. The rest is headroom for what a stage allocates at once on top of the mapped pages
#: while a trim runs (a copy of the capture's values: 1.3 GB at 112 M observations).
HIGH_WATER = 0.8
#: Seconds between the governor's looks at the resident set.
POLL_SECONDS = 0.01
#: Seconds it waits after a trim that left the resident set above the high-water mark (what
#: is left is the stages' ordinary memory, which only they free).
BACKOFF_SECONDS = 0.1


def resident_bytes() -> int:
    """This process's resident set in bytes (``/proc/self/statm``; 0 where there is none)."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * mmap.PAGESIZE
    except (OSError, IndexError, ValueError):
        return 0


def available_memory() -> int:
    """Bytes the system can give without swapping (``MemAvailable``; else physical memory)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        pass
    return total_memory()


class SpillStore:
    """Allocates arrays in unlinked, shared memory-mapped files under ``folder``, and keeps
    the process's resident set under ``limit`` bytes while it is open.

    A store spills only once it is engaged (:meth:`engage_for`, when a capture's size is
    known from its images' headers): a capture that fits the limit runs in ordinary memory.

    Args:
        folder: where the files are made (an existing folder on a local disk; not a tmpfs,
            whose pages are memory).
        limit: resident bytes the governor keeps the process under, mapped pages included.
        min_bytes: arrays smaller than this are ordinary arrays.
        engaged: spill from the start, whatever the capture's size.
    """

    def __init__(
        self,
        folder: str | Path,
        limit: int,
        min_bytes: int = MIN_SPILL_BYTES,
        engaged: bool = False,
    ) -> None:
        self.folder = Path(folder)
        self.limit = int(limit)
        self.min_bytes = int(min_bytes)
        self.engaged = engaged  # until then every array is an ordinary one
        self.spilled_bytes = 0  # every byte ever allocated here
        self.trims = 0
        self._maps: weakref.WeakValueDictionary[int, mmap.mmap] = weakref.WeakValueDictionary()
        self._spans: dict[int, int] = {}  # start address -> end address, live mappings
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._governor: threading.Thread | None = None

    def engage_for(self, pixels: int) -> bool:
        """Spill from now on if a capture of ``pixels`` camera pixels would need more than
        the limit in ordinary memory (:data:`~drprep_torch.memory.PIPELINE_BYTES_PER_PIXEL`);
        returns whether the store spills."""
        if pixels * PIPELINE_BYTES_PER_PIXEL > self.limit * HIGH_WATER:
            self.engaged = True
        return self.engaged

    # -- allocation -------------------------------------------------------------------------

    def empty(self, shape: int | tuple[int, ...], dtype) -> np.ndarray:
        """An uninitialised array: in a mapped file when it is at least ``min_bytes``."""
        shape = (shape,) if isinstance(shape, int) else tuple(int(s) for s in shape)
        dtype = np.dtype(dtype)
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if not self.engaged or nbytes < max(self.min_bytes, 1):
            return np.empty(shape, dtype)
        fd, name = tempfile.mkstemp(prefix="spill-", suffix=".bin", dir=self.folder)
        try:
            os.unlink(name)
            # Reserved now: on a disk that fills later, the first write into a page the file
            # cannot hold would kill the process with SIGBUS rather than raise.
            os.posix_fallocate(fd, 0, nbytes)
            mapping = mmap.mmap(fd, nbytes, flags=mmap.MAP_SHARED)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.folder)) from None
        finally:
            os.close(fd)
        array = self._register(mapping, np.ndarray(shape, dtype, buffer=mapping))
        self.spilled_bytes += nbytes
        return array

    def map_file(self, path: str | Path, dtype, shape: tuple[int, ...]) -> np.ndarray:
        """The array another process wrote to the file ``path``, mapped copy-on-write (pages
        are shared with every process that maps the file until written, and never written
        back), its pages dropped by the governor as this store's own are."""
        dtype = np.dtype(dtype)
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        with open(path, "rb") as f:
            mapping = mmap.mmap(f.fileno(), nbytes, access=mmap.ACCESS_COPY)
        return self._register(mapping, np.ndarray(tuple(shape), dtype, buffer=mapping))

    def _register(self, mapping: mmap.mmap, array: np.ndarray) -> np.ndarray:
        """``array``, the whole of ``mapping``, known to :meth:`holds` and to the governor
        until the mapping is freed."""
        start = array.ctypes.data
        with self._lock:
            self._maps[id(mapping)] = mapping
            self._spans[start] = start + array.nbytes
            weakref.finalize(mapping, self._forget, start)
        return array

    def _forget(self, start: int) -> None:
        with self._lock:
            self._spans.pop(start, None)

    def holds(self, array: np.ndarray) -> bool:
        """Whether ``array``'s data lies in one of this store's mappings."""
        address = array.ctypes.data
        with self._lock:
            return any(start <= address < end for start, end in self._spans.items())

    def array(self, array: np.ndarray) -> np.ndarray:
        """``array`` itself if it is small or already here, else a copy of it here."""
        if not self.engaged or array.nbytes < max(self.min_bytes, 1) or self.holds(array):
            return array
        out = self.empty(array.shape, array.dtype)
        np.copyto(out, array)
        return out

    def tensor(self, tensor: torch.Tensor) -> torch.Tensor:
        """A CPU tensor moved here as :meth:`array` moves an array (others as they are)."""
        if not self.engaged or tensor.device.type != "cpu" or tensor.nbytes < self.min_bytes:
            return tensor
        array = tensor.contiguous().numpy()
        moved = self.array(array)
        if moved is array and tensor.is_contiguous():
            return tensor
        import torch

        return torch.from_numpy(moved)

    def take(self, array: np.ndarray, order: np.ndarray) -> np.ndarray:
        """``array[order]`` (rows), written here."""
        out = self.empty((len(order), *array.shape[1:]), array.dtype)
        np.take(array, order, axis=0, out=out)
        return out

    def concatenate(self, parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
        """The parts' rows one after another, written here (``empty`` when there are none)."""
        if not parts:
            return empty
        rows = sum(len(p) for p in parts)
        out = self.empty((rows, *parts[0].shape[1:]), parts[0].dtype)
        np.concatenate(parts, axis=0, out=out)
        return out

    # -- the governor -----------------------------------------------------------------------

    def trim(self) -> None:
        """Drop every mapping's resident pages (their data stays in the files), and give the
        heap's free memory back to the system (what the ray tracer's and the kernels'
        threads freed stays in their arenas otherwise)."""
        with self._lock:
            maps = list(self._maps.values())
        for mapping in maps:
            with contextlib.suppress(ValueError, OSError):  # closed since it was listed
                mapping.madvise(mmap.MADV_DONTNEED)
        release_free_memory()
        self.trims += 1

    def _watch(self) -> None:
        high = self.limit * HIGH_WATER
        wait = POLL_SECONDS
        while not self._stop.wait(wait):
            wait = POLL_SECONDS
            if self.engaged and resident_bytes() > high:
                self.trim()
                if resident_bytes() > high:  # ordinary memory: trimming again will not help
                    wait = BACKOFF_SECONDS

    def __enter__(self) -> SpillStore:
        self._stop.clear()
        self._governor = threading.Thread(target=self._watch, name="drprep-spill", daemon=True)
        self._governor.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._governor is not None:
            self._governor.join()
            self._governor = None


_ACTIVE: SpillStore | None = None


@contextlib.contextmanager
def spilling(store: SpillStore | None) -> Iterator[SpillStore | None]:
    """Make ``store`` where the pipeline's large arrays go (``None``: ordinary memory), with
    its governor running, for the duration of the block."""
    global _ACTIVE
    if store is None:
        yield None
        return
    previous, _ACTIVE = _ACTIVE, store
    try:
        with store:
            yield store
    finally:
        _ACTIVE = previous


def active_store() -> SpillStore | None:
    """The store of the enclosing :func:`spilling` block, if there is one and it spills."""
    return _ACTIVE if _ACTIVE is not None and _ACTIVE.engaged else None


def open_store() -> SpillStore | None:
    """The store of the enclosing :func:`spilling` block, engaged or not."""
    return _ACTIVE


def engage_for(pixels: int) -> SpillStore | None:
    """Engage the enclosing block's store if a capture of ``pixels`` needs it (see
    :meth:`SpillStore.engage_for`); returns the store if it spills."""
    if _ACTIVE is not None and _ACTIVE.engage_for(pixels):
        return _ACTIVE
    return None


def empty(shape: int | tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised array, in the active store if there is one."""
    return _ACTIVE.empty(shape, dtype) if _ACTIVE is not None else np.empty(shape, dtype)


def spill_array(array: np.ndarray) -> np.ndarray:
    """``array``, moved into the active store if there is one and it is large."""
    return _ACTIVE.array(array) if _ACTIVE is not None else array


def spill_tensor(tensor: torch.Tensor) -> torch.Tensor:
    """``tensor``, moved into the active store if there is one and it is large."""
    return _ACTIVE.tensor(tensor) if _ACTIVE is not None else tensor


def copy(array: np.ndarray) -> np.ndarray:
    """A copy of ``array``, in the active store if there is one and it is large."""
    if _ACTIVE is None:
        return array.copy()
    out = _ACTIVE.empty(array.shape, array.dtype)
    np.copyto(out, array)
    return out


def empty_tensor(shape: tuple[int, ...], dtype: torch.dtype, device) -> torch.Tensor:
    """An uninitialised tensor, in the active store if there is one and it is on the CPU."""
    import torch

    if active_store() is None or torch.device(device).type != "cpu":
        return torch.empty(shape, dtype=dtype, device=device)
    return torch.from_numpy(empty(shape, torch.empty(0, dtype=dtype).numpy().dtype))


def clone(tensor: torch.Tensor) -> torch.Tensor:
    """A copy of a CPU ``tensor``, in the active store if there is one and it is large."""
    if active_store() is None or tensor.device.type != "cpu":
        return tensor.clone()
    import torch

    out = torch.from_numpy(empty(tuple(tensor.shape), tensor.numpy().dtype))
    return out.copy_(tensor)


def index_rows(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``values[index]`` (rows of a CPU tensor), in the active store if there is one."""
    if active_store() is None or values.device.type != "cpu":
        return values[index]
    import torch

    shape = (len(index), *values.shape[1:])
    out = torch.from_numpy(empty(shape, values[:0].numpy().dtype))
    return torch.index_select(values, 0, index, out=out)


def take(array: np.ndarray, order: np.ndarray) -> np.ndarray:
    """``array[order]`` (rows), in the active store if there is one."""
    return _ACTIVE.take(array, order) if _ACTIVE is not None else array[order]


def concatenate(parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
    """``np.concatenate(parts)``, in the active store if there is one."""
    if _ACTIVE is not None:
        return _ACTIVE.concatenate(parts, empty)
    return np.concatenate(parts) if parts else empty
