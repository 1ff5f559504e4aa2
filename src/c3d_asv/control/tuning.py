"""Tuning cases and a coordinate search for controller gains (never on evaluation seeds).

Gains are tuned on *random* station-keeping problems drawn from seeds >= 1000: a goal 8-25 m
away in a random direction, a random goal heading and initial heading, and a wind of 0-4 m/s
from a random direction, on the nominal simulator. Evaluation runs use the scenarios' own
seeds (below 1000), so no gain is fitted to an evaluation run, and nothing depends on the
built-in scenarios' goal or wind.

:func:`changed_tuning_case` draws the same kind of problem on a *changed* vessel (the kinds of
change the study uses, with other, random magnitudes and sides): a motor efficiency of
0.6-1.0 on a random side, a thruster turned by 8-25 deg either way on a random side, and
with probability 1/2 a load of 30-150 kg at a random point near the centre, all from
t = 2 s. It is what the outer loop's near-field additions were tuned on (``benchmarks/
tune_outer.py --changed``). :func:`launch_changed_tuning_case` draws the lake tests' kind of
problem: a vessel changed on shore (an engine trimmed 10-35 deg, with probability 1/2 a load of
10-60 kg off the centreline), with probability 1/2 a motor efficiency of 0.7-0.95 from t = 2 s,
and a manual retrain 1 s after the launch. :func:`far_tuning_case` draws far goals (30-90 m) in
breezes and small waves, for what the near problems cannot show (a long transit, a drift across
it); ``benchmarks/far_goals.py`` scores a controller on them.

The objective of a case is the paper's score window (from the first time within 2 m, over the
next 60 s): ``mean distance error (m) + mean heading error (rad)``, or a penalty of
``10 + pi`` if the vessel never gets within 2 m.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from c3d_asv.control.base import press_manual_retrains
from c3d_asv.errors import ScenarioError
from c3d_asv.experiments.metrics import compute_metrics
from c3d_asv.vessel import AddedLoad, EngineTrim, Environment, MotorEfficiency, Simulator, ThrusterAngle, WaveDrift, Wind

__all__ = ["TuningCase", "tuning_case", "changed_tuning_case", "launch_changed_tuning_case", "calibration_case",
           "far_tuning_case",
           "tuning_cases", "evaluate_case", "objective", "mean_objective",
           "coordinate_search", "FIRST_TUNING_SEED", "UNREACHED_PENALTY", "TUNING_WIND_MAX_MPS"]

#: Tuning seeds start here; evaluation seeds are below.
FIRST_TUNING_SEED = 1000
#: Objective of a case in which the vessel never gets within 2 m.
UNREACHED_PENALTY = 10.0 + math.pi
#: Largest mean wind of the tuning problems, m/s.
TUNING_WIND_MAX_MPS = 4.0
#: :func:`calibration_case` covers an operating wind up to this factor over its mean.
WIND_COVER = 1.25


@dataclass(frozen=True)
class TuningCase:
    """One random station-keeping problem.

    Attributes
    ----------
    seed : int
    goal, initial_pose : tuple of 3 floats
        (x m, y m, psi rad).
    environment : Environment
    changes : tuple of TimedChange
        Changes of the vessel (empty: the nominal vessel).
    manual_retrain_s : tuple of float
        Times of manual retrains (``trigger_retrain``), s; controllers without one ignore them.
    """

    seed: int
    goal: tuple[float, float, float]
    initial_pose: tuple[float, float, float]
    environment: Environment
    changes: tuple = ()
    manual_retrain_s: tuple[float, ...] = ()


def _goal_and_start(rng: np.random.Generator, lo: float, hi: float) -> tuple[tuple, tuple]:
    """A goal ``lo``-``hi`` m from the origin in a random direction with a random heading, and a
    start at the origin with a random heading (m, m, rad); draws in that order."""
    bearing = rng.uniform(-math.pi, math.pi)
    dist = rng.uniform(lo, hi)
    goal = (dist * math.cos(bearing), dist * math.sin(bearing), rng.uniform(-math.pi, math.pi))
    return goal, (0.0, 0.0, rng.uniform(-math.pi, math.pi))


def tuning_case(seed: int) -> TuningCase:
    """The random problem of a tuning seed (``seed >= FIRST_TUNING_SEED``)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < FIRST_TUNING_SEED:
        raise ScenarioError(f"tuning seed: must be an integer >= {FIRST_TUNING_SEED}, got {seed!r}")
    rng = np.random.default_rng(seed)
    goal, initial = _goal_and_start(rng, 8.0, 25.0)
    wind = Wind(speed_mps=rng.uniform(0.0, TUNING_WIND_MAX_MPS), direction_deg=rng.uniform(-180.0, 180.0))
    return TuningCase(seed, goal, initial, Environment(wind=wind))


