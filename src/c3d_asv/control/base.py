"""The controller contract shared by PID, the cascade, the oracle and the C3D supervisor."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel.observation import Observation

__all__ = ["Controller", "Event", "contract_problem", "checked_goal", "press_manual_retrains", "STATION_KEEPING", "EXCITING",
           "RETRAINING"]

#: States of the C3D supervisor (``status()["state"]``). Under ``EXCITING`` it follows its
#: random-walk excitation, not a goal: restricted in its ability to manoeuvre.
STATION_KEEPING = "STATION_KEEPING"
EXCITING = "EXCITING"
RETRAINING = "RETRAINING"


@dataclass(frozen=True, slots=True)
class Event:
    """Something a controller did, for the run log.

    Attributes
    ----------
    t : float
        Time of the event, s.
    kind : str
        The vocabulary the run log and metrics understand:

        - ``"detection"``: the change point detector alarmed (detail: which test, statistic);
        - ``"manual_trigger"``: a retrain was requested by hand;
        - ``"excitation_start"`` / ``"excitation_end"``: random-walk excitation;
        - ``"retrain_start"``: background retraining began;
        - ``"retrain_done"``: it ended; detail ``start_s``, ``end_s`` (simulated s), ``wall_s``,
          ``accepted`` (bool), ``reason`` (why rejected, if so), ``candidates``;
        - ``"model_swap"``: the new model is in use (detail: ``version``);
        - ``"detector_reset"``: the detector was reset and relearns its reference;
        - ``"riccati_failed"``: no stabilising LQR gain, previous gain kept;
        - ``"failsafe"`` / ``"resume"``: invalid sensor data -> zero thrust, and back.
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
    floats/strings for the log (references, detector statistic, supervisor state). A
    controller may also offer ``set_goal(goal=...)``, a new goal mid-run that keeps what it
    learnt (the built-in ones do; the ROS backseat and :mod:`c3d_asv.fleet` call ``reset`` on
    one that does not).
    """

    name: str
    events: list[Event]

    def reset(self, *, goal: tuple[float, float, float]) -> None: ...

    def command(self, obs: Observation) -> np.ndarray: ...

    def status(self) -> dict[str, Any]: ...


def contract_problem(controller: Any) -> str | None:
    """What ``controller`` lacks of the :class:`Controller` contract, or None if it has it all.

    ``name`` (a string), ``events`` (a list), ``reset(*, goal)``, ``command(obs)`` and
    ``status()``; signatures are checked where Python can read them, nothing is called.

    Returns
    -------
    str or None
        E.g. ``"a Foo without events (a list), reset(*, goal)"``.

    Examples
    --------
    >>> contract_problem(object())
    'an object without name (a string), events (a list), reset(*, goal), command(obs), status()'
    """
    import inspect

    if controller is None:
        return "None, not a controller"
    missing = []
    if not isinstance(getattr(controller, "name", None), str):
        missing.append("name (a string)")
    if not isinstance(getattr(controller, "events", None), list):
        missing.append("events (a list)")
    calls = (("reset", (), {"goal": (0.0, 0.0, 0.0)}, "reset(*, goal)"), ("command", (None,), {}, "command(obs)"),
             ("status", (), {}, "status()"))
    for method, args, kwargs, shown in calls:
        fn = getattr(controller, method, None)
        if not callable(fn):
            missing.append(shown)
            continue
        try:
            signature = inspect.signature(fn)
        except (TypeError, ValueError):  # a builtin without a readable signature: take it as it is
            continue
        try:
            signature.bind(*args, **kwargs)
        except TypeError:
            missing.append(shown)
    if not missing:
        return None
    noun = type(controller).__name__
    return f"{'an' if noun[:1].lower() in 'aeiou' else 'a'} {noun} without {', '.join(missing)}"


def checked_goal(goal) -> tuple[float, float, float]:
    """``goal`` as ``(x m, y m, psi rad)`` floats.

    Raises
    ------
    ScenarioError
        Unless three finite numbers.
    """
    g = np.asarray(goal, dtype=float).reshape(-1)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ScenarioError("goal: must be three finite numbers (x m, y m, heading rad)")
    return (float(g[0]), float(g[1]), float(g[2]))


def press_manual_retrains(controller, pending: list[float], *, t: float) -> None:
    """Press the manual retrains of ``pending`` (sorted times, s) that are due at time ``t``.

    Due ones are removed from ``pending``; a controller without ``trigger_retrain`` (no
    relearning) ignores them.
    """
    while pending and pending[0] <= t + 1e-9:
        pending.pop(0)
        trigger = getattr(controller, "trigger_retrain", None)
        if trigger is not None:
            trigger(reason="manual")
