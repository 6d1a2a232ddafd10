"""One whole run of ``drprep preprocess``: a scene file in, an output folder out.

The folder (:mod:`drprep_torch.output_folder`) is checked against the scene's inputs before any
image is read, written under a temporary name, and swapped in only when complete: the points
file, the masks and denoised images of every camera, and the report.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import resolved

if TYPE_CHECKING:
    from .pipeline import PreprocessConfig

#: The points file's name inside an output folder.
POINTS_FILE = "points.safetensors"
#: Where a run that spills keeps its memory-mapped files, inside the output's temporary
#: folder (removed before the folder becomes the output).
SPILL_FOLDER = ".spill"


def run_preprocess(
    config_path: str | Path,
    out: str | Path,
    config: PreprocessConfig | None = None,
    progress: bool | None = None,
    keep_views: bool = False,
    images: str | list[str] | None = None,
    references: str | list[str] | None = None,
    defines: dict[str, str] | None = None,
) -> dict:
    """Load a scene, preprocess it and write ``out/`` (points, masks, report).

    ``keep_views`` also saves every camera's per-pixel buffers in the points file (needed to
    run the multi-view stages again from the file; the Dataset, the selection and the
    reselection hook need none). ``images``, ``references`` and ``defines`` are those of a
    Mitsuba XML scene (:func:`~drprep_torch.load_scene`).

    ``out`` is checked against the scene's inputs before any ray is traced, and temporaries
    that killed runs left beside it are swept.

    Returns:
        The report that was written to ``out/report.json``.
    """
    from .importers.yaml_scene import load_scene
    from .output_folder import check_output_folder, output_folder, sweep_stale, writer_pool
    from .pipeline import PreprocessConfig, engine_for, preprocess, resident_limit
    from .report import build_report, write_report
    from .spill import SpillStore, open_store, spilling

    start = time.perf_counter()
    config = config or PreprocessConfig()
    check_output_folder(out, [resolved(Path(config_path), None, "")])  # before reading any image
    sweep_stale(out)
    with output_folder(out) as tmp:
        # The images are read into the spill store when the capture needs one, so its files
        # live in the output's temporary folder, from the first image to the last write.
        spill_folder = Path(config.spill_folder) if config.spill_folder else tmp / SPILL_FOLDER
        spill_folder.mkdir(exist_ok=True)
        try:
            # A cluster is joined before any image is read: an unreachable one fails at once.
            with engine_for(config) as engine:
                limit = resident_limit(config, engine.resident_reserve(), engine.workers)
                store = None if open_store() else SpillStore(spill_folder, limit)
                with spilling(store):
                    scene = load_scene(config_path, images, references, defines)
                    check_output_folder(out, scene.files)
                    loaded = time.perf_counter()
                    points = preprocess(scene, config, progress=progress)
                    processed = time.perf_counter()
                    with writer_pool(1) as saver:
                        # The points file streams to disk while the images are encoded beside it.
                        saved = saver.submit(points.save, tmp / POINTS_FILE, views=keep_views)
                        regions = _write_images(tmp, scene, points, config.multi_view, progress)
                        saved.result()
                    written = time.perf_counter()
                    timings = {
                        "load": loaded - start,
                        "write": written - processed,
                        "total": written - start,
                    }
                    report = build_report(scene, points, timings, regions)
        finally:
            if not config.spill_folder:
                shutil.rmtree(spill_folder, ignore_errors=True)
        write_report(tmp / "report.json", report)
    return report


def _write_images(folder: Path, scene, points, multi_view: bool, progress) -> dict:
    """Masks per camera (direct light; noise and highlights after denoising), after the
    multi-view stages the denoised radiance images, and the region statistics of every camera
    (of the denoised images beside the noisy and reference ones where there are any), camera
    by camera on a few threads (the encoders release the GIL; one image per thread in
    memory)."""
    from .imageio import write_exr, write_mask_png
    from .output_folder import writer_pool
    from .progress import progress_bar
    from .report import camera_regions
    from .stages.selection import selected_mask

    (folder / "masks").mkdir()
    if multi_view:
        (folder / "denoised").mkdir()
    bar = progress_bar(len(scene.cameras), "write", "camera", progress)
    points.pixels_of(0)  # the observations' order by camera, sorted once before the threads

    def write(c: int) -> dict | None:
        name, view = scene.camera_names[c], points.views[c]
        write_mask_png(folder / "masks" / f"direct_{name}.png", view.direct.cpu().numpy())
        if points.info.selection is not None:
            write_mask_png(
                folder / "masks" / f"selected_{name}.png", selected_mask(points, c).numpy()
            )
        image = None
        if multi_view:
            noisy, highlight = points.flag_masks(c)
            # As the paper's Fig. 9: direct-lit pixels white, noisy ones black.
            write_mask_png(folder / "masks" / f"noisy_{name}.png", (view.direct & ~noisy).numpy())
            write_mask_png(folder / "masks" / f"highlight_{name}.png", highlight.numpy())
            image = points.paint(c, points.obs_denoised, view.radiance.clone())
            write_exr(folder / "denoised" / f"{name}.exr", image.cpu().numpy(), compression="rle")
        regions = camera_regions(scene, points, c, image)
        bar.update()
        return regions

    with writer_pool(min(os.cpu_count() or 1, 4)) as pool:
        written = list(pool.map(write, range(len(scene.cameras))))
    bar.close()
    return dict(zip(scene.camera_names, written, strict=True))
