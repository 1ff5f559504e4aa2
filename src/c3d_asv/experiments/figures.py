"""The paper's figures, re-made from a study's data (written to ``DIR/figures``).

- ``errors_GROUP.png``: mean distance error and mean heading error per test and controller,
  bars with +-1 standard error over the seeds (the paper's Figs. of the simulated and the
  lake tests);
- ``trajectories_TEST.png``: the paths of C3D before retraining (``c3d-nominal``) and after
  (``c3d``) on the test of a group with the most changes, with the 2 m and 4 m circles;
- ``detector_TEST.png``: the change point detector's statistic with its threshold and the
  change instant (drawn by :func:`c3d_asv.detection.plot_detector`);
- ``excitation.png``: the random-walk excitation signal and its spectrum, and
  ``step_response.png``: the step response fit and its Bode plot (drawn by the functions of
  :mod:`c3d_asv.excitation`).

Figures are written atomically; a figure that cannot be made (no data, a plotting function
not available) is reported in :attr:`FigureSet.problems` rather than stopping the study.
"""

from __future__ import annotations

import csv
import importlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from c3d_asv.io import atomic_savefig

__all__ = ["FigureSet", "make_figures", "plot_error_bars", "plot_before_after", "read_log", "save_plan_view"]

_COLOURS = {"pid": "tab:gray", "c3d-nominal": "tab:blue", "c3d": "tab:red", "oracle": "tab:green"}


