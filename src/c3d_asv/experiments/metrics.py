"""Run metrics, as the paper defines them, computed from the *true* trajectory.

- distance error :math:`e_d = \\sqrt{(x - x_g)^2 + (y - y_g)^2}`, m;
- heading error :math:`e_h = |\\mathrm{wrap}(\\psi - \\psi_g)|`, deg;
- both recorded from the first time the vessel is within ``reach_radius_m`` (2 m) of the goal,
  over the next ``window_s`` (60 s); for a controller that swaps models (C3D), from the first
  time within 2 m *after the last model swap* (the paper's "C3D after retraining");
- ``vrx_pose_error``: VRX's station-keeping score, the mean over the run of
  :math:`E = d + 0.75^d e_h` (heading error in rad);
- ``final_mean_distance_error_m``, ``final_mean_heading_error_deg`` (beyond the paper): the
  same errors over the *last* ``window_s`` of the run, one interval for every controller.
  The paper's window starts when the vessel first arrives (after the swap for C3D), so
  controllers are scored over different stretches of time; an underactuated hull in a beam
  wind drifts sideways while it holds the goal heading and re-approaches when it has drifted
  out of the near region, so the errors depend on where in that cycle a window falls. The
  final window compares how each controller holds station long after arriving and after
  any relearning; ``final_closest_m`` is the closest distance to the goal in that window,
  and ``final_reason`` says when a vessel that had reached the goal was never within
  ``reach_radius_m`` of it in the last window (it lost station, e.g. blown downwind after a
  motor died, which a paper's window that closed before does not show), else ``None``;
- ``command_step_mean`` and ``command_abs_mean`` (beyond the paper; with the commands): the
  mean change of the thruster commands from one control period to the next, :math:`|a_k -
  a_{k-1}|`, and their mean magnitude, both thrusters, from the first time within 2 m to the
  end of the run (command units, full thrust = 1): how hard the controller works its motors
  while it holds station;
- ``false_alarms``: detections with no change of the vessel since the data of the model in use
  end (a refit's data end when its retrain starts, so a change during the refit is news to
  it; the nominal model's, put back after a failed probation, before every change);
  ``repeat_detections``: detections of a change already detected, with no model swap in
  between (the refit was rejected or never ran, so the model in use still predates the
  change): true alarms, not counted as false ones.

A run (:class:`~c3d_asv.experiments.run.Episode`) adds ``matched_filter_delay_s`` (beyond the
paper): for a change during a run on the built-in simulator, how soon an ideal detector that
knows the change could see it on the run's own commands, s
(:func:`~c3d_asv.detection.evaluation.matched_filter_reference`; None without such a change or
if not seen before the run ends).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from c3d_asv.control.base import Event

__all__ = ["compute_metrics", "heading_error"]


def heading_error(psi: np.ndarray, psi_goal: float) -> np.ndarray:
    """Absolute wrapped heading error, rad, in [0, pi]."""
    d = np.asarray(psi) - psi_goal
    return np.abs(np.arctan2(np.sin(d), np.cos(d)))


def compute_metrics(
    *,
    t: np.ndarray,
    eta: np.ndarray,
    goal: Sequence[float],
    events: Sequence[Event],
    change_times_s: Sequence[float],
    reach_radius_m: float = 2.0,
    window_s: float = 60.0,
    count_after_last_swap: bool = True,
    commands: np.ndarray | None = None,
) -> dict:
    """Metrics of one run.

    Parameters
    ----------
    t : ndarray (K,)
        Times, s.
    eta : ndarray (K, 3)
        True poses (x m, y m, psi rad).
    goal : (x_g, y_g, psi_g)
        Goal pose, m, m, rad.
    events : sequence of Event
        The controller's events (detections, retrains, swaps).
    change_times_s : sequence of float
        When the vessel changed, s.
    reach_radius_m, window_s : float
        Scoring window (see module docstring).
    count_after_last_swap : bool
        Start the window after the last ``model_swap`` event.
    commands : ndarray (K, 2), optional
        The thruster commands sent at the times ``t`` (for ``command_step_mean`` and
        ``command_abs_mean``; ``None`` leaves them null).

    Returns
    -------
    dict
        JSON-ready; errors are ``None`` with a ``reason`` when the vessel never got within
        ``reach_radius_m``; ``final_reason`` is set when it got there and then was never within
        ``reach_radius_m`` over the last ``window_s``.
    """
    t = np.asarray(t, dtype=float)
    eta = np.asarray(eta, dtype=float)
    gx, gy, gpsi = goal
    d = np.hypot(eta[:, 0] - gx, eta[:, 1] - gy)
    eh = heading_error(eta[:, 2], gpsi)
    swaps = [e.t for e in events if e.kind == "model_swap"]
    start_after = max(swaps) if (swaps and count_after_last_swap) else -math.inf
    detections = sorted(e.t for e in events if e.kind == "detection")
    retrains = [
        {
            "start_s": e.detail.get("start_s"),
            "end_s": e.detail.get("end_s", e.t),
            "wall_s": e.detail.get("wall_s"),
            "accepted": bool(e.detail.get("accepted", False)),
            "reason": e.detail.get("reason"),
        }
        for e in events
        if e.kind == "retrain_done"
    ]
    changes = sorted(float(c) for c in change_times_s)
    # A detection is true if a change happened after the data of the model in use end: the
    # model was fitted before that change. The first detection of a change gives its delay;
    # a later one with no swap in between (the refit was rejected, or never ran) is a repeat of
    # a true alarm. A detection with no change since those data is a false alarm.
    data_end = _model_data_ends(events)
    false_alarms = 0
    repeats = 0
    delays = []
    claimed: set[float] = set()
    for td in detections:
        last = max((i for i, s in enumerate(swaps) if s < td), default=None)  # the model in use at td
        anchor = -math.inf if last is None else data_end[last]
        since = [c for c in changes if anchor < c <= td + 1e-9]
        new = [c for c in since if c not in claimed]
        if new:
            delays.append(td - max(new))
            claimed.update(new)
        elif since:
            repeats += 1
        else:
            false_alarms += 1
    out = {
        "mean_distance_error_m": None,
        "std_distance_error_m": None,
        "mean_heading_error_deg": None,
        "std_heading_error_deg": None,
        "reached_at_s": None,
        "window_start_s": None,
        "window_s": None,
        "reason": None,
        "vrx_pose_error": float(np.mean(d + 0.75**d * eh)) if len(d) else None,
        "final_distance_m": float(d[-1]) if len(d) else None,
        "final_mean_distance_error_m": None,
        "final_mean_heading_error_deg": None,
        "final_window_start_s": None,
        "final_closest_m": None,
        "final_reason": None,
        "command_step_mean": None,
        "command_abs_mean": None,
        "change_times_s": changes,
        "detection_times_s": detections,
        "detection_delay_s": delays[0] if delays else None,
        "retrains": retrains,
        "model_swaps_s": swaps,
        "false_alarms": false_alarms,
        "repeat_detections": repeats,
    }
    if len(d):
        last = t >= t[-1] - window_s - 1e-9
        out.update(final_mean_distance_error_m=float(d[last].mean()),
                   final_mean_heading_error_deg=float(np.degrees(eh[last]).mean()),
                   final_window_start_s=float(t[last][0]),
                   final_closest_m=float(d[last].min()))
    within = np.flatnonzero(d <= reach_radius_m)
    if within.size:
        out["reached_at_s"] = float(t[within[0]])
        closest = out["final_closest_m"]
        if closest is not None and closest > reach_radius_m:
            out["final_reason"] = (f"lost station: not within {reach_radius_m:g} m of the goal in the last "
                                   f"{window_s:g} s (closest {closest:.2f} m, {d[-1]:.2f} m at the end) "
                                   f"after reaching it at {t[within[0]]:.1f} s")
        if commands is not None:
            a = np.asarray(commands, dtype=float)[within[0]:]
            if a.shape[0] >= 2:
                out["command_step_mean"] = float(np.abs(np.diff(a, axis=0)).mean())
                out["command_abs_mean"] = float(np.abs(a).mean())
    eligible = within[t[within] >= start_after] if within.size else within
    if not eligible.size:
        if not within.size:
            out["reason"] = f"never within {reach_radius_m:g} m of the goal (closest {d.min():.2f} m)"
        else:
            out["reason"] = f"never within {reach_radius_m:g} m after the last model swap at {start_after:.1f} s"
        return out
    t0 = float(t[eligible[0]])
    sel = (t >= t0) & (t <= t0 + window_s + 1e-9)
    out.update(
        mean_distance_error_m=float(d[sel].mean()),
        std_distance_error_m=float(d[sel].std()),
        mean_heading_error_deg=float(np.degrees(eh[sel]).mean()),
        std_heading_error_deg=float(np.degrees(eh[sel]).std()),
        window_start_s=t0,
        window_s=float(min(window_s, t[sel][-1] - t0)),
    )
    if t[-1] < t0 + window_s - 1e-6:
        out["reason"] = f"run ended {t0 + window_s - t[-1]:.1f} s before the {window_s:g} s window closed"
    return out


def _model_data_ends(events) -> list[float]:
    """For each ``model_swap`` event, when the data of the model it swapped in end, s.

    A refit ``retrain-N`` was fitted on data up to its retrain's start (the end of the
    excitation): a change after that, even one before the swap, is news to it. The nominal
    model (put back after a failed probation) predates every change. A model installed from
    a file (no retrain of that version): the swap's own time.
    """
    starts = {e.detail.get("version"): float(e.detail.get("start_s", e.t))
              for e in events if e.kind == "retrain_done" and isinstance(e.detail, dict)}
    ends = []
    for e in events:
        if e.kind != "model_swap":
            continue
        version = e.detail.get("version") if isinstance(e.detail, dict) else None
        if version == "nominal":
            ends.append(-math.inf)
        elif isinstance(version, str) and version.startswith("retrain-") and version[8:].isdigit() \
                and int(version[8:]) in starts:
            ends.append(starts[int(version[8:])])
        else:
            ends.append(float(e.t))
    return ends
