"""Whether numba's on-disk cache holds the compiled kernels.

The kernels are compiled on their first call after an install (or after their source
changed) and cached beside their modules; compiling them all takes about a minute on two
cores, during which a stage seems to stand still. :func:`uncompiled_kernels` lets the
pipeline say so before it starts.
"""

from __future__ import annotations

import numba


def uncompiled_kernels() -> list[str]:
    """Names of the kernels that have no fresh entry in numba's cache (empty when every
    kernel is cached, or when this numba keeps its cache where it cannot be read)."""
    from .. import camera_order, compiled, projection
    from . import (
        filter_kernels,
        formation_kernels,
        neighbour_kernels,
        pixel_kernels,
        texture_kernels,
        view_sample_kernels,
    )

    modules = (
        compiled,
        projection,
        camera_order,
        formation_kernels,
        neighbour_kernels,
        pixel_kernels,
        view_sample_kernels,
        filter_kernels,
        texture_kernels,
    )
    missing = []
    for module in modules:
        for name, kernel in vars(module).items():
            if not isinstance(kernel, numba.core.registry.CPUDispatcher):
                continue
            if kernel.py_func.__module__ != module.__name__:  # imported from another module
                continue
            try:  # numba's cache index, which is empty when missing or stale
                cached = bool(getattr(kernel, "_cache")._cache_file._load_index())  # noqa: B009
            except (AttributeError, OSError, ValueError):
                continue
            if not cached:
                missing.append(f"{module.__name__.rsplit('.', 1)[1]}.{name}")
    return missing
