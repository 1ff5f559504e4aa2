"""Metrics follow the paper's definitions; runs write their files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from c3d_asv.control.base import Event
from c3d_asv.experiments.metrics import compute_metrics
from c3d_asv.experiments.run import run_scenario, write_run
from c3d_asv.experiments.scenario import load_scenario


def straight_line(speed=0.5, n=2001, dt=0.1, goal_x=20.0):
    t = np.arange(n) * dt
    x = np.minimum(speed * t, goal_x + 0.5)
    eta = np.c_[x, np.zeros(n), np.full(n, math.radians(10.0))]
    return t, eta


def test_window_starts_within_two_metres_and_lasts_sixty_seconds():
    t, eta = straight_line()
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=[], change_times_s=[])
    assert m["reached_at_s"] == pytest.approx(36.0)
    # from 36 s to 41 s the distance falls 2 -> -0.5 ... then stays 0.5 m past the goal
    sel = (t >= 36.0) & (t <= 96.0 + 1e-9)
    d = np.abs(eta[sel, 0] - 20.0)
    assert m["mean_distance_error_m"] == pytest.approx(d.mean())
    assert m["mean_heading_error_deg"] == pytest.approx(10.0)
    assert m["std_heading_error_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["reason"] is None


def test_c3d_counts_after_the_last_swap_and_classifies_alarms():
    t, eta = straight_line()
    events = [Event(1.0, "detection"), Event(5.0, "detection"), Event(50.0, "model_swap"),
              Event(60.0, "detection")]
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=events, change_times_s=[2.0])
    assert m["window_start_s"] == pytest.approx(50.0)
    assert m["false_alarms"] == 2  # 1.0 s (before the change) and 60 s (no new change)
    assert m["detection_delay_s"] == pytest.approx(3.0)
    assert m["repeat_detections"] == 0


def test_a_detection_after_a_rejected_refit_is_a_repeat_not_a_false_alarm():
    """The refit after the first alarm was rejected: no swap, so the model in use still
    predates the change and a second alarm is right; after a swap it would be false."""
    t, eta = straight_line()
    rejected = [Event(5.0, "detection"), Event(22.0, "retrain_done", {"accepted": False}),
                Event(40.0, "detection"), Event(90.0, "detection")]
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=rejected, change_times_s=[2.0])
    assert (m["false_alarms"], m["repeat_detections"]) == (0, 2)
    assert m["detection_delay_s"] == pytest.approx(3.0)
    swapped = rejected[:2] + [Event(30.0, "model_swap")] + rejected[2:]
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=swapped, change_times_s=[2.0])
    assert (m["false_alarms"], m["repeat_detections"]) == (2, 0)
    # a second change after the swap is new: its first alarm gives a delay, the next repeats
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=swapped, change_times_s=[2.0, 35.0])
    assert (m["false_alarms"], m["repeat_detections"]) == (0, 1)


def test_a_change_during_the_refit_or_after_a_put_back_model_is_not_a_false_alarm():
    """A refit's data end when its retrain starts: a change between that and the swap is
    news to the new model. The nominal model put back after a failed probation predates
    every change. (Measured by a fuzzing run: a load 0.2 s after the excitation ended and a
    motor that died 5 s after the swap were counted as false alarms.)"""
    t, eta = straight_line()
    refit = [Event(5.0, "detection"),
             Event(23.0, "retrain_done", {"accepted": True, "start_s": 20.0, "version": 1}),
             Event(23.0, "model_swap", {"version": "retrain-1"}),
             Event(30.0, "detection")]
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=refit, change_times_s=[2.0, 21.0])
    assert (m["false_alarms"], m["repeat_detections"]) == (0, 0)
    assert m["detection_delay_s"] == pytest.approx(3.0)                # the first change's delay
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=refit, change_times_s=[2.0])
    assert (m["false_alarms"], m["repeat_detections"]) == (1, 0)      # no change after 20 s
    put_back = refit[:3] + [Event(43.0, "probation_failed"), Event(43.0, "model_swap", {"version": "nominal"}),
                            Event(50.0, "detection")]
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=put_back, change_times_s=[2.0])
    assert (m["false_alarms"], m["repeat_detections"]) == (0, 1)      # the nominal model predates 2 s


def test_final_window_is_the_last_sixty_seconds_for_every_controller():
    """The late-run errors cover the last 60 s whatever the paper's window does: the same
    interval with and without a model swap, and also for a run that never arrives."""
    t, eta = straight_line()
    eta[-300:, 2] = math.radians(40.0)        # turns away 30 s before the end
    last = t >= t[-1] - 60.0 - 1e-9
    d = np.abs(eta[last, 0] - 20.0)
    for events in ([], [Event(150.0, "model_swap")]):
        m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=events, change_times_s=[])
        assert m["final_window_start_s"] == pytest.approx(140.0)
        assert m["final_mean_distance_error_m"] == pytest.approx(d.mean())
        # 301 samples at 10 deg (140-170 s), 300 at 40 deg
        assert m["final_mean_heading_error_deg"] == pytest.approx((301 * 10.0 + 300 * 40.0) / 601)
    slow_t, slow_eta = straight_line(speed=0.01)
    m = compute_metrics(t=slow_t, eta=slow_eta, goal=(20.0, 0.0, 0.0), events=[], change_times_s=[])
    assert m["mean_distance_error_m"] is None
    assert m["final_mean_distance_error_m"] == pytest.approx(20.0 - slow_eta[slow_t >= 140.0 - 1e-9, 0].mean())


def test_command_effort_counts_from_the_arrival():
    """Command change per step and magnitude, both thrusters, from the first time within 2 m."""
    t, eta = straight_line()
    a = np.zeros((t.size, 2))
    a[:360] = 0.9                                  # driving there at 0.9 (before 36 s)
    a[360:, 0] = np.where(np.arange(t.size - 360) % 2 == 0, 0.2, -0.2)   # chatter +-0.2 on port
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=[], change_times_s=[], commands=a)
    assert m["reached_at_s"] == pytest.approx(36.0)
    assert m["command_step_mean"] == pytest.approx(0.4 * 0.5)        # 0.4 per step on one of two
    assert m["command_abs_mean"] == pytest.approx(0.2 * 0.5)
    assert compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=[],
                           change_times_s=[])["command_step_mean"] is None


def test_never_reaching_gives_null_errors_and_a_reason():
    t, eta = straight_line(speed=0.01)
    m = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=[], change_times_s=[])
    assert m["mean_distance_error_m"] is None and "never within 2 m" in m["reason"]


class ConstantThrust:
    """Drives straight at the goal heading (0 deg) with equal thrust; for file tests only."""

    name = "constant"

    def __init__(self):
        self.events = []

    def reset(self, *, goal):
        self.goal = goal

    def command(self, obs):
        return np.array([0.3, 0.3]) if obs.t < 3.0 else np.array([np.nan, 0.0])

    def status(self):
        return {"mode": "constant"}


def test_run_writes_metrics_log_and_figure(tmp_path):
    scen = load_scenario("nominal")
    res = run_scenario(scen, ConstantThrust(), seed=1, duration_s=5.0)
    assert res.metrics["invalid_commands"] == 21  # NaN commands from 3 s on replaced by zero
    assert np.all(res.commands[30:] == 0.0) and np.all(res.commands[:30] == 0.3)
    out = write_run(res, out_dir=tmp_path / "run", goal=scen.goal)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["reason"].startswith("never within")
    lines = (out / "log.csv").read_text().splitlines()
    assert len(lines) == 1 + 51 and lines[0].startswith("t,x,y,psi")
    assert (out / "trajectory.png").stat().st_size > 1000


def test_a_vessel_that_leaves_the_goal_after_arriving_is_flagged():
    """Arriving and then drifting away: the paper's window (60 s from the arrival) scores the
    run well; the final window's closest distance and ``final_reason`` say it lost station."""
    t, eta = straight_line(speed=0.5, goal_x=20.0)           # at the goal from 41 s to 200 s
    away = eta.copy()
    away[:, 1] = np.where(t > 110.0, 0.3 * (t - 110.0), 0.0)   # then 0.3 m/s sideways
    m = compute_metrics(t=t, eta=away, goal=(20.0, 0.0, 0.0), events=[], change_times_s=[])
    assert m["reason"] is None and m["mean_distance_error_m"] < 1.0
    assert m["final_closest_m"] == pytest.approx(math.hypot(0.5, 0.3 * 30.0), rel=1e-6)  # at 140 s
    assert m["final_reason"].startswith("lost station: not within 2 m of the goal in the last 60 s")
    kept = compute_metrics(t=t, eta=eta, goal=(20.0, 0.0, 0.0), events=[], change_times_s=[])
    assert kept["final_closest_m"] == pytest.approx(0.5) and kept["final_reason"] is None
    # a vessel that never arrived has its own reason, not this one
    never = compute_metrics(t=t, eta=straight_line(speed=0.01)[1], goal=(20.0, 0.0, 0.0), events=[],
                            change_times_s=[])
    assert never["final_reason"] is None and "never within" in never["reason"]


