"""Tune a part of the controller settings for the vessel of a scenario file (``c3d tune``).

The defaults of the project's controllers were tuned for the WAM-V 16. For another vessel
(``[vessel]`` overrides, another motor), :func:`tune_part` runs the coordinate search of
:mod:`c3d_asv.control.tuning` on random tuning problems (seeds >= 1000: random goals 8-25 m
away, headings and winds of 0-4 m/s; optionally on changed vessels) with *that* vessel, and
returns the best values of one part of the settings, which :func:`toml_table` writes as the
scenario file's ``[controller.<part>]`` table. Only the vessel, its simulation periods and its
sensors come from the scenario; its goal, wind and changes do not enter the tuning.

Which controller scores a part: ``outer`` and ``lqr`` the cascade on the nominal deep Koopman
model (``c3d-nominal``: the C3D controller without relearning; its model is trained for the
vessel on the first use and cached), ``oracle_lqr`` the oracle, ``pid`` the PID baseline.
C3D nominal never restarts its inner loop, C3D does (after an excitation, at a model swap):
check a tuned ``lqr`` table with ``c3d`` as well. Measured on the WAM-V 16: the surge
integrator weight 1 -> 0.25 with the rate weight 2 -> 8 improved C3D nominal on 256 tuning
problems and made C3D worse on 32 changed ones (objective 2.01 -> 2.53).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from c3d_asv.errors import C3DInputError, RiccatiError, ScenarioError

__all__ = ["GRIDS", "TUNED_BY", "TuneResult", "ZeroThrust", "tune_part", "toml_table"]

#: Candidate values per field of each part that ``c3d tune`` searches (a subset of the fields
#: and values the project's own defaults were searched on, ``benchmarks/tune_*.py``).
GRIDS: dict[str, dict[str, tuple]] = {
    "outer": {
        "d_bar": (1.5, 2.0, 2.5, 3.0, 4.0),
        "hysteresis": (0.25, 0.5, 1.0, 1.5),
        "k_x": (0.1, 0.15, 0.25, 0.4, 0.6),
        "k_psi": (0.3, 0.45, 0.6, 0.8, 1.0),
        "u_max": (0.4, 0.6, 0.8, 1.0),
        "lateral_accel_max": (0.05, 0.075, 0.1, 0.15, 0.25),
    },
    "lqr": {
        "r": ((0.3, 0.3), (1.0, 1.0), (3.0, 3.0), (10.0, 10.0)),
        "q_i": ((0.5, 2.0), (1.0, 1.0), (1.0, 8.0), (2.0, 32.0)),
        "q": ((2.0, 0.0, 20.0), (2.0, 0.0, 100.0), (2.0, 0.0, 400.0), (10.0, 0.0, 100.0)),
    },
    "pid": {
        "surge_max": (0.2, 0.3, 0.4, 0.6, 0.8),
        "turn_power": (1.0, 4.0, 16.0),
        "kp_d": (0.1, 0.3, 0.5, 0.8),
        "kd_d": (0.0, 1.0, 3.0),
        "kp_h": (0.5, 0.8, 1.2, 2.0),
        "kd_h": (0.5, 1.0, 2.5),
    },
}
GRIDS["oracle_lqr"] = GRIDS["lqr"]

#: The controller whose score tunes each part.
TUNED_BY = {"outer": "c3d-nominal", "lqr": "c3d-nominal", "oracle_lqr": "oracle", "pid": "pid"}


@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune_part` found.

    Attributes
    ----------
    part : str
        The tuned part of :class:`~c3d_asv.control.factory.ControllerSettings`.
    controller : str
        The controller that scored it.
    start_objective, objective : float
        Mean objective (mean distance error m + mean heading error rad over the paper's
        window; ``10 + pi`` for a problem never reached) of the starting and the best values.
    changed : dict
        The fields whose best value differs from the start (what the table sets).
    problems : int
        Number of tuning problems.
    holdout_start, holdout : float or None
        The same objective of the start and of the best values on the held-out problems
        (None without them): a search on few problems can fit their noise, and only these
        say whether the gain carries over.
    """

    part: str
    controller: str
    start_objective: float
    objective: float
    changed: dict[str, Any]
    problems: int
    holdout_start: float | None = None
    holdout: float | None = None


class ZeroThrust:
    """A controller that gives zero thrust: stands in for a candidate the factory cannot build
    (no stabilising LQR), which then never reaches the goal and scores the unreached penalty."""

    name = "none"

    def __init__(self) -> None:
        self.events: list = []

    def reset(self, *, goal) -> None:
        pass

    def command(self, obs) -> np.ndarray:
        return np.zeros(2)

    def status(self) -> dict:
        return {}


