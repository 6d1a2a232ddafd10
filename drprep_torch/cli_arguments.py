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


def definition(text: str) -> tuple[str, str]:
    """An argparse ``type`` for ``--define NAME=VALUE``."""
    name, equals, value = text.partition("=")
    if not equals or not name.strip():
        raise argparse.ArgumentTypeError(f"must be NAME=VALUE, got {shown(text)}")
    return name.strip(), value
