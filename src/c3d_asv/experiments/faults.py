"""Sensor-fault campaign: what the station-keeping controllers do when the sensors misbehave.

Each case adds one :class:`~c3d_asv.vessel.sensors.SensorFault` (dropout, NaN, inf, freeze,
jump, heading wrap or a single outlier, on the pose, the velocity or both sensors) to a
scenario, runs a controller in closed loop on the simulator and compares the run with the
same run (same seed) without the fault. The fault starts while the vessel keeps station
(by default at half the scenario's duration); the run ends ``recovery_s`` after the fault.

Measured per run (distance error = true horizontal distance to the goal, m):

- ``during_max_m`` / ``during_mean_m``: over the fault ``[start, end]`` (one control period
  for an outlier), and ``baseline_during_max_m`` for the fault-free run;
- ``after_max_m`` / ``after_mean_m`` over ``(end, end + recovery_s]`` (and the baseline's
  ``baseline_after_max_m``), ``final_m`` at the end;
- ``recovered_s``: time after the fault until the distance error stays within
  ``max(reach_radius_m, baseline_after_max_m) + recovery_margin_m`` (default 0.5 m) for the
  rest of the run (None: not within the window);
- ``nonfinite_commands``: commands that were NaN/inf (the controller contract says 0);
- ``max_data_age_s``: longest time without a valid sample (finite values; age by the
  samples' stamps); ``thrust_while_stale``: control steps at which the newest valid sample
  was older than the controller's limit (``stale_after_s``; for the pose alone the longer
  ``dead_reckoning_s``, while the velocity is fresh) and the command was not zero thrust
  (should be 0);
  ``zero_thrust_age_s``: age of the newest valid sample at the first zero-thrust command
  of the fault (None if the controller never went to zero thrust);
- ``failsafe`` / ``resumed_after_s``: whether the controller logged a ``failsafe`` event
  and how long after the fault it logged ``resume``;
- ``detections``: change point alarms acted upon during ``[start, end + recovery_s]``;
  ``retrain``: whether an excitation / retrain was started (``baseline_retrain``: in the
  fault-free run, same window); ``retrain_accepted``: outcome of the last retrain that
  finished in the window (None: none finished).

Nothing here depends on a particular scenario: the fault time, the windows and the
thresholds follow the scenario's duration, control period and metric settings.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel.sensors import SensorFault

__all__ = [
    "FaultCase",
    "FaultOutcome",
    "controller_limits",
    "default_cases",
    "measure_fault",
    "run_fault_case",
    "run_campaign",
    "summarise",
    "markdown_table",
]


@dataclass(frozen=True)
class FaultCase:
    """One fault of the campaign.

    Parameters
    ----------
    name : str
        Short identifier (``"pose_dropout_5s"``).
    fault : SensorFault
        The fault, with its start time, s.
    summary : str
        What it models, for tables.
    """

    name: str
    fault: SensorFault
    summary: str = ""

    @property
    def end_s(self) -> float:
        """End of the fault, s (an outlier ends where it starts; :func:`measure_fault` gives
        it one control period)."""
        f = self.fault
        return f.start_s if f.kind == "outlier" else f.start_s + f.duration_s


def default_cases(*, start_s: float, jump_m: float = 10.0, outlier_m: float = 10.0) -> tuple[FaultCase, ...]:
    """The standard faults: dropouts, NaN, inf, freezes, GPS jump, heading wrap, outliers.

    Parameters
    ----------
    start_s : float
        When every fault starts, s.
    jump_m : float
        Size of the GPS jump, m.
    outlier_m : float
        Size of a single pose outlier, m (a velocity outlier is ``outlier_m`` m/s).
    """
    s = float(start_s)

    def case(name: str, kind: str, channel: str, duration: float, summary: str, magnitude: float = 10.0):
        return FaultCase(name, SensorFault(kind=kind, channel=channel, start_s=s, duration_s=duration,
                                           magnitude=magnitude), summary)

    return (
        case("pose_dropout_0.3s", "dropout", "pose", 0.3, "GPS fix lost for 0.3 s (shorter than the stale limit)"),
        case("pose_dropout_5s", "dropout", "pose", 5.0, "GPS fix lost for 5 s"),
        case("pose_dropout_30s", "dropout", "pose", 30.0, "GPS fix lost for 30 s"),
        case("velocity_dropout_5s", "dropout", "velocity", 5.0, "velocity sensor silent for 5 s"),
        case("all_dropout_5s", "dropout", "all", 5.0, "every sensor silent for 5 s"),
        case("pose_nan_5s", "nan", "pose", 5.0, "pose reported as NaN for 5 s"),
        case("velocity_nan_5s", "nan", "velocity", 5.0, "velocity reported as NaN for 5 s"),
        case("all_inf_5s", "inf", "all", 5.0, "every value reported as +inf for 5 s"),
        case("pose_freeze_5s", "freeze", "pose", 5.0, "pose repeated with fresh stamps for 5 s (stuck driver)"),
        case("velocity_freeze_5s", "freeze", "velocity", 5.0, "velocity repeated with fresh stamps for 5 s"),
        case(f"pose_jump_{jump_m:g}m_10s", "jump", "pose", 10.0, f"GPS jump of {jump_m:g} m for 10 s", jump_m),
        case("velocity_jump_1mps_5s", "jump", "velocity", 5.0, "surge offset by 1 m/s for 5 s", 1.0),
        case("heading_wrap_30s", "heading_wrap", "pose", 30.0, "heading reported in [0, 2 pi) for 30 s"),
        case(f"pose_outlier_{outlier_m:g}m", "outlier", "pose", 0.0, f"one pose sample off by {outlier_m:g} m",
             outlier_m),
        case(f"velocity_outlier_{outlier_m:g}mps", "outlier", "velocity", 0.0,
             f"one surge sample off by {outlier_m:g} m/s", outlier_m),
    )


@dataclass(frozen=True)
class FaultOutcome:
    """What one faulty run did (see the module docstring for every field)."""

    case: str
    controller: str
    seed: int
    kind: str
    channel: str
    start_s: float
    duration_s: float
    magnitude: float
    baseline_during_max_m: float
    during_max_m: float
    during_mean_m: float
    baseline_after_max_m: float
    after_max_m: float
    after_mean_m: float
    final_m: float
    recovered_s: float | None
    nonfinite_commands: int
    max_data_age_s: float
    thrust_while_stale: int
    zero_thrust_age_s: float | None
    failsafe: bool
    resumed_after_s: float | None
    detections: int
    retrain: bool
    baseline_retrain: bool | None
    retrain_accepted: bool | None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (floats rounded to 1 mm / 1 ms)."""
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, float):
                out[k] = round(v, 3) if math.isfinite(v) else None
        return out