#: Goal distances of :func:`far_tuning_case`, m.
FAR_GOAL_RANGE_M = (30.0, 90.0)
#: Largest wave amplitude of :func:`far_tuning_case`, m.
FAR_WAVE_MAX_M = 0.08


def far_tuning_case(seed: int) -> TuningCase:
    """A far-goal problem of a tuning seed: a goal 30-90 m away in a random direction, random
    goal and initial headings, a wind of 0-4 m/s and waves of 0-8 cm amplitude travelling within
    30 deg of the wind (their drift force pushes a light hull sideways much as a current would).
    Score it over a run long enough to arrive (``benchmarks/far_goals.py`` uses 400 s)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < FIRST_TUNING_SEED:
        raise ScenarioError(f"tuning seed: must be an integer >= {FIRST_TUNING_SEED}, got {seed!r}")
    rng = np.random.default_rng(seed)
    goal, initial = _goal_and_start(rng, *FAR_GOAL_RANGE_M)
    wind_dir = rng.uniform(-180.0, 180.0)
    wind = Wind(speed_mps=rng.uniform(0.0, TUNING_WIND_MAX_MPS), direction_deg=wind_dir)
    waves = WaveDrift(enabled=True, amplitude_m=rng.uniform(0.0, FAR_WAVE_MAX_M),
                      direction_deg=_wrap_deg(wind_dir + rng.uniform(-30.0, 30.0)))
    return TuningCase(seed, goal, initial, Environment(wind=wind, waves=waves))


def _wrap_deg(angle: float) -> float:
    """An angle wrapped to [-180, 180), deg."""
    return (angle + 180.0) % 360.0 - 180.0


def calibration_case(seed: int, *, environment: Environment | None = None) -> TuningCase:
    """The problem of a tuning seed in a vessel's operating ``environment`` (detector calibration).

    A detector calibrated in calm water or a light breeze mistakes a gale or lake chop for a
    change of the vessel. With ``environment``, the random goal, start and wind direction of
    :func:`tuning_case` stay; the mean wind is drawn from ``[0, 1.25 v]`` (``v``: the
    environment's mean wind) instead of ``[0, 4]`` m/s when that range is wider; the
    environment's gusts, waves and current come along, turned with the wind (their directions
    relative to it kept). An environment no harsher than the tuning problems (mean wind up to
    3.2 m/s, no gusts, waves or current) gives exactly :func:`tuning_case`, as does ``None``.
    """
    base = tuning_case(seed)
    if environment is None:
        return base
    if not isinstance(environment, Environment):
        raise ScenarioError(f"environment: expected an Environment, got {type(environment).__name__}")
    wind, waves, current = environment.wind, environment.waves, environment.current
    scale = max(1.0, WIND_COVER * float(wind.speed_mps) / TUNING_WIND_MAX_MPS)
    calm_extras = wind.gust_std_mps == 0.0 and not waves.enabled and current.speed_mps == 0.0 \
        and current.variation_std_mps == 0.0
    if scale == 1.0 and calm_extras:
        return base
    w0 = base.environment.wind
    turn = w0.direction_deg - float(wind.direction_deg)
    env = Environment(
        wind=replace(wind, speed_mps=w0.speed_mps * scale, direction_deg=w0.direction_deg),
        waves=replace(waves, direction_deg=_wrap_deg(float(waves.direction_deg) + turn)),
        current=replace(current, direction_deg=_wrap_deg(float(current.direction_deg) + turn)))
    return replace(base, environment=env)


def changed_tuning_case(seed: int) -> TuningCase:
    """The random problem of a tuning seed on a randomly changed vessel (module notes)."""
    base = tuning_case(seed)
    rng = np.random.default_rng([seed, 1])
    sides = ("port", "starboard")
    changes: list = [
        MotorEfficiency(time_s=2.0, side=sides[int(rng.integers(2))], factor=float(rng.uniform(0.6, 1.0))),
        ThrusterAngle(time_s=2.0, side=sides[int(rng.integers(2))],
                      angle_deg=float(rng.choice((-1.0, 1.0)) * rng.uniform(8.0, 25.0))),
    ]
    if rng.uniform() < 0.5:
        changes.append(AddedLoad(time_s=2.0, mass_kg=float(rng.uniform(30.0, 150.0)),
                                 x_m=float(rng.uniform(-1.0, 1.0)), y_m=float(rng.uniform(-0.5, 0.5))))
    return replace(base, changes=tuple(changes))


def launch_changed_tuning_case(seed: int) -> TuningCase:
    """The random problem of a tuning seed on a vessel changed on shore, retrained by hand.

    As the lake tests: changes present from the start, which no detector sees happening, and a
    manual retrain 1 s after the launch. An engine trimmed by 10-35 deg on a random side, with
    probability 1/2 a load of 10-60 kg at a random point off the centreline, and with
    probability 1/2 a motor efficiency of 0.7-0.95 on a random side from t = 2 s (module notes).
    """
    base = tuning_case(seed)
    rng = np.random.default_rng([seed, 2])
    sides = ("port", "starboard")
    changes: list = [EngineTrim(time_s=0.0, side=sides[int(rng.integers(2))],
                                trim_deg=float(rng.uniform(10.0, 35.0)))]
    if rng.uniform() < 0.5:
        changes.append(AddedLoad(time_s=0.0, mass_kg=float(rng.uniform(10.0, 60.0)),
                                 x_m=float(rng.uniform(-1.0, 1.0)),
                                 y_m=float(rng.choice((-1.0, 1.0)) * rng.uniform(0.3, 1.0))))
    if rng.uniform() < 0.5:
        changes.append(MotorEfficiency(time_s=2.0, side=sides[int(rng.integers(2))],
                                       factor=float(rng.uniform(0.7, 0.95))))
    return replace(base, changes=tuple(changes), manual_retrain_s=(1.0,))


def evaluate_case(make_controller: Callable[[Simulator], Any], case: TuningCase, *,
                  duration_s: float = 150.0, plant_factory: Callable[[TuningCase], Any] | None = None) -> dict:
    """Run one case on the simulator (with the case's changes) and return the paper's metrics.

    ``plant_factory(case)`` builds the plant (default: the built-in WAM-V 16 simulator in the
    case's environment with its changes); :func:`c3d_asv.experiments.tune.tune_part` passes
    one for the vessel of a scenario file.
    """
    sim = plant_factory(case) if plant_factory is not None else \
        Simulator(environment=case.environment, changes=case.changes)
    ctl = make_controller(sim)
    obs = sim.reset(seed=case.seed, initial_pose=case.initial_pose)
    ctl.reset(goal=case.goal)
    n = int(round(duration_s / sim.control_dt))
    t = np.empty(n + 1)
    eta = np.empty((n + 1, 3))
    cmds = np.empty((n + 1, 2))
    manual = sorted(case.manual_retrain_s)
    for k in range(n + 1):
        t[k] = obs.t
        eta[k] = sim.truth.eta
        press_manual_retrains(ctl, manual, t=obs.t)
        a = ctl.command(obs)
        cmds[k] = a
        if k < n:
            obs = sim.step(a)
    return compute_metrics(t=t, eta=eta, goal=case.goal, events=ctl.events,
                           change_times_s=sorted({c.time_s for c in case.changes}), commands=cmds)


def objective(metrics: dict) -> float:
    """``mean distance error (m) + mean heading error (rad)``, or the unreached penalty."""
    d = metrics.get("mean_distance_error_m")
    h = metrics.get("mean_heading_error_deg")
    if d is None or h is None:
        return UNREACHED_PENALTY
    return float(d) + math.radians(float(h))


def tuning_cases(seeds: Sequence[int] = (), changed_seeds: Sequence[int] = (),
                 launch_seeds: Sequence[int] = ()) -> list[TuningCase]:
    """The nominal, changed and launch-changed problems of these tuning seeds, in that order."""
    return [tuning_case(int(s)) for s in seeds] + [changed_tuning_case(int(s)) for s in changed_seeds] \
        + [launch_changed_tuning_case(int(s)) for s in launch_seeds]


def mean_objective(make: Callable[[Simulator], Any], cases: Sequence[TuningCase], *,
                   plant_factory: Callable[[TuningCase], Any] | None = None) -> float:
    """Mean :func:`objective` of one controller factory over ``cases``."""
    return float(np.mean([objective(evaluate_case(make, c, plant_factory=plant_factory)) for c in cases]))


def coordinate_search(
    *,
    make_controller: Callable[[Any], Callable[[Simulator], Any]],
    start: Any,
    grid: dict[str, Sequence[float]],
    seeds: Sequence[int],
    passes: int = 2,
    log: Callable[[str], None] | None = None,
    changed_seeds: Sequence[int] = (),
    launch_seeds: Sequence[int] = (),
    plant_factory: Callable[[TuningCase], Any] | None = None,
    start_cost: float | None = None,
) -> tuple[Any, float]:
    """Coordinate search over frozen-dataclass parameters.

    Parameters
    ----------
    make_controller : callable
        ``params -> (simulator -> controller)``.
    start : frozen dataclass
        Starting parameters.
    grid : dict
        Candidate values per field name.
    seeds : sequence of int
        Tuning seeds (>= FIRST_TUNING_SEED).
    passes : int
        Sweeps over all fields.
    log : callable, optional
        Receives one line per evaluation.
    changed_seeds : sequence of int
        Further tuning seeds whose problems are on a changed vessel (:func:`changed_tuning_case`).
    launch_seeds : sequence of int
        Further tuning seeds whose problems are on a vessel changed on shore and retrained by
        hand (:func:`launch_changed_tuning_case`).
    plant_factory : callable, optional
        ``case -> plant`` (see :func:`evaluate_case`).
    start_cost : float, optional
        The objective of ``start`` on these problems if the caller has it already.

    Returns
    -------
    (best_params, best_objective)
    """
    cases = tuning_cases(seeds, changed_seeds, launch_seeds)

    def cost(params) -> float:
        return mean_objective(make_controller(params), cases, plant_factory=plant_factory)

    best, best_cost = start, (cost(start) if start_cost is None else float(start_cost))
    if log:
        log(f"start {best_cost:.4f}")
    for _ in range(passes):
        improved = False
        for name, values in grid.items():
            for value in values:
                if getattr(best, name) == value:
                    continue
                cand = replace(best, **{name: value})
                c = cost(cand)
                if log:
                    log(f"{name}={value}: {c:.4f} (best {best_cost:.4f})")
                if c < best_cost - 1e-9:
                    best, best_cost, improved = cand, c, True
        if not improved:
            break
    return best, best_cost
