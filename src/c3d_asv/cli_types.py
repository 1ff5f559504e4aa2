"""Value types of the ``c3d`` command line (``argparse`` ``type=`` callables).

Each one turns the text of an option into a value or raises
:class:`argparse.ArgumentTypeError` with a short reason; ``argparse`` then prints one line
naming the option and exits with code 2. One set for every sub-command, so that the same
kind of value is checked, and refused, the same way everywhere.

Examples
--------
>>> positive_float("0.5"), nonnegative_float("0"), seed("7"), seed_list("1, 2,3")
(0.5, 0.0, 7, (1, 2, 3))
>>> positive_float("nan")
Traceback (most recent call last):
...
argparse.ArgumentTypeError: must be a finite number > 0, got 'nan'
"""

from __future__ import annotations

import argparse
import math

__all__ = ["positive_float", "nonnegative_float", "positive_int", "nonnegative_int", "seed", "seed_list",
           "positive_int_list", "names"]

_SEED_LIMIT = 2**32  # numpy's SeedSequence takes any size; the study's files keep seeds in 32 bits


def _number(text: str, *, strictly_positive: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and (value > 0.0 if strictly_positive else value >= 0.0)):
        raise argparse.ArgumentTypeError(
            f"must be a finite number {'>' if strictly_positive else '>='} 0, got {text!r}")
    return value


def _integer(text: str, *, low: int, high: int | None = None, high_text: str | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < low or (high is not None and value >= high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high_text or high})"
        raise argparse.ArgumentTypeError(f"must be {allowed}, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, rates, periods)."""
    return _number(text, strictly_positive=True)


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (times that may be zero, filter constants where 0 is off)."""
    return _number(text, strictly_positive=False)


def positive_int(text: str) -> int:
    """A whole number >= 1 (counts)."""
    return _integer(text, low=1)


def nonnegative_int(text: str) -> int:
    """A whole number >= 0 (epochs, delays in steps)."""
    return _integer(text, low=0)


def seed(text: str) -> int:
    """A random seed: a whole number in [0, 2^32)."""
    return _integer(text, low=0, high=_SEED_LIMIT, high_text="2^32")


def seed_list(text: str) -> tuple[int, ...]:
    """Comma-separated seeds (empty items ignored)."""
    return tuple(seed(x.strip()) for x in text.split(",") if x.strip())


def positive_int_list(text: str) -> tuple[int, ...]:
    """Comma-separated whole numbers >= 1, at least one (e.g. prediction horizons in steps)."""
    out = tuple(positive_int(x.strip()) for x in text.split(",") if x.strip())
    if not out:
        raise argparse.ArgumentTypeError(f"must list at least one whole number >= 1, got {text!r}")
    return out


def names(text: str) -> tuple[str, ...]:
    """Comma-separated names, at least one."""
    out = tuple(x.strip() for x in text.split(",") if x.strip())
    if not out:
        raise argparse.ArgumentTypeError("must name at least one")
    return out


def named_factory(text: str) -> tuple[str, str]:
    """``NAME=package.module:function``: a controller name and the factory that makes it."""
    name, sep, path = text.partition("=")
    name, path = name.strip(), path.strip()
    if not sep or not name or "," in name or path.count(":") != 1 or not all(path.split(":")):
        raise argparse.ArgumentTypeError(f"expected NAME=package.module:function, got {text!r}")
    return name, path
