"""The cascade controller wrapper: failsafe on invalid measurements, status, model swaps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from c3d_asv.control.base import Controller
from c3d_asv.control.cascade import CascadeController, CascadeParams, observation_problem
from c3d_asv.control.lqr import KoopmanLQRParams, LinearLiftedModel
from c3d_asv.errors import ScenarioError
from c3d_asv.vessel.observation import Observation


def _model(scale=1.0):
    A = np.diag([0.96, 0.98, 0.95])
    B = scale * np.array([[0.04, 0.04], [0.0, 0.0], [-0.02, 0.02]])
    return LinearLiftedModel(A=A, B=B, C=np.eye(3))


def _obs(t, eta=(0.0, 0.0, 0.0), nu=(0.0, 0.0, 0.0), pose_age=0.0, vel_age=0.0):
    return Observation(t, np.array(eta, dtype=float), np.array(nu, dtype=float), t - pose_age, t - vel_age)


def test_is_a_controller_and_reports_status():
    ctl = CascadeController(model=_model())
    assert isinstance(ctl, Controller)
    ctl.reset(goal=(20.0, 0.0, 0.0))
    a = ctl.command(_obs(0.0))
    assert a.shape == (2,)
    s = ctl.status()
    for key in ("u_ref", "r_ref", "u_err", "r_err", "tracking_error", "mode", "d_g"):
        assert key in s
    assert s["mode"] == "far" and s["d_g"] == pytest.approx(20.0)
    assert s["u_ref"] > 0.0 and s["u_err"] == pytest.approx(-s["u_ref"])
    # the integrator makes the thrusters push forward within a few steps
    for k in range(1, 5):
        a = ctl.command(_obs(0.1 * k))
    assert a[0] > 0.0 and a[1] > 0.0


@pytest.mark.parametrize("bad", [
    dict(eta=(np.nan, 0.0, 0.0)),
    dict(nu=(0.0, np.inf, 0.0)),
    dict(pose_age=2.1),  # beyond the default dead reckoning of 2 s
    dict(vel_age=0.51),
])
def test_invalid_observation_gives_zero_thrust_then_resumes(bad):
    ctl = CascadeController(model=_model(), cascade=CascadeParams(stale_after_s=0.5))
    ctl.reset(goal=(20.0, 5.0, 0.0))
    for k in range(20):
        ctl.command(_obs(0.1 * k))
    assert np.any(ctl.inner.integrator != 0.0)
    for k in range(20, 25):
        a = ctl.command(_obs(0.1 * k, **bad))
        assert np.array_equal(a, np.zeros(2))
        assert ctl.failsafe and ctl.status()["mode"] == "failsafe"
    kinds = [e.kind for e in ctl.events]
    assert kinds == ["failsafe"]          # recorded once, not every step
    assert ctl.events[0].t == pytest.approx(2.0)
    a = ctl.command(_obs(2.5))
    assert not ctl.failsafe
    assert [e.kind for e in ctl.events] == ["failsafe", "resume"]
    assert ctl.events[1].t == pytest.approx(2.5)
    # the integrator restarted from zero: the first command after resuming holds no integral term
    assert np.all(np.isfinite(a))
    assert np.all(np.abs(ctl.inner.integrator) <= 1.0)


def test_stale_threshold_is_inclusive_and_configurable():
    assert observation_problem(_obs(1.0, pose_age=0.5), stale_after_s=0.5) is None
    assert observation_problem(_obs(1.0, pose_age=0.5000001), stale_after_s=0.5) == "stale pose"
    assert observation_problem(_obs(1.0, vel_age=2.0), stale_after_s=3.0) is None
    assert observation_problem(_obs(1.0, vel_age=math.inf), stale_after_s=3.0) == "stale velocity"
    with pytest.raises(ScenarioError, match="cascade.stale_after_s"):
        CascadeParams(stale_after_s=0.0)
    # the pose has its own, longer limit when it is dead-reckoned
    assert observation_problem(_obs(1.0, pose_age=1.9), stale_after_s=0.5, pose_stale_after_s=2.0) is None
    assert observation_problem(_obs(1.0, pose_age=2.01), stale_after_s=0.5, pose_stale_after_s=2.0) == "stale pose"
    assert observation_problem(_obs(1.0, pose_age=1.0, vel_age=0.6), stale_after_s=0.5,
                               pose_stale_after_s=2.0) == "stale velocity"
    assert CascadeParams(stale_after_s=0.5, dead_reckoning_s=2.0).pose_stale_after_s == 2.0
    assert CascadeParams(stale_after_s=0.5, dead_reckoning_s=0.2).pose_stale_after_s == 0.5
    with pytest.raises(ScenarioError, match="cascade.dead_reckoning_s"):
        CascadeParams(dead_reckoning_s=math.inf)


def test_between_slow_fixes_the_pose_is_dead_reckoned_not_held():
    """A fix once a second: in between, the controller steers on the pose carried forward with
    the velocity (no failsafe); once the fix is older than the dead-reckoning limit it stops."""
    ctl = CascadeController(model=_model(), cascade=CascadeParams(stale_after_s=0.5, dead_reckoning_s=2.0))
    ctl.reset(goal=(20.0, 0.0, 0.0))
    u = 1.0
    for k in range(16):  # the fix of t = 0 held for 1.5 s while the vessel moves at 1 m/s
        t = 0.1 * k
        a = ctl.command(Observation(t, np.zeros(3), np.array([u, 0.0, 0.0]), 0.0, t))
        assert not ctl.failsafe and np.all(np.isfinite(a))
    assert ctl.status()["d_g"] == pytest.approx(20.0 - 1.5 * u, abs=1e-9)  # not the held 20 m
    ctl.command(Observation(2.1, np.zeros(3), np.array([u, 0.0, 0.0]), 0.0, 2.1))
    assert ctl.failsafe and [e.detail["reason"] for e in ctl.events] == ["stale pose"]


def test_never_nan_on_random_and_hostile_measurements():
    ctl = CascadeController(model=_model())
    ctl.reset(goal=(3.0, -2.0, 1.0))
    rng = np.random.default_rng(0)
    specials = [np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0]
    for k in range(500):
        eta = rng.uniform(-100, 100, 3)
        nu = rng.uniform(-3, 3, 3)
        if k % 7 == 0:
            eta[rng.integers(3)] = specials[rng.integers(len(specials))]
        if k % 11 == 0:
            nu[rng.integers(3)] = specials[rng.integers(len(specials))]
        a = ctl.command(_obs(0.1 * k, eta=eta, nu=nu))
        assert a.shape == (2,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)


def test_set_model_swaps_or_keeps_previous_gain_with_event():
    ctl = CascadeController(model=_model())
    ctl.reset(goal=(10.0, 0.0, 0.0))
    ctl.command(_obs(0.0))
    K0 = ctl.inner.K.copy()
    assert ctl.set_model(_model(0.5), t=1.0, version="v2")
    assert ctl.events[-1].kind == "model_swap" and ctl.events[-1].detail == {"version": "v2"}
    assert not np.allclose(ctl.inner.K, K0)
    K1 = ctl.inner.K.copy()
    bad = LinearLiftedModel(A=np.diag([1.3, 0.9, 0.9]), B=np.array([[0.0, 0.0], [0.0, 0.0], [0.1, 0.1]]),
                            C=np.eye(3))
    assert not ctl.set_model(bad, t=2.0)
    assert ctl.events[-1].kind == "riccati_failed" and ctl.events[-1].t == 2.0
    np.testing.assert_array_equal(ctl.inner.K, K1)


def test_reset_validates_goal_and_clears_events():
    ctl = CascadeController(model=_model(), lqr=KoopmanLQRParams())
    ctl.command(_obs(0.0, eta=(np.nan, 0, 0)))
    assert ctl.events
    ctl.reset(goal=(1.0, 2.0, 0.5))
    assert ctl.events == [] and ctl.goal == (1.0, 2.0, 0.5)
    with pytest.raises(ScenarioError, match="goal"):
        ctl.reset(goal=(1.0, np.nan, 0.0))


def test_velocity_lowpass_is_validated():
    with pytest.raises(ScenarioError, match="cascade.velocity_lowpass_s"):
        CascadeParams(velocity_lowpass_s=-0.1)
    with pytest.raises(ScenarioError, match="cascade.velocity_lowpass_s"):
        CascadeParams(velocity_lowpass_s=math.inf)


def test_velocity_lowpass_smooths_the_thrusters_in_closed_loop():
    """On the simulator (the paper's sensor noise, the true-model cascade), the low-pass on
    the velocity the inner loop feeds back makes the commands change less from one period
    to the next while the vessel still reaches and holds the goal."""
    from dataclasses import replace

    from c3d_asv.control.factory import ControllerSettings, make_controller
    from c3d_asv.experiments.run import run_scenario
    from c3d_asv.experiments.scenario import load_scenario

    scenario = load_scenario("nominal")
    out = {}
    for tau in (0.0, 0.14):
        plant = scenario.make_plant()
        settings = replace(ControllerSettings(), cascade=CascadeParams(velocity_lowpass_s=tau))
        res = run_scenario(scenario, make_controller("oracle", plant=plant, settings=settings), seed=4, plant=plant)
        out[tau] = res.metrics
        assert np.all(np.isfinite(res.commands))
        assert res.metrics["mean_distance_error_m"] is not None and res.metrics["mean_distance_error_m"] < 1.5
    assert out[0.14]["command_step_mean"] < 0.75 * out[0.0]["command_step_mean"], \
        (out[0.14]["command_step_mean"], out[0.0]["command_step_mean"])


def test_a_lifting_that_overflows_gives_the_failsafe_and_keeps_the_integrator():
    class Overflowing(LinearLiftedModel):
        def lift(self, nu):
            z = np.asarray(nu, dtype=float).copy()
            if z[0] > 2.0:  # a lifting that overflows on a fast sample
                z[2] = np.inf
            return z

    base = _model()
    ctl = CascadeController(model=Overflowing(A=base.A, B=base.B, C=base.C))
    ctl.reset(goal=(20.0, 0.0, 0.0))
    for k in range(5):
        ctl.command(_obs(0.1 * k, nu=(0.5, 0.0, 0.0)))
    kept = ctl.inner.integrator.tolist()
    assert any(kept)
    a = ctl.command(_obs(0.5, nu=(2.5, 0.0, 0.0)))
    assert a.tolist() == [0.0, 0.0] and ctl.failsafe
    assert [e.detail["reason"] for e in ctl.events] == ["non-finite lifted state"]
    assert ctl.inner.integrator.tolist() == kept


class _DelayRegister:
    """A linear model in ``z = [nu, a_{k-1}, ..., a_{k-d}]`` (a command delay register)."""

    def __init__(self, d: int) -> None:
        r = 3 + 2 * d
        self.input_delay_steps = d
        self.A = 0.9 * np.eye(r)
        self.B = np.zeros((r, 2))
        self.B[0] = (0.04, 0.04)
        self.B[2] = (-0.02, 0.02)
        self.C = np.eye(3, r)

    def lift(self, nu):
        raise AssertionError("a model with a delay register is lifted with its history")

    def lift_with_history(self, nu, past):
        return np.concatenate([np.asarray(nu, dtype=float), np.asarray(past)[::-1].reshape(-1)])


def test_the_command_history_holds_the_last_commands_sent_across_overrides_and_model_swaps():
    ctl = CascadeController(model=_DelayRegister(3))
    nu = np.array([0.1, 0.0, 0.02])
    sent = [np.array([0.1 * k, -0.05 * k]) for k in range(1, 6)]
    for a in sent:
        ctl.note_command(a)
    np.testing.assert_array_equal(ctl.lift(nu), np.concatenate([nu, sent[4], sent[3], sent[2]]))
    override = np.array([0.9, -0.9])   # the supervisor's excitation replaces the last command
    ctl.note_command(override, replace_last=True)
    np.testing.assert_array_equal(ctl.lift(nu), np.concatenate([nu, override, sent[3], sent[2]]))
    # a model with a longer register: the older slots are zeros; a shorter one: the newest kept
    assert ctl.set_model(_DelayRegister(5))
    np.testing.assert_array_equal(ctl.lift(nu), np.concatenate([nu, override, sent[3], sent[2], np.zeros(4)]))
    ctl.note_command(sent[0])
    np.testing.assert_array_equal(ctl.lift(nu), np.concatenate([nu, sent[0], override, sent[3], sent[2], np.zeros(2)]))
    assert ctl.set_model(_DelayRegister(2))
    np.testing.assert_array_equal(ctl.lift(nu), np.concatenate([nu, sent[0], override]))
    # the cascade records what it commands itself
    ctl.reset(goal=(10.0, 0.0, 0.0))
    a = ctl.command(_obs(0.0))
    np.testing.assert_array_equal(ctl.lift(nu), np.concatenate([nu, a, np.zeros(2)]))