def test_both_motors_dying_while_holding_station_is_flagged_on_the_simulator():
    """The PID holds the WAM-V on its goal in a 4 m/s wind; both motors die at 60 s and the
    wind carries it away. The paper's window (0-60 s) closed before: only the final window
    shows it, and the problem table lists it."""
    from c3d_asv.control.factory import make_controller
    from c3d_asv.experiments.report import run_problems
    from c3d_asv.experiments.scenario import scenario_from_dict

    def scenario(changes):
        return scenario_from_dict({
            "name": "drift", "duration_s": 150.0,
            "goal": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0.0},
            "environment": {"wind": {"speed_mps": 4.0, "direction_deg": 60.0}},
            "changes": changes})

    dead = [{"kind": "motor_efficiency", "time_s": 60.0, "side": side, "factor": 0.0}
            for side in ("port", "starboard")]
    rows = {}
    for name, changes in (("kept", []), ("dead", dead)):
        scen = scenario(changes)
        res = run_scenario(scen, make_controller("pid", plant=scen.make_plant()), seed=0)
        rows[name] = dict(res.metrics, test=name, controller="pid", seed=0, duration_s=150.0)
    kept, dead_run = rows["kept"], rows["dead"]
    assert kept["reached_at_s"] == 0.0 and dead_run["reached_at_s"] == 0.0
    assert kept["final_closest_m"] < 2.0 and kept["final_reason"] is None
    # the paper's window, 0-60 s, is the same run until the motors die
    assert dead_run["reason"] is None and dead_run["mean_distance_error_m"] < 2.0
    assert dead_run["final_closest_m"] > 4.0 and dead_run["final_distance_m"] > dead_run["final_closest_m"] + 3.0
    problems = run_problems([kept, dead_run], [], detecting=())
    assert [(p["test"], p["kind"]) for p in problems] == [("dead", "lost_station")]
    assert "after reaching it at 0.0 s" in problems[0]["problem"]
