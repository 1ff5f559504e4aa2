"""A study's results: ``results.json`` (machine-readable) and ``report.md`` (for people).

``results.json`` holds the configuration, the seeds, the timing, every run's metrics, and
``summary[test][controller]`` where each statistic is ``{"mean", "sem", "n"}`` over the seeds
whose run produced it (``sem`` is the standard error of the mean, ``std(ddof=1) / sqrt(n)``,
``None`` for fewer than two values):

- ``mean_distance_error_m``, ``std_distance_error_m`` (m), ``mean_heading_error_deg``,
  ``std_heading_error_deg`` (deg): the paper's metrics (60 s from the first time within 2 m;
  for a controller that swaps models, after the last swap);
- ``detection_delay_s`` (s): first detection after a change, for runs that detected one;
- ``matched_filter_delay_s`` (s): for runs with a change during the run on the built-in
  simulator, how soon an ideal detector that knows the change could see it on the run's own
  commands (:func:`~c3d_asv.detection.evaluation.matched_filter_reference`): the part of a
  detection delay that the data themselves impose;
- ``vrx_pose_error``: VRX's station-keeping score;
- ``final_mean_distance_error_m`` (m), ``final_mean_heading_error_deg`` (deg): the errors over
  the last scoring window (60 s) of each run, the same interval for every controller (beyond
  the paper; see :mod:`c3d_asv.experiments.metrics`);
- ``command_step_mean``, ``command_abs_mean``: how much the thruster commands change from one
  control period to the next, and their size, while holding station (command units).

It also holds ``goals`` (issue goals, measured, pass or fail), ``paper`` (the paper's numbers
beside ours) and ``problems`` (runs where something went wrong).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from c3d_asv import __version__
from c3d_asv.experiments.executors import available_cores
from c3d_asv.io import atomic_write_text

__all__ = [
    "SCHEMA",
    "STATISTICS",
    "StudyGoals",
    "PaperClaims",
    "PAPER_CLAIMS",
    "mean_sem",
    "summarise",
    "run_problems",
    "evaluate_goals",
    "compare_with_paper",
    "build_results",
    "render_report",
    "write_report",
]

#: Identifier of the results.json layout.
SCHEMA = "c3d-asv/study-results/1"

#: The per-run metrics summarised as mean and standard error.
STATISTICS: tuple[str, ...] = (
    "mean_distance_error_m",
    "std_distance_error_m",
    "mean_heading_error_deg",
    "std_heading_error_deg",
    "detection_delay_s",
    "matched_filter_delay_s",
    "vrx_pose_error",
    "final_mean_distance_error_m",
    "final_mean_heading_error_deg",
    "command_step_mean",
    "command_abs_mean",
)


@dataclass(frozen=True)
class StudyGoals:
    """The goals of the study (issue 6), each one row of the report.

    Attributes
    ----------
    controller : str
        The controller the goals are about.
    error_limits : tuple of (group key, m, deg)
        Mean distance and heading error limits in every test of a group.
    improvement_group : str
        Group whose changed tests must show the improvement.
    baselines : tuple of str
        Controllers that ignore changes; ``controller`` must be ``min_improvement`` below each.
    min_improvement : float
        Fraction, e.g. 0.4 for "at least 40 % below".
    oracle : str
        The perfect-knowledge reference.
    oracle_tolerance : float
        ``controller`` within this fraction above ``oracle``.
    delay_limits : tuple of (group key or test name, s)
        Mean detection delay limits in the tests with a change during the run.
    wall_limit_s : float
        Wall time of the whole default study, s.
    """

    controller: str = "c3d"
    error_limits: tuple[tuple[str, float, float], ...] = (("simulation", 1.0, 5.0), ("lake", 1.2, 8.0))
    improvement_group: str = "simulation"
    baselines: tuple[str, ...] = ("pid", "c3d-nominal")
    min_improvement: float = 0.40
    oracle: str = "oracle"
    oracle_tolerance: float = 0.20
    delay_limits: tuple[tuple[str, float], ...] = (("simulation", 1.5), ("real_motor", 3.0))
    wall_limit_s: float = 600.0


@dataclass(frozen=True)
class PaperClaims:
    """The paper's reported numbers (section III).

    Attributes
    ----------
    controller : str
        Our controller that corresponds to the paper's "C3D Retrain".
    error_bounds : tuple of (group key, m, deg)
        "position error below ... and heading error below ..." in every test of a group.
    min_improvement : float
        "at least 13.9 % improvement in mean distance error ... compared to the methods that
        do not consider system changes".
    baselines : tuple of str
        Those methods.
    detection_delays : tuple of (test, s)
        Detection delays reported per test.
    """

    controller: str = "c3d"
    error_bounds: tuple[tuple[str, float, float], ...] = (("simulation", 1.9, 9.7), ("lake", 1.6, 12.8))
    min_improvement: float = 0.139
    baselines: tuple[str, ...] = ("pid", "c3d-nominal")
    detection_delays: tuple[tuple[str, float], ...] = (
        ("motor", 3.6), ("motor_rudder", 1.8), ("motor_rudder_load", 2.8), ("real_motor", 6.6),
    )


#: The numbers of the paper.
PAPER_CLAIMS = PaperClaims()


# -- statistics ------------------------------------------------------------------------------

def mean_sem(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """``{"mean", "sem", "n"}`` of the finite values (None and NaN are left out).

    Examples
    --------
    >>> mean_sem([1.0, 3.0, None])
    {'mean': 2.0, 'sem': 1.0, 'n': 2}
    """
    x = np.array([float(v) for v in values if v is not None and math.isfinite(float(v))], dtype=float)
    if x.size == 0:
        return {"mean": None, "sem": None, "n": 0}
    sem = float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else None
    return {"mean": float(x.mean()), "sem": sem, "n": int(x.size)}


def _changes_during_run(run: dict[str, Any]) -> list[float]:
    dur = run.get("duration_s") or math.inf
    return [c for c in run.get("change_times_s") or [] if 0.0 < c < dur]


def summarise(runs: Sequence[dict[str, Any]], *, tests: Sequence[str], controllers: Sequence[str],
              detecting: Sequence[str] = ("c3d",)) -> dict[str, dict[str, dict[str, Any]]]:
    """``summary[test][controller]``: each of :data:`STATISTICS` as ``{"mean", "sem", "n"}``,
    plus ``runs`` (finished runs), ``scored`` (runs with errors), ``seeds``,
    ``false_alarms`` (total), ``missed_detections`` (for detecting controllers), ``retrains``.
    """
    summary: dict[str, dict[str, dict[str, Any]]] = {}
    for test in tests:
        summary[test] = {}
        for ctrl in controllers:
            sel = [r for r in runs if r.get("test") == test and r.get("controller") == ctrl]
            entry: dict[str, Any] = {k: mean_sem([r.get(k) for r in sel]) for k in STATISTICS}
            entry["runs"] = len(sel)
            entry["scored"] = sum(r.get("mean_distance_error_m") is not None for r in sel)
            entry["seeds"] = sorted(int(r["seed"]) for r in sel)
            entry["false_alarms"] = int(sum(int(r.get("false_alarms") or 0) for r in sel))
            entry["missed_detections"] = (
                sum(1 for r in sel if _changes_during_run(r) and r.get("detection_delay_s") is None)
                if ctrl in detecting else None
            )
            entry["retrains"] = int(sum(len(r.get("retrains") or []) for r in sel))
            summary[test][ctrl] = entry
    return summary


def run_problems(runs: Sequence[dict[str, Any]], failures: Sequence[dict[str, Any]], *,
                 detecting: Sequence[str] = ("c3d",)) -> list[dict[str, Any]]:
    """Runs where something went wrong, one row per problem.

    Exceptions; runs that were not scored or whose window was cut short (the metrics'
    ``reason``); runs that reached the goal and were not within the reach radius over the
    last window (the metrics' ``final_reason``: the paper's window, which closes 60 s after
    the arrival, can score such a run well); invalid commands; false alarms; missed detections (detecting controllers,
    a change during the run and no detection); rejected retrains; new models put back after
    their probation; failed Riccati designs; failsafe episodes; a velocity sensor slower than the control loop (C3D's detector and
    relearning cannot work with it).
    """
    rows: list[dict[str, Any]] = []

    def add(r: dict[str, Any], kind: str, problem: str) -> None:
        rows.append({"test": r.get("test"), "controller": r.get("controller"), "seed": r.get("seed"),
                     "kind": kind, "problem": problem})

    for f in failures:
        add(f, "raised", f"raised: {f.get('error')}")
    for r in runs:
        if r.get("reason"):
            kind = "not_scored" if r.get("mean_distance_error_m") is None else "short_window"
            add(r, kind, str(r["reason"]))
        if r.get("final_reason"):
            add(r, "lost_station", str(r["final_reason"]))
        if r.get("invalid_commands"):
            add(r, "invalid_commands", f"{r['invalid_commands']} invalid (non-finite) commands replaced by zero thrust")
        if r.get("false_alarms"):
            add(r, "false_alarm", f"{r['false_alarms']} false alarm(s) (detections at {_fmt_times(r.get('detection_times_s'))})")
        if r.get("controller") in detecting and _changes_during_run(r) and r.get("detection_delay_s") is None:
            add(r, "missed_detection", f"change at {_fmt_times(_changes_during_run(r))} not detected")
        rejected = [x for x in r.get("retrains") or [] if not x.get("accepted")]
        if rejected:
            why = "; ".join(str(x.get("reason") or "rejected") for x in rejected)
            add(r, "retrain_rejected", f"{len(rejected)} retrain(s) rejected ({why})")
        put_back = [e for e in r.get("events") or [] if e.get("kind") == "probation_failed"]
        if put_back:
            why = ", ".join(_put_back_why(e.get("detail") or {}) for e in put_back)
            add(r, "model_put_back", f"{len(put_back)} new model(s) put back after the probation ({why})")
        kinds: dict[str, int] = {}
        for e in r.get("events") or []:
            if e.get("kind") in ("riccati_failed", "failsafe", "slow_velocity_sensor"):
                kinds[e["kind"]] = kinds.get(e["kind"], 0) + 1
        for kind, n in kinds.items():
            add(r, kind, f"{n} {kind} event(s)")
    rows.sort(key=lambda x: (str(x["test"]), str(x["controller"]), int(x["seed"] or 0)))
    return rows


def _put_back_why(detail: dict[str, Any]) -> str:
    """Why a probation put the old model back: the way the vessel made, or the prediction errors."""
    if detail.get("stalled"):
        try:
            return (f"the vessel made {float(detail['made_m']):.1f} m of the {float(detail['asked_m']):.1f} m "
                    f"toward the goal that the far mode asked")
        except (KeyError, TypeError, ValueError):
            return "the vessel made too little way toward the goal"
    return f"its prediction error {_ratio(detail)} the old model's"


def _ratio(detail: dict[str, Any]) -> str:
    """``"1.8x"``: a probation's new over old prediction error (``"?"`` if unknown)."""
    new, old = detail.get("new_error"), detail.get("old_error")
    try:
        return f"{float(new) / float(old):.1f}x"
    except (TypeError, ValueError, ZeroDivisionError):
        return "?"


