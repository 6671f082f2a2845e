"""Argument types of the command line, checked when parsed (so a bad value is one line on
stderr and exit status 2, before any work starts), and the parser class that prints argparse's
own errors as one line.

>>> from bearingrs.cli_args import nonnegative_int, positive_int
>>> nonnegative_int("0"), positive_int("3")
(0, 3)
>>> try:
...     nonnegative_int("-5")
... except Exception as e:
...     print(e)
must be an integer >= 0, got '-5'
"""

from __future__ import annotations

import argparse
import math
import sys

__all__ = [
    "OneLineErrorParser",
    "integer_in",
    "nonnegative_int",
    "positive_int",
    "relative_tolerance",
]

#: Largest seed or count the command line accepts (the core's seeds are 64-bit).
MAX_INT = 2**63 - 1


class OneLineErrorParser(argparse.ArgumentParser):
    """An `ArgumentParser` whose usage errors are one line ("prog: error: message (see prog
    --help)") with exit status 2; sub-parsers inherit the class."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _integer(text: str) -> int | None:
    """An integer written as digits or as an integer-valued number ('1e3'); None otherwise."""
    text = text.strip()
    if len(text) > 40:
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        return None
    if not math.isfinite(value) or value != int(value):
        return None
    return int(value)


def integer_in(lo: int, hi: int = MAX_INT):
    """An argparse type: an integer in lo..hi (also written like 1e3)."""

    def parse(text: str) -> int:
        value = _integer(text)
        if value is None or not lo <= value <= hi:
            bound = f">= {lo}" if hi == MAX_INT else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"must be an integer {bound}, got {text!r}")
        return value

    parse.__name__ = "integer"
    return parse


nonnegative_int = integer_in(0)
positive_int = integer_in(1)


def relative_tolerance(text: str) -> float:
    """An argparse type: a number in (0, 1)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1), got {text!r}")
    return value


def stderr_line(message: str) -> None:
    """Prints 'bearingrs: error: message' on stderr."""
    print(f"bearingrs: error: {message}", file=sys.stderr)
