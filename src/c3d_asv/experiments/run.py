"""One station-keeping run: a scenario, a controller, a seed -> metrics, log and figure.

The loop closes on the plant (the simulator or an external Plant), never on a learned model:

    obs = plant.reset(seed, initial_pose); controller.reset(goal)
    repeat: a = controller.command(obs); obs = plant.step(a)

A command that is not finite is replaced by zero thrust and counted in
``metrics["invalid_commands"]`` (the contract says it never happens; the count shows it).
"""

from __future__ import annotations

import csv
import io
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from c3d_asv.control.base import Controller, Event, press_manual_retrains
from c3d_asv.errors import ControllerFailedError, ScenarioError, SimulationDivergedError
from c3d_asv.experiments.metrics import compute_metrics
from c3d_asv.experiments.scenario import Scenario
from c3d_asv.experiments.figures import save_plan_view
from c3d_asv.io import atomic_write_json, atomic_write_text

__all__ = ["Episode", "RunResult", "run_scenario", "write_run", "plot_trajectory"]


@dataclass
class RunResult:
    """Everything a run produced.

    Attributes
    ----------
    metrics : dict
        See :func:`~c3d_asv.experiments.metrics.compute_metrics`, plus run facts.
    t : ndarray (K,)
        Times, s.
    true_eta, true_nu, meas_eta, meas_nu : ndarray (K, 3)
        True and measured pose and velocity.
    commands : ndarray (K, 2)
        Thruster commands applied from each time.
    status : list of dict
        The controller's status at each step.
    events : list of Event
    """

    metrics: dict
    t: np.ndarray
    true_eta: np.ndarray
    true_nu: np.ndarray
    meas_eta: np.ndarray
    meas_nu: np.ndarray
    commands: np.ndarray
    status: list[dict[str, Any]] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)


def run_scenario(
    scenario: Scenario,
    controller: Controller,
    *,
    seed: int,
    duration_s: float | None = None,
    plant=None,
) -> RunResult:
    """Run ``controller`` on ``scenario`` with ``seed`` and score it.

    Parameters
    ----------
    scenario : Scenario
    controller : Controller
    seed : int
        Seeds the plant's noise (the controller seeds itself).
    duration_s : float, optional
        Override of the scenario's duration, s (e.g. a quick mode).
    plant : Plant, optional
        A plant to use instead of ``scenario.make_plant()``.
    """
    episode = Episode(scenario, controller, seed=seed, duration_s=duration_s, plant=plant)
    for _ in range(episode.n_steps + 1):
        episode.step()
    return episode.finish()


class Episode:
    """One vessel's run, a control period at a time: what :func:`run_scenario` loops over, and
    what a fleet (:mod:`c3d_asv.fleet`) steps side by side.

    Parameters
    ----------
    scenario, controller, seed, duration_s, plant
        As for :func:`run_scenario`.

    Attributes
    ----------
    obs : Observation
        The latest measurement (the one the next :meth:`step` commands on).
    n_steps : int
        Control periods of the run; :meth:`step` is called ``n_steps + 1`` times (the last
        one records the final state and sends no command).
    """

    def __init__(self, scenario: Scenario, controller: Controller, *, seed: int,
                 duration_s: float | None = None, plant=None) -> None:
        self.scenario = scenario
        self.controller = controller
        self.seed = int(seed)
        self.plant = plant if plant is not None else scenario.make_plant()
        self.duration = scenario.duration_s if duration_s is None else float(duration_s)
        n = self.n_steps = int(round(self.duration / self.plant.control_dt))
        self.obs = self.plant.reset(seed=seed, initial_pose=scenario.initial_pose)
        controller.reset(goal=scenario.goal)
        self._manual = sorted(scenario.manual_retrain_s)
        self._t = np.empty(n + 1)
        self._te = np.empty((n + 1, 3))
        self._tn = np.empty((n + 1, 3))
        self._me = np.empty((n + 1, 3))
        self._mn = np.empty((n + 1, 3))
        self._cmds = np.zeros((n + 1, 2))
        self._status: list[dict[str, Any]] = []
        self._invalid = 0
        self._k = 0
        self._wall = 0.0

    @property
    def last_status(self) -> dict[str, Any]:
        """The controller's status after the last period's command (empty before the first)."""
        return self._status[-1] if self._status else {}

    def step(self) -> None:
        """Record this period, command on :attr:`obs` and (but for the last period) step the plant.

        A command that is not finite is replaced by zero thrust and counted."""
        k, obs, controller = self._k, self.obs, self.controller
        wall0 = time.perf_counter()
        truth = self.plant.truth
        self._t[k], self._te[k], self._tn[k], self._me[k], self._mn[k] = obs.t, truth.eta, truth.nu, obs.eta, obs.nu
        if not (np.isfinite(self._te[k]).all() and np.isfinite(self._tn[k]).all()):
            raise SimulationDivergedError(
                f"simulation: the vessel's true state is not finite at t = {float(obs.t):.2f} s (the physics step "
                f"cannot integrate this vessel's mass, inertia and damping: try a smaller [simulation] physics_dt_s; "
                f"or the plant diverged)")
        press_manual_retrains(controller, self._manual, t=obs.t)
        try:
            a = np.asarray(controller.command(obs), dtype=float)
            status = controller.status()
        except Exception as exc:  # a controller of one's own; the run cannot go on without its command
            raise ControllerFailedError(f"controller {getattr(controller, 'name', '?')}: failed at t = "
                                        f"{float(obs.t):.2f} s: {type(exc).__name__}: {exc}") from exc
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            self._invalid += 1
            a = np.zeros(2)
        self._cmds[k] = a
        self._status.append(status)
        if k < self.n_steps:
            self.obs = self.plant.step(a)
        self._k = k + 1
        self._wall += time.perf_counter() - wall0

    def finish(self) -> RunResult:
        """Close the controller (its background work) and score the run."""
        controller, scenario = self.controller, self.scenario
        close = getattr(controller, "close", None)
        if close is not None:
            close()
        events = list(controller.events)
        change_times = [c.time_s for c in scenario.changes]
        if scenario.plant_path is not None:
            change_times = _plant_change_times(self.plant, scenario.plant_path)
        metrics = compute_metrics(
            t=self._t, eta=self._te, goal=scenario.goal, events=events, change_times_s=change_times,
            reach_radius_m=scenario.metrics.reach_radius_m, window_s=scenario.metrics.window_s,
            commands=self._cmds,
        )
        metrics.update(
            scenario=scenario.name,
            controller=controller.name,
            seed=self.seed,
            duration_s=self.duration,
            wall_s=self._wall,
            invalid_commands=self._invalid,
            matched_filter_delay_s=self._matched_filter_delay(),
            events=[{"t": e.t, "kind": e.kind, "detail": e.detail} for e in events],
        )
        return RunResult(metrics, self._t, self._te, self._tn, self._me, self._mn, self._cmds,
                         self._status, events)

    def _matched_filter_delay(self) -> float | None:
        """How soon an ideal detector that knows the change could see it on this run's commands, s
        (:func:`~c3d_asv.detection.evaluation.matched_filter_reference`; None without a change during
        the run or for a plant of one's own; ``inf`` is None too)."""
        if self.scenario.plant_path is not None:
            return None
        from c3d_asv.detection.evaluation import matched_filter_reference

        k = self._k
        d = matched_filter_reference(scenario=self.scenario, seed=self.seed, commands=self._cmds[:k],
                                     true_nu=self._tn[:k], times=self._t[:k],
                                     weather_seed=getattr(self.plant, "weather_seed", None))
        return d if d is not None and math.isfinite(d) else None


