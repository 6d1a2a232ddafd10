"""Giving freed memory back to the operating system between stages.

Point formation allocates its per-task arrays on the ray tracer's threads, and glibc keeps
what those threads freed in per-thread arenas instead of returning it: at 32 cameras of 800²
that is ~0.7 GB of resident memory nobody uses, carried into every later stage. glibc's
``malloc_trim`` returns it; elsewhere this is a no-op.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _trim():
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):  # not glibc (musl, macOS, Windows)
        return None


def release_free_memory() -> None:
    """Return the heap's free memory to the operating system, where the C library can."""
    trim = _trim()
    if trim is not None:
        trim(0)