@dataclass
class FigureSet:
    """Figures written and figures that could not be made.

    Attributes
    ----------
    written : list of Path
    problems : list of str
        One line per figure not made, saying why.
    """

    written: list[Path] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_plan_view(fig, ax, *, title: str, path: str | Path, title_size: float | None = None) -> Path:
    """Finish a plan view (equal axes in east / north metres, legend, grid) and write it to
    ``path`` atomically; the figure is closed."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title, fontsize=title_size)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = atomic_savefig(fig, path, dpi=110)
    _plt().close(fig)
    return out


def _colour(ctrl: str, i: int) -> str:
    return _COLOURS.get(ctrl, f"C{i % 10}")


def plot_error_bars(summary: dict[str, dict[str, dict[str, Any]]], *, tests: Sequence[str],
                    controllers: Sequence[str], path: str | Path, title: str) -> Path:
    """Grouped bars of mean distance error (m) and mean heading error (deg) with +-1 SEM.

    Parameters
    ----------
    summary : dict
        ``summary[test][controller][stat] = {"mean", "sem", "n"}`` (see
        :func:`~c3d_asv.experiments.report.summarise`).
    tests, controllers : sequence of str
        Bars: one group per test, one bar per controller.
    path : path
        Output PNG.
    title : str
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 2.2 * len(tests) + 3), 4.0))
    x = np.arange(len(tests))
    width = 0.8 / max(1, len(controllers))
    for ax, stat, ylabel in ((axes[0], "mean_distance_error_m", "mean distance error (m)"),
                             (axes[1], "mean_heading_error_deg", "mean heading error (deg)")):
        for i, c in enumerate(controllers):
            means = [summary[t][c][stat]["mean"] for t in tests]
            sems = [summary[t][c][stat]["sem"] for t in tests]
            m = np.array([np.nan if v is None else v for v in means], dtype=float)
            e = np.array([0.0 if v is None else v for v in sems], dtype=float)
            pos = x - 0.4 + width * (i + 0.5)
            ax.bar(pos, np.nan_to_num(m), width, yerr=e, capsize=3, color=_colour(c, i), label=c,
                   edgecolor="black", linewidth=0.5)
            for p, v in zip(pos, m):
                if not math.isfinite(v):  # never scored: mark it rather than draw a zero bar
                    ax.text(p, 0.0, "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
        ax.set_xticks(x)
        ax.set_xticklabels(tests, rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    out = atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return out


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a run's ``log.csv`` (numeric columns as float arrays, others as str arrays)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return {}
    header, body = rows[0], rows[1:]
    cols: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        vals = [r[j] if j < len(r) else "" for r in body]
        try:
            cols[name] = np.array([float(v) if v != "" else np.nan for v in vals])
        except ValueError:
            cols[name] = np.array(vals)
    return cols


def plot_before_after(logs: dict[str, dict[str, np.ndarray]], *, goal: Sequence[float], path: str | Path,
                      title: str, radii: Sequence[float] = (2.0, 4.0),
                      emphasis_from_s: dict[str, float] | None = None) -> Path:
    """Paths of several runs of one test on one axis, with the goal and the circles.

    Parameters
    ----------
    logs : dict of label to log columns
        Each with ``t`` (s), ``x``, ``y`` (m).
    goal : (x, y, psi)
        Goal pose (m, m, rad).
    path : path
        Output PNG.
    title : str
    radii : sequence of float
        Circles about the goal, m.
    emphasis_from_s : dict of label to float, optional
        Draw a run's path thin before this time and thick after it (e.g. after its last
        model swap: the path flown with the retrained model), s.
    """
    plt = _plt()
    emphasis_from_s = emphasis_from_s or {}
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    for i, (label, log) in enumerate(logs.items()):
        colour = _colour(label, i)
        t0 = emphasis_from_s.get(label)
        if t0 is not None and "t" in log and np.any(log["t"] >= t0):
            k = int(np.searchsorted(log["t"], t0))
            ax.plot(log["x"][: k + 1], log["y"][: k + 1], lw=0.8, color=colour, alpha=0.45,
                    label=f"{label} until {t0:.0f} s")
            ax.plot(log["x"][k:], log["y"][k:], lw=1.8, color=colour, label=f"{label} after {t0:.0f} s")
        else:
            ax.plot(log["x"], log["y"], lw=1.4, color=colour, label=label)
        ax.plot(log["x"][:1], log["y"][:1], "o", color=colour, ms=4)
    gx, gy, gpsi = goal
    for radius, style in zip(radii, ("--", ":", "-.")):
        ax.add_patch(plt.Circle((gx, gy), radius, fill=False, color="black", ls=style, lw=1.0,
                                label=f"{radius:g} m"))
    ax.plot([gx], [gy], marker="*", color="k", ms=12, ls="none", label="goal")
    ax.arrow(gx, gy, 1.5 * math.cos(gpsi), 1.5 * math.sin(gpsi), width=0.06, color="k")
    return save_plan_view(fig, ax, title=title, path=path, title_size=10)


def _external(module: str, attr: str):
    """``module.attr`` if the module and the attribute exist, else None."""
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        return None


def make_figures(config, *, results: dict[str, Any], out_dir: str | Path, scenarios) -> FigureSet:
    """Make every figure of the study into ``out_dir/figures``.

    Parameters
    ----------
    config : StudyConfig
    results : dict
        ``results.json`` content.
    out_dir : path
        The study folder (run logs are read from ``out_dir/runs``).
    scenarios : sequence of Scenario
        The tests.
    """
    from c3d_asv.experiments.study import run_dir

    out = Path(out_dir)
    figdir = out / "figures"
    figs = FigureSet()
    summary = results["summary"]
    controllers = results["config"]["controllers"]
    by_name = {s.name: s for s in scenarios}
    artefact_seed = next((s for s in config.artefact_seeds if s in config.seeds), None)

    def attempt(label: str, fn) -> None:
        try:
            made = fn()
        except Exception as exc:  # noqa: BLE001 - a figure that fails is reported, not fatal
            figs.problems.append(f"{label}: {type(exc).__name__}: {exc}")
            return
        if isinstance(made, str):
            figs.problems.append(f"{label}: {made}")
        elif made is not None:
            figs.written.extend(made if isinstance(made, list) else [made])

    for g in results["config"]["groups"]:
        attempt(f"errors_{g['key']}.png", lambda g=g: plot_error_bars(
            summary, tests=g["tests"], controllers=controllers, path=figdir / f"errors_{g['key']}.png",
            title=f"{g['title']}: mean error ± 1 standard error over {len(config.seeds)} seed(s)"))

    # before / after retraining, on the test of each group with the most changes
    for g in results["config"]["groups"]:
        changed = [t for t in g["tests"] if by_name[t].changes]
        if not changed:
            continue
        test = max(changed, key=lambda t: (len(by_name[t].changes), g["tests"].index(t)))
        name = f"trajectories_{test}.png"

        def before_after(test=test, name=name):
            if artefact_seed is None:
                return "no artefact seed among the study's seeds (no logs)"
            logs = {}
            for c in ("c3d-nominal", "c3d"):
                p = run_dir(out, test=test, controller=c, seed=artefact_seed) / "log.csv"
                if c in controllers and p.is_file():
                    logs[c] = read_log(p)
            if not logs:
                return f"no log of c3d-nominal or c3d on {test} (seed {artefact_seed})"
            run = next((r for r in results["runs"] if r["test"] == test and r["controller"] == "c3d"
                        and r["seed"] == artefact_seed), None)
            swaps = (run or {}).get("model_swaps_s") or []
            emphasis = {"c3d": max(swaps)} if swaps else {}
            return plot_before_after(logs, goal=by_name[test].goal, path=figdir / name, emphasis_from_s=emphasis,
                                     title=f"{test}, seed {artefact_seed}: C3D before (c3d-nominal) and after "
                                           f"retraining (c3d)")

        attempt(name, before_after)

    attempt("detector_*.png", lambda: _detector_figures(config, results=results, out=out, scenarios=scenarios,
                                                        seed=artefact_seed))
    attempt("excitation.png", lambda: _excitation_figure(figdir / "excitation.png", scenario=scenarios[0]))
    attempt("step_response.png", lambda: _step_response_figure(figdir / "step_response.png",
                                                               scenario=scenarios[0]))
    return figs


def _close(fig) -> None:
    if fig is not None and hasattr(fig, "savefig"):
        _plt().close(fig)


def _detector_figures(config, *, results, out: Path, scenarios, seed) -> list[Path] | str:
    plot = _external("c3d_asv.detection", "plot_detector")
    if plot is None:
        return "c3d_asv.detection.plot_detector is not available"
    from c3d_asv.experiments.study import run_dir

    detecting = [c for c in results["config"]["detecting_controllers"] if c in results["config"]["controllers"]]
    if not detecting:
        return "no detecting controller in this study"
    if seed is None:
        return "no artefact seed among the study's seeds (no logs)"
    ctrl = detecting[0]
    written: list[Path] = []
    missing: list[str] = []
    for sc in scenarios:
        info = results["tests"][sc.name]
        during = [c for c in info["change_times_s"] if 0.0 < c < info["duration_s"]]
        if not during:
            continue
        log_path = run_dir(out, test=sc.name, controller=ctrl, seed=seed) / "log.csv"
        if not log_path.is_file():
            missing.append(sc.name)
            continue
        log = read_log(log_path)
        if "detector_statistic" not in log or "detector_threshold" not in log:
            missing.append(f"{sc.name} (no detector columns in the log)")
            continue
        run = next((r for r in results["runs"] if r["test"] == sc.name and r["controller"] == ctrl
                    and r["seed"] == seed), None)
        detections = [d for d in (run or {}).get("detection_times_s") or [] if d >= during[0]]
        detection = detections[0] if detections else None
        thr = log["detector_threshold"]
        t = log["t"]
        # the threshold in force at the alarm (or at the change, when there was none)
        at = detection if detection is not None else during[0]
        k = int(min(np.searchsorted(t, at), len(t) - 1))
        threshold = float(thr[k]) if math.isfinite(thr[k]) else float(np.nanmedian(thr))
        path = out / "figures" / f"detector_{sc.name}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        fig = plot(t, log["detector_statistic"], threshold, during[0], detection, path,
                   title=f"{sc.name}: change point detector of {ctrl} (seed {seed})")
        _close(fig)
        written.append(path)
    if missing and not written:
        return f"no {ctrl} log with a detector statistic for {', '.join(missing)}"
    return written


def _excitation_figure(path: Path, *, scenario) -> Path | str:
    """The random walk that trained the nominal model, its spectrum and the vessel's poles."""
    plot = _external("c3d_asv.excitation", "plot_excitation") or _external("c3d_asv.excitation.plots",
                                                                          "plot_excitation")
    if plot is None:
        return "c3d_asv.excitation.plot_excitation is not available"
    from c3d_asv.control.factory import ControllerSettings
    from c3d_asv.excitation import RandomWalk

    training = ControllerSettings().nominal
    _, rw = training.resolved()
    fit = _step_fit(scenario)
    if isinstance(fit, str):
        return fit
    control_dt = fit[2]
    n = int(round(training.duration_s / control_dt))
    commands = RandomWalk(rw).generate(n_steps=n, control_dt=control_dt, seed=training.seed)
    poles = tuple(float(p) for p in fit[1].poles_hz)
    path.parent.mkdir(parents=True, exist_ok=True)
    return plot(commands, control_dt=control_dt, path=path, params=rw, poles_hz=poles)


_STEP_CACHE: dict[str, Any] = {}


def _step_fit(scenario):
    """A forward-thrust step test on the nominal vessel in calm water (a plant of the user's own:
    its nominal vessel in its own weather), its fit, and the plant's control period, s."""
    if scenario.params is None:
        key = repr(scenario)
    else:
        key = repr((scenario.params, scenario.physics_dt, scenario.control_dt, scenario.sensors))
    if key in _STEP_CACHE:
        return _STEP_CACHE[key]
    run_step_test = _external("c3d_asv.excitation.step_response", "run_step_test")
    fit_step_response = _external("c3d_asv.excitation.step_response", "fit_step_response")
    if run_step_test is None or fit_step_response is None:
        return "c3d_asv.excitation.step_response (run_step_test, fit_step_response) is not available"
    from c3d_asv.vessel import Simulator

    if scenario.params is None:
        plant = scenario.make_plant(changes=False, faults=False)
    else:
        plant = Simulator(params=scenario.params, physics_dt=scenario.physics_dt, control_dt=scenario.control_dt,
                          sensors=scenario.sensors)
    test = run_step_test(plant, command=1.0, before=0.0, seed=0)
    _STEP_CACHE[key] = (test, fit_step_response(test), float(plant.control_dt))
    return _STEP_CACHE[key]


def _step_response_figure(path: Path, *, scenario) -> Path | str:
    plot = _external("c3d_asv.excitation", "plot_step_response") or _external("c3d_asv.excitation.plots",
                                                                             "plot_step_response")
    if plot is None:
        return "c3d_asv.excitation.plot_step_response is not available"
    got = _step_fit(scenario)
    if isinstance(got, str):
        return got
    test, fit, _ = got
    path.parent.mkdir(parents=True, exist_ok=True)
    return plot(test, fit, path=path)