def tune_part(scenario, *, part: str, seeds: Sequence[int], changed_seeds: Sequence[int] = (),
              launch_seeds: Sequence[int] = (), passes: int = 2, fields: Sequence[str] | None = None,
              holdout_seeds: Sequence[int] = (), log: Callable[[str], None] | None = None,
              cache_dir=None) -> TuneResult:
    """Coordinate search over one part of the controller settings, on ``scenario``'s vessel.

    Parameters
    ----------
    scenario : Scenario
        Its vessel (built-in simulator), periods and sensors are used; its own
        ``[controller.*]`` values are the starting point. A plant of the user's own
        (``vessel.plant``) is tuned in its own weather on the problems' goals and starts (its
        nominal vessel, ``nominal_plant_kwargs``; the C3D nominal model learnt from it once,
        :func:`~c3d_asv.control.supervisor.plant_nominal_model`): nominal problems only, and
        not the oracle's part.
    part : {"outer", "lqr", "oracle_lqr", "pid"}
    seeds, changed_seeds, launch_seeds : sequence of int
        Tuning seeds (>= 1000) of nominal, changed and launch-changed problems
        (:mod:`c3d_asv.control.tuning`).
    passes : int
        Sweeps over the fields.
    fields : sequence of str, optional
        Search only these fields of :data:`GRIDS` ``[part]``.
    holdout_seeds : sequence of int
        Tuning seeds of nominal problems not searched on, to score the start and the best
        values on afterwards (:attr:`TuneResult.holdout`).
    log : callable, optional
        One line per evaluation.
    cache_dir : path, optional
        Where the nominal model is cached.

    Raises
    ------
    C3DInputError
        Unknown part or field; changed problems or the oracle's part for a plant of the user's
        own; no problem at all.
    """
    from c3d_asv.control.factory import make_controller, nominal_cascade
    from c3d_asv.control.supervisor import plant_nominal_model
    from c3d_asv.control.tuning import coordinate_search, mean_objective, tuning_cases
    from c3d_asv.vessel import Simulator

    if part not in GRIDS:
        raise C3DInputError(f"--part: must be one of {', '.join(GRIDS)}, got {part!r}")
    grid = GRIDS[part]
    if fields:
        unknown = [f for f in fields if f not in grid]
        if unknown:
            raise C3DInputError(f"--fields: {', '.join(unknown)} not searched for {part}; known: {', '.join(grid)}")
        grid = {f: grid[f] for f in fields}
    own = scenario.plant_path is not None
    if own and (changed_seeds or launch_seeds):
        raise C3DInputError(f"{scenario.source}: vessel.plant: a plant of your own cannot be changed by the "
                            "tuning problems: tune it on nominal ones (--seeds, no --changed or --launch)")
    if own and part == "oracle_lqr":
        raise C3DInputError(f"{scenario.source}: vessel.plant: the oracle needs the built-in simulator's true "
                            "parameters; a plant of your own has no oracle to tune")
    n_problems = len(seeds) + len(changed_seeds) + len(launch_seeds)
    if n_problems == 0:
        raise C3DInputError("tune: no tuning problem (give --seeds, --changed or --launch)")
    base = scenario.controller_settings()
    controller = TUNED_BY[part]

    def plant_factory(case):
        if own:   # its own weather; the case gives the goal and the start
            return scenario.make_plant(changes=False, faults=False)
        return Simulator(params=scenario.params, physics_dt=scenario.physics_dt, control_dt=scenario.control_dt,
                         environment=case.environment, sensors=scenario.sensors, changes=case.changes)

    learnt = None   # a plant of the user's own: its nominal model, learnt once for the whole search
    if own and controller == "c3d-nominal":
        learnt, _, _ = plant_nominal_model(plant=scenario.make_plant(changes=False, faults=False),
                                           training=base.nominal, cache_dir=cache_dir)

    def make(params):
        settings = dataclasses.replace(base, **{part: params})

        def build(sim):
            try:
                if learnt is not None:
                    return nominal_cascade(learnt, settings=settings)
                return make_controller(controller, plant=sim, vessel=scenario.params, settings=settings,
                                       cache_dir=cache_dir)
            except (RiccatiError, ScenarioError):
                return ZeroThrust()
        return build

    if set(holdout_seeds) & set(seeds):
        raise C3DInputError("tune: the held-out seeds must not be tuning seeds")
    start = getattr(base, part)
    start_cost = mean_objective(make(start), tuning_cases(seeds, changed_seeds, launch_seeds),
                                plant_factory=plant_factory)
    best, cost = coordinate_search(make_controller=make, start=start, grid=grid, seeds=seeds,
                                   changed_seeds=changed_seeds, launch_seeds=launch_seeds, passes=passes,
                                   log=log, plant_factory=plant_factory, start_cost=start_cost)
    changed = {f.name: getattr(best, f.name) for f in dataclasses.fields(best)
               if getattr(best, f.name) != getattr(start, f.name)}
    held_start = held = None
    if holdout_seeds:
        held_cases = tuning_cases(holdout_seeds)
        held_start = mean_objective(make(start), held_cases, plant_factory=plant_factory)
        held = held_start if not changed else mean_objective(make(best), held_cases, plant_factory=plant_factory)
    return TuneResult(part=part, controller=controller, start_objective=float(start_cost), objective=float(cost),
                      changed=changed, problems=n_problems, holdout_start=held_start, holdout=held)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return repr(float(value)) if isinstance(value, float) else str(int(value))


def toml_table(result: TuneResult, *, command: str) -> str:
    """The scenario-file table of a result, with a comment saying how it was found."""
    lines = [f"# {command}",
             f"# {result.controller} on {result.problems} tuning problems: objective "
             f"{result.start_objective:.4f} -> {result.objective:.4f}"]
    if result.holdout is not None:
        lines.append(f"# held out: {result.holdout_start:.4f} -> {result.holdout:.4f}")
    lines.append(f"[controller.{result.part}]")
    lines += [f"{name} = {_toml_value(value)}" for name, value in result.changed.items()]
    return "\n".join(lines) + "\n"
