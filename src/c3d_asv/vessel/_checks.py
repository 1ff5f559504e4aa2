"""The one range check of the vessel layer's parameter objects."""

from __future__ import annotations

import math

from c3d_asv.errors import ScenarioError

__all__ = ["check_number"]


def check_number(name: str, value: float, lo: float = -math.inf, hi: float = math.inf) -> float:
    """``value`` as a float if it is a finite number in ``[lo, hi]``; else a ScenarioError
    naming the field ``name`` and the allowed range (booleans are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{name}: must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ScenarioError(f"{name}: must be in [{lo}, {hi}], got {value!r}")
    return float(value)
