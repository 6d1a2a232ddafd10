"""Progress bars (tqdm) for the stages: shown on a terminal, or always, or never."""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


def progress_bar(total: int, description: str, unit: str, progress: bool | None) -> tqdm:
    """A bar of ``total`` ``unit`` s; ``progress``: True always, False never, None only when
    standard error is a terminal."""
    disable = None if progress is None else not progress
    return tqdm(total=total, desc=description, unit=unit, disable=disable, leave=False)


def bars_shown(progress: bool | None) -> bool:
    """Whether :func:`progress_bar` shows bars for ``progress``."""
    return progress is True or (progress is None and sys.stderr.isatty())


def progress_note(message: str, progress: bool | None) -> None:
    """One line on standard error where the bars are shown (:func:`bars_shown`), written so
    that it does not break a bar."""
    if bars_shown(progress):
        tqdm.write(message, file=sys.stderr)