class _Recorder:
    """A Plant wrapper that records every observation's stamps and finiteness."""

    def __init__(self, plant) -> None:
        self._plant = plant
        self.control_dt = plant.control_dt
        self.rows: list[tuple[float, float, float, bool]] = []

    def _keep(self, obs):
        finite = bool(np.all(np.isfinite(obs.eta)) and np.all(np.isfinite(obs.nu)))
        self.rows.append((float(obs.t), float(obs.pose_stamp), float(obs.velocity_stamp), finite))
        return obs

    def reset(self, *, seed=None, initial_pose=(0.0, 0.0, 0.0)):
        self.rows = []
        return self._keep(self._plant.reset(seed=seed, initial_pose=initial_pose))

    def step(self, command):
        return self._keep(self._plant.step(command))

    @property
    def truth(self):
        return self._plant.truth


def _data_ages(rows: list[tuple[float, float, float, bool]]) -> tuple[np.ndarray, np.ndarray]:
    """Ages of the newest valid pose and velocity samples at each step, s (inf before the first)."""
    pose_age, vel_age = np.empty(len(rows)), np.empty(len(rows))
    newest_p = newest_v = -math.inf
    for k, (t, ps, vs, finite) in enumerate(rows):
        if finite:
            newest_p, newest_v = max(newest_p, ps), max(newest_v, vs)
        pose_age[k], vel_age[k] = t - newest_p, t - newest_v
    return pose_age, vel_age


