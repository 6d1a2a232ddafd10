"""``preprocess``: the stages in order, from a Scene to DRPoints.

Each stage is a callable transform (a config dataclass plus ``__call__``), in the spirit of
torchvision's transforms, built as ``Stage(config, scene=..., tables=..., tracing=...)`` with
only what it reads; this module only chains them: point formation (the paper's steps 1-2),
then, unless ``multi_view`` is off, mixed-pixel flags, noise and highlight detection (steps
3-4), the multi-view line fit of radiance against direct irradiance (step 5, the paper's
average made a line), per-view detail on textured and view-dependent objects and the blend of
surfaces in mixed pixels, and, when a selection is configured, the top p% of each object's
points (step 6).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from .dask_engine import local_reserve
from .engine import Engine, active_engine, running, start_engine
from .errors import InputError, is_count, require
from .memory import release_free_memory
from .points import DRPoints
from .progress import bars_shown, progress_bar, progress_note
from .scene import Scene
from .spill import (
    SpillStore,
    active_store,
    available_memory,
    engage_for,
    open_store,
    spill_tensor,
    spilling,
)
from .stages.denoising import Denoise, DenoiseConfig
from .stages.formation import FormationConfig, FormPoints
from .stages.kernel_cache import uncompiled_kernels
from .stages.mixed_pixels import DetectMixedPixels, MixedPixelConfig
from .stages.mixed_reconstruction import MixedReconstructionConfig, ReconstructMixed
from .stages.neighbourhoods import SharedTables
from .stages.noise import DetectNoise, NoiseConfig
from .stages.selection import Select, SelectionConfig
from .stages.view_detail import ViewDetail, ViewDetailConfig
from .tracing.config import TracingConfig

#: The share of the available memory a run keeps under when no limit is given.
MEMORY_SHARE = 0.75
#: The smallest memory limit: the interpreter and its libraries take about 0.5 GB.
MIN_MEMORY_LIMIT = 1 << 30


@dataclass(frozen=True)
class PreprocessConfig:
    """Configuration of every stage, each with the paper's defaults.

    Attributes:
        tracing: rays per Embree call and threads, for every stage that traces.
        formation: point formation (light samples, cosine cut-off, seed).
        mixed: which pixels blend two surfaces; the later stages read the flags it sets.
        noise: noise and highlight thresholds.
        denoise: weights of the multi-view line fit.
        view_detail: when an object counts as textured or view-dependent, and the per-view
            filters that then give each observation its own value.
        mixed_reconstruction: how a mixed pixel's surfaces are found and valued (with
            ``mixed``'s test and crease angle).
        multi_view: run mixed-pixel, noise and highlight detection and denoising after
            point formation; off, ``obs_denoised`` is a copy of ``obs_radiance``.
        selection: select the top ``fraction`` of each object's points last; ``None`` leaves
            every point selected.
        memory_limit: bytes of resident memory the run keeps under (``None``:
            :data:`MEMORY_SHARE` of the memory available when it starts). A capture that
            would need more spills its large arrays to memory-mapped files
            (:mod:`drprep_torch.spill`); the results are the same bit for bit.
        spill_folder: where those files go (``None``: the output's temporary folder under
            :func:`~drprep_torch.run.run_preprocess`, else the system's temporary folder).
        workers: run the primary pass per block of cameras and the neighbourhood kernels per
            shard of points on a local Dask cluster of this many worker processes
            (:mod:`drprep_torch.engine`; needs the ``distributed`` extra). ``None`` or 1: this
            process alone. The results are the same bit for bit.
        scheduler: the address of a running Dask scheduler (``tcp://host:8786``) whose
            workers do the same; not with ``workers``.
    """

    tracing: TracingConfig = field(default_factory=TracingConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    mixed: MixedPixelConfig = field(default_factory=MixedPixelConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    denoise: DenoiseConfig = field(default_factory=DenoiseConfig)
    view_detail: ViewDetailConfig = field(default_factory=ViewDetailConfig)
    mixed_reconstruction: MixedReconstructionConfig = field(
        default_factory=MixedReconstructionConfig
    )
    multi_view: bool = True
    selection: SelectionConfig | None = None
    memory_limit: int | None = None
    spill_folder: str | os.PathLike | None = None
    workers: int | None = None
    scheduler: str | None = None

    def __post_init__(self) -> None:
        limit = self.memory_limit
        require(
            limit is None or (is_count(limit) and limit >= MIN_MEMORY_LIMIT),
            "memory_limit",
            f"None or an integer >= {MIN_MEMORY_LIMIT} bytes",
            limit,
        )
        folder = self.spill_folder
        require(
            folder is None or (isinstance(folder, str | os.PathLike) and os.path.isdir(folder)),
            "spill_folder",
            "None or an existing folder",
            folder,
        )
        workers, scheduler = self.workers, self.scheduler
        require(
            workers is None or (is_count(workers) and workers >= 1),
            "workers",
            "None or an integer >= 1",
            workers,
        )
        require(
            scheduler is None or (isinstance(scheduler, str) and scheduler.strip() != ""),
            "scheduler",
            "None or an address such as tcp://host:8786",
            scheduler,
        )
        require(
            workers is None or scheduler is None,
            "workers",
            "None when a scheduler is given (its cluster has its own workers)",
            workers,
        )

    def resident_limit(self) -> int:
        """``memory_limit``, or :data:`MEMORY_SHARE` of the memory available now."""
        if self.memory_limit is not None:
            return int(self.memory_limit)
        return int(available_memory() * MEMORY_SHARE)


def _why_no_point(points: DRPoints) -> str:
    pixels = sum(v.object_id.numel() for v in points.views)
    seen = sum(int(((v.object_id >= 0) & v.valid).sum()) for v in points.views)
    if seen == 0:
        return (
            f"no direct-lit point: none of the {pixels} pixels of the {len(points.views)} "
            "cameras sees an object with a valid radiance; check the cameras' to_world and "
            "convention (they may look away from the objects) and the images (NaN, Inf and "
            "negative pixels are not used)"
        )
    return (
        f"no direct-lit point: {seen} of the {pixels} camera pixels see an object, but no "
        f"light reaches any of them; check the lights ({', '.join(points.light_names)}): an "
        "area light emits on the side its normals face, a light inside or behind an object is "
        "shadowed, and light and camera must be on the same side of a surface"
    )


def preprocess(
    scene: Scene, config: PreprocessConfig | None = None, progress: bool | None = None
) -> DRPoints:
    """Run the preprocessing stages on a scene.

    Args:
        scene: from :func:`drprep_torch.load_scene`.
        config: stage parameters (defaults: the paper's).
        progress: show progress bars (``None``: only on a terminal).

    Returns:
        The scene's DRPoints; ``info.seconds`` holds every stage's wall time.

    Raises:
        InputError: no direct-lit point was formed (the message says what to check).
    """
    config = config or PreprocessConfig()
    with contextlib.ExitStack() as stack:
        engine = stack.enter_context(engine_for(config))
        if open_store() is None:
            folder = stack.enter_context(tempfile.TemporaryDirectory(dir=config.spill_folder))
            limit = resident_limit(config, engine.resident_reserve(), engine.workers)
            stack.enter_context(spilling(SpillStore(folder, limit)))
        engage_for(sum(c.width * c.height for c in scene.cameras))
        return _preprocess(scene, config, progress)


def resident_limit(config: PreprocessConfig, reserve: int = 0, workers: int = 0) -> int:
    """What this process keeps under: the run's limit less ``reserve``, what ``workers``
    local workers take of it (:meth:`~drprep_torch.engine.Engine.resident_reserve`).

    Raises:
        InputError: that leaves this process under :data:`MIN_MEMORY_LIMIT`.
    """
    limit = config.resident_limit()
    if limit - reserve < MIN_MEMORY_LIMIT:
        raise InputError(
            None,
            "workers",
            f"{workers} local workers take {reserve / 2**30:.1f} GiB of the "
            f"{limit / 2**30:.1f} GiB memory limit, leaving under "
            f"{MIN_MEMORY_LIMIT / 2**30:.0f} GiB for the run: give fewer workers or a larger "
            "memory limit",
        )
    return limit - reserve


@contextlib.contextmanager
def engine_for(config: PreprocessConfig) -> Iterator[Engine]:
    """The engine ``config``'s ``workers`` or ``scheduler`` ask for, active inside the block
    and closed after it; the active one where it already runs on a cluster or none is asked
    for."""
    engine = active_engine()
    if engine.remote or (config.workers is None and config.scheduler is None):
        yield engine
        return
    if config.workers is not None and config.workers > 1:  # refused before a worker starts
        resident_limit(config, local_reserve(config.workers), config.workers)
    with contextlib.closing(start_engine(config.workers, config.scheduler)) as engine:
        with running(engine):
            yield engine


def _spilled(points: DRPoints) -> DRPoints:
    """``points`` with its large tensors moved to the spill store, if one is spilling."""
    return points.map_tensors(spill_tensor) if active_store() is not None else points


def _preprocess(scene: Scene, config: PreprocessConfig, progress: bool | None) -> DRPoints:
    # Numba's cache index is read only where the note would be seen.
    uncompiled = uncompiled_kernels() if bars_shown(progress) else []
    if uncompiled:
        progress_note(
            f"drprep: compiling {len(uncompiled)} kernels with numba; this happens once after "
            "an install (about a minute on two cores), later runs load them from its cache",
            progress,
        )
    tracing = config.tracing
    points = _spilled(FormPoints(config.formation, tracing=tracing, progress=progress)(scene))
    release_free_memory()
    if points.num_points == 0:
        raise InputError(scene.path, "", _why_no_point(points))
    seconds = dict(points.info.seconds)
    stages: dict[str, Callable[[DRPoints], DRPoints]] = {}
    if config.multi_view:
        shared = SharedTables()  # the stages after mixed-pixel detection read the same tables
        stages.update(
            mixed=DetectMixedPixels(config.mixed),
            noise=DetectNoise(config.noise, scene=scene, tables=shared),
            denoise=Denoise(config.denoise, scene=scene, tables=shared, tracing=tracing),
            view_detail=ViewDetail(config.view_detail, scene=scene, tables=shared),
            mixed_reconstruction=ReconstructMixed(
                config.mixed_reconstruction,
                scene=scene,
                tables=shared,
                tracing=tracing,
                mixed=config.mixed,
            ),
        )
    if config.selection is not None:
        stages["selection"] = Select(config.selection)
    bar = progress_bar(len(stages), "stages", "stage", progress)
    for name, stage in stages.items():
        bar.set_postfix_str(f"{name}: {points.num_points} points, {points.num_observations} obs")
        start = time.perf_counter()
        points = _spilled(stage(points))
        seconds[name] = time.perf_counter() - start
        release_free_memory()
        bar.update()
    bar.close()
    store = open_store()
    execution = dict(points.info.execution)
    execution["workers"] = active_engine().workers
    if store is not None:
        execution.update(memory_limit=store.limit, spilled_bytes=store.spilled_bytes)
    return points.replace(info=points.info.replace(seconds=seconds, execution=execution))
