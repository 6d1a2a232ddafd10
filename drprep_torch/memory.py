"""Giving freed memory back to the operating system between stages.

Point formation allocates its per-task arrays on the ray tracer's threads, and glibc keeps
what those threads freed in per-thread arenas instead of returning it: at 32 cameras of 800²
that is ~0.7 GB of resident memory nobody uses, carried into every later stage. glibc's
``malloc_trim`` returns it; elsewhere this is a no-op.
"""

from __future__ import annotations

import ctypes
import functools
import os


@functools.cache
def _trim():
    # The symbols already loaded into the process, libc's among them: looking the library
    # up by name (ctypes.util.find_library) runs ``ldconfig -p`` in a child forked from a
    # process then holding the capture's images.
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError, TypeError):  # not glibc (musl, macOS, Windows)
        return None


def release_free_memory() -> None:
    """Return the heap's free memory to the operating system, where the C library can."""
    trim = _trim()
    if trim is not None:
        trim(0)


#: Resident bytes a run holds per camera pixel at its peak (the images, the per-pixel hit
#: buffers, the points and observations they make), as the scale benchmark measures it: 6.4 GB
#: at 100 cameras of 800² (108 bytes a pixel, the interpreter and its libraries included).
#: A capture whose pixels need more than its memory limit spills (:mod:`drprep_torch.spill`).
PIPELINE_BYTES_PER_PIXEL = 110


def total_memory() -> int:
    """Bytes of physical memory of this machine (where the system says; else unbounded).

    What a size read from a file's header is checked against before it is allocated: an
    image or a table larger than the machine could never be processed, and allocating it
    first would take the memory before the refusal.
    """
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # not POSIX
        return 1 << 62