def controller_limits(controller) -> tuple[float, float] | None:
    """``(stale_after_s, pose_stale_after_s)`` of a project controller (its ``CascadeParams``),
    or None for a controller that does not say."""
    params = getattr(controller, "cascade_params", None)
    if params is None:
        params = getattr(getattr(controller, "cascade", None), "cascade_params", None)
    if params is None or not hasattr(params, "pose_stale_after_s"):
        return None
    return float(params.stale_after_s), float(params.pose_stale_after_s)


def measure_fault(result, rows, *, fault: SensorFault | None, goal, recovery_s: float, stale_after_s: float,
                  pose_stale_after_s: float | None = None, baseline=None, reach_radius_m: float = 2.0,
                  recovery_margin_m: float = 0.5) -> dict[str, Any]:
    """The outcome fields of one run (see the module docstring).

    Parameters
    ----------
    result : RunResult
        The faulty run.
    rows : list
        ``(t, pose_stamp, velocity_stamp, finite)`` per step, from the recording plant.
    fault : SensorFault or None
        The fault (None: measure the baseline itself).
    goal : tuple
        ``(x m, y m, psi rad)``.
    recovery_s : float
        Length of the window after the fault, s.
    stale_after_s : float
        The controller's stale-data limit, s.
    pose_stale_after_s : float, optional
        Its limit for the pose alone (it dead-reckons a pose up to this old while the velocity
        is fresh; ``CascadeParams.dead_reckoning_s``), s; default ``stale_after_s``.
    baseline : RunResult, optional
        The fault-free run with the same seed (for the ``baseline_*`` fields).
    reach_radius_m : float
        Recovery radius floor, m.
    recovery_margin_m : float
        Tolerance added to the recovery radius, m.
    """
    t = np.asarray(result.t)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.1
    d = np.hypot(result.true_eta[:, 0] - goal[0], result.true_eta[:, 1] - goal[1])
    start = fault.start_s if fault is not None else float(t[-1]) - recovery_s
    length = 0.0 if fault is None or fault.kind == "outlier" else fault.duration_s
    end = start + max(length, dt)
    eps = 1e-9
    during = (t >= start - eps) & (t <= end + eps)
    after = (t > end + eps) & (t <= end + recovery_s + eps)
    window = (t >= start - eps) & (t <= end + recovery_s + eps)

    def stat(x, mask, fn):
        return float(fn(x[mask])) if mask.any() else math.nan

    def started(evs) -> bool:
        return any(e.kind in ("excitation_start", "retrain_start") and start - eps <= e.t <= end + recovery_s + eps
                   for e in evs)

    if baseline is not None:
        db = np.hypot(baseline.true_eta[:, 0] - goal[0], baseline.true_eta[:, 1] - goal[1])
        n = min(len(db), len(d))
        base_during = stat(db[:n], during[:n], np.max)
        base_after = stat(db[:n], after[:n], np.max)
        base_retrain = started(baseline.events)
    else:
        base_during = base_after = math.nan
        base_retrain = None
    radius = (max(reach_radius_m, base_after) if math.isfinite(base_after) else reach_radius_m) + recovery_margin_m
    recovered = None
    idx = np.nonzero(after)[0]
    if idx.size:
        outside = idx[d[idx] > radius]
        if outside.size == 0:
            recovered = 0.0
        elif outside[-1] < idx[-1]:
            recovered = float(t[outside[-1] + 1] - end)
    cmds = np.asarray(result.commands)
    nonfinite = int(np.sum(~np.all(np.isfinite(cmds), axis=1)))
    pose_age, vel_age = (a[: len(t)] for a in _data_ages(rows))
    age = np.maximum(pose_age, vel_age)  # the older of the two newest valid samples
    zero = np.all(cmds[: len(age)] == 0.0, axis=1)
    pose_limit = stale_after_s if pose_stale_after_s is None else pose_stale_after_s
    stale = (vel_age > stale_after_s + eps) | (pose_age > pose_limit + eps)
    thrust_stale = int(np.sum(stale & ~zero & window[: len(age)]))
    zero_age = None
    first_zero = np.nonzero(zero & window[: len(age)] & (age > 0) & np.isfinite(age))[0]
    if first_zero.size and stale[window[: len(age)]].any():
        zero_age = float(age[first_zero[0]])
    events = [e for e in result.events if start - eps <= e.t <= end + recovery_s + eps]
    failsafe = any(e.kind == "failsafe" for e in events)
    resumes = [e.t for e in events if e.kind == "resume" and e.t >= start - eps]
    resumed = float(resumes[0] - end) if failsafe and resumes else None
    detections = sum(1 for e in events if e.kind == "detection" and "ignored" not in e.detail)
    retrain = started(events)
    done = [e for e in events if e.kind == "retrain_done"]
    accepted = bool(done[-1].detail.get("accepted")) if done else None
    return {
        "baseline_during_max_m": base_during,
        "during_max_m": stat(d, during, np.max),
        "during_mean_m": stat(d, during, np.mean),
        "baseline_after_max_m": base_after,
        "after_max_m": stat(d, after, np.max),
        "after_mean_m": stat(d, after, np.mean),
        "final_m": float(d[-1]),
        "recovered_s": recovered,
        "nonfinite_commands": nonfinite,
        "max_data_age_s": float(np.max(age[window[: len(age)]])) if window.any() else math.nan,
        "thrust_while_stale": thrust_stale,
        "zero_thrust_age_s": zero_age,
        "failsafe": failsafe,
        "resumed_after_s": resumed,
        "detections": detections,
        "retrain": retrain,
        "baseline_retrain": base_retrain,
        "retrain_accepted": accepted,
    }