def _fmt_times(times) -> str:
    times = list(times or [])
    return ", ".join(f"{t:.1f} s" for t in times) if times else "-"


# -- goals -----------------------------------------------------------------------------------

def _group_tests(groups: Sequence[dict[str, Any]], key: str, tests: Sequence[str]) -> list[str]:
    for g in groups:
        if g["key"] == key:
            return [t for t in g["tests"] if t in tests]
    return [key] if key in tests else []


def _stat(summary, test: str, ctrl: str, name: str) -> float | None:
    try:
        return summary[test][ctrl][name]["mean"]
    except KeyError:
        return None


def _row(goal: str, measured: str, passed: bool | None, note: str = "") -> dict[str, Any]:
    return {"goal": goal, "measured": measured, "pass": passed, "note": note}


def _f(x: float | None, unit: str = "", digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}{unit}"


def evaluate_goals(results: dict[str, Any], *, goals: StudyGoals = StudyGoals(),
                   changed_tests: Sequence[str] = (), unchanged_tests: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Measure each goal; ``pass`` is True, False, or None when it cannot be measured here.

    Parameters
    ----------
    results : dict
        ``results.json`` content (``summary``, ``config``, ``timing``, ``runs``).
    goals : StudyGoals
    changed_tests, unchanged_tests : sequence of str
        Tests with a change during the run, and tests with no change at all.
    """
    summary = results["summary"]
    tests = list(summary)
    groups = results["config"]["groups"]
    c = goals.controller
    rows: list[dict[str, Any]] = []
    for key, lim_d, lim_h in goals.error_limits:
        members = _group_tests(groups, key, tests)
        for label, stat, lim, unit in (("distance", "mean_distance_error_m", lim_d, " m"),
                                       ("heading", "mean_heading_error_deg", lim_h, " deg")):
            vals = {t: _stat(summary, t, c, stat) for t in members}
            goal = f"`{c}` mean {label} error < {lim:g}{unit} in every {key} test"
            if not members or c not in results["config"]["controllers"]:
                rows.append(_row(goal, "n/a", None, "not in this study"))
                continue
            missing = [t for t, v in vals.items() if v is None]
            worst = max((v for v in vals.values() if v is not None), default=None)
            wt = max((t for t in vals if vals[t] is not None), key=lambda t: vals[t], default=None)
            measured = f"worst {_f(worst, unit)} ({wt})" if worst is not None else "n/a"
            if missing:
                measured += f"; not scored: {', '.join(missing)}"
            rows.append(_row(goal, measured, (not missing) and worst < lim,
                             _oracle_worst_note(summary, members, goals.oracle, stat, unit, c)))
    # improvement over the baselines and closeness to the oracle
    members = [t for t in _group_tests(groups, goals.improvement_group, tests) if t in changed_tests]
    for base in goals.baselines:
        goal = (f"`{c}` at least {goals.min_improvement:.0%} below `{base}` in mean distance error "
                f"in every changed {goals.improvement_group} test")
        row = _improvement_row(goal, summary, members, c, base, goals.min_improvement)
        if goals.oracle != c and all(goals.oracle in summary.get(t, {}) for t in members) and members:
            ref = _improvement_row(goal, summary, members, goals.oracle, base, goals.min_improvement)
            row["note"] = f"for reference, `{goals.oracle}` (true model): {ref['measured']}"
        rows.append(row)
    goal = (f"`{c}` within {goals.oracle_tolerance:.0%} of `{goals.oracle}` in mean distance error "
            f"in every changed {goals.improvement_group} test")
    ratios = {}
    for t in members:
        a, o = _stat(summary, t, c, "mean_distance_error_m"), _stat(summary, t, goals.oracle, "mean_distance_error_m")
        ratios[t] = (a / o - 1.0) if (a is not None and o) else None
    if not members or any(v is None for v in ratios.values()):
        rows.append(_row(goal, _ratio_text(ratios, "above"), None if not members else False,
                         "" if members else "not in this study"))
    else:
        worst = max(ratios.values())
        rows.append(_row(goal, _ratio_text(ratios, "above"), worst <= goals.oracle_tolerance))
    # detection delays
    for key, lim in goals.delay_limits:
        members = [t for t in _group_tests(groups, key, tests) if t in changed_tests]
        is_group = any(g["key"] == key for g in groups)
        where = f"the changed {key} tests" if is_group else key
        goal = f"`{c}` detection delay <= {lim:g} s in {where}"
        if not members or c not in results["config"]["controllers"]:
            rows.append(_row(goal, "n/a", None, "not in this study"))
            continue
        parts, refs, ok = [], [], True
        for t in members:
            e = summary[t][c]
            d = e["detection_delay_s"]["mean"]
            missed = e.get("missed_detections") or 0
            parts.append(f"{t} {_f(d, ' s')}" + (f" ({missed} missed)" if missed else ""))
            ok = ok and d is not None and d <= lim and not missed
            ref = (e.get("matched_filter_delay_s") or {}).get("mean")
            if ref is not None:
                refs.append(f"{t} {_f(ref, ' s')}")
        note = ("for reference, a matched filter that knows the change, on the same runs' commands: "
                + "; ".join(refs)) if refs else ""
        rows.append(_row(goal, "; ".join(parts), ok, note))
    # false alarms on the tests without change
    members = [t for t in unchanged_tests if t in tests]
    goal = f"no false alarm of `{c}` in {', '.join(members) or 'the unchanged tests'} across all seeds"
    if not members or c not in results["config"]["controllers"]:
        rows.append(_row(goal, "n/a", None, "not in this study"))
    else:
        n = sum(summary[t][c]["false_alarms"] for t in members)
        runs = sum(summary[t][c]["runs"] for t in members)
        rows.append(_row(goal, f"{n} false alarm(s) in {runs} runs", n == 0))
    # wall time
    timing = results["timing"]
    cfg = results["config"]
    goal = f"whole default study in <= {goals.wall_limit_s / 60:g} min on this machine ({timing['cores']} cores)"
    measured = f"{timing['total_wall_s'] / 60:.1f} min ({timing['computed']} runs computed, {timing['reused']} reused)"
    if timing["reused"] or timing.get("failed"):
        rows.append(_row(goal, measured, None, "not a complete fresh run in one call (resumed or failures)"))
    elif cfg["quick"] or not cfg.get("is_default", False):
        rows.append(_row(goal, measured, None, "not the default study (quick or reduced)"))
    else:
        rows.append(_row(goal, measured, timing["total_wall_s"] <= goals.wall_limit_s))
    return rows


def _oracle_worst_note(summary, members, oracle: str, stat: str, unit: str, c: str) -> str:
    """``"for reference, `oracle` worst ..."`` when the oracle ran every one of ``members``."""
    if oracle == c or not members or not all(oracle in summary.get(t, {}) for t in members):
        return ""
    vals = {t: _stat(summary, t, oracle, stat) for t in members}
    if any(v is None for v in vals.values()):
        return ""
    wt = max(vals, key=lambda t: vals[t])
    return f"for reference, `{oracle}` (true model): worst {_f(vals[wt], unit)} ({wt})"


def _improvement_row(goal, summary, members, c, base, need) -> dict[str, Any]:
    vals = {}
    for t in members:
        a, b = _stat(summary, t, c, "mean_distance_error_m"), _stat(summary, t, base, "mean_distance_error_m")
        vals[t] = (1.0 - a / b) if (a is not None and b) else None
    if not members:
        return _row(goal, "n/a", None, "not in this study")
    if any(v is None for v in vals.values()):
        return _row(goal, _ratio_text(vals, "below"), False)
    return _row(goal, _ratio_text(vals, "below"), min(vals.values()) >= need)


def _ratio_text(vals: dict[str, float | None], word: str) -> str:
    if not vals:
        return "n/a"
    return "; ".join(f"{t} {'n/a' if v is None else f'{100 * v:.0f} %'}" for t, v in vals.items()) + f" {word}"


def compare_with_paper(results: dict[str, Any], *, claims: PaperClaims = PAPER_CLAIMS,
                       changed_tests: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Our numbers beside the paper's; ``holds`` says whether ours meet the paper's."""
    summary = results["summary"]
    tests = list(summary)
    groups = results["config"]["groups"]
    c = claims.controller
    rows: list[dict[str, Any]] = []

    def row(claim, paper, ours, holds):
        rows.append({"claim": claim, "paper": paper, "ours": ours, "holds": holds})

    for key, bd, bh in claims.error_bounds:
        members = _group_tests(groups, key, tests)
        for label, stat, bound, unit in (("distance", "mean_distance_error_m", bd, " m"),
                                         ("heading", "mean_heading_error_deg", bh, " deg")):
            vals = [_stat(summary, t, c, stat) for t in members]
            claim = f"C3D after retraining, mean {label} error, every {key} test"
            if not members or any(v is None for v in vals):
                row(claim, f"< {bound:g}{unit}", "n/a", None)
            else:
                worst = max(vals)
                row(claim, f"< {bound:g}{unit}", f"max {worst:.2f}{unit}", worst < bound)
    # the paper's claim is about its own tests: those of its groups, not scenario files added
    paper_tests = {t for key, _, _ in claims.error_bounds for t in _group_tests(groups, key, tests)}
    members = [t for t in tests if t in paper_tests and (t in changed_tests or _has_start_change(results, t))]
    vals = []
    for t in members:
        for base in claims.baselines:
            a, b = _stat(summary, t, c, "mean_distance_error_m"), _stat(summary, t, base, "mean_distance_error_m")
            vals.append((1.0 - a / b) if (a is not None and b) else None)
    claim = "mean distance error below the methods that ignore changes, every changed test of the paper's"
    if not vals or any(v is None for v in vals):
        row(claim, f">= {100 * claims.min_improvement:.1f} %", "n/a", None)
    else:
        row(claim, f">= {100 * claims.min_improvement:.1f} %", f"min {100 * min(vals):.1f} %",
            min(vals) >= claims.min_improvement)
    for test, delay in claims.detection_delays:
        claim = f"detection delay, {test}"
        if test not in summary or c not in summary[test]:
            row(claim, f"{delay:g} s", "n/a", None)
            continue
        d = summary[test][c]["detection_delay_s"]
        ours = "n/a" if d["mean"] is None else f"{d['mean']:.2f} s" + (f" ± {d['sem']:.2f}" if d["sem"] else "")
        row(claim, f"{delay:g} s", ours, None if d["mean"] is None else d["mean"] <= delay)
    return rows


def _has_start_change(results: dict[str, Any], test: str) -> bool:
    return bool(results.get("tests", {}).get(test, {}).get("changes_at_start"))


# -- results.json ----------------------------------------------------------------------------

def build_results(config, outcome, *, scenarios, workers: int, total_wall_s: float | None = None,
                  goals: StudyGoals = StudyGoals(), claims: PaperClaims = PAPER_CLAIMS) -> dict[str, Any]:
    """The ``results.json`` content of a study.

    Parameters
    ----------
    config : StudyConfig
    outcome : StudyOutcome
        Runs, failures, counts and timing.
    scenarios : sequence of Scenario
        The tests, in order.
    workers : int
        Parallel workers used.
    total_wall_s : float, optional
        Wall time of the whole call so far, s (default: the runs' wall time).
    """
    from c3d_asv.experiments.study import StudyConfig

    tests = [s.name for s in scenarios]
    grouped = {t for g in config.groups for t in g.tests}
    groups = [{"key": g.key, "title": g.title, "tests": [t for t in g.tests if t in tests]} for g in config.groups]
    groups = [g for g in groups if g["tests"]]
    rest = [t for t in tests if t not in grouped]
    if rest:
        groups.append({"key": "other", "title": "Other tests", "tests": rest})
    info = {}
    for s in scenarios:
        dur = s.duration_s if config.duration_s is None else float(config.duration_s)
        info[s.name] = {
            "description": s.description,
            "duration_s": dur,
            "change_times_s": sorted({c.time_s for c in s.changes}),
            "changes_during_run": any(0.0 < c.time_s < dur for c in s.changes),
            "changes_at_start": any(c.time_s <= 0.0 for c in s.changes),
            "manual_retrain_s": list(s.manual_retrain_s),
        }
    default = StudyConfig()
    is_default = (tuple(config.tests) == default.tests and tuple(config.controllers) == default.controllers
                  and tuple(config.seeds) == default.seeds and config.duration_s is None and not config.quick)
    summary = summarise(outcome.runs, tests=tests, controllers=config.controllers,
                        detecting=config.detecting_controllers)
    results: dict[str, Any] = {
        "schema": SCHEMA,
        "package_version": __version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "config": {
            "tests": tests,
            "controllers": list(config.controllers),
            "seeds": list(config.seeds),
            "duration_s": config.duration_s,
            "artefact_seeds": list(config.artefact_seeds),
            "quick": config.quick,
            "is_default": is_default,
            "groups": groups,
            "detecting_controllers": list(config.detecting_controllers),
        },
        "seeds": list(config.seeds),
        "tests": info,
        "timing": {
            "runs_wall_s": outcome.wall_s,
            "total_wall_s": outcome.wall_s if total_wall_s is None else float(total_wall_s),
            "run_wall_s_sum": float(sum(r.get("wall_s") or 0.0 for r in outcome.runs)),
            "computed": outcome.computed,
            "reused": outcome.reused,
            "failed": len(outcome.failures),
            "not_run": outcome.runs_not_made,
            "planned": len(tests) * len(config.controllers) * len(config.seeds),
            "workers": int(workers),
            "cores": available_cores(),
            "load_average_1min": _load(),
        },
        "summary": summary,
        "runs": list(outcome.runs),
        "failures": list(outcome.failures),
        "not_run": list(outcome.not_run),
        "problems": run_problems(outcome.runs, outcome.failures, detecting=config.detecting_controllers),
    }
    refresh_assessment(results, goals=goals, claims=claims)
    return results


def _load() -> float | None:
    """The 1-minute load average (other work sharing the cores), if the OS reports it."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def refresh_assessment(results: dict[str, Any], *, goals: StudyGoals = StudyGoals(),
                       claims: PaperClaims = PAPER_CLAIMS) -> dict[str, Any]:
    """(Re)compute ``goals`` and ``paper`` in ``results`` (e.g. after the timing changed)."""
    info = results["tests"]
    changed = [t for t, i in info.items() if i["changes_during_run"]]
    unchanged = [t for t, i in info.items() if not i["change_times_s"]]
    results["goals"] = evaluate_goals(results, goals=goals, changed_tests=changed, unchanged_tests=unchanged)
    results["paper"] = compare_with_paper(results, claims=claims, changed_tests=changed)
    return results


# -- report.md -------------------------------------------------------------------------------

def _pm(stat: dict[str, Any], digits: int = 2) -> str:
    if stat["mean"] is None:
        return "n/a"
    s = f"{stat['mean']:.{digits}f}"
    if stat["sem"] is not None:
        s += f" ± {stat['sem']:.{digits}f}"
    return s


def _verdict(p: bool | None) -> str:
    return "n/a" if p is None else ("**pass**" if p else "**FAIL**")


def _esc(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _group_rows(group: dict, cfg: dict, summary: dict, cells: Callable[[dict], list[str]]) -> list[str]:
    """One table row per test of ``group`` and controller: the test, the controller, then
    ``cells(summary[test][controller])``."""
    return ["| " + " | ".join([t, c, *cells(summary[t][c])]) + " |"
            for t in group["tests"] for c in cfg["controllers"]]


def render_report(results: dict[str, Any], *, figures: Sequence[Path] = (), figure_problems: Sequence[str] = (),
                  out_dir: Path | None = None) -> str:
    """The Markdown report of a study (``results.json`` content in, text out)."""
    cfg, timing, summary = results["config"], results["timing"], results["summary"]
    lines = ["# Station-keeping study: C3D and baselines", ""]
    mode = "quick (CI) " if cfg["quick"] else ""
    dur = "each scenario's own duration" if cfg["duration_s"] is None else f"runs shortened to {cfg['duration_s']:g} s"
    lines += [
        f"A {mode}study of {len(cfg['tests'])} tests x {len(cfg['controllers'])} controllers "
        f"({', '.join(cfg['controllers'])}) x {len(cfg['seeds'])} seeds ({_seed_text(cfg['seeds'])}), {dur}. "
        f"Package {results['package_version']}, {results['created']}.",
        "",
        f"Wall time: {timing['total_wall_s']:.1f} s in all ({timing['runs_wall_s']:.1f} s of runs; "
        f"{timing['computed']} runs computed, {timing['reused']} reused from an earlier call, "
        f"{timing['failed']} failed"
        + (f", {timing['not_run']} not run (below)" if timing.get("not_run") else "")
        + f") with {timing['workers']} worker(s) on {timing['cores']} cores. "
        f"Sum of the runs' own wall times: {timing['run_wall_s_sum']:.1f} s."
        + (f" Load average when the runs ended: {timing['load_average_1min']:.1f}."
           if timing.get("load_average_1min") is not None else ""),
        "",
        "Errors are over 60 s from the first time the vessel is within 2 m of the goal (for `c3d`, after "
        "its last model swap), computed on the true trajectory; values are mean ± standard error over "
        "the seeds.",
        "",
        "## Goals",
        "",
        "| goal | measured | result | note |",
        "|---|---|---|---|",
    ]
    for g in results["goals"]:
        lines.append(f"| {_esc(g['goal'])} | {_esc(g['measured'])} | {_verdict(g['pass'])} | {_esc(g['note'])} |")
    lines += ["", "## Our numbers beside the paper's", "", "| claim | paper | ours | ours meet it |", "|---|---|---|---|"]
    for r in results["paper"]:
        lines.append(f"| {_esc(r['claim'])} | {r['paper']} | {r['ours']} | {_verdict(r['holds'])} |")
    for g in cfg["groups"]:
        lines += ["", f"## {g['title']}", "",
                  "| test | controller | mean distance error (m) | std distance (m) | mean heading error (deg) "
                  "| std heading (deg) | detection delay (s) | false alarms | scored / runs |",
                  "|---|---|---|---|---|---|---|---|---|"]
        lines += _group_rows(g, cfg, summary, lambda e: [
            _pm(e["mean_distance_error_m"]), _pm(e["std_distance_error_m"]), _pm(e["mean_heading_error_deg"]),
            _pm(e["std_heading_error_deg"]), _pm(e["detection_delay_s"]), str(e["false_alarms"]),
            f"{e['scored']} / {e['runs']}"])
        lines += ["", f"Late in the run ({g['title'].lower()}): the errors over the last scoring window of "
                  "every run (60 s unless the scenario sets another), one interval for every controller; "
                  "VRX's score over the whole run; and how much the thruster commands change from one "
                  "control period to the next and how large they are, from the first arrival within 2 m to "
                  "the end (command units, full thrust = 1; see the notes of `c3d_asv.experiments.metrics`).",
                  "",
                  "| test | controller | last window: mean distance error (m) | last window: mean heading error (deg) "
                  "| VRX pose error | command change per step | mean command magnitude |",
                  "|---|---|---|---|---|---|---|"]
        lines += _group_rows(g, cfg, summary, lambda e: [
            _pm(e[k]) for k in ("final_mean_distance_error_m", "final_mean_heading_error_deg", "vrx_pose_error",
                                "command_step_mean", "command_abs_mean")])
    lines += ["", "## Figures", ""]
    for p in figures:
        rel = Path(p).relative_to(out_dir) if out_dir is not None and Path(p).is_relative_to(out_dir) else Path(p)
        lines.append(f"- [{rel.as_posix()}]({rel.as_posix()})")
    for msg in figure_problems:
        lines.append(f"- not made: {_esc(msg)}")
    if not figures and not figure_problems:
        lines.append("- none")
    if results.get("not_run"):
        lines += ["", "## Runs not made", "",
                  "Controllers that cannot run a test at all (not counted as failed):", "",
                  "| test | controller | seeds | why |", "|---|---|---|---|"]
        for x in results["not_run"]:
            lines.append(f"| {x['test']} | {x['controller']} | {_seed_text(x['seeds'])} | {_esc(x['reason'])} |")
    lines += ["", "## Runs where something went wrong", ""]
    probs = results["problems"]
    if not probs:
        lines.append("None.")
    else:
        kinds = sorted({p.get("kind", "other") for p in probs})
        ctrls = [c for c in cfg["controllers"] if any(p["controller"] == c for p in probs)]
        ctrls += sorted({str(p["controller"]) for p in probs} - set(ctrls))
        lines += ["Runs with each kind of problem, by controller:", "",
                  "| problem | " + " | ".join(ctrls) + " |", "|---|" + "---|" * len(ctrls)]
        for k in kinds:
            counts = [len({(p["test"], p["seed"]) for p in probs if p.get("kind", "other") == k
                           and p["controller"] == c}) for c in ctrls]
            lines.append(f"| {k} | " + " | ".join(str(n) for n in counts) + " |")
        lines += ["", "| test | controller | seed | problem |", "|---|---|---|---|"]
        for p in probs:
            lines.append(f"| {p['test']} | {p['controller']} | {p['seed']} | {_esc(p['problem'])} |")
    return "\n".join(lines) + "\n"


def _seed_text(seeds: Sequence[int]) -> str:
    s = sorted(seeds)
    if s and s == list(range(s[0], s[-1] + 1)) and len(s) > 2:
        return f"{s[0]}..{s[-1]}"
    return ", ".join(str(x) for x in s)


def write_report(results: dict[str, Any], *, path: str | Path, figures=None) -> Path:
    """Write ``report.md`` atomically; ``figures`` is a :class:`~c3d_asv.experiments.figures.FigureSet`."""
    path = Path(path)
    written = list(figures.written) if figures is not None else []
    problems = list(figures.problems) if figures is not None else []
    text = render_report(results, figures=written, figure_problems=problems, out_dir=path.parent)
    return atomic_write_text(path, text)
