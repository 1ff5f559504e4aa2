"""A vessel model of your own, written without any part of the project's simulator.

A 4 m aluminium workboat with two outboards (430 kg), in the 3-DOF form of Fossen's handbook:
rigid-body and added mass, Coriolis, linear plus quadratic damping, outboards whose thrust is
quadratic in the throttle (weaker astern), a transport delay and a first-order lag, a steady
wind with gusts, and noisy GPS, compass and velocity. It follows the Plant contract
(``reset``, ``step``, ``truth``, ``control_dt``; see :mod:`c3d_asv.vessel.simulator`) and
nothing more: the project learns its nominal model from its own random walk and identifies its
delay from a step response. ``docs/examples/own_boat.toml`` runs it::

    PYTHONPATH=docs/examples c3d run docs/examples/own_boat.toml --controller c3d --out runs/own

With ``damaged=True`` the starboard outboard loses ``damage_loss`` of its thrust at
``damage_at_s`` (``change_times_s`` tells the metrics); the scenario's
``nominal_plant_kwargs = { damaged = false }`` gives the project the undamaged boat to learn.
"""

from __future__ import annotations

import math

import numpy as np

from c3d_asv.vessel.observation import Observation, Truth


class OwnBoat:
    """A twin-outboard workboat (all units SI: kg, m, s, N, rad).

    Parameters
    ----------
    wind_mps, wind_toward_deg : float
        Steady wind speed, m/s, and the direction it blows toward (ENU, from east), deg.
    gust_std_mps : float
        Standard deviation of the gusts (a first-order process of 3 s), m/s.
    damaged : bool
        Whether the starboard outboard loses thrust during the run.
    damage_at_s : float
        When, s.
    damage_loss : float
        Fraction of its thrust lost, in [0, 1].
    """

    control_dt = 0.1
    physics_dt = 0.01

    mass, izz = 430.0, 520.0
    added = (25.0, 35.0, 120.0)                  # surge, sway, yaw added mass (kg, kg, kg m^2)
    damping = (35.0, 220.0, 420.0)               # linear: N s/m, N s/m, N m s
    damping_quadratic = (45.0, 350.0, 200.0)     # quadratic: N s^2/m^2, N s^2/m^2, N m s^2
    engine_x, engine_y = -1.9, 0.65              # outboards' position, m (port at +y)
    forward_n, reverse_n = 300.0, 120.0          # thrust at full throttle ahead and astern, N
    input_delay, thrust_lag = 0.3, 0.25          # s
    wind_area = (0.9, 2.6)                       # frontal and lateral wind area coefficients, N/(m/s)^2

    def __init__(self, *, wind_mps: float = 2.5, wind_toward_deg: float = 20.0, gust_std_mps: float = 0.3,
                 damaged: bool = False, damage_at_s: float = 60.0, damage_loss: float = 0.4) -> None:
        if not 0.0 <= damage_loss <= 1.0:
            raise ValueError(f"damage_loss: must be in [0, 1], got {damage_loss!r}")
        self.wind_mps, self.wind_toward = float(wind_mps), math.radians(wind_toward_deg)
        self.gust_std = float(gust_std_mps)
        self.damaged, self.damage_at_s, self.damage_loss = bool(damaged), float(damage_at_s), float(damage_loss)
        self.change_times_s = [self.damage_at_s] if self.damaged else []
        # optional: names these dynamics, so the project keeps the boat's learning data on disk
        # (change the version whenever the equations below change)
        self.learning_key = (f"own_boat 1: wind {wind_mps:g} m/s toward {wind_toward_deg:g} deg, gusts "
                             f"{gust_std_mps:g}, damaged {self.damaged} at {damage_at_s:g} s by {damage_loss:g}")
        self.reset(seed=0)

    # -- Plant contract -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, initial_pose=(0.0, 0.0, 0.0)) -> Observation:
        self._rng = np.random.default_rng(seed)
        self.time = 0.0
        self._eta = np.array(initial_pose, dtype=float)
        self._nu = np.zeros(3)
        self._thrust = np.zeros(2)
        self._queue = [np.zeros(2)] * int(round(self.input_delay / self.physics_dt))
        self._gust = np.zeros(2)
        return self._measure()

    def step(self, command) -> Observation:
        a = np.clip(np.nan_to_num(np.asarray(command, dtype=float), nan=0.0), -1.0, 1.0)
        for _ in range(int(round(self.control_dt / self.physics_dt))):
            self._queue.append(a)
            self._advance(self._queue.pop(0))
        return self._measure()

    @property
    def truth(self) -> Truth:
        return Truth(t=self.time, eta=self._eta.copy(), nu=self._nu.copy(), thrust=self._thrust.copy())

    # -- the model ------------------------------------------------------------------------
    def _thrust_of(self, a: np.ndarray) -> np.ndarray:
        t = np.where(a >= 0.0, self.forward_n * a * a, -self.reverse_n * a * a)
        if self.damaged and self.time >= self.damage_at_s:
            t = t * np.array([1.0, 1.0 - self.damage_loss])
        return t

    def _advance(self, a: np.ndarray) -> None:
        dt = self.physics_dt
        self._thrust += (self._thrust_of(a) - self._thrust) * (dt / self.thrust_lag)
        u, v, r = self._nu
        psi = self._eta[2]
        # wind relative to the hull, with gusts (a first-order process)
        self._gust += -self._gust * dt / 3.0 + self.gust_std * math.sqrt(2.0 * dt / 3.0) * self._rng.standard_normal(2)
        w = self.wind_mps * np.array([math.cos(self.wind_toward), math.sin(self.wind_toward)]) + self._gust
        c, s = math.cos(psi), math.sin(psi)
        wu, wv = c * w[0] + s * w[1] - u, -s * w[0] + c * w[1] - v
        tau_wind = np.array([self.wind_area[0] * wu * abs(wu), self.wind_area[1] * wv * abs(wv), 0.0])
        port, stbd = self._thrust
        tau = np.array([port + stbd, 0.0, self.engine_y * (stbd - port)]) + tau_wind
        m = np.array([self.mass + self.added[0], self.mass + self.added[1], self.izz + self.added[2]])
        coriolis = np.array([-m[1] * v * r, m[0] * u * r, (m[1] - m[0]) * u * v])
        drag = np.array(self.damping) * self._nu + np.array(self.damping_quadratic) * np.abs(self._nu) * self._nu
        self._nu = self._nu + dt * (tau - coriolis - drag) / m
        u, v, r = self._nu
        self._eta = self._eta + dt * np.array([c * u - s * v, s * u + c * v, r])
        self.time += dt

    def _measure(self) -> Observation:
        noise = self._rng.standard_normal(6)
        eta = self._eta + noise[:3] * np.array([0.15, 0.15, 0.01])
        eta[2] = math.atan2(math.sin(eta[2]), math.cos(eta[2]))
        nu = self._nu + noise[3:] * np.array([0.02, 0.02, 0.005])
        t = round(self.time, 9)
        return Observation(t=t, eta=eta, nu=nu, pose_stamp=t, velocity_stamp=t)
