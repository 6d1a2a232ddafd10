"""Shards on the workers of a Dask ``distributed`` cluster (:class:`DaskEngine`): a local
one of N worker processes, or an existing one joined by its scheduler's address
(``pip install "drprep_torch[distributed]"``).

Dask reschedules the tasks of a worker that dies (its nanny starts another) and retries a task
that raised, and the engine sends again a shared value whose last copy died with a worker, so
a lost worker costs its shards' time, not the run. DESIGN.md says why Dask and not Ray.

The workers of a local cluster are not sent the shared tables: they are written once to files
in the spill store's folder, and each worker maps them copy-on-write, its resident set kept
under :data:`WORKER_MEMORY` by a spill store's governor, which the run's memory limit sets
aside for it. A cluster elsewhere is sent them, once per worker.
"""

from __future__ import annotations

import logging
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, shown

#: How many shards each worker gets per stage: a lost worker's share is redone by the others in
#: a quarter of its time, and the last shards to finish leave few workers idle.
SHARDS_PER_WORKER = 4
#: Times Dask reruns a task that raised before the run fails (a worker that dies is counted by
#: the scheduler's ``allowed-failures`` instead).
RETRIES = 2
#: Times a task cancelled for a shared value that the cluster lost is submitted again.
RESUBMITS = 2
#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT = 10.0
#: Resident bytes each worker of a local cluster keeps under, out of the run's memory limit:
#: its interpreter and libraries (about 0.5 GB) and the pages of the shared tables it has
#: read, which it drops above 80 % of this as the spill store drops its own.
WORKER_MEMORY = 3 << 29
#: What to install for :class:`DaskEngine`.
EXTRA = 'pip install "drprep_torch[distributed]"'


def local_reserve(workers: int) -> int:
    """Of a run's memory limit, what ``workers`` workers on this machine take."""
    return workers * WORKER_MEMORY


