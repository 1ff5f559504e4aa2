"""Physics of the simulator: each test checks a number the model must produce."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import brentq

from c3d_asv.errors import CommandError, ScenarioError
from c3d_asv.vessel import (
    AddedLoad,
    EngineTrim,
    HullDrag,
    MotorEfficiency,
    SensorConfig,
    Simulator,
    ThrusterAngle,
    wamv16,
)
from c3d_asv.vessel.simulator import BatchSimulator

QUIET = SensorConfig(position_std_m=0, heading_std_rad=0, velocity_std_mps=0, yaw_rate_std_radps=0)


def run(sim, command, seconds, *, seed=0):
    sim.reset(seed=seed)
    out = []
    for _ in range(int(round(seconds / sim.control_dt))):
        sim.step(command)
        out.append(np.r_[sim.truth.t, sim.truth.eta, sim.truth.nu])
    return np.array(out)


def test_thrust_curve_matches_vrx_table():
    curve = wamv16().curve
    cmds = [1.0, 0.75, 0.5, 0.25, 0.1, -0.25, -0.5, -0.75, -1.0]
    expected = [242.67, 181.9, 80.6, 14.3, 3.27, -1.87, -15.3, -56.4, -100.0]
    np.testing.assert_allclose(curve.thrust(np.array(cmds)), expected, rtol=0.01, atol=0.05)


@pytest.mark.parametrize("cmd", [1.0, 0.6])
def test_steady_surge_speed_is_root_of_drag_balance(cmd):
    p = wamv16()
    sim = Simulator(sensors=QUIET)
    traj = run(sim, (cmd, cmd), 80.0)
    total = 2 * float(p.curve.thrust(cmd))
    u_expected = brentq(lambda u: p.x_u * u + p.x_uu * u * abs(u) - total, 0.0, 10.0)
    assert traj[-1, 4] == pytest.approx(u_expected, rel=1e-4)
    assert abs(traj[-1, 5]) < 1e-9 and abs(traj[-1, 6]) < 1e-9


def test_yaw_rate_step_has_time_constant_iz_over_nr():
    p = replace(wamv16(), xg=0.0, yg=0.0, thrust_lag_s=0.0, input_delay_s=0.0)
    sim = Simulator(params=p, sensors=QUIET, control_dt=0.01)
    t_port = float(p.curve.thrust(0.5))
    cmd_stbd = brentq(lambda c: float(p.curve.thrust(c)) + t_port, -1.0, 0.0)
    traj = run(sim, (0.5, cmd_stbd), 20.0)
    moment = -2 * p.engine_y * t_port  # port pushes forward, starboard back: clockwise
    r_ss = moment / p.n_r
    tau = p.izz / p.n_r
    r = traj[:, 6]
    t = traj[:, 0]
    assert r[-1] == pytest.approx(r_ss, rel=1e-3)
    r_at_tau = np.interp(tau, t, r)
    assert r_at_tau / r_ss == pytest.approx(1 - math.exp(-1), abs=0.005)
    assert np.max(np.abs(traj[:, 4])) < 1e-6  # no surge from a pure couple


@pytest.mark.parametrize("factor", [3.0, 0.5])
def test_hull_drag_scales_the_surge_drag_balance(factor):
    """Constant thrust from rest: the steady surge speed solves T = f (x_u u + x_uu u|u|)."""
    p = wamv16()
    total = 2 * float(p.curve.thrust(1.0))
    nominal = run(Simulator(sensors=QUIET), (1.0, 1.0), 80.0)
    sim = Simulator(sensors=QUIET, changes=[HullDrag(time_s=0.0, surge_factor=factor)])
    traj = run(sim, (1.0, 1.0), 80.0)
    # f x_uu u^2 + f x_u u - T = 0, the positive root
    u_expected = (-p.x_u + math.sqrt(p.x_u**2 + 4.0 * p.x_uu * total / factor)) / (2.0 * p.x_uu)
    assert traj[-1, 4] == pytest.approx(u_expected, rel=1e-5)
    assert abs(traj[-1, 4] - nominal[-1, 4]) > 0.1 * nominal[-1, 4]
    assert abs(traj[-1, 5]) < 1e-9 and abs(traj[-1, 6]) < 1e-9
    assert sim.params.x_u == pytest.approx(factor * p.x_u) and sim.params.x_uu == pytest.approx(factor * p.x_uu)


def test_hull_drag_in_yaw_scales_the_steady_yaw_rate_and_factors_compose():
    p = replace(wamv16(), xg=0.0, yg=0.0, thrust_lag_s=0.0, input_delay_s=0.0)
    changes = [HullDrag(time_s=0.0, yaw_factor=1.5), HullDrag(time_s=0.0, yaw_factor=2.0, sway_factor=0.5)]
    sim = Simulator(params=p, sensors=QUIET, control_dt=0.01, changes=changes)
    t_port = float(p.curve.thrust(0.5))
    cmd_stbd = brentq(lambda c: float(p.curve.thrust(c)) + t_port, -1.0, 0.0)
    traj = run(sim, (0.5, cmd_stbd), 20.0)
    assert sim.configuration.drag_factor == (1.0, 0.5, 3.0)
    moment = -2 * p.engine_y * t_port
    assert traj[-1, 6] == pytest.approx(moment / (3.0 * p.n_r), rel=1e-3)  # n_rr = 0: linear yaw damping


@pytest.mark.parametrize(
    "values, message",
    [
        ({"surge_factor": 0.0}, r"changes.surge_factor: must be in \(0.0, 10.0\]"),
        ({"yaw_factor": 10.5}, r"changes.yaw_factor: must be in \(0.0, 10.0\]"),
        ({"sway_factor": math.nan}, "changes.sway_factor: must be a finite number"),
        ({"surge_factor": True}, "changes.surge_factor: must be a finite number"),
        ({}, "changes.surge_factor: at least one of surge_factor, sway_factor, yaw_factor must differ from 1"),
        ({"surge_factor": 1.0, "sway_factor": 1.0, "yaw_factor": 1.0}, "must differ from 1"),
    ],
)
def test_hull_drag_rejects_bad_factors(values, message):
    with pytest.raises(ScenarioError, match=message):
        HullDrag(time_s=1.0, **values)
    HullDrag(time_s=1.0, surge_factor=10.0, sway_factor=1e-3)  # both ends of (0, 10] that are in


def test_thrust_starts_exactly_after_the_input_delay():
    sim = Simulator(sensors=QUIET, control_dt=0.01)
    sim.reset(seed=0)
    thrust = []
    for _ in range(100):
        sim.step((1.0, 1.0))
        thrust.append((sim.truth.t, sim.thrust[0]))
    thrust = np.array(thrust)
    before = thrust[thrust[:, 0] <= 0.4 + 1e-9, 1]
    after = thrust[thrust[:, 0] >= 0.41 - 1e-9, 1]
    idle = float(wamv16().curve.thrust(0.0))  # VRX's curve gives 0.04 N at a zero command
    assert np.all(before <= idle + 1e-12)
    assert np.all(after > idle + 5.0)
    # first-order lag: one lag time after the delay, 63 % of the final thrust
    lag = wamv16().thrust_lag_s
    i = int(round((0.4 + lag) / 0.01)) - 1
    assert thrust[i, 1] / 242.67 == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_turning_circle_sense_and_frame():
    sim = Simulator(sensors=QUIET)
    traj = run(sim, (1.0, 0.3), 60.0)  # port stronger: turn to starboard (clockwise in ENU)
    assert traj[-1, 6] < 0.0
    assert traj[50, 2] < 0.0  # heading east, turning right moves it south (y < 0)
    assert traj[:, 3][-1] < -math.pi  # heading keeps decreasing (not wrapped in truth)
    x, y = traj[-300:, 1], traj[-300:, 2]
    # a circle: distance to the centroid nearly constant
    rad = np.hypot(x - x.mean(), y - y.mean())
    assert rad.std() / rad.mean() < 0.05


def test_measurement_noise_has_configured_std():
    sim = Simulator()
    sim.reset(seed=3)
    diffs = []
    for _ in range(4000):
        obs = sim.step((0.0, 0.0))
        tr = sim.truth
        d_eta = obs.eta - tr.eta
        d_eta[2] = math.atan2(math.sin(d_eta[2]), math.cos(d_eta[2]))
        diffs.append(np.r_[d_eta, obs.nu - tr.nu])
    std = np.array(diffs).std(axis=0)
    c = SensorConfig()
    expected = [c.position_std_m, c.position_std_m, c.heading_std_rad,
                c.velocity_std_mps, c.velocity_std_mps, c.yaw_rate_std_radps]
    np.testing.assert_allclose(std, expected, rtol=0.05)


def test_controllers_see_measurements_not_truth():
    sim = Simulator()
    obs = sim.reset(seed=0, initial_pose=(1.0, 2.0, 0.3))
    assert not np.allclose(obs.eta, sim.truth.eta)
    np.testing.assert_allclose(obs.eta, sim.truth.eta, atol=1.0)


@pytest.mark.parametrize(
    "change, check",
    [
        (MotorEfficiency(time_s=3.0, side="starboard", factor=0.8), "turns_starboard"),
        (ThrusterAngle(time_s=3.0, side="starboard", angle_deg=18.0), "turns_starboard"),
        (EngineTrim(time_s=3.0, side="starboard", trim_deg=30.0), "turns_starboard_slower"),
        (AddedLoad(time_s=3.0, mass_kg=100.0, x_m=0.0, y_m=0.0), "slower"),
        (HullDrag(time_s=3.0, surge_factor=2.0), "slower"),
    ],
)
def test_timed_change_alters_response_at_its_time(change, check):
    nominal = run(Simulator(sensors=QUIET), (0.8, 0.8), 10.0)
    changed = run(Simulator(sensors=QUIET, changes=[change]), (0.8, 0.8), 10.0)
    t = nominal[:, 0]
    before = t <= 3.0 + 1e-9
    np.testing.assert_array_equal(nominal[before], changed[before])
    after = slice(np.searchsorted(t, 3.0) + 5, None)
    assert not np.allclose(nominal[after], changed[after])
    if check.startswith("turns_starboard"):
        assert np.all(changed[after, 6] < -1e-4)  # clockwise yaw rate
    if check in ("slower", "turns_starboard_slower"):
        assert np.all(changed[after, 4] < nominal[after, 4])


def test_added_load_moves_cog_and_inertia():
    sim = Simulator(changes=[AddedLoad(time_s=0.0, mass_kg=23.0, x_m=0.0, y_m=-1.0)])
    sim.reset(seed=0)
    sim.step((0.0, 0.0))
    p0, p = wamv16(), sim.params
    assert p.mass == pytest.approx(p0.mass + 23.0)
    assert p.yg == pytest.approx(-23.0 / p.mass)
    assert p.izz == pytest.approx(p0.izz + 23.0)


def test_same_seed_same_trajectory_and_different_seed_differs():
    cmds = np.random.default_rng(5).uniform(-1, 1, size=(300, 2))

    def observe(seed):
        sim = Simulator()
        sim.reset(seed=seed)
        return np.array([np.r_[sim.step(c).eta, sim.truth.eta] for c in cmds])

    np.testing.assert_array_equal(observe(7), observe(7))
    assert not np.allclose(observe(7), observe(8))


@pytest.mark.parametrize("bad", [(np.nan, 0.0), (0.0, np.inf), (1.0,), "ab"])
def test_bad_commands_are_rejected(bad):
    sim = Simulator()
    sim.reset(seed=0)
    with pytest.raises((CommandError, ValueError)):
        sim.step(bad)


def test_batched_simulator_matches_single_vessel():
    cmds = np.random.default_rng(1).uniform(-1, 1, size=(100, 2))
    single = Simulator(sensors=QUIET)
    single.reset(seed=0)
    batch = BatchSimulator(n=3)
    for c in cmds:
        single.step(c)
        batch.step(np.tile(c, (3, 1)))
    np.testing.assert_allclose(batch.states[:, 0:6], np.tile(single._state[0:6], (3, 1)), atol=1e-12)


def test_invalid_timing_is_a_scenario_error():
    with pytest.raises(ScenarioError, match="whole multiple"):
        Simulator(physics_dt=0.03, control_dt=0.1)
