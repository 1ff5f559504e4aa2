"""A fleet run: every vessel with its own controller, side by side, kept apart by the give-way rule.

Each control period the rule (:class:`~c3d_asv.fleet.separation.SeparationRule`) hears every
vessel's *measured* position and velocity over ground (its body velocity turned by its measured
heading), then each vessel's controller commands on its own measurement and its plant steps.
A C3D vessel under its random-walk excitation is restricted in its ability to manoeuvre (the
others give way to it). A vessel told to give way gets a new goal (``set_goal(goal=...)``: the
built-in controllers keep their model, detector and relearning; a controller without it is
``reset`` to the new goal).
Every vessel is scored against its own goal, as a single run is
(:func:`~c3d_asv.experiments.metrics.compute_metrics`); the fleet adds the separations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from c3d_asv.control.base import EXCITING
from c3d_asv.errors import ScenarioError
from c3d_asv.experiments.figures import save_plan_view
from c3d_asv.experiments.run import Episode, RunResult, write_run
from c3d_asv.fleet.scenario import FleetScenario
from c3d_asv.io import atomic_write_json
from c3d_asv.ros.convert import world_from_body  # (no ROS needed)

__all__ = ["FleetResult", "run_fleet", "write_fleet", "separation_metrics"]


@dataclass
class FleetResult:
    """What a fleet run produced.

    Attributes
    ----------
    metrics : dict
        Fleet figures (:func:`separation_metrics`, the give-way orders, the vessels' mean
        errors) and ``vessels``: each vessel's own metrics by name.
    runs : list of RunResult
        Each vessel's run, in the file's order.
    orders : list of dict
        Every change of order: ``t`` (s), ``vessel``, ``kind`` (goal / wait / detour),
        ``other`` (the vessel given way to), ``goal`` (x m, y m, psi rad).
    """

    metrics: dict
    runs: list[RunResult]
    orders: list[dict[str, Any]] = field(default_factory=list)


def _restricted(episode: Episode) -> bool:
    """Whether the vessel's last period was its random-walk excitation (it follows no goal)."""
    return episode.last_status.get("state") == EXCITING


def _set_goal(controller, goal) -> None:
    setter = getattr(controller, "set_goal", None)
    if callable(setter):
        setter(goal=goal)
    else:
        controller.reset(goal=goal)


def run_fleet(fleet: FleetScenario, *, controllers, seed: int | None = None, duration_s: float | None = None,
              separation: bool | None = None, plants=None) -> FleetResult:
    """Run a fleet and score it.

    Parameters
    ----------
    fleet : FleetScenario
    controllers : sequence of Controller
        One per vessel, in the file's order (e.g. from
        :func:`c3d_asv.experiments.study.build_controller` for each vessel's scenario).
    seed : int, optional
        Vessel ``i`` seeds its plant with ``seed + i`` (default: the file's seed).
    duration_s : float, optional
        Override of the run length, s.
    separation : bool, optional
        Override of ``fleet.enabled`` (False: no vessel gives way).
    plants : sequence of Plant, optional
        Plants to use instead of :meth:`FleetScenario.make_plants` (which shares the weather).

    Raises
    ------
    ScenarioError
        A controller per vessel is missing, or the plants' control periods differ.
    """
    n = len(fleet.vessels)
    if len(controllers) != n:
        raise ScenarioError(f"controllers: one per vessel needed ({n}), got {len(controllers)}")
    base = fleet.seed if seed is None else int(seed)
    plants = list(plants) if plants is not None else fleet.make_plants(seed=base)
    lengths = [_length_m(scn, plant) for scn, plant in zip(fleet.vessels, plants)]
    episodes = [Episode(scn, ctrl, seed=base + i, duration_s=duration_s, plant=plant)
                for i, (scn, ctrl, plant) in enumerate(zip(fleet.vessels, controllers, plants))]
    periods = {float(ep.plant.control_dt) for ep in episodes}
    if len(periods) > 1:
        raise ScenarioError(f"vessels: the plants' control periods differ ({sorted(periods)} s); they must be one")
    rule = fleet.rule(enabled=separation)
    names = fleet.vessel_names
    try:
        orders_log, counts = _run_periods(episodes, rule=rule, names=names)
    except BaseException:
        for ep in episodes:                      # no C3D retrain thread outlives a failed run
            close = getattr(ep.controller, "close", None)
            if close is not None:
                close()
        raise
    runs = [ep.finish() for ep in episodes]
    metrics = separation_metrics(runs, names=names, lengths=lengths,
                                 safety_radius_m=fleet.separation.safety_radius_m)
    scored = [r.metrics["mean_distance_error_m"] for r in runs if r.metrics.get("mean_distance_error_m") is not None]
    metrics.update(
        fleet=fleet.name,
        controllers=[c.name for c in controllers],
        seed=base,
        separation=bool(rule.params.enabled),
        give_way=counts,
        all_reached=all(r.metrics.get("reached_at_s") is not None for r in runs),
        mean_distance_error_m=float(np.mean(scored)) if scored else None,
        worst_distance_error_m=float(np.max(scored)) if scored else None,
        vessels={name: r.metrics for name, r in zip(names, runs)},
    )
    return FleetResult(metrics, runs, orders_log)


def _length_m(scenario, plant) -> float:
    """A vessel's waterline length, m: its parameters', or what a plant of the user's own states
    as ``waterline_length`` (0 if it does not: the vessel counts as a point)."""
    if scenario.params is not None:
        return float(scenario.params.waterline_length)
    try:
        length = float(getattr(plant, "waterline_length", 0.0) or 0.0)
    except (TypeError, ValueError):
        length = math.nan
    if not (math.isfinite(length) and 0.0 <= length <= 1e3):
        raise ScenarioError(f"vessel.plant: {scenario.plant_path}.waterline_length must be a length in [0, 1000] m, "
                            f"got {getattr(plant, 'waterline_length', None)!r}")
    return length


