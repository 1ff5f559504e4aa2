"""The simulator: the Plant that C3D learns and controls.

The Plant contract (any vessel model, inside or outside this project, can follow it):

- ``reset(*, seed, initial_pose) -> Observation``
- ``step(command) -> Observation``: apply ``(a_port, a_starboard)`` in [-1, 1] for one control
  period and return the measurement at its end;
- ``truth -> Truth``: the true state, for metrics only;
- ``control_dt``: the control period, s; ``time``: the current time, s;
- optional: ``input_delay_s`` (the transport delay of the commands, s; else the project
  identifies it from a step response) and ``change_times_s`` (the times the plant changes
  itself during a run, s, for the metrics' detection delays and false alarms).

A plant with ``base_params`` (this simulator) is described by its parameters; any other is
learnt from itself: its own random walk trains the nominal model and the detector is
calibrated on its own closed-loop runs (:func:`c3d_asv.control.supervisor.plant_nominal_model`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from c3d_asv.errors import CommandError, ScenarioError
from c3d_asv.vessel.changes import Configuration, TimedChange, pack
from c3d_asv.vessel.dynamics import STATE_SIZE, advance_batch, advance_packed, measure
from c3d_asv.vessel.environment import Environment
from c3d_asv.vessel.observation import Observation, Truth
from c3d_asv.vessel.params import VesselParams, wamv16
from c3d_asv.vessel.sensors import SensorConfig, SensorFault

__all__ = ["Simulator", "BatchSimulator", "AppliedChange", "Plant"]

_BLOCK = 512  # control steps of random numbers drawn at once


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi], rad."""
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True)
class AppliedChange:
    """A timed change as it was applied: its time, s, and the change itself."""

    t: float
    change: TimedChange


class Plant:  # documentation of the contract; Simulator follows it
    """Protocol-like base documenting the Plant contract (see module docstring)."""

    control_dt: float

    def reset(self, *, seed: int | None = None, initial_pose: Sequence[float] = (0.0, 0.0, 0.0)) -> Observation:
        raise NotImplementedError

    def step(self, command: Sequence[float]) -> Observation:
        raise NotImplementedError

    @property
    def truth(self) -> Truth:
        raise NotImplementedError


