"""The ``drprep`` command line.

    drprep preprocess configs/cornell_box.yaml --out out/cornell_box
    drprep report out/cornell_box

Bad input (an option, a scene field, a mesh, an image, ``--out``) is reported as one line
naming the file and the field, with exit status 2, before any ray is traced. ``--out`` replaces
only a previous drprep output (:mod:`drprep_torch.output_folder`); the new one is written under
a temporary name and renamed only when complete (:mod:`drprep_torch.run`). A fault of the
machine during the run (a full disk, a quota, a file-size limit) is one line saying what to do,
with exit status 1; the temporary folder is removed and a previous output kept. SIGINT and
SIGTERM remove the temporary folder and exit with 130 and 143, without a traceback.

The pipeline's modules (torch, numba, Embree) are imported only once a command runs, so
``--help``, ``--version`` and option errors answer at once.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from .cli_arguments import (
    COSINE,
    COUNT,
    FRACTION,
    LENGTH,
    POSITIVE,
    RANK_BY,
    SQUARE,
    SQUARE_OR_ZERO,
    definition,
    memory_size,
)
from .errors import InputError, shown
from .fit_run import add_fit_arguments, run_fit
from .tracing.config import DEFAULT_CHUNK_RAYS, LightSamplingConfig, TracingConfig

if TYPE_CHECKING:
    from .pipeline import PreprocessConfig

_STARTED = time.perf_counter()
#: Longest error message printed for an unexpected ValueError (its text may hold arrays).
MAX_MESSAGE = 500


def _preprocess_config(args: argparse.Namespace) -> PreprocessConfig:
    from .pipeline import PreprocessConfig
    from .stages.formation import FormationConfig
    from .stages.selection import SelectionConfig
    from .stages.view_detail import OIDN_PRIOR_WEIGHT, ViewDetailConfig

    lighting = LightSamplingConfig(
        area_samples=args.light_samples,
        penumbra_samples=args.penumbra_samples,
        penumbra_outline_samples=args.penumbra_outline_samples,
        partial_samples=args.partial_samples,
        faint_samples=args.faint_samples,
        cos_min=args.cos_min,
        seed=args.seed,
    )
    tracing = TracingConfig(chunk_rays=args.chunk_rays, threads=args.threads)
    ranked = any(v is not None for v in (args.rank_by, args.cell_size, args.cell_texels))
    selection = None
    if args.fraction is not None or ranked:
        # A rule without a fraction keeps every point, and records the rule for the
        # Dataset's and the hook's later selections.
        selection = SelectionConfig(
            fraction=1.0 if args.fraction is None else args.fraction,
            rank_by=args.rank_by or "luminance",
            cell_size=args.cell_size,
            cell_texels=args.cell_texels,
        )
    return PreprocessConfig(
        tracing=tracing,
        formation=FormationConfig(lighting=lighting),
        multi_view=not args.no_denoise,
        view_detail=ViewDetailConfig(
            oidn_weight=OIDN_PRIOR_WEIGHT if args.oidn_prior else 0.0,
            oidn_device=args.oidn_device,
        ),
        selection=selection,
        memory_limit=args.memory_limit,
        workers=args.workers,
        scheduler=args.scheduler,
    )


def _read_report(folder: Path) -> dict:
    from .report import check_report

    path = Path(folder) / "report.json"
    if not path.is_file():
        raise InputError(path, "", "no report.json here: run `drprep preprocess` first")
    try:
        return check_report(json.loads(path.read_text()), path)
    except RecursionError as exc:
        raise InputError(path, "", "not valid JSON: nested too deeply") from exc
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        if isinstance(exc, InputError):
            raise
        raise InputError(path, "", f"not valid JSON: {shown(str(exc))}") from exc


# -- options ---------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line (no usage block) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"drprep: error: {message} (see drprep {self._command()}--help)\n")

    def _command(self) -> str:
        words = self.prog.split()[1:]
        return "".join(f"{w} " for w in words)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog="drprep", description="Image preprocessing for differentiable rendering.")
    parser.add_argument("--version", action="version", version=f"drprep_torch {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    pre = commands.add_parser("preprocess", help="form DRPoints from a scene and its images")
    pre.add_argument("config", type=Path, help="scene YAML, or a Mitsuba 3 scene XML")
    pre.add_argument(
        "--images",
        metavar="PATH",
        nargs="+",
        help="Mitsuba XML only: each sensor's image, as a pattern with {name} (the sensor's "
        "id, or sensor0, sensor1, ... for sensors without one: 'images/{name}.exr'), one file "
        "for a single sensor, or one file per sensor in sensor order; relative to the "
        "current folder",
    )
    pre.add_argument(
        "--references",
        metavar="PATH",
        nargs="+",
        help="Mitsuba XML only: clean reference images for the report, like --images",
    )
    pre.add_argument(
        "-D",
        "--define",
        metavar="NAME=VALUE",
        type=definition,
        action="append",
        default=[],
        help="Mitsuba XML only: set a <default> parameter of the scene file, as mitsuba -D "
        "does (e.g. --define res=128); repeat for several",
    )
    pre.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output folder: a new path, an empty folder or a previous drprep output",
    )
    defaults = LightSamplingConfig()
    pre.add_argument(
        "--light-samples",
        type=SQUARE,
        default=defaults.area_samples,
        help="shadow rays per area light and point, a perfect square (default %(default)s)",
    )
    pre.add_argument(
        "--penumbra-samples",
        type=SQUARE_OR_ZERO,
        default=defaults.penumbra_samples,
        help="area samples again for shadow-boundary points, a perfect square or 0 "
        "(default %(default)s)",
    )
    pre.add_argument(
        "--penumbra-outline-samples",
        type=COUNT,
        default=defaults.penumbra_outline_samples,
        help="samples along the light's outline for shadow-boundary points (default %(default)s)",
    )
    pre.add_argument(
        "--partial-samples",
        type=SQUARE_OR_ZERO,
        default=defaults.partial_samples,
        help="area samples again for partly shadowed points, a perfect square or 0 "
        "(default %(default)s)",
    )
    pre.add_argument(
        "--faint-samples",
        type=SQUARE_OR_ZERO,
        default=defaults.faint_samples,
        help="area samples again for partly shadowed points that see under half a light, "
        "a perfect square or 0 (default %(default)s)",
    )
    pre.add_argument(
        "--cos-min",
        type=COSINE,
        default=defaults.cos_min,
        help="grazing cut-off on cos(normal, light) (default %(default)s, the paper's)",
    )
    pre.add_argument("--seed", type=COUNT, default=defaults.seed, help="light-sampling seed")
    pre.add_argument(
        "--chunk-rays", type=POSITIVE, default=DEFAULT_CHUNK_RAYS, help="rays per batch"
    )
    pre.add_argument("--threads", type=POSITIVE, default=None, help="threads (default: all cores)")
    pre.add_argument(
        "--memory-limit",
        type=memory_size,
        default=None,
        help="resident memory to stay under, e.g. 8GB; a larger capture spills its arrays to "
        "memory-mapped files in the output's temporary folder, with the same results "
        "(default: 3/4 of the memory available at the start)",
    )
    cluster = pre.add_mutually_exclusive_group()
    cluster.add_argument(
        "--workers",
        type=POSITIVE,
        default=None,
        help="run the primary pass and the neighbourhood kernels on a local Dask cluster of "
        "this many processes, with the same results (needs the distributed extra; default: "
        "this process alone)",
    )
    cluster.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="the same on the workers of a running Dask scheduler, e.g. tcp://host:8786",
    )
    pre.add_argument(
        "--no-denoise",
        action="store_true",
        help="stop after point formation (no noise, highlight or denoising stages)",
    )
    pre.add_argument(
        "--oidn-prior",
        action="store_true",
        help="on textured objects, blend Intel Open Image Denoise's value on the multi-view "
        "estimates where non-local means found few likes (sharper grout lines and "
        "silhouettes, and finer textures filtered per view; about 0.8 s more a 800x800 "
        "camera on two cores)",
    )
    pre.add_argument(
        "--oidn-device",
        choices=("auto", "cpu", "cuda"),
        default="auto",
        help="where --oidn-prior runs Open Image Denoise: auto (a CUDA GPU where there is "
        "one, even with the capture on the CPU, else the CPU; each worker's own on a "
        "cluster), cpu or cuda",
    )
    pre.add_argument(
        "--keep-views",
        action="store_true",
        help="also save each camera's per-pixel buffers in the points file (~25 bytes a pixel)",
    )
    pre.add_argument(
        "--fraction",
        type=FRACTION,
        default=None,
        help="select the brightest fraction of each object's points, e.g. 0.1 (default: all)",
    )
    pre.add_argument(
        "--rank-by",
        choices=RANK_BY,
        default=None,
        help="what ranks a point: its luminance (the paper, default), its direct irradiance "
        "(light and dark texels alike), or its irradiance within each cell of the object "
        "(coverage: every part of a texture keeps samples)",
    )
    cells = pre.add_mutually_exclusive_group()
    cells.add_argument(
        "--cell-size",
        type=LENGTH,
        default=None,
        help="coverage's cell edge in world units (default: per object, cells that keep about "
        "8 points each)",
    )
    cells.add_argument(
        "--cell-texels",
        type=LENGTH,
        default=None,
        help="coverage's cell edge in texels of each object's finest bitmap (a Mitsuba scene's; "
        "objects without one take the default cells)",
    )
    shown_bars = pre.add_mutually_exclusive_group()
    shown_bars.add_argument(
        "--progress", action="store_true", help="show progress bars even when not on a terminal"
    )
    shown_bars.add_argument("--no-progress", action="store_true", help="never show progress bars")
    rep = commands.add_parser("report", help="print the statistics of a preprocessing output")
    rep.add_argument("folder", type=Path, help="a `drprep preprocess --out` folder")
    fit = commands.add_parser("fit", help="fit a Mitsuba scene's materials to a points file")
    add_fit_arguments(fit)
    bars = fit.add_mutually_exclusive_group()
    bars.add_argument("--progress", action="store_true", help="show the bar off a terminal")
    bars.add_argument("--no-progress", action="store_true", help="never show the bar")
    return parser


# -- signals and the entry point -------------------------------------------------------------


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived; a BaseException so no ``except Exception`` swallows it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` in the block (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise Interrupted(signum)

    held = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, interrupt) for s in held}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _one_or_list(paths: list[str] | None) -> str | list[str] | None:
    """``--images a.exr`` is one file or a pattern; ``--images a.exr b.exr`` a list."""
    return paths[0] if paths is not None and len(paths) == 1 else paths


def _run(args: argparse.Namespace) -> None:
    if args.command == "report":
        from .report import format_report

        print(format_report(_read_report(args.folder)))
        return
    progress = True if args.progress else False if args.no_progress else None
    if args.command == "fit":
        result = run_fit(args, progress)
        loss = result["final_loss"]
        print(
            f"fitted {len(result['values'])} keys on {result['samples']} samples in "
            f"{result['iterations']} steps ({result['integrator']['type']}, final loss "
            f"{'none' if loss is None else f'{loss:.4g}'}) -> {args.out}"
        )
        return
    from .run import run_preprocess

    config = _preprocess_config(args)
    report = run_preprocess(
        args.config,
        args.out,
        config,
        progress=progress,
        keep_views=args.keep_views,
        images=_one_or_list(args.images),
        references=_one_or_list(args.references),
        defines=dict(args.define),
    )
    counts = report["counts"]
    print(
        f"{counts['points']} points, {counts['observations']} observations from "
        f"{len(report['cameras'])} cameras in {_process_seconds():.2f} s -> {args.out}"
    )


def _process_seconds() -> float:
    """Wall seconds since this process started (start-up and imports included), where the
    system says; else since the command line was read."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return uptime - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return time.perf_counter() - _STARTED


