"""Sensor faults in closed loop on the simulator (never on a learned model).

Every controller (PID, oracle, the C3D nominal cascade, the C3D supervisor) keeps station
through dropouts, NaN and inf values: it never commands NaN or inf, commands zero thrust
whenever its newest valid velocity sample is older than 0.5 s or its newest position fix
older than the 2 s it dead-reckons, and resumes within one control period of valid data
returning. A single outlier does not make C3D retrain, while a real change
still does. The distance errors are measured by :mod:`c3d_asv.experiments.faults` (the
figures in docs/reliability.md come from ``c3d bench faults``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import reliability_support as rs
from c3d_asv.control.cascade import CascadeParams
from c3d_asv.experiments.faults import FaultCase, default_cases, run_campaign
from c3d_asv.experiments.run import run_scenario
from c3d_asv.vessel import MotorEfficiency
from c3d_asv.vessel.sensors import SensorFault

START = 15.0  # s: the vessel keeps station by then (it starts 1.5 m from its goal)
RECOVERY = 15.0  # s (shorter than C3D's excitation: a wrongly triggered retrain shows, and costs nothing)
DT = 0.1
POSE_LIMIT = CascadeParams().pose_stale_after_s  # s: how long a lost position fix is dead-reckoned
CONTROLLERS = ("pid", "c3d-nominal", "c3d")  # the oracle is the same cascade as c3d-nominal
INVALID = ("pose_dropout_5s", "velocity_dropout_5s", "all_dropout_5s", "pose_nan_5s", "velocity_nan_5s",
           "all_inf_5s")


@pytest.fixture(scope="module")
def campaign():
    cases = {c.name: c for c in default_cases(start_s=START)}
    chosen = [cases[n] for n in (*INVALID, "pose_dropout_0.3s", "pose_freeze_5s", "velocity_freeze_5s",
                                 "velocity_jump_1mps_5s")]
    chosen += [FaultCase("pose_jump_10m_5s", SensorFault(kind="jump", channel="pose", start_s=START, duration_s=5.0,
                                                         magnitude=10.0)),
               FaultCase("heading_wrap_10s", SensorFault(kind="heading_wrap", channel="pose", start_s=START,
                                                         duration_s=10.0))]
    out = run_campaign(scenario=rs.station_scenario(duration_s=60.0), controllers=CONTROLLERS, cases=chosen,
                       seeds=(0,), recovery_s=RECOVERY, controller_factory=rs.make)
    return {(r["case"], r["controller"]): r for r in out["rows"]}


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("case", INVALID)
def test_invalid_data_zero_thrust_past_the_stale_limit_then_resume(campaign, case, controller):
    r = campaign[(case, controller)]
    limit = POSE_LIMIT if case == "pose_dropout_5s" else 0.5  # a lost fix alone is dead-reckoned
    assert r["nonfinite_commands"] == 0
    assert r["max_data_age_s"] >= 4.9  # the fault really hid the data for 5 s
    assert r["thrust_while_stale"] == 0  # zero thrust whenever the newest valid sample is past its limit
    assert r["failsafe"]
    assert r["zero_thrust_age_s"] is not None and r["zero_thrust_age_s"] <= limit + DT + 1e-6
    if "dropout" in case:  # thrust until the limit, not before
        assert r["zero_thrust_age_s"] >= limit - 1e-6
    else:  # NaN / inf are invalid at once
        assert r["zero_thrust_age_s"] <= DT + 1e-6
    assert r["resumed_after_s"] is not None and r["resumed_after_s"] <= DT + 1e-6
    # back to station keeping: inside the paper's 4 m circle at the end, never far away
    assert r["final_m"] <= 4.0
    assert r["after_max_m"] <= r["baseline_after_max_m"] + 4.0


@pytest.mark.parametrize("case", INVALID)
def test_a_dropout_or_nan_does_not_make_c3d_retrain(campaign, case):
    """Lost data are not a changed vessel. (Held samples during the first 0.5 s of a velocity
    dropout used to reach the detector as a vessel that stopped dead, and it alarmed.)"""
    r = campaign[(case, "c3d")]
    assert not r["retrain"] and r["detections"] == 0


def test_a_frozen_velocity_driver_does_not_make_c3d_retrain(campaign):
    """Bit-identical velocities under fresh stamps (a stuck driver) are not transitions of a
    vessel that stopped dead: the detector does not see them."""
    r = campaign[("velocity_freeze_5s", "c3d")]
    assert not r["retrain"] and r["detections"] == 0


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_dropout_shorter_than_the_stale_limit_is_ridden_through(campaign, controller):
    r = campaign[("pose_dropout_0.3s", controller)]
    assert not r["failsafe"] and r["thrust_while_stale"] == 0 and r["nonfinite_commands"] == 0
    assert r["after_max_m"] <= r["baseline_after_max_m"] + 0.5


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("case", ["pose_freeze_5s", "velocity_freeze_5s", "pose_jump_10m_5s",
                                  "velocity_jump_1mps_5s", "heading_wrap_10s"])
def test_wrong_but_finite_data_never_gives_a_nonfinite_command(campaign, case, controller):
    r = campaign[(case, controller)]
    assert r["nonfinite_commands"] == 0 and r["thrust_while_stale"] == 0
    assert np.isfinite(r["after_max_m"])


@pytest.mark.parametrize("controller", ["c3d-nominal", "c3d"])
def test_heading_reported_in_0_to_2pi_changes_nothing(campaign, controller):
    r = campaign[("heading_wrap_10s", controller)]
    assert r["during_max_m"] <= r["baseline_during_max_m"] + 0.05
    assert r["after_max_m"] <= r["baseline_after_max_m"] + 0.05


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_gps_jump_then_recovery(campaign, controller):
    r = campaign[("pose_jump_10m_5s", controller)]
    assert r["recovered_s"] is not None and r["final_m"] <= 4.0  # back once the fix is right again


def _c3d_run(*, faults=(), changes=(), seed=0, duration_s=30.0):
    sc = replace(rs.station_scenario(duration_s=duration_s), faults=tuple(faults), changes=tuple(changes))
    ctl = rs.supervisor(detector=rs.small_detector())
    res = run_scenario(sc, ctl, seed=seed)
    return res, [e for e in res.events if e.kind in ("detection", "excitation_start", "retrain_start")]


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("fault", [SensorFault(kind="outlier", channel="velocity", start_s=START, magnitude=10.0),
                                   SensorFault(kind="outlier", channel="velocity", start_s=START, magnitude=-1.0),
                                   SensorFault(kind="outlier", channel="pose", start_s=START, magnitude=10.0)],
                         ids=["surge+10mps", "surge-1mps", "pose10m"])
def test_a_single_outlier_does_not_trigger_a_retrain(fault, seed):
    res, acted = _c3d_run(faults=[fault], seed=seed)
    assert acted == [], acted
    assert np.all(np.isfinite(res.commands))


def test_a_real_change_still_triggers_the_retrain():
    """The control case of the outlier test: the same detector does see a weakened motor."""
    _, acted = _c3d_run(changes=[MotorEfficiency(time_s=START, side="starboard", factor=0.5)])
    kinds = [e.kind for e in acted]
    assert "detection" in kinds and "excitation_start" in kinds
    assert min(e.t for e in acted) >= START


def test_invalid_data_during_the_excitation_gives_zero_thrust():
    """While C3D excites the vessel for a retrain, a 5 s loss of every sensor must stop the
    thrusters after 0.5 s, like in station keeping."""
    sc = replace(rs.station_scenario(duration_s=60.0), manual_retrain_s=(START,))
    case = FaultCase("all_nan_during_excitation",
                     SensorFault(kind="nan", channel="all", start_s=START + 5.0, duration_s=5.0))
    out = run_campaign(scenario=sc, controllers=("c3d",), cases=[case], recovery_s=5.0,
                       controller_factory=rs.make)
    r = out["rows"][0]
    assert r["nonfinite_commands"] == 0
    assert r["thrust_while_stale"] == 0


def test_the_fault_measurement_itself_on_a_synthetic_run():
    """measure_fault on a run whose answers are known (no simulator)."""
    from c3d_asv.control.base import Event
    from c3d_asv.experiments.faults import measure_fault
    from c3d_asv.experiments.run import RunResult

    t = np.round(np.arange(0, 101) * DT, 10)  # 0 .. 10 s
    eta = np.zeros((t.size, 3))
    eta[:, 0] = np.where((t >= 3.0) & (t <= 5.0), 3.0, 1.0)  # 3 m off during the fault, else 1 m
    cmds = np.full((t.size, 2), 0.3)
    cmds[(t >= 3.6 - 1e-9) & (t < 5.0 - 1e-9)] = 0.0  # zero thrust from 0.6 s after the last sample
    stamps = np.where((t >= 3.0) & (t < 5.0), 3.0, t)  # pose and velocity held from 3 s to 5 s
    rows = [(float(tk), float(s), float(s), True) for tk, s in zip(t, stamps)]
    events = [Event(3.6, "failsafe", {}), Event(5.0, "resume", {}), Event(5.5, "detection", {"ignored": "x"}),
              Event(6.0, "detection", {}), Event(6.0, "excitation_start", {})]
    res = RunResult(metrics={}, t=t, true_eta=eta, true_nu=np.zeros_like(eta), meas_eta=eta, meas_nu=eta,
                    commands=cmds, events=events)
    base = RunResult(metrics={}, t=t, true_eta=np.c_[np.full(t.size, 1.0), np.zeros((t.size, 2))],
                     true_nu=np.zeros_like(eta), meas_eta=eta, meas_nu=eta, commands=cmds)
    fault = SensorFault(kind="dropout", channel="all", start_s=3.0, duration_s=2.0)
    m = measure_fault(res, rows, fault=fault, goal=(0.0, 0.0, 0.0), recovery_s=4.0, stale_after_s=0.5,
                      baseline=base)
    assert m["during_max_m"] == pytest.approx(3.0) and m["baseline_during_max_m"] == pytest.approx(1.0)
    assert m["after_max_m"] == pytest.approx(1.0) and m["recovered_s"] == 0.0
    assert m["thrust_while_stale"] == 0 and m["zero_thrust_age_s"] == pytest.approx(0.6)
    assert m["max_data_age_s"] == pytest.approx(1.9)
    assert m["failsafe"] and m["resumed_after_s"] == pytest.approx(0.0)
    assert m["detections"] == 1 and m["retrain"] and m["baseline_retrain"] is False
    assert m["nonfinite_commands"] == 0
    cmds[(t >= 4.0 - 1e-9) & (t < 4.2 - 1e-9)] = 0.5  # thrust on 0.9 s old data, two steps
    cmds[50] = np.nan
    m = measure_fault(res, rows, fault=fault, goal=(0.0, 0.0, 0.0), recovery_s=4.0, stale_after_s=0.5)
    assert m["thrust_while_stale"] == 2 and m["nonfinite_commands"] == 1
    # a lost fix alone (the velocity fresh) is judged against the pose's own, longer limit
    pose_only = [(float(tk), float(s), float(tk), True) for tk, s in zip(t, stamps)]
    res.commands[:] = 0.3
    m = measure_fault(res, pose_only, fault=fault, goal=(0.0, 0.0, 0.0), recovery_s=4.0, stale_after_s=0.5,
                      pose_stale_after_s=2.5)
    assert m["thrust_while_stale"] == 0 and m["max_data_age_s"] == pytest.approx(1.9)
    m = measure_fault(res, pose_only, fault=fault, goal=(0.0, 0.0, 0.0), recovery_s=4.0, stale_after_s=0.5,
                      pose_stale_after_s=1.0)
    assert m["thrust_while_stale"] == 9  # pose 1.1 .. 1.9 s old with thrust


@pytest.mark.parametrize("controller", ("pid", "c3d-nominal"))
def test_a_one_hertz_gps_keeps_station_on_dead_reckoning(controller):
    """A position fix once a second (a common small-boat GPS), on the simulator: the pose is
    carried forward between fixes, so the controller never drops into the failsafe and keeps
    station about as well as with a fix every period. With the pose held to the 0.5 s limit of
    the velocity (no dead reckoning) the same run spends most of its time in the failsafe."""
    from c3d_asv.control.factory import make_controller

    base = rs.station_scenario(duration_s=60.0)
    slow = replace(base, sensors=replace(base.sensors, pose_rate_hz=1.0))

    def run(scenario, dead_reckoning_s, seed=3):
        params = CascadeParams(dead_reckoning_s=dead_reckoning_s)
        if controller == "pid":
            ctl = make_controller("pid", plant=scenario.make_plant())
            ctl = type(ctl)(params=ctl.params, cascade=params)
        else:
            model, _ = rs.small_nominal()
            from c3d_asv.control.cascade import CascadeController
            ctl = CascadeController(model=model.to_fast(), cascade=params)
        res = run_scenario(scenario, ctl, seed=seed)
        d = np.hypot(res.true_eta[:, 0] - scenario.goal[0], res.true_eta[:, 1] - scenario.goal[1])
        zero = np.all(res.commands == 0.0, axis=1)
        return float(np.mean(d[res.t >= 20.0])), float(np.mean(zero)), res.metrics["events"]

    # the hold error of one 60 s run varies by +-0.4 m from seed to seed: two seeds each
    d_fast = np.mean([run(base, 2.0, seed)[0] for seed in (3, 4)])
    d_slow, zero_slow, events = run(slow, 2.0)
    d_slow = np.mean([d_slow, run(slow, 2.0, 4)[0]])
    _, zero_held, events_held = run(slow, 0.5)
    assert not any(e["kind"] == "failsafe" for e in events) and zero_slow < 0.02
    assert d_slow <= d_fast + 0.6, (d_slow, d_fast)
    assert zero_held > 0.3 and any(e["kind"] == "failsafe" for e in events_held)


def test_a_velocity_sensor_slower_than_the_loop_is_reported_once():
    """A velocity at half the control rate: the supervisor says so once (not with a sensor at
    the loop's rate) and keeps station on the cascade."""
    base = rs.station_scenario(duration_s=30.0)
    slow = replace(base, sensors=replace(base.sensors, velocity_rate_hz=5.0))
    for scenario, expect in ((base, 0), (slow, 1)):
        ctl = rs.supervisor(detector=rs.SILENT_DETECTOR)
        res = run_scenario(scenario, ctl, seed=2)
        said = [e for e in res.metrics["events"] if e["kind"] == "slow_velocity_sensor"]
        assert len(said) == expect
        assert res.metrics["invalid_commands"] == 0
        if expect:
            assert said[0]["detail"]["held_fraction"] == pytest.approx(0.5, abs=0.05)
            assert said[0]["detail"]["fault_signatures_muted"] is True  # since step 20
            assert said[0]["t"] == pytest.approx(9.9, abs=0.05)  # after the first 100 valid steps


@pytest.mark.parametrize("rate_hz", [5.0, 2.5])
def test_with_a_slow_velocity_sensor_a_change_is_still_seen_and_learnt(rate_hz):
    """The held steps are filled in by interpolation between fresh samples, so the detector
    sees one-period transitions and the excitation yields data to learn from. (Before, every
    held step broke the stream: with a 5 Hz sensor at a 10 Hz loop a weakened motor was never
    detected and no transition was ever recorded.)"""
    base = rs.station_scenario(duration_s=60.0)
    sc = replace(base, sensors=replace(base.sensors, velocity_rate_hz=rate_hz),
                 changes=(MotorEfficiency(time_s=START, side="starboard", factor=0.5),))
    ctl = rs.supervisor(detector=rs.small_detector())
    res = run_scenario(sc, ctl, seed=0)
    kinds = [e.kind for e in res.events]
    assert "detection" in kinds and min(e.t for e in res.events if e.kind == "detection") >= START
    starts = [e for e in res.events if e.kind == "retrain_start"]
    # 20 s of excitation at 10 Hz: about 200 one-period transitions, though only a half or a
    # quarter of the velocity samples are new
    assert starts and starts[0].detail["samples"] >= 150
    done = [e for e in res.events if e.kind == "retrain_done"]
    assert done and "only" not in str(done[0].detail.get("reason"))
    assert np.all(np.isfinite(res.commands))
