"""PID baseline: mixing signs, switching, failsafe, integrators, closed loop on the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from c3d_asv.control.base import Controller
from c3d_asv.control.pid import PIDController, PIDParams
from c3d_asv.errors import ScenarioError
from c3d_asv.vessel import Simulator
from c3d_asv.vessel.observation import Observation


def _obs(t, eta=(0.0, 0.0, 0.0), nu=(0.0, 0.0, 0.0)):
    return Observation(t, np.array(eta, float), np.array(nu, float), t, t)


def test_is_a_controller_goal_ahead_drives_straight():
    pid = PIDController()
    assert isinstance(pid, Controller)
    pid.reset(goal=(20.0, 0.0, 0.0))
    a = pid.command(_obs(0.0))
    assert a[0] == pytest.approx(a[1]) and a[0] > 0.0
    assert pid.status()["mode"] == "far"


def test_goal_to_port_turns_counter_clockwise():
    pid = PIDController()
    pid.reset(goal=(0.0, 20.0, 0.0))         # north of an east-facing vessel: to port
    a = pid.command(_obs(0.0))
    assert a[1] > a[0]                          # starboard pushes harder -> CCW
    assert pid.status()["e_h"] == pytest.approx(math.pi / 2)
    # abeam: cos(90 deg) = 0, so no surge, only the turn
    assert a[0] == pytest.approx(-a[1])


def test_near_mode_holds_goal_heading_and_backs_up():
    p = PIDParams(d_switch=3.0, hysteresis=1.0)
    pid = PIDController(params=p)
    pid.reset(goal=(0.0, 0.0, 0.5))
    a = pid.command(_obs(0.0, eta=(1.0, 0.0, 0.5)))   # goal 1 m behind-ish along the bow
    s = pid.status()
    assert s["mode"] == "near"
    assert s["e_h"] == pytest.approx(0.0)
    assert s["e_d"] == pytest.approx(-math.cos(0.5))
    assert a[0] < 0.0 and a[1] < 0.0 and a[0] == pytest.approx(a[1])
    # leaves the near mode only past d_switch + hysteresis
    pid.command(_obs(0.1, eta=(3.5, 0.0, 0.5)))
    assert pid.status()["mode"] == "near"
    pid.command(_obs(0.2, eta=(4.0, 0.0, 0.5)))
    assert pid.status()["mode"] == "far"


def test_yaw_priority_and_limits():
    p = PIDParams(surge_max=0.6, yaw_max=0.7, kp_h=10.0)
    pid = PIDController(params=p)
    pid.reset(goal=(20.0, 1.0, 0.0))
    for k in range(20):
        a = pid.command(_obs(0.1 * k, eta=(0.0, 0.0, -1.0)))
        assert np.all(np.abs(a) <= 1.0)
        s = pid.status()
        assert abs(s["yaw"]) <= 0.7 + 1e-12 and abs(s["surge"]) + abs(s["yaw"]) <= 1.0 + 1e-12


def test_heading_integrator_is_clamped_and_frozen_when_saturated():
    p = PIDParams(kp_h=0.0, ki_h=1.0, kd_h=0.0, i_limit_h=2.0, yaw_max=0.5)
    pid = PIDController(params=p)
    pid.reset(goal=(0.0, 0.0, 1.0))
    for k in range(200):
        pid.command(_obs(0.1 * k, eta=(0.0, 0.0, 0.0)))
    # ki * i saturates the yaw output at 0.5 once i = 0.5: integration stops there (<< i_limit)
    assert pid._i_h == pytest.approx(0.5, abs=0.11)
    p2 = PIDParams(kp_h=0.0, ki_h=0.1, kd_h=0.0, i_limit_h=2.0, yaw_max=1.0)
    pid2 = PIDController(params=p2)
    pid2.reset(goal=(0.0, 0.0, 1.0))
    for k in range(400):
        pid2.command(_obs(0.1 * k, eta=(0.0, 0.0, 0.0)))
    assert pid2._i_h == pytest.approx(2.0)


def test_invalid_measurements_failsafe_and_resume():
    pid = PIDController()
    pid.reset(goal=(10.0, 0.0, 0.0))
    pid.command(_obs(0.0))
    a = pid.command(_obs(0.1, eta=(np.nan, 0.0, 0.0)))
    assert np.array_equal(a, np.zeros(2)) and pid.status()["mode"] == "failsafe"
    a = pid.command(Observation(0.2, np.zeros(3), np.zeros(3), -2.0, 0.2))   # stale pose (older than the 2 s dead reckoning)
    assert np.array_equal(a, np.zeros(2))
    pid.command(_obs(0.3))
    assert [e.kind for e in pid.events] == ["failsafe", "resume"]
    assert [e.t for e in pid.events] == pytest.approx([0.1, 0.3])


def test_closed_loop_on_the_simulator_reaches_and_holds():
    goal = (14.0, 6.0, 0.3)
    sim = Simulator()
    pid = PIDController()
    obs = sim.reset(seed=21, initial_pose=(0.0, 0.0, -0.5))
    pid.reset(goal=goal)
    dist = []
    reached = None
    for k in range(1200):
        a = pid.command(obs)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
        obs = sim.step(a)
        d = math.hypot(sim.truth.eta[0] - goal[0], sim.truth.eta[1] - goal[1])
        if reached is None and d < 2.0:
            reached = sim.time
        if reached is not None and sim.time <= reached + 60.0:
            dist.append(d)
    assert reached is not None and reached < 80.0
    assert np.mean(dist) < 2.0


@pytest.mark.parametrize("field, value", [("kp_d", -1.0), ("surge_max", 1.5), ("d_switch", 0.0),
                                          ("ki_h", float("nan")), ("control_dt", 0.0), ("turn_power", True)])
def test_invalid_params(field, value):
    with pytest.raises(ScenarioError, match=f"pid.{field}"):
        PIDParams(**{field: value})


def test_pid_detour_steers_round_to_the_goal_line_from_ahead_of_the_goal():
    # the goal faces east; the vessel starts 15 m east of it (ahead), facing west at it
    goal = (0.0, 0.0, 0.0)
    obs = Observation(0.0, np.array([15.0, 0.5, math.pi]), np.zeros(3), 0.0, 0.0)
    bearings = {}
    for detour in (0.0, 6.0):
        pid = PIDController(params=PIDParams(approach_detour_m=detour))
        pid.reset(goal=goal)
        pid.command(obs)
        bearings[detour] = pid.status()["e_h"]
    assert bearings[0.0] == pytest.approx(math.atan2(0.5, 15.0), abs=1e-9)   # at the goal itself
    # with the detour: at the point 6 m abeam of the goal on the vessel's (port) side
    assert bearings[6.0] == pytest.approx(-math.atan2(6.0 - 0.5, 15.0), abs=1e-9)
