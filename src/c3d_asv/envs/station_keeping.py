"""``c3d_asv/StationKeeping-v0``: station keeping as a Gymnasium environment.

Action
    ``(a_port, a_starboard)`` in [-1, 1] (float32 Box).
Observation (float32 Box, 6 values, scaled to about [-1, 1])
    The *measured* pose error in the body frame and the measured velocity:
    ``(dx_body / 20 m, dy_body / 20 m, heading error / pi, u / 3 m/s, v / 3 m/s, r / 1 rad/s)``,
    clipped to [-1, 1]. ``dx_body, dy_body`` is the goal's position seen from the vessel.
Reward
    ``-(d + 0.75**d * e_h) * dt``: minus VRX's station-keeping pose error (true distance d, m;
    true heading error e_h, rad) integrated over the control period, so the return is minus
    the time integral of the VRX score.
Termination
    Never (station keeping has no terminal state); truncated at the scenario's duration.
Options for ``reset(options=...)``
    ``{"scenario": name-or-path}`` to switch scenario; the seed goes through ``seed=``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from c3d_asv.experiments.scenario import Scenario, load_scenario
from c3d_asv.vessel import wrap_angle

__all__ = ["StationKeepingEnv"]

_SCALE = np.array([20.0, 20.0, math.pi, 3.0, 3.0, 1.0])


class StationKeepingEnv(gym.Env):
    """Station keeping on the simulator (see module docstring for spaces and reward).

    Parameters
    ----------
    scenario : str or Scenario
        Built-in name, path, or a loaded :class:`~c3d_asv.experiments.scenario.Scenario`.
    render_mode : None
        Rendering is not provided.
    """

    metadata = {"render_modes": []}

    def __init__(self, *, scenario: str | Scenario = "nominal", render_mode: None = None) -> None:
        super().__init__()
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        self._set_scenario(scenario)

    def _set_scenario(self, scenario: str | Scenario) -> None:
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.plant = self.scenario.make_plant()
        self._max_steps = int(round(self.scenario.duration_s / self.plant.control_dt))

    def _observe(self, obs) -> np.ndarray:
        gx, gy, gpsi = self.scenario.goal
        x, y, psi = obs.eta
        c, s = math.cos(psi), math.sin(psi)
        dx, dy = gx - x, gy - y
        vec = np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(gpsi - psi), *obs.nu])
        vec = np.nan_to_num(vec / _SCALE, nan=0.0, posinf=1.0, neginf=-1.0)
        return np.clip(vec, -1.0, 1.0).astype(np.float32)

    def _reward(self) -> float:
        truth = self.plant.truth
        gx, gy, gpsi = self.scenario.goal
        d = math.hypot(truth.eta[0] - gx, truth.eta[1] - gy)
        e_h = math.pi - abs(abs(wrap_angle(gpsi - truth.eta[2])) - math.pi)
        return -(d + 0.75**d * e_h) * self.plant.control_dt

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and "scenario" in options:
            self._set_scenario(options["scenario"])
        plant_seed = int(self.np_random.integers(0, 2**31 - 1))
        obs = self.plant.reset(seed=plant_seed, initial_pose=self.scenario.initial_pose)
        self._steps = 0
        return self._observe(obs), {"t": obs.t}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        obs = self.plant.step(a)
        self._steps += 1
        truth = self.plant.truth
        info = {"t": obs.t, "true_eta": truth.eta, "true_nu": truth.nu}
        return self._observe(obs), float(self._reward()), False, self._steps >= self._max_steps, info