def _run(scenario, controller, *, seed: int, faults: tuple, duration_s: float):
    from c3d_asv.experiments.run import run_scenario

    sc = replace(scenario, faults=tuple(scenario.faults) + tuple(faults))
    plant = sc.make_plant()
    ctl = controller(plant) if callable(controller) and not hasattr(controller, "command") else controller
    rec = _Recorder(plant)
    result = run_scenario(sc, ctl, seed=seed, duration_s=duration_s, plant=rec)
    return result, rec.rows, ctl


def run_fault_case(*, scenario, case: FaultCase, controller, seed: int, recovery_s: float = 30.0,
                   stale_after_s: float | None = None, pose_stale_after_s: float | None = None,
                   baseline=None) -> FaultOutcome:
    """Run one fault case and measure it.

    Parameters
    ----------
    scenario : Scenario
        The scenario the fault is added to.
    case : FaultCase
        The fault.
    controller : Controller or callable
        A controller, or ``factory(plant) -> Controller`` (called with this run's plant).
    seed : int
        Seed of the plant's noise.
    recovery_s : float
        Window after the fault, s.
    stale_after_s, pose_stale_after_s : float, optional
        Stale-data limits the outcome is checked against (all data; the pose alone), s.
        Default: the controller's own (:func:`controller_limits`), else 0.5 s for both.
    baseline : (RunResult, rows), optional
        The fault-free run with the same seed and controller; run here if not given.
    """
    _check_window(scenario, case, recovery_s)
    duration = case.end_s + recovery_s + 2 * scenario.control_dt
    result, rows, ctl = _run(scenario, controller, seed=seed, faults=(case.fault,), duration_s=duration)
    if baseline is None:
        baseline = _run(scenario, controller, seed=seed, faults=(), duration_s=duration)[:2]
    own = controller_limits(ctl) or (0.5, 0.5)
    stale_after_s = own[0] if stale_after_s is None else float(stale_after_s)
    if pose_stale_after_s is None:
        pose_stale_after_s = max(own[1], stale_after_s)
    fields = measure_fault(result, rows, fault=case.fault, goal=scenario.goal, recovery_s=recovery_s,
                           stale_after_s=stale_after_s, pose_stale_after_s=pose_stale_after_s,
                           baseline=baseline[0],
                           reach_radius_m=scenario.metrics.reach_radius_m)
    f = case.fault
    return FaultOutcome(case=case.name, controller=str(getattr(ctl, "name", "?")), seed=int(seed), kind=f.kind,
                        channel=f.channel, start_s=f.start_s, duration_s=f.duration_s, magnitude=f.magnitude,
                        **fields)


