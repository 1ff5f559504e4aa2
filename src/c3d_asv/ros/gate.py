"""The state fail-safe of the backseat (pure, no ROS needed).

A state message is *valid* when the node has a clock, all of its pose and velocity values are
finite, its stamp is strictly newer than the last valid one, it is not older than
``timeout_s`` when it arrives, and it is not more than ``max_future_s`` ahead of the node's
clock. The node is in *fail-safe*
(zero thrust) while no valid state is younger than ``timeout_s``; it leaves fail-safe by
itself with the next valid state.

Reasons (``StateGate.reason``), in the status topic:

``no_state``
    nothing valid received yet;
``stale``
    the last valid state is older than the timeout and nothing else arrived;
``no_clock``
    the node's clock does not run yet (``now`` is NaN: under simulated time, before the first
    ``/clock`` message), so no age can be judged; states are rejected until it runs;
``non_finite``, ``out_of_order``, ``delayed``, ``future_stamp``
    the last message received was rejected for this reason (NaN/inf values; a stamp not newer
    than the last valid one; a stamp already older than the timeout on arrival; a stamp ahead
    of the clock) and no valid one came within the timeout.

Ages are measured between the message stamp and the node's clock, so the frontseat's and the
backseat's clocks must agree (one computer, NTP/chrony, or ROS simulated time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from c3d_asv.errors import C3DInputError

__all__ = ["GateSettings", "StateGate", "REJECT_REASONS"]

REJECT_REASONS = ("no_clock", "non_finite", "out_of_order", "delayed", "future_stamp")
_EPS = 1e-6  # s: comparisons of stamps carried as float seconds


@dataclass(frozen=True)
class GateSettings:
    """Fail-safe settings.

    Parameters
    ----------
    timeout_s : float
        Longest time without a valid state before thrust is zeroed, s (default 0.5).
    max_future_s : float
        Largest accepted lead of a stamp over the node's clock, s (default 0.5).
    """

    timeout_s: float = 0.5
    max_future_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("timeout_s", "max_future_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise C3DInputError(f"{name}: must be a number > 0 s, got {value!r}")


@dataclass
class StateGate:
    """Validates incoming states and says when the node must be in fail-safe.

    Examples
    --------
    >>> import numpy as np
    >>> g = StateGate(settings=GateSettings(timeout_s=0.5))
    >>> g.offer(stamp=1.0, eta=np.zeros(3), nu=np.zeros(3), now=1.0)
    >>> g.check(now=1.4), g.check(now=1.6)
    (None, 'stale')
    >>> g.offer(stamp=1.0, eta=np.zeros(3), nu=np.zeros(3), now=1.6)
    'out_of_order'
    """

    settings: GateSettings = field(default_factory=GateSettings)
    last_valid_stamp: float = -math.inf
    last_reject: str | None = None
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r: 0 for r in REJECT_REASONS})

    def offer(self, *, stamp: float, eta: np.ndarray, nu: np.ndarray, now: float) -> str | None:
        """Offer one state; returns ``None`` if it is valid, else the reason it was rejected.

        Parameters
        ----------
        stamp : float
            Sample time of the state, s.
        eta, nu : numpy.ndarray
            Pose ``(x, y, psi)`` and body velocity ``(u, v, r)``.
        now : float
            The node's clock when the state arrived, s (NaN: no clock yet).
        """
        s = self.settings
        if not math.isfinite(now):
            reason = "no_clock"
        elif not (math.isfinite(stamp) and np.all(np.isfinite(eta)) and np.all(np.isfinite(nu))):
            reason = "non_finite"
        elif stamp <= self.last_valid_stamp + 1e-9:
            reason = "out_of_order"
        elif now - stamp > s.timeout_s + _EPS:
            reason = "delayed"
        elif stamp - now > s.max_future_s + _EPS:
            reason = "future_stamp"
        else:
            self.last_valid_stamp = float(stamp)
            self.last_reject = None
            self.accepted += 1
            return None
        self.last_reject = reason
        self.rejected[reason] += 1
        return reason

    def age(self, *, now: float) -> float:
        """Age of the last valid state, s (inf if none)."""
        return now - self.last_valid_stamp

    def check(self, *, now: float) -> str | None:
        """``None`` while a valid state is younger than the timeout, else the fail-safe reason
        (``"no_clock"`` whenever ``now`` is NaN)."""
        if not math.isfinite(now):
            return "no_clock"
        if self.last_valid_stamp == -math.inf:
            return self.last_reject or "no_state"
        if self.age(now=now) > self.settings.timeout_s + _EPS:
            return self.last_reject or "stale"
        return None