def _steps(name: str, physics_dt: float, control_dt: float) -> int:
    for label, value in (("simulation.physics_dt_s", physics_dt), ("simulation.control_dt_s", control_dt)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ScenarioError(f"{label}: must be a number > 0, got {value!r}")
    n = control_dt / physics_dt
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ScenarioError(f"{name}: control_dt_s must be a whole multiple of physics_dt_s")
    return int(round(n))


class Simulator(Plant):
    """A twin-thruster vessel in Fossen's 3-DOF model, RK4 at ``physics_dt``.

    Parameters
    ----------
    params : VesselParams, optional
        The vessel (default :func:`~c3d_asv.vessel.params.wamv16`).
    physics_dt : float
        Integration step, s (default 0.01, i.e. 100 Hz).
    control_dt : float
        Control period, s (default 0.1); a whole multiple of ``physics_dt``.
    environment : Environment, optional
        Wind, wave drift, current.
    sensors : SensorConfig, optional
        Noise and rates (default: the paper's noise, a sample every control step).
    changes : sequence of TimedChange
        Applied at their times (see :mod:`c3d_asv.vessel.changes`).
    faults : sequence of SensorFault
        Sensor faults (see :mod:`c3d_asv.vessel.sensors`).
    weather_seed : int, optional
        Draw the gusts and the current's wander from a stream of their own, seeded by this
        (and independent of every ``reset`` seed), so that vessels given the same weather seed
        feel the same weather at the same time (a fleet in one stretch of water). None (the
        default): one stream, seeded at ``reset``, for the weather and the sensor noise.

    Examples
    --------
    >>> sim = Simulator()
    >>> obs = sim.reset(seed=1)
    >>> for _ in range(600):
    ...     obs = sim.step((1.0, 1.0))
    >>> round(float(sim.truth.nu[0]), 2)  # steady surge under 2 x 242.67 N, m/s
    2.26
    """

    def __init__(
        self,
        *,
        params: VesselParams | None = None,
        physics_dt: float = 0.01,
        control_dt: float = 0.1,
        environment: Environment | None = None,
        sensors: SensorConfig | None = None,
        changes: Sequence[TimedChange] = (),
        faults: Sequence[SensorFault] = (),
        weather_seed: int | None = None,
    ) -> None:
        self.base_params = params if params is not None else wamv16()
        if weather_seed is not None and (isinstance(weather_seed, bool) or not isinstance(weather_seed, int)
                                         or weather_seed < 0):
            raise ScenarioError(f"weather_seed: must be an integer >= 0, got {weather_seed!r}")
        self.weather_seed = weather_seed
        self.physics_dt = float(physics_dt)
        self.control_dt = float(control_dt)
        self.n_sub = _steps("simulation", self.physics_dt, self.control_dt)
        self.environment = environment if environment is not None else Environment()
        self.sensors = sensors if sensors is not None else SensorConfig()
        self.changes = tuple(sorted(changes, key=lambda c: c.time_s))
        self.faults = tuple(faults)
        self.delay_steps = int(round(self.base_params.input_delay_s / self.physics_dt))
        self._g = self.base_params.curve.as_array()
        self._wave = self.environment.waves.force(length_m=self.base_params.waterline_length)
        self.reset(seed=None)

    # -- contract ---------------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | None = None,
        initial_pose: Sequence[float] = (0.0, 0.0, 0.0),
        initial_velocity: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> Observation:
        """Start a run at ``initial_pose`` (x m, y m, psi rad); returns the first measurement."""
        pose = np.asarray(initial_pose, dtype=float)
        vel = np.asarray(initial_velocity, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ScenarioError("initial.pose: must be three finite numbers (x m, y m, heading)")
        if vel.shape != (3,) or not np.all(np.isfinite(vel)):
            raise ScenarioError("initial.velocity: must be three finite numbers (u, v, r)")
        self._rng = np.random.default_rng(seed)
        # the weather's own stream: SeedSequence([weather_seed, 1]) never equals a plain seed's
        self._weather_rng = (None if self.weather_seed is None
                             else np.random.default_rng(np.random.SeedSequence([self.weather_seed, 1])))
        self._state = np.zeros(STATE_SIZE)
        self._state[0:3] = pose
        self._state[3:6] = vel
        self._ring = np.zeros((self.delay_steps + 1, 2))
        self._ipar = np.array([0, self.delay_steps, self.n_sub], dtype=np.int64)
        self._t = 0.0
        self._k = 0
        self._config = Configuration()
        self._packed = pack(self.base_params, self._config)
        self._pending = list(self.changes)
        self.applied: list[AppliedChange] = []
        cur = self.environment.current
        self._current_mean = np.array(cur.mean())
        self._current_var = np.zeros(2)
        self._current = self._current_mean.copy()
        self._block_i = _BLOCK
        w = self.environment.wind
        self._env = np.array([self.physics_dt, w.speed_mps, math.radians(w.direction_deg), w.gust_std_mps,
                              w.gust_tau_s, self._wave[0], self._wave[1], *self._current])
        sc = self.sensors
        self._std = np.array([sc.position_std_m, sc.heading_std_rad, sc.velocity_std_mps, sc.yaw_rate_std_radps])
        self._every_step = sc.pose_rate_hz is None and sc.velocity_rate_hz is None and not self.faults
        self._last_eta = np.full(3, np.nan)
        self._last_nu = np.full(3, np.nan)
        self._pose_stamp = -math.inf
        self._vel_stamp = -math.inf
        self._next_pose = 0.0
        self._next_vel = 0.0
        self._held_store: dict = {}
        self._obs = self._measure()
        return self._obs

    def step(self, command: Sequence[float]) -> Observation:
        """Apply ``(a_port, a_starboard)`` for one control period; returns the new measurement.

        Raises
        ------
        CommandError
            If the command is not two finite numbers. Finite values outside [-1, 1] are clipped.
        """
        a = np.array(command, dtype=float)
        if a.shape != (2,):
            raise CommandError(f"command: expected (a_port, a_starboard), got shape {a.shape}")
        if not (math.isfinite(a[0]) and math.isfinite(a[1])):
            raise CommandError(f"command: must be finite, got {a.tolist()}")
        while self._pending and self._pending[0].time_s <= self._t + 1e-9:
            change = self._pending.pop(0)
            self._config = change.apply(self._config)
            self._packed = pack(self.base_params, self._config)
            self.applied.append(AppliedChange(self._t, change))
        if self._block_i >= _BLOCK:
            self._draw_block()
        i = self._block_i
        self._block_i += 1
        cur = self.environment.current
        if cur.variation_std_mps > 0.0:
            phi = math.exp(-self.control_dt / cur.variation_tau_s)
            self._current_var = phi * self._current_var + cur.variation_std_mps * math.sqrt(1 - phi * phi) * self._cur_noise[i]
            self._current = self._current_mean + self._current_var
        env = self._env
        if cur.variation_std_mps > 0.0:
            env[7], env[8] = self._current
        a[0] = min(max(a[0], -1.0), 1.0)
        a[1] = min(max(a[1], -1.0), 1.0)
        advance_packed(self._state, self._ring, self._ipar, a, self._packed, self._g, env,
                       self._gust_noise[i])
        self._k += 1
        self._t = self._k * self.control_dt
        self._obs = self._measure()
        return self._obs

    @property
    def truth(self) -> Truth:
        """The true state now (copies)."""
        s = self._state
        return Truth(self._t, s[0:3].copy(), s[3:6].copy(), self.thrust)

    # -- extras -----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Current simulated time, s."""
        return self._t

    @property
    def observation(self) -> Observation:
        """The last measurement."""
        return self._obs

    @property
    def configuration(self) -> Configuration:
        """The current hardware configuration (after the changes applied so far)."""
        return self._config

    @property
    def params(self) -> VesselParams:
        """Effective parameters now: added loads folded into mass, CoG and inertia, hull-drag
        factors into the damping (:meth:`Configuration.effective`)."""
        return self._config.effective(self.base_params)

    @property
    def thrust(self) -> np.ndarray:
        """Delivered thrust per side after efficiency and trim, N (along the thruster axis)."""
        scale = np.array(self._config.efficiency) * np.cos(self._config.trim_rad)
        return self._state[6:8] * scale

    @property
    def current(self) -> np.ndarray:
        """Current velocity now, world frame (east, north), m/s."""
        return self._current.copy()

    # -- internals --------------------------------------------------------------------------
    def _draw_block(self) -> None:
        rng = self._rng
        weather = rng if self._weather_rng is None else self._weather_rng
        self._gust_noise = weather.standard_normal((_BLOCK, self.n_sub))
        self._sensor_noise = rng.standard_normal((_BLOCK, 6))
        self._cur_noise = weather.standard_normal((_BLOCK, 2))
        self._block_i = 0

    def _measure(self) -> Observation:
        t = self._t
        s = self._state
        sc = self.sensors
        if self._block_i >= _BLOCK:
            self._draw_block()
        n = self._sensor_noise[self._block_i]
        if self._every_step:
            out = np.empty(6)
            measure(s, n, self._std, out)
            return Observation(t, out[0:3], out[3:6], t, t)
        eps = 1e-9
        if sc.pose_rate_hz is None or t + eps >= self._next_pose:
            self._last_eta = np.array([
                s[0] + sc.position_std_m * n[0],
                s[1] + sc.position_std_m * n[1],
                wrap_angle(s[2] + sc.heading_std_rad * n[2]),
            ])
            self._pose_stamp = t
            if sc.pose_rate_hz is not None:
                self._next_pose += 1.0 / sc.pose_rate_hz
        if sc.velocity_rate_hz is None or t + eps >= self._next_vel:
            self._last_nu = np.array([
                s[3] + sc.velocity_std_mps * n[3],
                s[4] + sc.velocity_std_mps * n[4],
                s[5] + sc.yaw_rate_std_radps * n[5],
            ])
            self._vel_stamp = t
            if sc.velocity_rate_hz is not None:
                self._next_vel += 1.0 / sc.velocity_rate_hz
        eta, nu, ps, vs = self._last_eta, self._last_nu, self._pose_stamp, self._vel_stamp
        if self.faults:
            eta, nu, ps, vs = self._apply_faults(t, eta, nu, ps, vs)
        return Observation(t, eta, nu, ps, vs)

    def _apply_faults(self, t, eta, nu, ps, vs):
        eta = eta.copy()
        nu = nu.copy()
        for f in self.faults:
            if not f.active(t, step_s=self.control_dt):
                continue
            for channel in ("pose", "velocity"):
                if not f.affects(channel):
                    continue
                value = eta if channel == "pose" else nu
                if f.kind == "dropout":
                    held, stamp = self._held_store.get(channel, (value.copy(), ps if channel == "pose" else vs))
                    self._held_store[channel] = (held, stamp)
                    value[:] = held
                    if channel == "pose":
                        ps = stamp
                    else:
                        vs = stamp
                elif f.kind == "freeze":
                    held, _ = self._held_store.get(channel, (value.copy(), t))
                    self._held_store[channel] = (held, t)
                    value[:] = held
                elif f.kind == "nan":
                    value[:] = np.nan
                elif f.kind == "inf":
                    value[:] = np.inf
                elif f.kind in ("jump", "outlier"):
                    if channel == "pose":
                        value[0] += f.magnitude * math.cos(math.pi / 8)
                        value[1] += f.magnitude * math.sin(math.pi / 8)
                    else:
                        value[0] += f.magnitude
                elif f.kind == "heading_wrap" and channel == "pose":
                    value[2] = value[2] % (2 * math.pi)
        # a fault that ended releases what it held
        for channel in list(self._held_store):
            if not any(f.active(t, step_s=self.control_dt) and f.affects(channel) and f.kind in ("dropout", "freeze")
                       for f in self.faults):
                del self._held_store[channel]
        return eta, nu, ps, vs


class BatchSimulator:
    """Many vessels stepped together (for studies and benchmarks); truth only, no sensors.

    Parameters
    ----------
    n : int
        Number of vessels.
    params : VesselParams, optional
        Shared vessel parameters.
    physics_dt, control_dt : float
        As for :class:`Simulator`.
    environment : Environment, optional
        Shared environment.
    """

    def __init__(self, *, n: int, params: VesselParams | None = None, physics_dt: float = 0.01,
                 control_dt: float = 0.1, environment: Environment | None = None) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ScenarioError(f"n: must be an integer >= 1, got {n!r}")
        self.params = params if params is not None else wamv16()
        self.physics_dt = float(physics_dt)
        self.control_dt = float(control_dt)
        self.n_sub = _steps("simulation", self.physics_dt, self.control_dt)
        self.environment = environment if environment is not None else Environment()
        self.delay_steps = int(round(self.params.input_delay_s / self.physics_dt))
        self._g = self.params.curve.as_array()
        self.n = n
        self.reset(seed=None)

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """All vessels at rest at the origin; returns the (n, 9) state array."""
        self._rng = np.random.default_rng(seed)
        self.states = np.zeros((self.n, STATE_SIZE))
        self._rings = np.zeros((self.n, self.delay_steps + 1, 2))
        self._ring_pos = np.zeros(self.n, dtype=np.int64)
        self._packed = np.tile(pack(self.params, Configuration()), (self.n, 1))
        return self.states

    def step(self, commands: np.ndarray) -> np.ndarray:
        """Advance every vessel one control period with ``commands`` (n, 2)."""
        cmds = np.asarray(commands, dtype=float)
        if cmds.shape != (self.n, 2) or not np.all(np.isfinite(cmds)):
            raise CommandError(f"commands: expected finite array of shape ({self.n}, 2)")
        w = self.environment.wind
        wave = self.environment.waves.force(length_m=self.params.waterline_length)
        cur = self.environment.current.mean()
        noise = self._rng.standard_normal((self.n, self.n_sub)) if w.gust_std_mps > 0 else np.zeros((self.n, self.n_sub))
        advance_batch(self.states, self._rings, self._ring_pos, self.delay_steps, np.clip(cmds, -1, 1),
                      self.n_sub, self.physics_dt, self._packed, self._g, w.speed_mps,
                      math.radians(w.direction_deg), w.gust_std_mps, w.gust_tau_s, noise,
                      wave[0], wave[1], cur[0], cur[1])
        return self.states