def _check_window(scenario, case: FaultCase, recovery_s: float) -> None:
    if not (isinstance(recovery_s, (int, float)) and math.isfinite(recovery_s) and recovery_s > 0):
        raise ScenarioError(f"recovery_s: must be a finite number > 0, got {recovery_s!r}")
    if case.fault.start_s <= 0:
        raise ScenarioError(f"fault {case.name}: start_s must be > 0 (the fault hits station keeping)")


def run_campaign(*, scenario, controllers: Sequence[str] = ("c3d-nominal", "c3d"),
                 cases: Sequence[FaultCase] | None = None, seeds: Sequence[int] = (0,),
                 recovery_s: float = 30.0, start_s: float | None = None,
                 controller_factory: Callable[[str, Any], Any] | None = None,
                 progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every case x controller x seed, each with its fault-free baseline.

    Parameters
    ----------
    scenario : Scenario
        The scenario (its own faults and changes are kept).
    controllers : sequence of str
        Controller names for ``controller_factory``.
    cases : sequence of FaultCase, optional
        Default :func:`default_cases` starting at ``start_s``.
    seeds : sequence of int
        Plant seeds.
    recovery_s : float
        Window after each fault, s.
    start_s : float, optional
        Start of the default faults, s (default: half the scenario's duration).
    controller_factory : callable, optional
        ``factory(name, plant) -> Controller``; default
        :func:`c3d_asv.control.factory.make_controller`.
    progress : callable, optional
        Called with a line of text per finished run.

    Returns
    -------
    dict
        ``rows`` (one :meth:`FaultOutcome.to_dict` per run), ``scenario``, ``seeds``,
        ``recovery_s``, ``wall_s``.
    """
    if controller_factory is None:
        from c3d_asv.control.factory import make_controller
        from c3d_asv.experiments.study import nominal_plant_of

        def controller_factory(name, plant):
            return make_controller(name, plant=plant, vessel=scenario.params,
                                   **nominal_plant_of(scenario, controller=name))

    if cases is None:
        start = scenario.duration_s / 2 if start_s is None else float(start_s)
        cases = default_cases(start_s=start)
    cache: dict[str, Any] = {}

    def build(name: str):
        def factory(plant):
            # one controller per name (reset() before each run restores its initial state);
            # the oracle reads its plant's configuration, so it is built per plant
            if name == "oracle" or name not in cache:
                cache[name] = controller_factory(name, plant)
            return cache[name]
        return factory

    t0 = time.perf_counter()
    rows = []
    for name in controllers:
        for seed in seeds:
            longest = max(c.end_s for c in cases) + recovery_s + 2 * scenario.control_dt
            base = _run(scenario, build(name), seed=seed, faults=(), duration_s=longest)[:2]
            for case in cases:
                n = int(round((case.end_s + recovery_s + 2 * scenario.control_dt) / scenario.control_dt)) + 1
                cut = (_truncate(base[0], n), base[1][:n])
                out = run_fault_case(scenario=scenario, case=case, controller=build(name), seed=seed,
                                     recovery_s=recovery_s, baseline=cut)
                rows.append(out.to_dict())
                if progress is not None:
                    progress(f"{name} seed {seed} {case.name}: during {out.during_max_m:.2f} m,"
                             f" after {out.after_max_m:.2f} m, retrain {out.retrain}")
    return {"scenario": scenario.name, "controllers": list(controllers), "seeds": [int(s) for s in seeds],
            "recovery_s": recovery_s, "cases": {c.name: c.summary for c in cases}, "rows": rows,
            "wall_s": round(time.perf_counter() - t0, 2)}


def _truncate(result, n: int):
    """A RunResult cut to its first ``n`` steps (only the fields the measurement reads)."""
    return replace(result, t=result.t[:n], true_eta=result.true_eta[:n], true_nu=result.true_nu[:n],
                   meas_eta=result.meas_eta[:n], meas_nu=result.meas_nu[:n], commands=result.commands[:n],
                   status=result.status[:n], events=[e for e in result.events if e.t <= result.t[:n][-1] + 1e-9])


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per (case, controller) over the seeds of :func:`run_campaign`'s ``rows``.

    Distances are means over the seeds (``*_worst_m``: the largest), counts are sums,
    ``retrains`` the number of seeds whose run started a retrain, delays the largest.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["case"], r["controller"]), []).append(r)

    def mean(values):
        vals = [v for v in values if v is not None]
        return round(float(np.mean(vals)), 3) if vals else None

    def worst(values):
        vals = [v for v in values if v is not None]
        return round(float(np.max(vals)), 3) if vals else None

    out = []
    for (case, controller), rs in groups.items():
        col = {k: [r[k] for r in rs] for k in rs[0]}
        recovered = None if any(v is None for v in col["recovered_s"]) else worst(col["recovered_s"])
        out.append({
            "case": case, "controller": controller, "seeds": len(rs),
            "baseline_during_max_m": mean(col["baseline_during_max_m"]),
            "during_max_m": mean(col["during_max_m"]), "during_max_worst_m": worst(col["during_max_m"]),
            "baseline_after_max_m": mean(col["baseline_after_max_m"]),
            "after_max_m": mean(col["after_max_m"]), "after_max_worst_m": worst(col["after_max_m"]),
            "final_m": mean(col["final_m"]), "recovered_s": recovered,
            "zero_thrust_age_s": worst(col["zero_thrust_age_s"]), "resumed_after_s": worst(col["resumed_after_s"]),
            "nonfinite_commands": int(sum(col["nonfinite_commands"])),
            "thrust_while_stale": int(sum(col["thrust_while_stale"])),
            "failsafe": sum(bool(v) for v in col["failsafe"]), "detections": int(sum(col["detections"])),
            "retrains": sum(bool(v) for v in col["retrain"]),
            "baseline_retrains": sum(bool(v) for v in col["baseline_retrain"]),
        })
    return out


def markdown_table(summary: Sequence[dict[str, Any]], *, cases: dict[str, str] | None = None) -> str:
    """The summary as a Markdown table (one row per case and controller)."""
    def f(v, unit=""):
        return "-" if v is None else f"{v:.2f}{unit}" if isinstance(v, float) else str(v)

    head = ("| fault | controller | distance error during, m (fault-free) | after, m (fault-free) | final, m |"
            " back within radius after, s | zero thrust at data age, s | resumed after, s | NaN/inf commands |"
            " thrust on stale data | retrains (fault-free) |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for s in summary:
        label = s["case"] if not cases or s["case"] not in cases else f"{s['case']} ({cases[s['case']]})"
        lines.append(
            f"| {label} | {s['controller']} | {f(s['during_max_m'])} ({f(s['baseline_during_max_m'])}) |"
            f" {f(s['after_max_m'])} ({f(s['baseline_after_max_m'])}) | {f(s['final_m'])} |"
            f" {f(s['recovered_s']) if s['recovered_s'] is not None else 'not within the window'} |"
            f" {f(s['zero_thrust_age_s'])} | {f(s['resumed_after_s'])} | {s['nonfinite_commands']} |"
            f" {s['thrust_while_stale']} | {s['retrains']}/{s['seeds']} ({s['baseline_retrains']}/{s['seeds']}) |")
    return "\n".join(lines) + "\n"
