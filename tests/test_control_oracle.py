"""The oracle: linearised true model (delay, lag, thrust curve) and its closed loop on the simulator."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from c3d_asv.control.oracle import OracleController, OracleModel, OracleParams, ThrustInverse, linearise_vessel
from c3d_asv.control.outer import OuterLoopParams
from c3d_asv.vessel import Environment, HullDrag, MotorEfficiency, SensorConfig, Simulator, WaveDrift, Wind, wamv16
from c3d_asv.vessel.changes import Configuration

QUIET = SensorConfig(position_std_m=0.0, heading_std_rad=0.0, velocity_std_mps=0.0, yaw_rate_std_radps=0.0)


def test_thrust_inverse_inverts_the_curve():
    curve = wamv16().curve
    inv = ThrustInverse(curve=curve)
    assert inv.t_max == pytest.approx(float(curve.thrust(1.0)))
    assert inv.t_min == pytest.approx(-100.0)
    for target in (-90.0, -40.0, -5.0, 2.0, 14.3, 80.6, 181.9, 240.0):
        assert float(curve.thrust(inv(np.array([target]))[0])) == pytest.approx(target, rel=2e-3, abs=0.05)
    # out of range: saturated
    assert inv(np.array([1e4]))[0] == pytest.approx(1.0)
    assert float(curve.thrust(inv(np.array([-1e4]))[0])) == pytest.approx(-100.0)


def test_delay_and_lag_structure():
    p = wamv16()
    A, B, C, n_delay = linearise_vessel(params=p, config=Configuration(), control_dt=0.1, input_delay_s=0.4)
    assert n_delay == 4 and A.shape == (13, 13) and B.shape == (13, 2) and C.shape == (3, 13)
    z = np.zeros(13)
    nus = []
    for k in range(8):
        z = A @ z + B @ (np.array([0.5, 0.5]) if k == 0 else np.zeros(2))
        nus.append(C @ z)
    # an impulse at k = 0 moves the vessel only after the 0.4 s delay: nu_1..nu_4 are zero
    assert np.all(np.array(nus[:4]) == 0.0)
    assert nus[4][0] > 0.0
    # fractional delay: 0.45 s -> 5 slots, and the first response is smaller than with 0.4 s
    A2, B2, C2, n2 = linearise_vessel(params=p, config=Configuration(), control_dt=0.1, input_delay_s=0.45)
    assert n2 == 5
    z = np.zeros(A2.shape[0])
    z = A2 @ z + B2 @ np.array([0.5, 0.5])
    for _ in range(4):
        z = A2 @ z
    assert 0.0 < (C2 @ z)[0] < nus[4][0]


def test_linear_model_predicts_the_simulator_near_rest():
    sim = Simulator(sensors=QUIET)
    sim.reset(seed=0)
    model = OracleModel(params=sim.base_params, config=sim.configuration, control_dt=sim.control_dt,
                        input_delay_s=sim.delay_steps * sim.physics_dt)
    inv = ThrustInverse(curve=sim.base_params.curve)
    rng = np.random.default_rng(0)
    z = model.lift(np.zeros(3))
    truth, pred = [], []
    w = np.zeros(2)
    for k in range(300):
        if k % 20 == 0:
            w = rng.uniform(-0.1, 0.15, 2)
        a = inv(w * inv.t_max)
        w_applied = sim.base_params.curve.thrust(a) / inv.t_max
        z = model.A @ z + model.B @ w_applied
        sim.step(a)
        truth.append(sim.truth.nu)
        pred.append(model.C @ z)
    truth, pred = np.array(truth), np.array(pred)
    rms = np.sqrt(np.mean(truth**2, axis=0))
    err = np.sqrt(np.mean((truth - pred) ** 2, axis=0))
    assert err[0] < 0.2 * rms[0]      # surge (quadratic drag, secant linearisation)
    assert err[2] < 0.05 * rms[2]     # yaw rate


def test_model_follows_a_motor_efficiency_change():
    base = wamv16()
    nominal = OracleModel(params=base, config=Configuration(), control_dt=0.1, input_delay_s=0.4)
    weak = OracleModel(params=base, config=Configuration(efficiency=(1.0, 0.8)), control_dt=0.1,
                       input_delay_s=0.4)
    # thrust states enter the velocity rows: starboard column scaled by 0.8, port unchanged
    np.testing.assert_allclose(weak.A[:3, 4], 0.8 * nominal.A[:3, 4], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(weak.A[:3, 3], nominal.A[:3, 3], rtol=1e-12)


def test_model_follows_a_hull_drag_change():
    """Surge decouples at rest, so the surge entry of A is exp(-f (x_u + x_uu a) dt / m), with a
    the linearisation amplitude of u: a factor f on the surge drag multiplies its log by f."""
    base = wamv16()
    amp = OracleParams().amplitude[0]
    nominal = OracleModel(params=base, config=Configuration(), control_dt=0.1, input_delay_s=0.4)
    drag = OracleModel(params=base, config=HullDrag(time_s=0.0, surge_factor=3.0, yaw_factor=1.5).apply(
        Configuration()), control_dt=0.1, input_delay_s=0.4)
    expected = math.exp(-3.0 * (base.x_u + base.x_uu * amp) * 0.1 / base.mass)
    assert drag.A[0, 0] == pytest.approx(expected, rel=1e-9)
    assert nominal.A[0, 0] == pytest.approx(math.exp(-(base.x_u + base.x_uu * amp) * 0.1 / base.mass), rel=1e-9)
    assert drag.A[0, 0] < nominal.A[0, 0]             # surge speed decays faster
    assert drag.A[2, 2] < nominal.A[2, 2]             # and so does the yaw rate
    # the motors' lag and the delay line do not depend on the hull
    np.testing.assert_allclose(drag.A[3:, 3:], nominal.A[3:, 3:], rtol=1e-12)


def test_oracle_sees_a_hull_drag_change_of_the_plant():
    sim = Simulator(changes=(HullDrag(time_s=1.0, surge_factor=3.0),))
    ctl = OracleController(plant=sim)
    obs = sim.reset(seed=3)
    ctl.reset(goal=(10.0, 0.0, 0.0))
    before = ctl.inner.model.A[0, 0]
    for _ in range(30):
        obs = sim.step(ctl.command(obs))
    swaps = [e for e in ctl.events if e.kind == "model_swap"]
    assert len(swaps) == 1 and swaps[0].t == pytest.approx(1.1)
    assert math.log(ctl.inner.model.A[0, 0]) == pytest.approx(3.0 * math.log(before), rel=1e-9)


def test_oracle_swaps_model_when_the_plant_changes():
    sim = Simulator(changes=(MotorEfficiency(time_s=1.0, side="starboard", factor=0.8),))
    ctl = OracleController(plant=sim)
    obs = sim.reset(seed=3)
    ctl.reset(goal=(10.0, 0.0, 0.0))
    a_weak_before = ctl.inner.model.A[:3, 4].copy()
    for _ in range(30):
        obs = sim.step(ctl.command(obs))
    swaps = [e for e in ctl.events if e.kind == "model_swap"]
    assert len(swaps) == 1 and swaps[0].t == pytest.approx(1.1)
    np.testing.assert_allclose(ctl.inner.model.A[:3, 4], 0.8 * a_weak_before, rtol=1e-9, atol=1e-15)
    # reset goes back to the configuration of the (reset) plant
    sim.reset(seed=3)
    ctl.reset(goal=(10.0, 0.0, 0.0))
    np.testing.assert_allclose(ctl.inner.model.A[:3, 4], a_weak_before)


def test_an_unstabilisable_configuration_is_tried_once_and_the_gain_kept():
    """A dead motor leaves one input for the two integrated channels: the Riccati equation has
    no stabilising solution. The oracle says so once, keeps its gain and sends finite commands,
    and designs again when the configuration changes once more (the motor comes back at 90 %)."""
    sim = Simulator(changes=(MotorEfficiency(time_s=1.0, side="port", factor=0.0),
                             MotorEfficiency(time_s=4.0, side="port", factor=0.9)))
    ctl = OracleController(plant=sim)
    obs = sim.reset(seed=5)
    ctl.reset(goal=(10.0, 0.0, 0.0))
    gain_before = ctl.inner.K.copy()
    kinds = []
    for k in range(60):
        a = ctl.command(obs)
        assert np.all(np.isfinite(a))
        if k == 35:
            np.testing.assert_array_equal(ctl.inner.K, gain_before)
        obs = sim.step(a)
    kinds = [(e.kind, round(e.t, 1)) for e in ctl.events if e.kind in ("riccati_failed", "model_swap")]
    assert kinds == [("riccati_failed", 1.1), ("model_swap", 4.1)]


def _hold(goal, *, seed, initial_pose=(0.0, 0.0, 0.5), steps=1000, settle=600):
    sim = Simulator()
    ctl = OracleController(plant=sim)
    obs = sim.reset(seed=seed, initial_pose=initial_pose)
    ctl.reset(goal=goal)
    dist, head, reached = [], [], None
    for k in range(steps):
        a = ctl.command(obs)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
        obs = sim.step(a)
        tr = sim.truth
        d = np.hypot(tr.eta[0] - goal[0], tr.eta[1] - goal[1])
        if reached is None and d < 2.0:
            reached = sim.time
        if k >= settle:
            dist.append(d)
            head.append(abs(np.angle(np.exp(1j * (tr.eta[2] - goal[2])))))
    return reached, float(np.mean(dist)), float(np.degrees(np.mean(head)))


def test_oracle_station_keeps_on_the_simulator():
    # goal heading close to the approach bearing (-30 deg): the switched law settles on the goal
    reached, dist, head = _hold((12.0, -7.0, -0.6), seed=11)
    assert reached is not None and reached < 40.0
    assert dist < 1.0
    assert head < 5.0


def test_oracle_reaches_a_goal_at_right_angles_to_the_approach():
    # goal heading 90 deg off the approach: turning on the spot skids the hull sideways, which
    # the underactuated near-mode law cannot undo (it re-approaches when the offset leaves the
    # hysteresis band), so the bound is looser
    reached, dist, head = _hold((-6.0, 14.0, 0.4), seed=12)
    assert reached is not None and reached < 60.0
    assert dist < 3.0


def test_a_far_goal_is_reached_across_a_strong_wave_drift():
    """Closed loop on the simulator: 8 cm waves push the WAM-V sideways at about 0.8 m/s. With the
    skid limit everywhere (the earlier outer loop) the far mode held the speed at its floor while
    the hull drifted and never reached a goal 72 m away in 300 s; limited to the last 25 m, the
    oracle arrives."""
    env = Environment(wind=Wind(speed_mps=3.0, direction_deg=20.0),
                      waves=WaveDrift(enabled=True, amplitude_m=0.08, direction_deg=20.0))
    goal = (-60.0, 40.0, np.pi)
    reached = {}
    for name, outer in (("near", OuterLoopParams()), ("everywhere", replace(OuterLoopParams(), skid_within_m=np.inf))):
        sim = Simulator(environment=env)
        ctl = OracleController(plant=sim, outer=outer)
        obs = sim.reset(seed=2, initial_pose=(0.0, 0.0, 0.0))
        ctl.reset(goal=goal)
        reached[name] = None
        for _ in range(3000):
            obs = sim.step(ctl.command(obs))
            if np.hypot(sim.truth.eta[0] - goal[0], sim.truth.eta[1] - goal[1]) < 2.0:
                reached[name] = sim.time
                break
    assert reached["everywhere"] is None
    assert reached["near"] is not None and reached["near"] < 250.0


def test_projected_anti_windup_holds_station_better_with_a_dead_motor():
    """Closed loop on the simulator: the port motor dies (0 %) while the oracle keeps station in
    a breeze. The conditional rule stalls the working motor whenever the dead one is saturated;
    the projected rule lets it keep position."""
    from c3d_asv.control.lqr import KoopmanLQRParams

    goal = (10.0, 5.0, np.radians(20.0))
    for seed in (21, 23):
        held = {}
        for rule in ("conditional", "projected"):
            sim = Simulator(environment=Environment(wind=Wind(speed_mps=1.5, direction_deg=200.0)),
                            changes=(MotorEfficiency(time_s=40.0, side="port", factor=0.0),))
            ctl = OracleController(plant=sim, lqr=KoopmanLQRParams(anti_windup=rule))
            obs = sim.reset(seed=seed, initial_pose=(0.0, 0.0, 0.0))
            ctl.reset(goal=goal)
            dist = []
            for k in range(1400):
                obs = sim.step(ctl.command(obs))
                if k >= 800:
                    dist.append(np.hypot(sim.truth.eta[0] - goal[0], sim.truth.eta[1] - goal[1]))
            held[rule] = float(np.mean(dist))
        assert held["projected"] < 0.8 * held["conditional"], (seed, held)


def test_upwind_hold_point_halves_the_drift_in_a_beam_wind():
    """Closed loop on the simulator: a 2.5 m/s wind from abeam pushes the WAM-V, which holds the
    goal heading with two stern thrusters, sideways at about 4 cm/s; the near mode holds only
    the along-track distance, so the vessel drifts across the hysteresis band and re-approaches.
    With the hold point upwind of the goal (the drift measured while it holds) every later
    approach ends on the windward side and the drift carries the vessel across the goal."""
    goal = (20.0, 0.0, 0.0)
    for seed, wind_to in ((1, 80.0), (2, -90.0)):
        held = {}
        for tau in (0.0, 30.0):
            sim = Simulator(environment=Environment(wind=Wind(speed_mps=2.5, direction_deg=wind_to)))
            ctl = OracleController(plant=sim, outer=OuterLoopParams(upwind_time_s=tau))
            obs = sim.reset(seed=seed, initial_pose=(0.0, 0.0, 0.0))
            ctl.reset(goal=goal)
            dist, lateral = [], []
            for _ in range(2000):
                obs = sim.step(ctl.command(obs))
                x, y, _ = sim.truth.eta
                d = np.hypot(x - goal[0], y - goal[1])
                if dist or d < 2.0:
                    dist.append(d)
                    lateral.append(y)
            assert dist, "never within 2 m"
            held[tau] = (float(np.mean(dist)), float(np.mean(lateral[-1000:])))
        assert held[30.0][0] < 0.75 * held[0.0][0], (seed, held)
        # over the last 100 s the mean leeward offset (wind toward +y: the vessel drifts to +y)
        # is at most half the plain loop's
        assert np.sign(wind_to) * held[30.0][1] < 0.5 * np.sign(wind_to) * held[0.0][1], (seed, held)
