"""The controller contract shared by PID, the cascade, the oracle and the C3D supervisor."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from c3d_asv.vessel.observation import Observation

__all__ = ["Controller", "Event"]


@dataclass(frozen=True, slots=True)
class Event:
    """Something a controller did, for the run log.

    Attributes
    ----------
    t : float
        Time of the event, s.
    kind : str
        E.g. ``"detection"``, ``"excitation_start"``, ``"retrain_start"``, ``"model_swap"``,
        ``"retrain_rejected"``, ``"riccati_failed"``, ``"failsafe"``, ``"resume"``.
    detail : dict
        JSON-serialisable detail.
    """

    t: float
    kind: str
    detail: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """A station-keeping controller.

    ``reset(goal=...)`` before a run, then ``command(obs)`` once per control period.
    ``command`` returns ``(a_port, a_starboard)`` in [-1, 1] and never NaN.
    ``events`` lists what happened (detections, retrains); ``status()`` returns a flat dict of
    floats/strings for the log (references, detector statistic, supervisor state).
    """

    name: str
    events: list[Event]

    def reset(self, *, goal: tuple[float, float, float]) -> None: ...

    def command(self, obs: Observation) -> np.ndarray: ...

    def status(self) -> dict[str, Any]: ...
