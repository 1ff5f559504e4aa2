"""PID baseline: a distance PID and a heading PID mixed into differential thrust.

The paper's baseline ("PID", section III). Its structure mirrors the switched outer loop so the
comparison is about the inner control, not the strategy:

- far from the goal (``d_g >= d_switch``, with the same kind of hysteresis band): the heading
  PID turns the bow toward the goal, the distance PID drives the distance :math:`d_g` to zero,
  its output scaled by :math:`\\max(0, \\cos(\\psi - \\psi_c))^p` so the vessel turns before it
  drives;
- near the goal: the heading PID holds the goal heading :math:`\\psi_g`, the distance PID acts
  on the signed along-track distance :math:`s = (p_g - p)\\cdot(\\cos\\psi, \\sin\\psi)`
  (positive when the goal is ahead).

Both derivative terms act on the measurement (yaw rate for the heading, surge speed for the
distance) to avoid derivative kicks when the target switches. The outputs are mixed as

.. math:: a_{port} = s - w, \\qquad a_{stbd} = s + w

(a positive yaw command w turns counter-clockwise: the port thruster sits at +y), with yaw
priority: if ``|s| + |w| > 1`` the surge part is scaled down first. Integrators are clamped
and frozen while their output saturates (conditional integration).

Tuning (honest, on data that are never used for evaluation): ``benchmarks/tune_pid.py`` does a
coordinate search over the gains on the nominal simulator, on random goals, headings and
winds drawn from seeds 1000 and up (evaluation runs use the scenario seeds, below 1000), and
prints the best gains; the defaults below are its result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from c3d_asv.control.base import Event, checked_goal
from c3d_asv.control.cascade import CascadeParams
from c3d_asv.control.navigation import PoseFilter
from c3d_asv.control.outer import FAR, NEAR, DriftHold, approach_aim, detour_active, wrap_angle
from c3d_asv.errors import ScenarioError

__all__ = ["PIDParams", "PIDController"]


@dataclass(frozen=True)
class PIDParams:
    """Gains and limits of the PID baseline.

    Parameters
    ----------
    kp_d, ki_d, kd_d : float
        Distance PID: proportional (1/m), integral (1/(m s)), derivative on surge speed (s/m).
    kp_h, ki_h, kd_h : float
        Heading PID: proportional (1/rad), integral (1/(rad s)), derivative on yaw rate (s/rad).
    d_switch : float
        Distance below which the near-goal targets are used, m.
    hysteresis : float
        The far targets come back at ``d_switch + hysteresis``, m.
    surge_max : float
        Limit of the surge part of the command (0..1].
    turn_power : float
        Far mode: the distance PID's output is scaled by ``max(0, cos(heading error))**turn_power``.
    yaw_max : float
        Limit of the yaw part of the command (0..1].
    i_limit_d, i_limit_h : float
        Clamp of the integrator states, m s and rad s.
    control_dt : float
        Control period, s (the integrators integrate error times this).
    approach_lookahead_m, approach_direct_m : float
        The far-mode aim point of the cascade's outer loop (0: the goal itself), m; see
        :func:`c3d_asv.control.outer.approach_aim`.
    approach_detour_m : float
        Lateral clearance of the detour round to the goal line of a far start that is not
        behind the goal, as ``OuterLoopParams.approach_detour_m`` (0: off), m.
    upwind_time_s, upwind_max_m : float
        The upwind hold point of the cascade's outer loop (``OuterLoopParams.upwind_time_s``,
        ``upwind_max_m``; :class:`c3d_asv.control.outer.DriftHold`), s and m (0 s: the goal).
    """

    kp_d: float = 0.5
    ki_d: float = 0.01
    kd_d: float = 3.0
    kp_h: float = 0.8
    ki_h: float = 0.02
    kd_h: float = 1.0
    d_switch: float = 2.0
    hysteresis: float = 0.5
    surge_max: float = 0.4
    turn_power: float = 16.0
    yaw_max: float = 0.8
    i_limit_d: float = 10.0
    i_limit_h: float = 5.0
    control_dt: float = 0.1
    approach_lookahead_m: float = 3.0
    approach_direct_m: float = 8.0
    approach_detour_m: float = 0.0
    upwind_time_s: float = 0.0
    upwind_max_m: float = 0.75

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"pid.{name}: must be a finite number, got {value!r}")
            if value < 0.0:
                raise ScenarioError(f"pid.{name}: must be >= 0, got {value!r}")
        for name in ("d_switch", "control_dt", "surge_max", "yaw_max"):
            if getattr(self, name) <= 0.0:
                raise ScenarioError(f"pid.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("surge_max", "yaw_max"):
            if getattr(self, name) > 1.0:
                raise ScenarioError(f"pid.{name}: must be <= 1, got {getattr(self, name)!r}")


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class PIDController:
    """Distance and heading PIDs mixed into differential thrust (a Controller).

    Parameters
    ----------
    params : PIDParams
        Gains and limits.
    cascade : CascadeParams
        Failsafe settings (the same rules as the cascade: invalid or stale data -> zero thrust).
    name : str
        Name in the run log.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.vessel.observation import Observation
    >>> pid = PIDController(params=PIDParams())
    >>> pid.reset(goal=(20.0, 0.0, 0.0))
    >>> a = pid.command(Observation(0.0, np.zeros(3), np.zeros(3), 0.0, 0.0))
    >>> bool(a[0] > 0 and a[1] > 0 and abs(a[0] - a[1]) < 1e-12)  # goal dead ahead
    True
    """

    def __init__(self, *, params: PIDParams = PIDParams(), cascade: CascadeParams = CascadeParams(),
                 name: str = "pid") -> None:
        if not isinstance(params, PIDParams):
            raise ScenarioError(f"pid: expected PIDParams, got {type(params).__name__}")
        self.params = params
        self.cascade_params = cascade
        self.pose_filter = PoseFilter(params=cascade.pose_filter)
        self.name = name
        self.events: list[Event] = []
        self.reset(goal=(0.0, 0.0, 0.0))

    def reset(self, *, goal) -> None:
        """Start a run toward ``goal = (x_g m, y_g m, psi_g rad)``."""
        self.goal = checked_goal(goal)
        self.events = []
        self._mode: str | None = None
        self._detour = False
        self._i_d = 0.0
        self._i_h = 0.0
        self._failsafe = False
        self._last_t = 0.0
        self._drift = DriftHold(time_s=self.params.upwind_time_s, max_m=self.params.upwind_max_m)
        self._hold_offset = 0.0
        self.pose_filter.reset()
        self._status: dict[str, Any] = {"mode": "idle", "d_g": float("nan"), "e_d": 0.0, "e_h": 0.0,
                                        "surge": 0.0, "yaw": 0.0}

    def set_goal(self, *, goal) -> None:
        """Go to ``goal = (x_g m, y_g m, psi_g rad)`` mid-run: the mode and both integrators
        start anew, the drift estimate is kept."""
        self.goal = checked_goal(goal)
        self._mode = None
        self._detour = False
        self._i_d = self._i_h = 0.0
        self._hold_offset = 0.0

    def command(self, obs) -> np.ndarray:
        """``(a_port, a_starboard)`` in [-1, 1]; zero thrust on invalid measurements."""
        if math.isfinite(float(obs.t)):
            self._last_t = float(obs.t)
        problem = self.cascade_params.problem(obs)
        if problem is not None:
            if not self._failsafe:
                self._failsafe = True
                self.events.append(Event(self._last_t, "failsafe", {"reason": problem}))
            self._status = {**self._status, "mode": "failsafe", "surge": 0.0, "yaw": 0.0}
            return np.zeros(2)
        if self._failsafe:
            self._failsafe = False
            self._i_d = self._i_h = 0.0
            self.pose_filter.reset()
            self.events.append(Event(self._last_t, "resume", {}))
        p = self.params
        x, y, psi = self.pose_filter.update(t=float(obs.t), eta=obs.eta, nu=obs.nu, pose_stamp=float(obs.pose_stamp))
        u, r = float(obs.nu[0]), float(obs.nu[2])
        goal = self.goal
        if p.upwind_time_s > 0.0:                    # the hold point upwind of the goal
            self._drift.update(t=float(obs.t), psi=psi, nu=obs.nu, goal=goal, use=self._mode == NEAR)
            if self._mode != NEAR:
                self._hold_offset = self._drift.offset_m()
            goal = DriftHold.point(goal, self._hold_offset)
        gx, gy, gpsi = goal
        dx, dy = gx - x, gy - y
        d = math.hypot(dx, dy)
        if not math.isfinite(d):
            return np.zeros(2)
        previous = self._mode
        if self._mode is None:
            self._mode = NEAR if d < p.d_switch else FAR
        elif self._mode == FAR and d < p.d_switch:
            self._mode = NEAR
            self._i_d = 0.0
        elif self._mode == NEAR and d >= p.d_switch + p.hysteresis:
            self._mode = FAR
            self._i_d = 0.0
        entering_far = self._mode == FAR and previous != FAR
        if entering_far or self._detour:
            self._detour = detour_active(self._detour, entering_far=entering_far, far=self._mode == FAR,
                                         eta=(x, y, psi), goal=goal,
                                         detour_m=p.approach_detour_m if p.approach_detour_m > 0.0 else math.inf,
                                         direct_m=p.approach_direct_m)
        c, s = math.cos(psi), math.sin(psi)
        along = dx * c + dy * s                      # signed distance to the goal along the bow
        if self._mode == FAR:
            if p.approach_lookahead_m > 0.0:         # steer to the aim point, drive on the distance
                ax, ay, _ = approach_aim(eta=(x, y, psi), goal=goal, lookahead_m=p.approach_lookahead_m,
                                         direct_m=p.approach_direct_m,
                                         detour_m=p.approach_detour_m if self._detour else math.inf)
                dx, dy = ax - x, ay - y
                along = dx * c + dy * s
            d_aim = math.hypot(dx, dy)
            e_h = wrap_angle(math.atan2(dy, dx) - psi)
            e_d = d_aim
            scale = max(0.0, along / d_aim) ** p.turn_power if d_aim > 0.0 else 0.0
        else:
            e_h = wrap_angle(gpsi - psi)
            e_d = along
            scale = 1.0
        dt = p.control_dt
        yaw_raw = p.kp_h * e_h + p.ki_h * self._i_h - p.kd_h * r
        yaw = _clip(yaw_raw, -p.yaw_max, p.yaw_max)
        surge_raw = scale * (p.kp_d * e_d + p.ki_d * self._i_d) - p.kd_d * u
        surge = _clip(surge_raw, -p.surge_max, p.surge_max)
        room = max(0.0, 1.0 - abs(yaw))
        surge = _clip(surge, -room, room)
        # conditional integration: freeze an integrator whose output is saturated the same way
        if not (yaw != yaw_raw and e_h * yaw_raw > 0.0):
            self._i_h = _clip(self._i_h + e_h * dt, -p.i_limit_h, p.i_limit_h)
        if not (surge != surge_raw and e_d * surge_raw > 0.0):
            self._i_d = _clip(self._i_d + e_d * dt, -p.i_limit_d, p.i_limit_d)
        a = np.array([_clip(surge - yaw, -1.0, 1.0), _clip(surge + yaw, -1.0, 1.0)])
        self._status = {"mode": self._mode, "d_g": d, "e_d": e_d, "e_h": e_h, "surge": surge, "yaw": yaw}
        return a

    def status(self) -> dict[str, Any]:
        """``mode``, ``d_g`` (m), ``e_d`` (m), ``e_h`` (rad), ``surge``, ``yaw`` (command parts)."""
        return dict(self._status)
