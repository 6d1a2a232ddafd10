"""The command line's argument types: each parses one option's text, or refuses it in the
one line argparse prints (``must be ..., got ...``)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from .errors import shown


def checked(kind: Callable, rule: Callable[[Any], bool], what: str) -> Callable[[str], object]:
    """An argparse ``type``: ``kind(text)``, refused unless ``rule`` holds."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {shown(text)}") from None
        if not rule(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {shown(text)}")
        return value

    return parse


SQUARE = checked(int, lambda v: v >= 1 and math.isqrt(v) ** 2 == v, "a perfect square >= 1")
SQUARE_OR_ZERO = checked(int, lambda v: v >= 0 and math.isqrt(v) ** 2 == v, "0 or a perfect square")
COUNT = checked(int, lambda v: v >= 0, "an integer >= 0")
POSITIVE = checked(int, lambda v: v >= 1, "an integer >= 1")
LENGTH = checked(float, lambda v: math.isfinite(v) and v > 0, "a number > 0")
#: ``SelectionConfig``'s rules (``stages.selection.RANK_BY``, which imports torch; a test
#: keeps the two equal).
RANK_BY = ("luminance", "irradiance", "coverage")
COSINE = checked(float, lambda v: -1.0 <= v < 1.0, "a number in [-1, 1)")
FRACTION = checked(float, lambda v: 0.0 < v <= 1.0, "a number in (0, 1]")
WEIGHT = checked(float, lambda v: math.isfinite(v) and v >= 0, "a number >= 0")


def _levels(text: str) -> int | str:
    return "all" if text == "all" else int(text)


TEXTURE_LEVELS = checked(_levels, lambda v: v == "all" or v >= 1, "an integer >= 1 or all")


_SIZE_UNITS = {"": 1, "b": 1, "k": 1e3, "kb": 1e3, "kib": 2**10, "m": 1e6, "mb": 1e6,
               "mib": 2**20, "g": 1e9, "gb": 1e9, "gib": 2**30, "t": 1e12, "tb": 1e12,
               "tib": 2**40}  # fmt: skip
#: The smallest ``--memory-limit`` (``pipeline.MIN_MEMORY_LIMIT``, which imports torch; a
#: test keeps the two equal).
MIN_MEMORY_LIMIT = 1 << 30


def memory_size(text: str) -> int:
    """An argparse ``type`` for a size in bytes: ``8GB``, ``8G``, ``7.5GiB``, ``500MB``."""
    number = text.strip().rstrip("bBiIkKmMgGtT")
    unit = text.strip()[len(number) :].lower()
    try:
        value = float(number) * _SIZE_UNITS[unit]
    except (KeyError, ValueError):
        raise argparse.ArgumentTypeError(
            f"must be a size such as 8GB or 512MiB, got {shown(text)}"
        ) from None
    if not (math.isfinite(value) and value >= MIN_MEMORY_LIMIT):
        raise argparse.ArgumentTypeError(f"must be at least 1GiB, got {shown(text)}")
    return int(value)


def definition(text: str) -> tuple[str, str]:
    """An argparse ``type`` for ``--define NAME=VALUE``."""
    name, equals, value = text.partition("=")
    if not equals or not name.strip():
        raise argparse.ArgumentTypeError(f"must be NAME=VALUE, got {shown(text)}")
    return name.strip(), value