#: What to do about an environment fault, by errno.
_REMEDY = {
    errno.ENOSPC: "free space there and run again",
    errno.EDQUOT: "free space within the quota, or raise it, and run again",
    errno.EFBIG: "the file-size limit (ulimit -f) is too low for it: raise it and run again",
    errno.EBUSY: "it is in use (a mount point, or open elsewhere): choose another --out",
    errno.EROFS: "the file system is read-only: choose another --out",
    errno.EACCES: "it may not be written: choose another --out, or change its permissions",
    errno.EPERM: "it may not be written: choose another --out, or change its permissions",
    errno.EIO: "the device failed to read or write: check it and run again",
}


def environment_fault(exc: OSError, out: Path | None = None) -> str:
    """One line for an operating-system error during a run: what failed (the file, or the
    output folder ``out`` being written), why, and what to do. The output folder is untouched
    by then (its temporary is removed, a previous one kept)."""
    where = " and ".join(str(f) for f in (exc.filename, exc.filename2) if f)
    where = where or (f"writing {out}" if out is not None else "")
    reason = exc.strerror or str(exc) or type(exc).__name__
    remedy = _REMEDY.get(exc.errno or 0, "fix that and run again")
    return (
        f"{where + ': ' if where else ''}{reason}: {remedy} (no output was written; a "
        "previous output is kept as it was)"
    )


def main(argv: list[str] | None = None) -> int:
    """Run ``drprep``; returns the exit status (0; 2 for bad input; 1 for a fault of the
    machine, such as a full disk; 130/143 interrupted)."""
    args = None
    try:
        with _signals_interrupt():
            args = build_parser().parse_args(argv)
            _run(args)
            sys.stdout.flush()
    except SystemExit as exc:  # argparse: --help, --version and option errors
        return exc.code if isinstance(exc.code, int) else 2
    except InputError as exc:
        print(f"drprep: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a bad value the option checks cannot see
        message = " ".join(str(exc).split())
        print(f"drprep: error: {message[:MAX_MESSAGE]}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        name = signal.Signals(exc.signum).name
        print(f"drprep: interrupted by {name}", file=sys.stderr)
        return 128 + exc.signum
    except BrokenPipeError:  # `drprep report out | head`: the reader left, which is fine
        # Python flushes stdout again at exit, which would fail once more: point it nowhere.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # the machine, not the input: a full disk, a busy mount, a quota
        out = getattr(args, "out", None)
        print(f"drprep: error: {environment_fault(exc, out)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