class DaskEngine:
    """Shards on the workers of a Dask ``distributed`` cluster.

    Build one with :meth:`local` or :meth:`connect`; :meth:`close` ends the client (and the
    cluster it started).
    """

    def __init__(self, client: Any, cluster: Any = None) -> None:
        self.client = client
        self._cluster = cluster
        self._files: dict[str, list[Path]] = {}  # a shared value's key -> the files it wrote
        self._values: dict[str, Any] = {}  # a shared value's key -> what was sent
        self._resent: dict[str, Any] = {}  # a shared value's key -> its handle sent again

    @classmethod
    def local(cls, workers: int) -> DaskEngine:
        """A cluster of ``workers`` processes on this machine, one task at a time each (the
        kernels use every core through numba's threads). What the shards share is written
        once to files that every worker maps (:class:`MappedArray`), not sent to each."""
        distributed = _import_distributed("workers")
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        return cls(distributed.Client(cluster), cluster)

    @classmethod
    def connect(cls, address: str, timeout: float | None = None) -> DaskEngine:
        """The cluster whose scheduler listens at ``address`` (``tcp://host:8786``).

        Raises:
            InputError: no scheduler answered there within ``timeout`` seconds (default
                :data:`CONNECT_TIMEOUT`).
        """
        distributed = _import_distributed("scheduler")
        timeout = CONNECT_TIMEOUT if timeout is None else timeout
        try:
            client = distributed.Client(address, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(
                None,
                "scheduler",
                f"no Dask scheduler answered at {shown(address)} within {timeout:g} s "
                f"({type(exc).__name__}: {shown(str(exc))})",
            ) from None
        return cls(client)

    @property
    def workers(self) -> int:
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    remote = True

    def shards_wanted(self) -> int:
        return SHARDS_PER_WORKER * self.workers

    def share(self, value: Any) -> Any:
        """``value`` on every worker, sent once: a future the tasks take as an argument.

        On a local cluster its large arrays go to files in the spill store's folder, and the
        workers are sent where they are (:meth:`release` removes them)."""
        from . import spill

        store = spill.open_store()
        files: list[Path] = []
        if self._cluster is not None and store is not None:
            value = _to_files(value, store.folder, files)
        handle = self._scattered(value)
        self._files[handle.key] = files
        self._values[handle.key] = value
        return handle

    def _scattered(self, value: Any) -> Any:
        # A list of one: scatter would send a tuple's items (a NamedTuple of tables) apart.
        return self.client.scatter([value], broadcast=True, hash=False)[0]

    def _sent_again(self, shared: tuple) -> tuple:
        """``shared`` with each handle whose value the cluster lost sent again (once per
        loss). Dask's memory manager drops all but one worker's copy of a broadcast value
        that no running task needs, and a value whose last copy dies with its worker is not
        recovered: every task that reads it is cancelled."""
        out = []
        for handle in shared:
            key = getattr(handle, "key", None)
            if key in self._values and handle.status != "finished":
                again = self._resent.get(key)
                if again is None or again.status != "finished":
                    again = self._resent[key] = self._scattered(self._values[key])
                handle = again
            out.append(handle)
        return tuple(out)

    def release(self, handle: Any) -> None:
        """Forget a shared value: the workers drop it, and the files it was written to go."""
        for path in self._files.pop(handle.key, []):
            path.unlink(missing_ok=True)
        self._values.pop(handle.key, None)
        again = self._resent.pop(handle.key, None)
        if again is not None:
            again.release()
        handle.release()

    def resident_reserve(self) -> int:
        """Of the run's memory limit, what this machine's workers take: each worker's
        :data:`WORKER_MEMORY` on a local cluster, none for one elsewhere."""
        return local_reserve(self.workers) if self._cluster is not None else 0

    def _submit(self, fn: Callable, tasks: Sequence, shared: tuple, name: str) -> list:
        run = uuid.uuid4().hex[:8]
        return [
            self._submit_one(fn, task, shared, f"drprep-{name}-{i}-{run}")
            for i, task in enumerate(tasks)
        ]

    def _submit_one(self, fn: Callable, task: Any, shared: tuple, key: str) -> Any:
        return self.client.submit(
            run_task, fn, task, WORKER_MEMORY, *shared, key=key, pure=False, retries=RETRIES
        )

    def each(
        self, fn: Callable, tasks: Sequence, *shared: Any, name: str = "shard"
    ) -> Iterator[tuple[int, Any]]:
        """``(i, fn(tasks[i], *shared))`` on the workers, as each finishes: a result is
        dropped here once the caller has taken it. A task cancelled because a shared value
        was lost is submitted again with the value sent again, at most :data:`RESUBMITS`
        times."""
        from distributed import as_completed

        futures = self._submit(fn, tasks, shared, name)
        keys = [future.key for future in futures]
        index = {key: i for i, key in enumerate(keys)}
        resubmitted = [0] * len(tasks)
        pending = as_completed(futures)
        futures.clear()  # as_completed holds them, each until it is taken
        for future in pending:
            i = index.pop(future.key)
            if future.status == "cancelled" and resubmitted[i] < RESUBMITS:
                resubmitted[i] += 1
                shared = self._sent_again(shared)
                again = self._submit_one(fn, tasks[i], shared, f"{keys[i]}-{resubmitted[i]}")
                index[again.key] = i
                pending.add(again)
                continue
            yield i, _fetched(future)

    def map(self, fn: Callable, tasks: Sequence, *shared: Any, name: str = "shard") -> list:
        """``[fn(task, *shared) for task in tasks]`` on the workers, in order."""
        results: list[Any] = [None] * len(tasks)
        for i, result in self.each(fn, tasks, *shared, name=name):
            results[i] = result
        return results

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __repr__(self) -> str:
        return f"DaskEngine({self.client.scheduler.address!r}, workers={self.workers})"


@dataclass(frozen=True)
class MappedArray:
    """An array written to a file that the workers on this machine map rather than receive."""

    path: str
    dtype: str
    shape: tuple[int, ...]


def _map_arrays(value: Any, fn: Callable[[Any], Any]) -> Any:
    """``value`` with ``fn`` applied to itself, or to each field of a tuple of values (a
    NamedTuple of tables), recursively."""
    if isinstance(value, tuple):
        fields = [_map_arrays(v, fn) for v in value]
        return type(value)(*fields) if hasattr(value, "_fields") else tuple(fields)
    return fn(value)


def _to_files(value: Any, folder: Path, files: list[Path]) -> Any:
    """``value`` with its arrays of at least ``spill.MIN_SPILL_BYTES`` written to files in
    ``folder`` (appended to ``files``) and replaced by :class:`MappedArray`."""
    from .spill import MIN_SPILL_BYTES

    def written(array: Any) -> Any:
        if not isinstance(array, np.ndarray) or array.nbytes < MIN_SPILL_BYTES:
            return array
        path = folder / f"shared-{uuid.uuid4().hex}.bin"
        files.append(path)
        np.ascontiguousarray(array).tofile(path)
        return MappedArray(str(path), array.dtype.str, tuple(array.shape))

    return _map_arrays(value, written)


def run_task(fn: Callable, task: Any, limit: int, *shared: Any) -> Any:
    """``fn(task, *shared)`` on a worker, the :class:`MappedArray` among ``shared`` mapped
    from their files for the task's duration, under a spill store's governor that keeps
    the worker under ``limit`` resident bytes."""
    mapped: list[MappedArray] = []
    _map_arrays(shared, lambda v: mapped.append(v) if isinstance(v, MappedArray) else None)
    if not mapped:
        return fn(task, *shared)
    from .spill import SpillStore

    def opened(value: Any) -> Any:
        if isinstance(value, MappedArray):
            return store.map_file(value.path, value.dtype, value.shape)
        return value

    # The store only maps files here and makes none, so its folder is never written.
    with SpillStore(tempfile.gettempdir(), limit, engaged=True) as store:
        return fn(task, *_map_arrays(shared, opened))


#: Times a finished shard's result is fetched again when the connection to the worker holding
#: it breaks (the worker died after the shard finished; the scheduler then runs it again).
FETCH_ATTEMPTS = 4


def _fetched(future: Any) -> Any:
    """``future.result()``, fetched again while the worker it is on goes away mid-transfer:
    distributed raises an ``OSError`` then, and tornado's stream an ``AssertionError``
    (its read buffer is gone under it). A shard's own errors are raised at once."""
    for attempt in range(FETCH_ATTEMPTS):
        try:
            return future.result()
        except (OSError, AssertionError):
            if future.status == "error" or attempt == FETCH_ATTEMPTS - 1:
                raise
            time.sleep(0.5 * (attempt + 1))
    raise AssertionError("unreachable")


def _import_distributed(field: str) -> Any:
    try:
        import distributed
    except ImportError:
        raise InputError(
            None, field, f"a cluster needs Dask's distributed scheduler: {EXTRA}"
        ) from None
    return distributed