def _log_csv(result: RunResult) -> str:
    keys: list[str] = []
    for s in result.status:
        for key in s:
            if key not in keys:
                keys.append(key)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["t", "x", "y", "psi", "u", "v", "r", "x_meas", "y_meas", "psi_meas", "u_meas", "v_meas",
                "r_meas", "a_port", "a_starboard", *keys])
    for k in range(len(result.t)):
        row = [result.t[k], *result.true_eta[k], *result.true_nu[k], *result.meas_eta[k], *result.meas_nu[k],
               *result.commands[k]]
        st = result.status[k] if k < len(result.status) else {}
        row += [st.get(key, "") for key in keys]
        w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
    return buf.getvalue()


def plot_trajectory(result: RunResult, *, goal, path: str | Path, title: str | None = None) -> Path:
    """Path, goal, the 2 m and 4 m circles, and change / detection / swap marks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    x, y = result.true_eta[:, 0], result.true_eta[:, 1]
    ax.plot(x, y, color="tab:blue", lw=1.2, label="path (true)")
    gx, gy, gpsi = goal
    for radius, colour in ((2.0, "tab:red"), (4.0, "tab:green")):
        ax.add_patch(plt.Circle((gx, gy), radius, fill=False, color=colour, ls="--", label=f"{radius:g} m"))
    ax.plot([gx], [gy], marker="*", color="k", ms=12, ls="none", label="goal")
    ax.arrow(gx, gy, 1.5 * math.cos(gpsi), 1.5 * math.sin(gpsi), width=0.05, color="k")
    ax.plot([x[0]], [y[0]], "ko", ms=5, label="start")

    def mark(times, marker, colour, label):
        idx = [int(np.searchsorted(result.t, tt)) for tt in times if tt <= result.t[-1]]
        idx = [min(i, len(x) - 1) for i in idx]
        if idx:
            ax.plot(x[idx], y[idx], marker, color=colour, ms=9, ls="none", label=label)

    mark(result.metrics.get("change_times_s", []), "X", "tab:orange", "change")
    mark(result.metrics.get("detection_times_s", []), "^", "tab:purple", "detection")
    mark(result.metrics.get("model_swaps_s", []), "s", "tab:brown", "model swap")
    return save_plan_view(fig, ax, path=path,
                          title=title or f"{result.metrics.get('scenario')} / {result.metrics.get('controller')}")


def write_run(result: RunResult, *, out_dir: str | Path, goal) -> Path:
    """Write ``metrics.json``, ``log.csv`` and ``trajectory.png`` into ``out_dir``.

    All three are made in a staging folder inside ``out_dir`` first and then renamed into
    place, ``metrics.json`` last: a run that cannot be written (a metric that is not finite, a
    figure that fails) leaves an earlier run in ``out_dir`` as it was.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=out))
    try:
        atomic_write_json(staging / "metrics.json", result.metrics)
        atomic_write_text(staging / "log.csv", _log_csv(result))
        plot_trajectory(result, goal=goal, path=staging / "trajectory.png")
        for name in ("log.csv", "trajectory.png", "metrics.json"):
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out


def _plant_change_times(plant, path: str) -> list[float]:
    """The times a plant of the user's own says it changes itself (its optional
    ``change_times_s``, s), for the metrics; none if it does not say."""
    times = getattr(plant, "change_times_s", ())
    try:
        out = sorted(float(t) for t in times)
    except (TypeError, ValueError):
        out = None
    if out is None or not all(math.isfinite(t) and t >= 0.0 for t in out):
        raise ScenarioError(f"vessel.plant: {path}.change_times_s must be a list of times >= 0 s, got {times!r}")
    return out
