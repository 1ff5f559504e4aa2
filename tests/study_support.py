"""Test-only stand-in controllers for the study machinery (not the project's controllers).

They close the loop on the real simulator with a plain proportional law, so the study's
plumbing (executors, resuming, summaries, report, figures) can be tested without training a
Koopman model. ``standin_factory`` answers to the project's controller names with different
gains; ``"c3d"`` also records a ``"detection"`` event a fixed delay after each change during
the run (a fixture for the report's delay bookkeeping, not a detector). ``"boom"`` raises
mid-run. ``STANDIN_SLEEP_S`` (environment) slows every step, for the interruption test.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from c3d_asv.control.base import Event

#: Delay of the fixture's "detection" after a change, s.
FIXTURE_DELAY_S = 0.7

_GAINS = {"pid": 0.15, "c3d-nominal": 0.25, "c3d": 0.35, "oracle": 0.4, "slow": 0.1, "boom": 0.3}


class StandIn:
    """Proportional go-to-goal, then hold heading (differential thrust)."""

    def __init__(self, *, name: str, gain: float, change_times=(), boom_at_s: float | None = None) -> None:
        self.name = name
        self.gain = gain
        self.events: list[Event] = []
        self._changes = sorted(change_times)
        self._boom = boom_at_s
        self._sleep = float(os.environ.get("STANDIN_SLEEP_S", "0") or 0.0)
        self.goal = (0.0, 0.0, 0.0)

    def reset(self, *, goal) -> None:
        self.goal = tuple(float(g) for g in goal)
        self.events = []
        self._pending = [c for c in self._changes if c > 0.0]

    def command(self, obs) -> np.ndarray:
        if self._sleep:
            time.sleep(self._sleep)
        t = float(obs.t)
        if self._boom is not None and t >= self._boom:
            raise RuntimeError("stand-in controller failed on purpose")
        while self._pending and t >= self._pending[0] + FIXTURE_DELAY_S - 1e-9:
            self.events.append(Event(t, "detection", {"fixture": True}))
            self._pending.pop(0)
        x, y, psi = (float(v) for v in obs.eta)
        r = float(obs.nu[2])
        gx, gy, gpsi = self.goal
        dx, dy = gx - x, gy - y
        d = math.hypot(dx, dy)
        if d > 1.0:
            want = math.atan2(dy, dx)
            err = math.atan2(math.sin(want - psi), math.cos(want - psi))
            surge = min(1.0, self.gain * d) * max(0.0, math.cos(err))
        else:
            err = math.atan2(math.sin(gpsi - psi), math.cos(gpsi - psi))
            surge = self.gain * (dx * math.cos(psi) + dy * math.sin(psi))
        turn = 1.2 * err - 0.8 * r
        return np.clip(np.array([surge - turn, surge + turn]), -1.0, 1.0)

    def status(self) -> dict:
        return {"gain": self.gain}


def standin_factory(name: str, *, scenario, plant, seed: int, quick: bool = False) -> StandIn:
    """Stand-ins under the project's controller names (see module docstring)."""
    del plant, seed, quick
    if name not in _GAINS:
        raise ValueError(f"unknown stand-in {name!r}")
    changes = sorted({c.time_s for c in scenario.changes}) if name == "c3d" else []
    return StandIn(name=name, gain=_GAINS[name], change_times=changes,
                   boom_at_s=5.0 if name == "boom" else None)


FACTORY = "study_support:standin_factory"


def own_factory(name: str, *, scenario, plant, seed: int, quick: bool = False) -> StandIn:
    """A user's own controller for ``--add-controller`` (a stand-in with its own gain)."""
    del scenario, plant, seed, quick
    return StandIn(name=name, gain=0.2)


# Broken factories for the up-front checks of --controller and --add-controller.
NOT_A_FACTORY = 5


def raising_factory(name: str, *, scenario, plant, seed: int, quick: bool = False):
    """A factory that fails."""
    raise RuntimeError("factory failed on purpose")


def none_factory(name: str, *, scenario, plant, seed: int, quick: bool = False):
    """A factory that forgets to return its controller."""
    return None


class _NoCommand:
    name = "no-command"
    events: list = []

    def reset(self, *, goal) -> None:
        pass

    def status(self) -> dict:
        return {}


def lacking_factory(name: str, *, scenario, plant, seed: int, quick: bool = False):
    """A factory whose controller has no ``command``."""
    return _NoCommand()
