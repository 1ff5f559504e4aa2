"""The one range check of the vessel layer's parameter objects."""

from __future__ import annotations

import math

from c3d_asv.errors import ScenarioError

__all__ = ["check_number"]


def check_number(name: str, value: float, lo: float = -math.inf, hi: float = math.inf, *,
                 lo_open: bool = False) -> float:
    """``value`` as a float if it is a finite number in ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``); else a ScenarioError naming the field ``name`` and the allowed range
    (booleans are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{name}: must be a finite number, got {value!r}")
    above = lo < value if lo_open else lo <= value
    if not (above and value <= hi):
        raise ScenarioError(f"{name}: must be in {'(' if lo_open else '['}{lo}, {hi}], got {value!r}")
    return float(value)
