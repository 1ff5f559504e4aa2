"""The cascade controller: Lyapunov outer loop + LQR-with-integrator inner loop on a model.

Paper section II.B.3 and the loop body of Algorithm 1 (observe, outer loop, lift, inner
loop). With the nominal deep Koopman model and no detector this is the paper's
"C3D Nominal"; the supervisor (:mod:`c3d_asv.control.supervisor`) adds detection and
retraining around it, and the oracle (:mod:`c3d_asv.control.oracle`) gives it the true model.

Models that carry past commands (``input_delay_steps > 0``, e.g. a DKR with an input delay
shift register) are lifted with ``lift_with_history(nu, last_commands)``: the cascade keeps
the last commands it sent (and any other command recorded with :meth:`note_command`).

Invalid measurements. ``command`` never returns NaN. A measurement with a non-finite pose or
velocity, whose velocity stamp is older than ``CascadeParams.stale_after_s``, whose pose
stamp is older than ``CascadeParams.pose_stale_after_s`` (or so large that the references or
the lifted state overflow), puts the controller in ``failsafe``: it commands zero thrust and
records a ``"failsafe"`` event. At the first valid measurement again it records ``"resume"``,
zeroes the integrator (it was built on data that are no longer current) and continues.

Slow or missing position fixes (beyond the paper). Between two fixes the pose is carried
forward with the measured body velocity and yaw rate (dead reckoning, paper eq. (1); see
:mod:`c3d_asv.control.navigation`), for up to ``CascadeParams.dead_reckoning_s`` after the
last fix while the velocity stays fresh. A 1 Hz GPS (common on small boats) is then usable:
with the 0.5 s limit of all data it put every controller into the failsafe half of the
time (200 failsafe events in a 200 s run). With a new fix every control period (the paper's
set-up, the built-in tests) nothing changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from c3d_asv.control.base import Event, checked_goal
from c3d_asv.control.lqr import KoopmanLQR, KoopmanLQRParams, LiftedLinearModel
from c3d_asv.control.navigation import PoseFilter, PoseFilterParams
from c3d_asv.control.outer import LyapunovOuterLoop, OuterLoopParams
from c3d_asv.errors import RiccatiError, ScenarioError

__all__ = ["CascadeParams", "CascadeController", "observation_problem", "FAILSAFE"]

#: Upper bound of the sensor-age limits ``stale_after_s`` and ``dead_reckoning_s``, s: a pose
#: carried forward for longer than a minute has drifted too far to steer by.
MAX_SENSOR_AGE_S = 60.0
#: Upper bound of ``velocity_lowpass_s``, s: with 1e300 the inner loop fed back a velocity that
#: never moved and the vessel never reached its goal.
MAX_VELOCITY_LOWPASS_S = 10.0

FAILSAFE = "failsafe"


@dataclass(frozen=True)
class CascadeParams:
    """Settings of the cascade wrapper.

    Parameters
    ----------
    stale_after_s : float
        A velocity sample older than this (by its stamp) is invalid, s; so is a pose sample,
        unless ``dead_reckoning_s`` is longer.
    dead_reckoning_s : float
        How long after the last position fix the pose is carried forward with the measured
        velocity (module notes), s; the pose limit is ``max(stale_after_s, dead_reckoning_s)``.
        In (0, 60]. Measured on the ``nominal`` test with a 1 Hz fix (seeds 0-3, mean distance / heading
        error over the paper's window): C3D nominal 0.97 m / 5.0 deg and the PID 1.33 m /
        3.8 deg (0.94 m / 1.3 deg and 1.36 m / 4.2 deg with a fix every period); with the
        0.5 s limit both spent half the run in the failsafe.
    pose_filter : PoseFilterParams
        The pose filter in front of the outer loop (:mod:`c3d_asv.control.navigation`; the
        PID baseline uses the same one). ``PoseFilterParams(enabled=False)``: the raw fix, as
        in the paper.
    velocity_lowpass_s : float
        Time constant of a first-order low-pass on the measured velocity that the inner loop
        lifts and feeds back, s, in [0, 10] (0: off, the measured velocity as in the paper; the outer loop
        and the detector always see the measurement). For motors that should not chatter:
        with the paper's sensor noise the cascade changes its commands by about 0.3 (of full
        thrust) per control period while it holds station, the PID baseline by 0.1. Measured
        with C3D nominal on 64 tuning problems (seeds 1064-1095, nominal and changed; objective
        mean distance m + mean heading rad over the paper's window): 0.14 s (a smoothing
        factor of 0.5 at 10 Hz) halved the command change (0.30 -> 0.16 per period) and raised
        the objective from 1.47 to 1.64 (0.1 s: 1.61; 0.22 s: 1.72); on seeds 1048-1063 it
        lowered it (2.01 -> 1.95). Off by default: it costs accuracy.
    """

    stale_after_s: float = 0.5
    dead_reckoning_s: float = 2.0
    pose_filter: PoseFilterParams = PoseFilterParams()
    velocity_lowpass_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("stale_after_s", "dead_reckoning_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v <= MAX_SENSOR_AGE_S):
                raise ScenarioError(f"cascade.{name}: must be a number in (0, {MAX_SENSOR_AGE_S:g}] s, got {v!r}")
        # the pose limit, once (it is read at every control step)
        object.__setattr__(self, "_pose_limit", float(max(self.stale_after_s, self.dead_reckoning_s)))
        if not isinstance(self.pose_filter, PoseFilterParams):
            raise ScenarioError("cascade.pose_filter: expected PoseFilterParams")
        v = self.velocity_lowpass_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= MAX_VELOCITY_LOWPASS_S):
            raise ScenarioError(f"cascade.velocity_lowpass_s: must be a number in [0, {MAX_VELOCITY_LOWPASS_S:g}] s, "
                                f"got {v!r}")

    @property
    def pose_stale_after_s(self) -> float:
        """Age beyond which a pose fix is stale, s: ``max(stale_after_s, dead_reckoning_s)``."""
        return self._pose_limit

    def problem(self, obs) -> str | None:
        """:func:`observation_problem` with these limits."""
        return observation_problem(obs, stale_after_s=self.stale_after_s, pose_stale_after_s=self._pose_limit)


def observation_problem(obs, *, stale_after_s: float, pose_stale_after_s: float | None = None) -> str | None:
    """Why an observation cannot be used, or None if it can.

    Parameters
    ----------
    obs : Observation
        The measurement.
    stale_after_s : float
        Maximum age of a sample, s.
    """
    try:
        eta = obs.eta.tolist() if isinstance(obs.eta, np.ndarray) else list(obs.eta)
        nu = obs.nu.tolist() if isinstance(obs.nu, np.ndarray) else list(obs.nu)
        t = float(obs.t)
        pose_age = t - float(obs.pose_stamp)
        vel_age = t - float(obs.velocity_stamp)
    except (TypeError, ValueError, AttributeError):
        return "bad measurement"
    if len(eta) != 3 or len(nu) != 3:
        return "bad shape"
    try:
        for v in eta + nu:
            if not math.isfinite(v):
                return "non-finite measurement"
    except TypeError:
        return "bad measurement"
    if not math.isfinite(t):
        return "non-finite time"
    if not (pose_age <= (stale_after_s if pose_stale_after_s is None else pose_stale_after_s)):
        return "stale pose"
    if not (vel_age <= stale_after_s):
        return "stale velocity"
    return None


class CascadeController:
    """Outer loop + LQR inner loop on a lifted linear model (a Controller).

    Parameters
    ----------
    model : LiftedLinearModel
        ``A``, ``B``, ``C``, ``lift`` (e.g. a trained ``FastKoopman``).
    outer : OuterLoopParams
        Outer-loop gains and limits.
    lqr : KoopmanLQRParams
        Inner-loop weights and limits.
    cascade : CascadeParams
        Failsafe settings.
    name : str
        Name in the run log (``"c3d-nominal"`` by default).

    Raises
    ------
    RiccatiError
        The model has no stabilising LQR gain.
    """

    def __init__(self, *, model: LiftedLinearModel, outer: OuterLoopParams = OuterLoopParams(),
                 lqr: KoopmanLQRParams = KoopmanLQRParams(), cascade: CascadeParams = CascadeParams(),
                 name: str = "c3d-nominal") -> None:
        if not isinstance(cascade, CascadeParams):
            raise ScenarioError(f"cascade: expected CascadeParams, got {type(cascade).__name__}")
        self.name = name
        self.events: list[Event] = []
        self.cascade_params = cascade
        self.outer = LyapunovOuterLoop(params=outer)
        self.inner = KoopmanLQR(model=model, params=lqr)
        self.note_reverse_authority()
        self.pose_filter = PoseFilter(params=cascade.pose_filter)
        self.goal = (0.0, 0.0, 0.0)
        self._failsafe = False
        self._status: dict[str, Any] | tuple = {}  # a dict, or the last period's values (status())
        self._last_t = 0.0
        # whether a subclass (the oracle) hooks into the step; the base class's hooks do nothing
        self._hooked = any(getattr(type(self), name) is not getattr(CascadeController, name)
                           for name in ("_before_step", "_to_command", "_after_command"))
        self._delay_of: tuple[object, int] = (None, 0)  # (model, its input_delay_steps)
        self._ref = np.zeros(2)  # this period's (u_ref, r_ref), read by the inner loop only
        self.reset(goal=self.goal)
        self.events = []

    # -- Controller contract --------------------------------------------------------------
    def reset(self, *, goal) -> None:
        """Start a run toward ``goal = (x_g m, y_g m, psi_g rad)``."""
        self.goal = checked_goal(goal)
        self.outer.reset()
        self.inner.reset()
        self.pose_filter.reset()
        self.events = []
        self._failsafe = False
        self._nu_f: np.ndarray | None = None
        self._nu_f_t = 0.0
        self._tracking_error = 0.0
        k = int(getattr(self.inner.model, "input_delay_steps", 0) or 0)
        self._new_history(k)
        self._last_command = [0.0, 0.0]
        self._status = {"u_ref": 0.0, "r_ref": 0.0, "u_err": 0.0, "r_err": 0.0,
                        "tracking_error": 0.0, "mode": "idle", "d_g": float("nan")}

    def set_goal(self, *, goal) -> None:
        """Go to ``goal = (x_g m, y_g m, psi_g rad)`` from where the vessel is, mid-run: the outer
        loop decides its mode anew (see :meth:`LyapunovOuterLoop.retarget`); the inner loop, its
        integrator and the command history carry on (a fleet's separation rule moves goals)."""
        self.goal = checked_goal(goal)
        self.outer.retarget()

    def command(self, obs) -> np.ndarray:
        """``(a_port, a_starboard)`` in [-1, 1] for this control period; never NaN."""
        return self.command_checked(obs, self.cascade_params.problem(obs))

    def command_checked(self, obs, problem: str | None) -> np.ndarray:
        """:meth:`command` for a measurement already checked by :func:`observation_problem`."""
        t = float(obs.t)
        if math.isfinite(t):
            self._last_t = t
        if problem is not None:
            return self._safe(obs, problem)
        if self._failsafe:
            self.resume_if_failsafe(t)
        nu = np.asarray(obs.nu, dtype=float)
        listed = nu.tolist()
        eta = self.pose_filter.update(t=t, eta=obs.eta, nu=listed, pose_stamp=float(obs.pose_stamp))
        if self._hooked:
            self._before_step(obs)
        u_ref, r_ref = self.outer.reference(eta=eta, nu=listed, goal=self.goal, t=t)
        if not (math.isfinite(u_ref) and math.isfinite(r_ref)):
            return self._safe(obs, "non-finite reference (measurement out of range)")
        ref = self._ref
        ref[0] = u_ref
        ref[1] = r_ref
        inner_out = self.inner.step(nu=self._smoothed(t, nu), nu_ref=ref, past=self._past())
        out = self._to_command(inner_out) if self._hooked else inner_out
        a0, a1 = out.tolist() if isinstance(out, np.ndarray) else (float(v) for v in out)
        if not (-1.0 <= a0 <= 1.0 and -1.0 <= a1 <= 1.0):  # (NaN too)
            if not (math.isfinite(a0) and math.isfinite(a1)):  # the inner loop changed nothing
                return self._safe(obs, "non-finite lifted state")
            a0, a1 = min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0)
        a = np.array([a0, a1])
        self._note(a0, a1)
        if self._hooked:
            self._after_command(nu=nu, inner_output=inner_out, command=a)
        u_err = listed[0] - u_ref
        r_err = listed[2] - r_ref
        self._tracking_error = math.hypot(u_err, r_err)
        # the status dict is made when asked for (status()), not every period
        self._status = (u_ref, r_ref, u_err, r_err, self._tracking_error, self.outer.mode,
                        self.outer.goal_distance)
        return a

    def note_command(self, a, *, replace_last: bool = False) -> None:
        """Record a command sent to the thrusters (for a model that carries past commands).

        The cascade records its own commands; a caller that sends something else (the
        supervisor's excitation) records it here, with ``replace_last`` if it overrides the
        command the cascade just returned.
        """
        a0, a1 = np.asarray(a, dtype=float).reshape(2).tolist()
        self._note(a0, a1, replace_last=replace_last)

    def _note(self, a0: float, a1: float, *, replace_last: bool = False) -> None:
        """:meth:`note_command` for two floats.

        The history is a ring of ``k`` commands stored twice, ``ring[j]`` and ``ring[j + k]``:
        the last ``k`` in time order are then the rows ``head .. head + k - 1`` (a view, no
        copy), and a new command overwrites the oldest one's two rows.
        """
        self._last_command = [a0, a1]
        k = self._k
        if k == 0:
            return
        ring = self._ring
        j = (self._head - 1) % k if replace_last else self._head
        ring[j, 0] = ring[j + k, 0] = a0
        ring[j, 1] = ring[j + k, 1] = a1
        if not replace_last:
            self._head = (j + 1) % k

    def lift(self, nu: np.ndarray) -> np.ndarray:
        """The lifted state the inner loop uses for ``nu`` (with the command history if the
        model carries past commands)."""
        return self._lift(np.asarray(nu, dtype=float))

    def _lift(self, nu: np.ndarray) -> np.ndarray:
        past = self._past()
        model = self.inner.model
        return model.lift(nu) if past is None else model.lift_with_history(nu, past)

    def _past(self) -> np.ndarray | None:
        """The commands the model in use carries in its lifted state, oldest first (None if it
        carries none)."""
        model = self.inner.model
        known, k = self._delay_of
        if model is not known:
            k = int(getattr(model, "input_delay_steps", 0) or 0)
            self._delay_of = (model, k)
        if k == 0:
            return None
        if self._k != k:
            self._resize_history(k)
        h = self._head
        return self._ring[h:h + k]

    def _new_history(self, k: int, last: np.ndarray | None = None) -> None:
        """A history of ``k`` commands: zeros, the newest ones ``last`` (oldest first) at its end."""
        h = np.zeros((k, 2))
        if last is not None and last.shape[0] and k:
            m = min(k, last.shape[0])
            h[k - m:] = last[last.shape[0] - m:]
        self._k, self._head = k, 0
        self._ring = np.concatenate([h, h])

    def _resize_history(self, k: int) -> None:
        old = self._ring[self._head:self._head + self._k]
        self._new_history(k, old)

    def _smoothed(self, t: float, nu: np.ndarray) -> np.ndarray:
        """The velocity the inner loop uses (``CascadeParams.velocity_lowpass_s``)."""
        tau = self.cascade_params.velocity_lowpass_s
        if tau <= 0.0:
            return nu
        dt = t - self._nu_f_t
        if self._nu_f is None or not (math.isfinite(dt) and dt > 0.0):
            self._nu_f = nu.copy()
        else:
            self._nu_f = self._nu_f + (1.0 - math.exp(-dt / tau)) * (nu - self._nu_f)
        self._nu_f_t = t
        return self._nu_f

    def restart_inner(self, *, bumpless: bool = False) -> None:
        """Restart the inner loop (its integrator was built on a vessel or model no longer in use).

        Parameters
        ----------
        bumpless : bool
            Start from the command last sent (:meth:`KoopmanLQR.reset` with ``command``): the
            thrusters do not jump. False: the integrator restarts at zero.
        """
        self.inner.reset(command=self._last_command if bumpless else None)

    def resume_if_failsafe(self, t: float) -> None:
        """Leave the failsafe (event ``"resume"``, integrator zeroed) if it is active."""
        if self._failsafe:
            self._failsafe = False
            self._nu_f = None
            self.restart_inner()
            self.pose_filter.reset()
            self._event(t, "resume", {})

    @property
    def tracking_error(self) -> float:
        """:math:`\\|(u, r) - (u_{ref}, r_{ref})\\|` of the last valid step (0 before any)."""
        return self._tracking_error

    def status(self) -> dict[str, Any]:
        """``u_ref`` (m/s), ``r_ref`` (rad/s), ``u_err``, ``r_err``, ``tracking_error``, ``mode``,
        ``d_g`` (m)."""
        s = self._status
        if isinstance(s, dict):
            return dict(s)
        u_ref, r_ref, u_err, r_err, tracking, mode, d_g = s
        return {"u_ref": u_ref, "r_ref": r_ref, "u_err": u_err, "r_err": r_err, "tracking_error": tracking,
                "mode": mode, "d_g": float(d_g)}

    # -- model management -----------------------------------------------------------------
    def set_model(self, model: LiftedLinearModel, *, t: float | None = None, version: str | None = None) -> bool:
        """Swap in a new model (re-solving the LQR); on failure keep the old one.

        Returns True if the model is in use; records ``"model_swap"`` or ``"riccati_failed"``.
        """
        t = self._last_t if t is None else float(t)
        try:
            self.inner.set_model(model)
        except RiccatiError as exc:
            self._event(t, "riccati_failed", {"reason": str(exc)})
            return False
        self._event(t, "model_swap", {"version": version if version is not None else "new"})
        self.note_reverse_authority()
        return True

    def note_reverse_authority(self) -> None:
        """Drive ahead only when the model in use gives the thrusters little astern thrust
        (outer-loop addition 13, ``OuterLoopParams.reverse_ratio_min``)."""
        self.outer.forward_only = self.inner.reverse_ratio < self.outer.params.reverse_ratio_min

    @property
    def failsafe(self) -> bool:
        """Whether the last command was the failsafe one."""
        return self._failsafe

    # -- hooks for subclasses -------------------------------------------------------------
    def _before_step(self, obs) -> None:
        """Called with a valid observation before the references are computed."""

    def _to_command(self, inner_output: np.ndarray) -> np.ndarray:
        """Map the inner loop's output to thruster commands (identity here)."""
        return inner_output

    def _after_command(self, *, nu: np.ndarray, inner_output: np.ndarray, command: np.ndarray) -> None:
        """Called with every command sent (also the failsafe one, with ``nu`` possibly NaN)."""

    # -- internals ------------------------------------------------------------------------
    def _safe(self, obs, problem: str) -> np.ndarray:
        a = np.zeros(2)
        if not self._failsafe:
            self._failsafe = True
            self._event(self._last_t, FAILSAFE, {"reason": problem})
        self.note_command(a)
        self._after_command(nu=np.full(3, np.nan), inner_output=a, command=a)
        self._status = {**self.status(), "u_ref": 0.0, "r_ref": 0.0, "mode": FAILSAFE}
        return a

    def _event(self, t: float, kind: str, detail: dict) -> None:
        self.events.append(Event(float(t), kind, dict(detail)))
