"""Progress bars (tqdm) for the stages: shown on a terminal, or always, or never."""

from __future__ import annotations

from tqdm.auto import tqdm


def progress_bar(total: int, description: str, unit: str, progress: bool | None) -> tqdm:
    """A bar of ``total`` ``unit`` s; ``progress``: True always, False never, None only when
    standard error is a terminal."""
    disable = None if progress is None else not progress
    return tqdm(total=total, desc=description, unit=unit, disable=disable, leave=False)