def _run_periods(episodes: list[Episode], *, rule, names: list[str]) -> tuple[list[dict[str, Any]], dict]:
    """Step every vessel through the run, applying the rule's orders before each period;
    returns the log of order changes and the count of give-way orders per vessel."""
    applied = [ep.scenario.goal for ep in episodes]
    last: list[tuple[str, int | None]] = [("goal", None)] * len(episodes)
    orders_log: list[dict[str, Any]] = []
    counts = {name: {"wait": 0, "detour": 0} for name in names}
    for _ in range(episodes[0].n_steps + 1):
        t = float(episodes[0].obs.t)
        orders = rule.update(t=t, positions=[ep.obs.eta[:2] for ep in episodes],
                             velocities=[world_from_body(float(ep.obs.nu[0]), float(ep.obs.nu[1]), float(ep.obs.eta[2]))
                                         for ep in episodes],
                             restricted=[_restricted(ep) for ep in episodes])
        for i, order in enumerate(orders):
            if order.goal != applied[i]:
                _set_goal(episodes[i].controller, order.goal)
                applied[i] = order.goal
                if order.kind != "goal" and (order.kind, order.other) != last[i]:   # a new give-way, not a waypoint
                    counts[names[i]][order.kind] += 1
                last[i] = (order.kind, order.other)
                orders_log.append({"t": t, "vessel": names[i], "kind": order.kind,
                                   "other": None if order.other is None else names[order.other],
                                   "goal": list(order.goal)})
        for ep in episodes:
            ep.step()
    return orders_log, counts


def separation_metrics(runs: list[RunResult], *, names: list[str], lengths: list[float],
                       safety_radius_m: float) -> dict[str, Any]:
    """The true separations of a fleet run.

    Returns
    -------
    dict
        ``min_separation_m`` (closest distance of two vessels' reference points), its
        ``min_separation_pair`` and ``min_separation_t_s``; ``min_clearance_m``, the closest
        distance less the two vessels' half waterline lengths (negative: their bounding circles
        overlapped, a collision is possible); ``time_below_safety_s``, the time any pair spent
        closer than the safety radius (s, summed over pairs).
    """
    best = (math.inf, None, None)
    clearance = math.inf
    below = 0.0
    t = runs[0].t
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    for i in range(len(runs)):
        for j in range(i):
            d = np.hypot(runs[i].true_eta[:, 0] - runs[j].true_eta[:, 0],
                         runs[i].true_eta[:, 1] - runs[j].true_eta[:, 1])
            k = int(np.argmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), [names[j], names[i]], float(t[k]))
            clearance = min(clearance, float(d[k]) - 0.5 * (lengths[i] + lengths[j]))
            below += float(np.count_nonzero(d < safety_radius_m)) * dt
    single = len(runs) < 2
    return {
        "min_separation_m": None if single else best[0],
        "min_separation_pair": best[1],
        "min_separation_t_s": best[2],
        "min_clearance_m": None if single else clearance,
        "time_below_safety_s": below,
        "safety_radius_m": float(safety_radius_m),
    }


def plot_fleet(result: FleetResult, *, fleet: FleetScenario, path: str | Path) -> Path:
    """Every vessel's path and goal, the safety circle round each goal, the closest approach."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    r = fleet.separation.safety_radius_m
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, run, scn) in enumerate(zip(fleet.vessel_names, result.runs, fleet.vessels)):
        c = colours[i % len(colours)]
        ax.plot(run.true_eta[:, 0], run.true_eta[:, 1], color=c, lw=1.2, label=name)
        ax.plot([run.true_eta[0, 0]], [run.true_eta[0, 1]], "o", color=c, ms=5)
        gx, gy, _ = scn.goal
        ax.plot([gx], [gy], "*", color=c, ms=12)
        ax.add_patch(plt.Circle((gx, gy), r, fill=False, color=c, ls=":", lw=0.8))
    m = result.metrics
    if m.get("min_separation_t_s") is not None:
        k = int(np.searchsorted(result.runs[0].t, m["min_separation_t_s"]))
        idx = [fleet.vessel_names.index(n) for n in m["min_separation_pair"]]
        xs = [result.runs[i].true_eta[k, 0] for i in idx]
        ys = [result.runs[i].true_eta[k, 1] for i in idx]
        ax.plot(xs, ys, "k--", lw=1.0, label=f"closest: {m['min_separation_m']:.1f} m at {m['min_separation_t_s']:.0f} s")
    return save_plan_view(fig, ax, path=path,
                          title=f"{fleet.name} / {', '.join(sorted(set(m.get('controllers', []))))}"
                                f" (safety radius {r:g} m{'' if m.get('separation', True) else ', no give-way'})")


def write_fleet(result: FleetResult, *, fleet: FleetScenario, out_dir: str | Path) -> Path:
    """``fleet.json`` (metrics and the give-way orders), ``fleet.png`` and, per vessel,
    ``<vessel>/metrics.json``, ``log.csv`` and ``trajectory.png`` in ``out_dir`` (atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, run, scn in zip(fleet.vessel_names, result.runs, fleet.vessels):
        write_run(run, out_dir=out / name, goal=scn.goal)
    plot_fleet(result, fleet=fleet, path=out / "fleet.png")
    atomic_write_json(out / "fleet.json", {**result.metrics, "orders": result.orders})
    return out
