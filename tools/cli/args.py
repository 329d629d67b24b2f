"""Numbers on the command line, checked as numbers in files are: finite, in a stated range.

Each factory returns an argparse ``type=`` callable; a value outside the range is refused by
argparse with the value and the range named (``youbot-hil demo: error: argument --duration:
nan is not a number in (0, 86400] [s]``), exit code 2, before anything runs.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _range_text(lo: float | None, hi: float | None, lo_open: bool, unit: str) -> str:
    left = "(" if lo_open else "["
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    text = f"{left}{lo_s}, {hi_s}]"
    return f"{text} [{unit}]" if unit else text


def real(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    unit: str = "",
) -> Callable[[str], float]:
    """A finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``); None: unbounded."""
    span = _range_text(lo, hi, lo_open, unit)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        below = lo is not None and (value <= lo if lo_open else value < lo)
        if not math.isfinite(value) or below or (hi is not None and value > hi):
            where = f" in {span}" if lo is not None or hi is not None else ""
            raise argparse.ArgumentTypeError(f"{text} is not a finite number{where}")
        return value

    parse.__name__ = "number"  # argparse names the type in its messages
    return parse


def integer(
    lo: int | None = None, hi: int | None = None, *, unit: str = ""
) -> Callable[[str], int]:
    """A whole number in ``[lo, hi]``; None: unbounded."""
    span = _range_text(lo, hi, False, unit)

    def parse(text: str) -> int:
        try:
            value = int(text, 0)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text} is not a whole number in {span}")
        return value

    parse.__name__ = "integer"
    return parse


PORT = integer(1, 65535)
"""A UDP/TCP port number."""
SEED = integer(0, 2**32 - 1)
"""A random seed (numpy accepts 0 .. 2**32 - 1)."""
DURATION = real(0.0, 86400.0, lo_open=True, unit="s")
"""A run time limit: 0 < S <= one day [s]."""
