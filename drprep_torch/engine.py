"""Where a stage's shards run: in this process, or on a Dask cluster.

A stage that splits into shards (blocks of cameras for the primary pass and the per-camera
filters, batches of rays for formation's shadow and visibility queries, ranges of points or
observations for the neighbourhood kernels) asks the active engine for its shards, shares once
what every shard reads (the scene's geometry, the neighbourhood tables), and maps a task over
the shards. Each shard's result depends only on its own range (every task writes only its own
rays', points' or cameras' outputs), and the stage puts each where it belongs, so what it
assembles is the same bit for bit whatever the engine and the number of workers.

:class:`InProcess` (the default) runs one shard covering everything, on this process's
threads; :class:`~.dask_engine.DaskEngine` runs them on the workers of a Dask cluster
(:mod:`.dask_engine`).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from .dask_engine import DaskEngine


class Engine(Protocol):
    """Runs the shards of a stage.

    Attributes:
        workers: how many processes share the shards.
        remote: the shards run in other processes, which must be sent what they read.
    """

    @property
    def workers(self) -> int: ...

    @property
    def remote(self) -> bool: ...

    def shards_wanted(self) -> int: ...

    def share(self, value: Any) -> Any: ...

    def release(self, handle: Any) -> None: ...

    def resident_reserve(self) -> int: ...

    def each(
        self, fn: Callable, tasks: Sequence, *shared: Any, name: str = "shard"
    ) -> Iterator[tuple[int, Any]]: ...

    def map(self, fn: Callable, tasks: Sequence, *shared: Any, name: str = "shard") -> list: ...

    def close(self) -> None: ...


def split(count: int, shards: int, smallest: int = 1) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: ``range(count)`` in at most ``shards`` contiguous ranges of
    near-equal size, none under ``smallest`` (but the only one); none when ``count`` is 0."""
    if count <= 0:
        return []
    shards = max(1, min(shards, count // max(smallest, 1)))
    step = math.ceil(count / shards)
    return [(start, min(start + step, count)) for start in range(0, count, step)]


class InProcess:
    """Every stage in this process: one shard over everything, run at once."""

    workers = 1
    remote = False

    def shards_wanted(self) -> int:
        return 1

    def share(self, value: Any) -> Any:
        return value

    def release(self, handle: Any) -> None:
        pass

    def resident_reserve(self) -> int:
        return 0

    def each(
        self, fn: Callable, tasks: Sequence, *shared: Any, name: str = "shard"
    ) -> Iterator[tuple[int, Any]]:
        for i, task in enumerate(tasks):
            yield i, fn(task, *shared)

    def map(self, fn: Callable, tasks: Sequence, *shared: Any, name: str = "shard") -> list:
        return [fn(task, *shared) for task in tasks]

    def close(self) -> None:
        pass

    def __repr__(self) -> str:
        return "InProcess()"


def start_engine(workers: int | None = None, scheduler: str | None = None) -> Engine:
    """The engine for these settings: :class:`InProcess` for neither (or one worker), a local
    cluster of ``workers`` processes, or the cluster at ``scheduler``."""
    if scheduler is not None:
        return DaskEngine.connect(scheduler)
    if workers is not None and workers > 1:
        return DaskEngine.local(workers)
    return InProcess()


_ACTIVE: list[Engine] = []


@contextlib.contextmanager
def running(engine: Engine) -> Iterator[Engine]:
    """Make ``engine`` the one :func:`active_engine` gives inside the block."""
    _ACTIVE.append(engine)
    try:
        yield engine
    finally:
        _ACTIVE.remove(engine)


def active_engine() -> Engine:
    """The innermost engine made active by :func:`running`, else :class:`InProcess`."""
    return _ACTIVE[-1] if _ACTIVE else InProcess()


#: The fewest points a shard of a neighbourhood kernel holds, and the fewest points or rays a
#: batch of ray queries sends to the workers: below this, sending the task costs more than
#: running it.
SMALLEST_POINT_SHARD = 1 << 14


@contextlib.contextmanager
def sharing(*values: Any) -> Iterator[tuple]:
    """``values`` shared once with the active engine's workers for the block's duration: the
    handles its tasks take as arguments (the values themselves in this process)."""
    engine = active_engine()
    handles: list[Any] = []
    try:
        for value in values:
            handles.append(engine.share(value))
        yield tuple(handles)
    finally:
        for handle in handles:
            engine.release(handle)


def map_ranges(fn: Callable, count: int, *shared: Any, name: str) -> list[list]:
    """``fn((start, stop), *shared)`` over the active engine's shards of ``range(count)``.

    ``shared`` is sent once to every worker. ``fn`` returns a tuple of arrays of
    ``stop - start`` rows each; the result holds, per position in that tuple, the parts in
    shard order (:func:`joined` puts them together).
    """
    with sharing(*shared) as handles:
        return map_shared_ranges(fn, (0, count), *handles, name=name)


def map_shared_ranges(fn: Callable, span: tuple[int, int], *handles: Any, name: str) -> list[list]:
    """:func:`map_ranges` over ``range(*span)``, with values already shared (:func:`sharing`)."""
    engine = active_engine()
    first, stop = span
    shards = [
        (first + a, first + b)
        for a, b in split(stop - first, engine.shards_wanted(), SMALLEST_POINT_SHARD)
    ]
    results = engine.map(fn, shards, *handles, name=name)
    return [list(parts) for parts in zip(*results, strict=True)] if results else []


def joined(parts: list, empty: Any) -> Any:
    """One array from a shard's parts (the only part itself, with nothing copied)."""
    from . import spill

    return parts[0] if len(parts) == 1 else spill.concatenate(parts, empty)
