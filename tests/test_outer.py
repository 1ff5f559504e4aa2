"""The switched Lyapunov outer loop: hand-computed values, dV/dt < 0 under exact tracking,
hysteresis, saturation and guards."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from c3d_asv.control.outer import (
    FAR,
    NEAR,
    LyapunovOuterLoop,
    OuterLoopParams,
    approach_aim,
    far_law,
    lyapunov_v1,
    lyapunov_v1_dot,
    lyapunov_v2,
    lyapunov_v2_dot,
    lyapunov_v2_goal,
    lyapunov_v2_goal_dot,
    near_heading_reference,
    near_law,
    near_terms,
    wrap_angle,
)
from c3d_asv.errors import C3DInputError, ScenarioError

# limits so wide that saturation never acts: the laws are then exactly the paper's (corrected)
WIDE = dict(u_min=-1e9, u_max=1e9, r_min=-1e9, r_max=1e9)


def _random_states(rng, n, d_lo, d_hi):
    for _ in range(n):
        bearing = rng.uniform(-math.pi, math.pi)
        d = rng.uniform(d_lo, d_hi)
        goal = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-math.pi, math.pi)])
        eta = np.array([goal[0] + d * math.cos(bearing), goal[1] + d * math.sin(bearing),
                        rng.uniform(-math.pi, math.pi)])
        nu = np.array([rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(-1, 1)])
        yield eta, nu, goal


def _kinematics(eta, nu):
    c, s = math.cos(eta[2]), math.sin(eta[2])
    return np.array([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1], nu[2]])


def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-7.0) == pytest.approx(-7.0 + 2 * math.pi)
    assert wrap_angle(0.3) == pytest.approx(0.3)


def test_far_law_hand_computed():
    # vessel at (3, 4) heading east, goal at the origin, sway 0.2 m/s:
    # ex=3, ey=4, d=5, a_u = 3, a_v = 4; bearing to the goal psi_c = atan2(-4, -3)
    # literal law: u_d = (-k_x d^2 - a_v v)/a_u = (-0.25*25 - 4*0.2)/3 = -2.35
    #              r_d = -k_psi (0 - psi_c) = -0.6 * 2.214297 = -1.328578
    p = OuterLoopParams(k_x=0.25, k_psi=0.6, singular_eps=1e-9, heading_feedforward=False)
    u_d, r_d = far_law(eta=(3.0, 4.0, 0.0), nu=(0.0, 0.2, 0.0), goal=(0.0, 0.0, 0.0), params=p)
    assert u_d == pytest.approx(-2.35, rel=1e-9)
    assert r_d == pytest.approx(-0.6 * (math.pi - math.atan(4.0 / 3.0)), rel=1e-9)
    assert r_d == pytest.approx(-1.328578, abs=1e-6)
    # with the bearing-rate feedforward, evaluated at the saturated speed u_min = -0.6:
    # psi_c_dot = (-a_v u + a_u v)/d^2 = (2.4 + 0.6)/25 = 0.12
    p_ff = OuterLoopParams(k_x=0.25, k_psi=0.6, singular_eps=1e-9, u_min=-0.6)
    u_d, r_d_ff = far_law(eta=(3.0, 4.0, 0.0), nu=(0.0, 0.2, 0.0), goal=(0.0, 0.0, 0.0), params=p_ff)
    assert u_d == pytest.approx(-2.35, rel=1e-9)
    assert r_d_ff == pytest.approx(-1.328578 + 0.12, abs=1e-6)
    # the regularisation changes u_d by the factor a_u^2/(a_u^2 + (eps d)^2) = 9/9.0625
    p_reg = OuterLoopParams(k_x=0.25, k_psi=0.6, singular_eps=0.05)
    u_reg, _ = far_law(eta=(3.0, 4.0, 0.0), nu=(0.0, 0.2, 0.0), goal=(0.0, 0.0, 0.0), params=p_reg)
    assert u_reg == pytest.approx(-2.35 * 9.0 / 9.0625, rel=1e-9)


def test_near_law_hand_computed():
    # vessel (1, 2) heading 0.5 rad, goal (0, 0) heading 0.2 rad
    # a_u = cos .5 + 2 sin .5 = 1.836435, a_v = -sin .5 + 2 cos .5 = 1.275739
    # r_d = -0.6 * 0.3 = -0.18; u_d = -k_x a_u - a_v r_d = -0.459109 + 0.229633 = -0.229476
    p = OuterLoopParams(k_x=0.25, k_psi=0.6, near_line="heading")   # the paper's law
    u_d, r_d = near_law(eta=(1.0, 2.0, 0.5), nu=(0.3, 0.1, 0.0), goal=(0.0, 0.0, 0.2), params=p)
    assert r_d == pytest.approx(-0.18, rel=1e-12)
    assert u_d == pytest.approx(-0.229476, abs=1e-6)


@pytest.mark.parametrize(
    "eta, expected",
    [((1.0, 1.0, 0.0), 1.0),               # heading east: line x = 0, 1 m ahead of it
     ((1.0, 1.0, math.pi / 2), 1.0),       # heading north: line y = 0
     ((1.0, 1.0, math.pi / 4), math.sqrt(2.0)),
     ((1.0, -1.0, math.pi / 4), 0.0),      # on the line
     ((-2.0, 0.5, 0.0), -2.0)],            # behind the line
)
def test_along_track_distance_is_distance_to_the_virtual_line(eta, expected):
    assert near_terms(eta=eta, nu=(0, 0, 0), goal=(0, 0, 0))["l"] == pytest.approx(expected, abs=1e-12)


def test_expanded_N_and_D_reduce_to_the_closed_form():
    rng = np.random.default_rng(1)
    for eta, nu, goal in _random_states(rng, 300, 0.05, 10.0):
        t = near_terms(eta=eta, nu=nu, goal=goal)
        c, s = math.cos(eta[2]), math.sin(eta[2])
        a_v = -(eta[0] - goal[0]) * s + (eta[1] - goal[1]) * c
        assert t["D"] == pytest.approx(1.0, abs=1e-9)
        assert t["N"] == pytest.approx(a_v * nu[2], abs=1e-9)


def test_bearing_rate_terms_match_finite_differences():
    rng = np.random.default_rng(2)
    h = 1e-6
    for eta, nu, goal in _random_states(rng, 100, 1.0, 20.0):
        t = near_terms(eta=eta, nu=nu, goal=goal)
        eta2 = eta + h * _kinematics(eta, nu)
        bearing = lambda e: math.atan2(goal[1] - e[1], goal[0] - e[0])  # noqa: E731
        psi_c_dot = wrap_angle(bearing(eta2) - bearing(eta)) / h
        assert t["rho_u"] * nu[0] + t["rho_v"] * nu[1] == pytest.approx(psi_c_dot, rel=1e-4, abs=1e-7)
        l2 = near_terms(eta=eta2, nu=nu, goal=goal)["l"]
        assert t["D"] * nu[0] + t["N"] == pytest.approx((l2 - t["l"]) / h, rel=1e-4, abs=1e-6)


def test_lyapunov_derivatives_match_finite_differences():
    rng = np.random.default_rng(3)
    h = 1e-5
    for eta, nu, goal in _random_states(rng, 100, 1.0, 20.0):
        eta2 = eta + h * _kinematics(eta, nu)
        eta0 = eta - h * _kinematics(eta, nu)
        fd1 = (lyapunov_v1(eta=eta2, goal=goal) - lyapunov_v1(eta=eta0, goal=goal)) / (2 * h)
        fd2 = (lyapunov_v2(eta=eta2, goal=goal) - lyapunov_v2(eta=eta0, goal=goal)) / (2 * h)
        if abs(abs(wrap_angle(eta[2] - math.atan2(goal[1] - eta[1], goal[0] - eta[0]))) - math.pi) > 1e-3:
            assert lyapunov_v1_dot(eta=eta, nu=nu, goal=goal) == pytest.approx(fd1, rel=1e-5, abs=1e-6)
        if abs(abs(wrap_angle(eta[2] - goal[2])) - math.pi) > 1e-3:
            assert lyapunov_v2_dot(eta=eta, nu=nu, goal=goal) == pytest.approx(fd2, rel=1e-5, abs=1e-6)


def test_v1_decreases_under_exact_tracking():
    p = OuterLoopParams(k_x=0.3, k_psi=0.7, d_bar=2.0, singular_eps=1e-3, approach_slowdown=False,
                        lateral_accel_max=math.inf, **WIDE)
    rng = np.random.default_rng(4)
    checked = 0
    for eta, nu, goal in _random_states(rng, 2000, p.d_bar, 60.0):
        ex, ey = eta[0] - goal[0], eta[1] - goal[1]
        d = math.hypot(ex, ey)
        a_u = ex * math.cos(eta[2]) + ey * math.sin(eta[2])
        if abs(a_u) < 20 * p.singular_eps * d:   # the documented guard band
            continue
        u_d, r_d = far_law(eta=eta, nu=nu, goal=goal, params=p)
        vdot = lyapunov_v1_dot(eta=eta, nu=(u_d, nu[1], r_d), goal=goal)
        e_c = wrap_angle(eta[2] - math.atan2(-ey, -ex))
        expected = -p.k_x * d * d - p.k_psi * e_c * e_c
        assert vdot < 0.0
        assert vdot == pytest.approx(expected, rel=5e-3)
        checked += 1
    assert checked > 1800


def test_paper_literal_v1_law_misses_the_bearing_rate_term():
    # without the feedforward, dV1/dt = -k_x d^2 - k_psi e^2 - e * psi_c_dot (module note 3)
    p = OuterLoopParams(k_x=0.3, k_psi=0.7, singular_eps=1e-9, heading_feedforward=False, **WIDE)
    rng = np.random.default_rng(5)
    for eta, nu, goal in _random_states(rng, 200, 3.0, 30.0):
        ex, ey = eta[0] - goal[0], eta[1] - goal[1]
        d = math.hypot(ex, ey)
        c, s = math.cos(eta[2]), math.sin(eta[2])
        a_u, a_v = ex * c + ey * s, -ex * s + ey * c
        if abs(a_u) < 0.05 * d:
            continue
        u_d, r_d = far_law(eta=eta, nu=nu, goal=goal, params=p)
        e_c = wrap_angle(eta[2] - math.atan2(-ey, -ex))
        psi_c_dot = (-a_v * u_d + a_u * nu[1]) / (d * d)
        vdot = lyapunov_v1_dot(eta=eta, nu=(u_d, nu[1], r_d), goal=goal)
        assert vdot == pytest.approx(-p.k_x * d * d - p.k_psi * e_c**2 - e_c * psi_c_dot, rel=1e-6, abs=1e-9)


def test_v2_decreases_under_exact_tracking():
    p = OuterLoopParams(k_x=0.4, k_psi=0.5, d_bar=3.0, lateral_accel_max=math.inf, near_line="heading", **WIDE)
    rng = np.random.default_rng(6)
    for eta, nu, goal in _random_states(rng, 2000, 0.0, p.d_bar):
        u_d, r_d = near_law(eta=eta, nu=nu, goal=goal, params=p)
        vdot = lyapunov_v2_dot(eta=eta, nu=(u_d, nu[1], r_d), goal=goal)
        l = near_terms(eta=eta, nu=nu, goal=goal)["l"]
        e_g = wrap_angle(eta[2] - goal[2])
        assert vdot == pytest.approx(-p.k_x * l * l - p.k_psi * e_g * e_g, rel=1e-9, abs=1e-12)
        assert vdot < 0.0


def test_approach_is_bow_first_and_turns_the_right_way():
    loop = LyapunovOuterLoop(params=OuterLoopParams(approach_lookahead_m=math.inf))  # the goal as the aim
    # heading straight at a goal 20 m east: full speed ahead, no turn
    u, r = loop.reference(eta=(-20.0, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 1.0))
    assert u == loop.params.u_max and abs(r) < 1e-12
    # goal to the north (left of an east heading): turn counter-clockwise, r > 0
    loop.reset()
    u, r = loop.reference(eta=(0.0, -20.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 0))
    assert r > 0.0
    assert abs(u) < 1e-9 + 0.02 * loop.params.u_max   # abeam: surge fades out (guard)
    # goal to the south: clockwise
    loop.reset()
    _, r = loop.reference(eta=(0.0, 20.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 0))
    assert r < 0.0


def test_hysteresis_band():
    p = OuterLoopParams(d_bar=3.0, hysteresis=1.0)
    loop = LyapunovOuterLoop(params=p)
    modes = []
    for d in (5.0, 2.9, 3.5, 3.99, 4.0, 3.5, 3.0, 2.99):
        loop.reference(eta=(d, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 0))
        modes.append(loop.mode)
    assert modes == [FAR, NEAR, NEAR, NEAR, FAR, FAR, FAR, NEAR]
    loop.reset()
    assert loop.mode is None
    loop.reference(eta=(3.5, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 0))
    assert loop.mode == FAR


def test_outputs_saturated_and_finite_everywhere():
    p = OuterLoopParams()
    loop = LyapunovOuterLoop(params=p)
    rng = np.random.default_rng(7)
    cases = list(_random_states(rng, 500, 0.0, 30.0))
    # singular points: on the goal, abeam of it, exactly on the switching distance
    cases += [(np.array([0.0, 0.0, 0.3]), np.zeros(3), np.zeros(3)),
              (np.array([0.0, 5.0, 0.0]), np.array([0.0, 0.5, 0.0]), np.zeros(3)),
              (np.array([p.d_bar, 0.0, math.pi / 2]), np.zeros(3), np.zeros(3))]
    for eta, nu, goal in cases:
        u, r = loop.reference(eta=eta, nu=nu, goal=goal)
        assert math.isfinite(u) and math.isfinite(r)
        assert p.u_min <= u <= p.u_max and p.r_min <= r <= p.r_max
    u, r = far_law(eta=(0.0, 0.0, 0.5), nu=(0, 0, 0), goal=(0.0, 0.0, 0.0), params=p)
    assert u == 0.0 and r == pytest.approx(-p.k_psi * 0.5)


def test_kinematic_closed_loop_reaches_goal_under_exact_tracking():
    # the switched law with a perfectly tracking inner loop (unicycle, no sway)
    p = OuterLoopParams(k_x=1.0, k_psi=0.3, d_bar=1.5, hysteresis=0.5, u_max=0.8, r_min=-0.35, r_max=0.35,
                        slowdown_power=1.0, lateral_accel_max=0.1, near_line="heading")
    rng = np.random.default_rng(8)
    for _ in range(6):
        b = rng.uniform(-math.pi, math.pi)
        start = np.array([25 * math.cos(b), 25 * math.sin(b), rng.uniform(-math.pi, math.pi)])
        goal = (0.0, 0.0, rng.uniform(-math.pi, math.pi))
        for line, lateral_left in (("heading", 0.6), ("goal", p.d_bar + p.hysteresis)):
            loop = LyapunovOuterLoop(params=replace(p, near_line=line))
            eta = start.copy()
            for _ in range(1500):
                u, r = loop.reference(eta=eta, nu=(0, 0, 0), goal=goal)
                eta = eta + 0.1 * _kinematics(eta, (u, 0.0, r))
            assert loop.mode == NEAR
            assert math.hypot(eta[0], eta[1]) < lateral_left     # lateral offset left by the V2 law
            assert abs(wrap_angle(eta[2] - goal[2])) < math.radians(0.5)
            if line == "goal":                                   # on the goal line
                assert abs(eta[0] * math.cos(goal[2]) + eta[1] * math.sin(goal[2])) < 0.02


@pytest.mark.parametrize("field, value", [("k_x", 0.0), ("k_psi", -1.0), ("d_bar", float("nan")),
                                          ("u_min", 0.1), ("r_max", -0.1), ("hysteresis", -1.0),
                                          ("singular_eps", 0.0), ("heading_feedforward", 1)])
def test_invalid_params_raise_scenario_error(field, value):
    with pytest.raises(ScenarioError, match=f"outer.{field}"):
        OuterLoopParams(**{field: value})
    assert issubclass(ScenarioError, C3DInputError)


def test_turn_aware_speed_limits():
    # far mode, goal 45 deg to port: forward limit u_max cos(45 deg)^p, and u r <= a_lat
    p = OuterLoopParams(u_max=0.6, slowdown_power=4.0, lateral_accel_max=math.inf, r_max=0.5, r_min=-0.5,
                        approach_lookahead_m=math.inf)
    u, r = LyapunovOuterLoop(params=p).reference(eta=(-10.0, -10.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 0))
    assert u == pytest.approx(0.6 * math.cos(math.pi / 4) ** 4)
    p2 = replace(p, lateral_accel_max=0.05)
    u2, r2 = LyapunovOuterLoop(params=p2).reference(eta=(-10.0, -10.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 0))
    assert abs(r2) == pytest.approx(0.5) and u2 == pytest.approx(0.05 / 0.5)
    # near mode: the yaw-rate limit shrinks with the measured surge speed
    p3 = replace(p, lateral_accel_max=0.1, d_bar=3.0)
    loop = LyapunovOuterLoop(params=p3)
    _, r_slow = loop.reference(eta=(1.0, 0.0, 0.0), nu=(0.1, 0, 0), goal=(0, 0, 2.0))
    _, r_fast = loop.reference(eta=(1.0, 0.0, 0.0), nu=(0.5, 0, 0), goal=(0, 0, 2.0))
    assert loop.mode == NEAR
    assert r_slow == pytest.approx(0.5) and r_fast == pytest.approx(0.1 / 0.5)
    # without the additions the far law saturates at u_max whatever the bearing
    p4 = replace(p, approach_slowdown=False)
    u4, _ = LyapunovOuterLoop(params=p4).reference(eta=(0.0, -10.0, 0.3), nu=(0, 0, 0), goal=(0, 0, 0))
    assert u4 == pytest.approx(0.6)


def test_near_mode_exit_waits_for_the_heading_when_asked():
    p = OuterLoopParams(d_bar=2.0, hysteresis=0.5, exit_heading_tol=math.radians(20), exit_distance_max=4.0)
    loop = LyapunovOuterLoop(params=p)
    loop.reference(eta=(1.0, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 2.0))
    assert loop.mode == NEAR
    loop.reference(eta=(3.0, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 2.0))    # still turning
    assert loop.mode == NEAR
    loop.reference(eta=(3.0, 0.0, 1.9), nu=(0, 0, 0), goal=(0, 0, 2.0))    # settled: leaves
    assert loop.mode == FAR
    loop.reset()
    loop.reference(eta=(1.0, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 2.0))
    loop.reference(eta=(4.0, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 2.0))    # too far: leaves anyway
    assert loop.mode == FAR


def test_reverse_re_approach_backs_onto_a_close_goal():
    p = OuterLoopParams(d_bar=1.0, hysteresis=0.5, reverse_within_m=5.0)
    loop = LyapunovOuterLoop(params=p)
    # goal 3 m behind the vessel (it faces east, the goal is west): back onto it
    u, r = loop.reference(eta=(3.0, 0.0, 0.0), nu=(0, 0, 0), goal=(0, 0, 0))
    assert loop.mode == FAR and loop.last["reverse"] is True
    assert u < 0.0 and abs(r) < 1e-9
    # the same far from the goal: turns to face it instead
    loop.reset()
    u, r = loop.reference(eta=(8.0, 0.0, 0.1), nu=(0, 0, 0), goal=(0, 0, 0))
    assert loop.last["reverse"] is False and u <= 1e-9 and abs(r) == pytest.approx(p.r_max)


def test_goal_line_near_law_hand_computed():
    # vessel (1, 2) heading 0.5 rad, goal (0, 0) heading 0.2 rad: l_g = cos .2 + 2 sin .2 = 1.377405
    # r_d = -0.6 * 0.3 = -0.18; u_d = -k_x l_g cos(0.3) = -0.25 * 1.377405 * 0.955336 = -0.328971
    p = OuterLoopParams(k_x=0.25, k_psi=0.6, near_line="goal")
    u_d, r_d = near_law(eta=(1.0, 2.0, 0.5), nu=(0.3, 0.1, 0.4), goal=(0.0, 0.0, 0.2), params=p)
    assert r_d == pytest.approx(-0.18, rel=1e-12)
    assert u_d == pytest.approx(-0.328971, abs=1e-6)
    # the paper's law at the same pose asks for a different surge (it follows the turning line)
    u_paper, _ = near_law(eta=(1.0, 2.0, 0.5), nu=(0.3, 0.1, 0.4), goal=(0.0, 0.0, 0.2),
                          params=replace(p, near_line="heading"))
    assert abs(u_paper - u_d) > 0.05


def test_goal_line_v2_decreases_under_exact_tracking():
    p = OuterLoopParams(k_x=0.4, k_psi=0.5, d_bar=3.0, lateral_accel_max=math.inf, near_line="goal", **WIDE)
    rng = np.random.default_rng(16)
    for eta, nu, goal in _random_states(rng, 2000, 0.0, p.d_bar):
        u_d, r_d = near_law(eta=eta, nu=nu, goal=goal, params=p)
        # the derivative formula matches a finite difference of V2g along the kinematics
        h = 1e-6
        fd = (lyapunov_v2_goal(eta=eta + h * _kinematics(eta, nu), goal=goal)
              - lyapunov_v2_goal(eta=eta - h * _kinematics(eta, nu), goal=goal)) / (2 * h)
        if abs(wrap_angle(eta[2] - goal[2])) < math.pi - 1e-3:
            assert lyapunov_v2_goal_dot(eta=eta, nu=nu, goal=goal) == pytest.approx(fd, rel=1e-5, abs=1e-7)
        vdot = lyapunov_v2_goal_dot(eta=eta, nu=(u_d, 0.0, r_d), goal=goal)
        l_g = (eta[0] - goal[0]) * math.cos(goal[2]) + (eta[1] - goal[1]) * math.sin(goal[2])
        e_g = wrap_angle(eta[2] - goal[2])
        assert vdot == pytest.approx(-p.k_x * (l_g * math.cos(e_g)) ** 2 - p.k_psi * e_g * e_g, rel=1e-9, abs=1e-12)
        assert vdot < 0.0


def test_goal_line_turns_first_and_does_not_chase_the_turning_line():
    # 1.2 m to port of the goal, on its line, heading 120 deg off: the paper's law drives ahead at
    # a_v r while it turns; the goal-line law turns on the spot
    goal = (0.0, 0.0, 0.0)
    eta = (0.0, 1.2, math.radians(120.0))
    p = OuterLoopParams(near_line="goal")
    u_goal, r_goal = LyapunovOuterLoop(params=p).reference(eta=eta, nu=(0, 0, 0), goal=goal)
    u_paper, r_paper = LyapunovOuterLoop(params=replace(p, near_line="heading")).reference(
        eta=eta, nu=(0, 0, 0), goal=goal)
    assert r_goal == pytest.approx(r_paper) and r_goal < 0.0
    assert abs(u_goal) < 1e-12
    assert abs(u_paper) > 0.3


def test_line_of_sight_and_zigzag_close_a_lateral_offset_on_the_kinematics():
    # unicycle with a first-order (0.5 s) response to the references: the goal-line law alone
    # keeps a pure lateral offset; the zig-zag with the line of sight closes it
    goal = (0.0, 0.0, 0.7)
    start = np.array([-math.sin(0.7) * 1.5, math.cos(0.7) * 1.5, 0.7])   # 1.5 m to port

    def final_lateral(p):
        loop = LyapunovOuterLoop(params=p)
        eta, u, r = start.copy(), 0.0, 0.0
        for _ in range(1200):
            ur, rr = loop.reference(eta=eta, nu=(u, 0.0, r), goal=goal)
            u += (ur - u) * 0.2
            r += (rr - r) * 0.2
            eta = eta + 0.1 * _kinematics(eta, (u, 0.0, r))
        assert loop.mode == NEAR
        return -eta[0] * math.sin(0.7) + eta[1] * math.cos(0.7), wrap_angle(eta[2] - 0.7)

    base = OuterLoopParams(near_line="goal", d_bar=3.0, hysteresis=2.0)
    lat0, _ = final_lateral(base)
    assert lat0 == pytest.approx(1.5, abs=1e-6)
    lat1, e1 = final_lateral(replace(base, lateral_gain=0.5, zigzag_lateral_m=0.5, zigzag_step_m=1.0))
    assert abs(lat1) < 0.3 and abs(e1) < math.radians(1.0)


def test_line_of_sight_heading_reference_sign():
    p = OuterLoopParams(lateral_gain=0.5, lateral_max=0.3, lateral_speed=0.1)
    goal = (0.0, 0.0, 0.0)
    # 1 m to port (y > 0) of an east goal heading: moving ahead, head to starboard (psi_ref < 0)
    assert near_heading_reference(eta=(0.0, 1.0, 0.0), nu=(0.2, 0, 0), goal=goal, params=p) == pytest.approx(-0.3)
    # moving astern: head to port, so backing up also closes the offset
    assert near_heading_reference(eta=(0.0, 1.0, 0.0), nu=(-0.2, 0, 0), goal=goal, params=p) == pytest.approx(0.3)
    # at rest: the goal heading; off by default
    assert near_heading_reference(eta=(0.0, 1.0, 0.0), nu=(0.0, 0, 0), goal=goal, params=p) == 0.0
    assert near_heading_reference(eta=(0.0, 1.0, 0.0), nu=(0.2, 0, 0), goal=goal, params=OuterLoopParams()) == 0.0


def test_approach_braking_limits_the_forward_speed_near_the_goal():
    goal = (0.0, 0.0, 0.0)
    p = OuterLoopParams(approach_decel=0.05, approach_lookahead_m=math.inf)
    for d in (1.6, 2.5, 4.0):   # (no sway: the skid limit is inactive)   # facing the goal, d m west of it
        u, _ = LyapunovOuterLoop(params=p).reference(eta=(-d, 0.0, 0.0), nu=(0, 0, 0), goal=goal)
        u_free, _ = LyapunovOuterLoop(params=replace(p, approach_decel=math.inf)).reference(
            eta=(-d, 0.0, 0.0), nu=(0, 0, 0), goal=goal)
        assert u == pytest.approx(min(u_free, math.sqrt(2 * 0.05 * (d - 0.5))), rel=1e-9)
    u_far, _ = LyapunovOuterLoop(params=p).reference(eta=(-20.0, 0.0, 0.0), nu=(0, 0, 0), goal=goal)
    assert u_far == p.u_max


def test_skid_aware_approach_speed():
    goal = (0.0, 0.0, 0.0)
    p = OuterLoopParams(skid_gain=1.0, skid_floor=0.15)
    eta = (-20.0, 0.0, 0.0)   # facing the goal 20 m ahead: full speed without skid
    u0, _ = LyapunovOuterLoop(params=p).reference(eta=eta, nu=(0.5, 0.0, 0.0), goal=goal)
    assert u0 == pytest.approx(p.u_max)
    u1, _ = LyapunovOuterLoop(params=p).reference(eta=eta, nu=(0.5, 0.2, 0.0), goal=goal)
    assert u1 == pytest.approx(p.u_max - 0.2)
    u2, _ = LyapunovOuterLoop(params=p).reference(eta=eta, nu=(0.5, -0.9, 0.0), goal=goal)
    assert u2 == pytest.approx(0.15)
    u3, _ = LyapunovOuterLoop(params=replace(p, skid_gain=0.0)).reference(eta=eta, nu=(0.5, -0.9, 0.0), goal=goal)
    assert u3 == pytest.approx(p.u_max)


def test_skid_limit_acts_only_near_the_goal():
    """Far from the goal a steady sideways drift does not hold the speed at the skid floor; the
    distance that counts is the goal's, not the aim point's on the goal line (3 m ahead)."""
    goal = (0.0, 0.0, 0.0)
    p = OuterLoopParams(skid_gain=1.0, skid_floor=0.15, skid_within_m=25.0)
    drifting = (0.5, -0.9, 0.0)
    for x, expected in ((-60.0, p.u_max), (-20.0, 0.15)):   # on the goal line, facing the goal
        loop = LyapunovOuterLoop(params=p)
        u, _ = loop.reference(eta=(x, 0.0, 0.0), nu=drifting, goal=goal)
        assert u == pytest.approx(expected)
    u_inf, _ = LyapunovOuterLoop(params=replace(p, skid_within_m=math.inf)).reference(
        eta=(-60.0, 0.0, 0.0), nu=drifting, goal=goal)
    assert u_inf == pytest.approx(0.15)
    with pytest.raises(ScenarioError, match="skid_within_m"):
        OuterLoopParams(skid_within_m=0.0)


def test_approach_aim_is_a_lookahead_point_on_the_goal_line():
    goal = (10.0, 5.0, math.radians(30.0))
    c, s_ = math.cos(goal[2]), math.sin(goal[2])
    # 20 m behind the goal along its heading and 4 m to port: aim 3 m ahead of the projection
    eta = (goal[0] - 20.0 * c - 4.0 * s_, goal[1] - 20.0 * s_ + 4.0 * c, 0.0)
    ax, ay, apsi = approach_aim(eta=eta, goal=goal, lookahead_m=3.0, direct_m=6.5)
    assert (ax, ay) == pytest.approx((goal[0] - 17.0 * c, goal[1] - 17.0 * s_), abs=1e-9) and apsi == goal[2]
    # within the direct distance behind it, or ahead of it, or with the lookahead off: the goal
    for along in (-6.0, 0.0, 3.0):
        near = (goal[0] + along * c - 4.0 * s_, goal[1] + along * s_ + 4.0 * c, 0.0)
        assert approach_aim(eta=near, goal=goal, lookahead_m=3.0, direct_m=6.5) == pytest.approx(goal)
    assert approach_aim(eta=eta, goal=goal, lookahead_m=math.inf) == pytest.approx(goal)


def _kinematic_arrival(params: OuterLoopParams, start, goal) -> float:
    """Heading error (rad) when a unicycle that follows the references exactly first gets
    within d_bar of the goal."""
    loop = LyapunovOuterLoop(params=params)
    x, y, psi = start
    u = 0.0  # starts at rest; then the surge it was told to hold
    for _ in range(3000):
        u, r = loop.reference(eta=(x, y, psi), nu=(u, 0.0, 0.0), goal=goal)
        x, y, psi = x + 0.1 * u * math.cos(psi), y + 0.1 * u * math.sin(psi), psi + 0.1 * r
        if math.hypot(x - goal[0], y - goal[1]) < params.d_bar:
            return abs(wrap_angle(psi - goal[2]))
    raise AssertionError("never arrived")


def test_lookahead_approach_arrives_closer_to_the_goal_heading():
    goal = (12.0, 9.0, math.radians(60.0))
    # starts behind the goal line, far enough behind for the line of sight to converge
    for start in ((0.0, 0.0, 0.0), (4.0, -6.0, 1.0), (0.0, -6.0, 0.5)):
        aligned = _kinematic_arrival(OuterLoopParams(), start, goal)
        direct = _kinematic_arrival(OuterLoopParams(approach_lookahead_m=math.inf), start, goal)
        assert aligned < 0.5 * direct and aligned < math.radians(15.0)


def test_approach_aim_detour_goes_round_to_the_goal_line():
    goal = (10.0, 5.0, math.radians(30.0))
    c, s_ = math.cos(goal[2]), math.sin(goal[2])

    def at(along, lateral):  # a point in the goal's frame (lateral positive to port)
        return (goal[0] + along * c - lateral * s_, goal[1] + along * s_ + lateral * c, 0.0)

    # ahead of the goal, a little to port: the point abeam of the goal 6 m to port
    assert approach_aim(eta=at(12.0, 0.5), goal=goal, lookahead_m=3.0, direct_m=8.0, detour_m=6.0) \
        == pytest.approx((*at(0.0, 6.0)[:2], goal[2]))
    # within the lookahead of its abeam line, or a little behind it: 8 + 3 m behind the goal
    # on the goal line
    for along in (2.0, -1.0, -5.0):
        assert approach_aim(eta=at(along, -9.0), goal=goal, lookahead_m=3.0, direct_m=8.0, detour_m=6.0) \
            == pytest.approx((*at(-11.0, 0.0)[:2], goal[2]))
    # further behind than the direct distance: the line of sight on the goal line, as without
    far = at(-20.0, 4.0)
    assert approach_aim(eta=far, goal=goal, lookahead_m=3.0, direct_m=8.0, detour_m=6.0) \
        == pytest.approx(approach_aim(eta=far, goal=goal, lookahead_m=3.0, direct_m=8.0))


def test_detour_brings_a_start_ahead_of_the_goal_in_along_the_goal_heading():
    goal = (12.0, 9.0, math.radians(60.0))
    c, s_ = math.cos(goal[2]), math.sin(goal[2])
    # 15 m ahead of the goal (facing it, or across), and 12 m abeam of it
    starts = [(goal[0] + 15.0 * c, goal[1] + 15.0 * s_, goal[2] + math.pi),
              (goal[0] + 15.0 * c + 2.0 * s_, goal[1] + 15.0 * s_ - 2.0 * c, goal[2] + 0.5 * math.pi),
              (goal[0] - 12.0 * s_, goal[1] + 12.0 * c, goal[2])]
    detour = OuterLoopParams(approach_detour_m=6.0)
    for start in starts:
        with_detour = _kinematic_arrival(detour, start, goal)
        without = _kinematic_arrival(OuterLoopParams(), start, goal)   # off by default
        assert with_detour < math.radians(25.0) < without, (start, with_detour, without)
    # a far mode that starts within the direct distance (a drift out of the near band) does not detour
    loop = LyapunovOuterLoop(params=detour)
    close = (goal[0] + 3.0 * c, goal[1] + 3.0 * s_, goal[2] + math.pi)
    loop.reference(eta=close, nu=(0.0, 0.0, 0.0), goal=goal)
    assert loop.mode == "far" and not loop.last["detour"]


def test_drift_estimate_and_upwind_hold_point():
    from c3d_asv.control.outer import DriftHold

    goal = (3.0, -2.0, math.radians(40.0))
    hold = DriftHold(time_s=15.0, max_m=0.75)
    assert hold.offset_m() == 0.0 and DriftHold.point(goal, 0.0) == pytest.approx(goal)
    # samples while turning fast or far off the goal heading are ignored
    for k in range(300):
        hold.update(t=0.1 * k, psi=goal[2] + 1.0, nu=(0.2, 0.3, 0.0), goal=goal)
        hold.update(t=0.1 * k + 0.05, psi=goal[2], nu=(0.2, 0.3, 0.2), goal=goal)
    assert hold.drift_mps == 0.0
    # a steady drift of 0.03 m/s to port at the goal heading: after 60 s (six time constants)
    # the estimate is within 1 % of it, and the hold point lies 15 s x 0.03 m/s to starboard
    hold.reset()
    for k in range(601):
        hold.update(t=100.0 + 0.1 * k, psi=goal[2] + 0.1, nu=(0.0, 0.03, 0.01), goal=goal)
    assert hold.drift_mps == pytest.approx(0.03, rel=0.01)
    assert hold.offset_m() == pytest.approx(-0.45, rel=0.01)
    x, y, psi = DriftHold.point(goal, hold.offset_m())
    lateral = -(x - goal[0]) * math.sin(goal[2]) + (y - goal[1]) * math.cos(goal[2])
    along = (x - goal[0]) * math.cos(goal[2]) + (y - goal[1]) * math.sin(goal[2])
    assert lateral == pytest.approx(hold.offset_m()) and along == pytest.approx(0.0, abs=1e-12) and psi == goal[2]
    # a fast drift saturates at max_m; a time that does not advance adds nothing
    for k in range(600):
        hold.update(t=200.0 + 0.1 * k, psi=goal[2], nu=(0.0, -0.2, 0.0), goal=goal)
    assert hold.offset_m() == pytest.approx(0.75)
    before = hold.drift_mps
    hold.update(t=200.0, psi=goal[2], nu=(0.0, 5.0, 0.0), goal=goal)
    assert hold.drift_mps == before


def test_upwind_hold_point_is_kept_while_near_and_follows_the_estimate_while_far():
    goal = (0.0, 0.0, 0.0)
    loop = LyapunovOuterLoop(params=OuterLoopParams(upwind_time_s=30.0))
    # far behind the goal on the goal line, sliding to port at 0.04 m/s: on the approach the
    # sway is skid, not drift, so no sample is taken and the hold point stays the goal
    for k in range(200):
        loop.reference(eta=(-10.0, 0.0, 0.0), nu=(0.5, 0.04, 0.0), goal=goal, t=0.1 * k)
    assert loop.mode == FAR and loop.last["hold_offset_m"] == 0.0 and loop._drift.drift_mps == 0.0
    # holding station at the goal and drifting to port at 0.04 m/s for 20 s: the estimate
    # grows, but the hold point stays where the near mode began
    for k in range(200):
        loop.reference(eta=(0.0, 0.0, 0.0), nu=(0.0, 0.04, 0.0), goal=goal, t=20.0 + 0.1 * k)
    assert loop.mode == NEAR and loop.last["hold_offset_m"] == 0.0
    assert loop._drift.drift_mps == pytest.approx(0.04 * (1.0 - math.exp(-2.0)), rel=0.02)
    # pushed out of the near band, the loop aims at the hold point upwind (to starboard, at
    # most 0.75 m) from the step after the switch on; the far mode adds no samples
    loop.reference(eta=(-3.0, 0.0, 0.0), nu=(0.5, 0.04, 0.0), goal=goal, t=40.0)
    assert loop.mode == FAR and loop.last["hold_offset_m"] == 0.0
    loop.reference(eta=(-3.0, 0.0, 0.0), nu=(0.5, 0.04, 0.0), goal=goal, t=40.05)
    assert loop.mode == FAR and loop.last["hold_offset_m"] == pytest.approx(-0.75)
    estimate = loop._drift.drift_mps
    for k in range(50):
        loop.reference(eta=(-3.0, 0.0, 0.0), nu=(0.5, 0.2, 0.0), goal=goal, t=40.1 + 0.1 * k)
    assert loop._drift.drift_mps == estimate
    # the switch distance is measured to the hold point: 1.2 m from it, 1.6 m from the goal
    off = loop.last["hold_offset_m"]
    loop.reference(eta=(-1.2 * math.cos(0.3), off + 1.2 * math.sin(0.3), 0.0), nu=(0.1, 0.0, 0.0), goal=goal, t=50.0)
    assert loop.mode == NEAR
    frozen = loop.last["hold_offset_m"]
    # in the near mode the estimate changes (the drift stopped) but the hold point stays
    for k in range(100):
        loop.reference(eta=(0.0, frozen, 0.0), nu=(0.0, 0.0, 0.0), goal=goal, t=50.1 + 0.1 * k)
    assert loop.mode == NEAR and loop.last["hold_offset_m"] == frozen
    assert abs(loop._drift.offset_m()) < abs(frozen)
    # without a time the loop is the plain one (no estimate)
    plain = LyapunovOuterLoop(params=OuterLoopParams(upwind_time_s=30.0))
    for _ in range(50):
        plain.reference(eta=(0.0, 0.0, 0.0), nu=(0.0, 0.04, 0.0), goal=goal)
    assert plain.last["hold_offset_m"] == 0.0
    with pytest.raises(ScenarioError, match="outer.upwind_max_m"):
        OuterLoopParams(upwind_max_m=-1.0)
    with pytest.raises(ScenarioError, match="outer.upwind_time_s"):
        OuterLoopParams(upwind_time_s=math.inf)


def test_a_restart_keeps_the_drift_estimate_and_the_hold_point_a_reset_forgets_them():
    goal = (0.0, 0.0, 0.0)
    loop = LyapunovOuterLoop(params=OuterLoopParams(upwind_time_s=30.0))
    for k in range(200):   # holding station, drifting to port at 0.04 m/s
        loop.reference(eta=(0.0, 0.0, 0.0), nu=(0.0, 0.04, 0.0), goal=goal, t=0.1 * k)
    for k in range(2):     # pushed out: the hold point moves upwind (to starboard)
        loop.reference(eta=(-3.0, 0.0, 0.0), nu=(0.5, 0.04, 0.0), goal=goal, t=20.0 + 0.1 * k)
    estimate, offset = loop._drift.drift_mps, loop.last["hold_offset_m"]
    assert estimate > 0.03 and offset == pytest.approx(-0.75)
    # the supervisor's restart after an excitation: the vessel changed, the weather did not
    loop.restart()
    assert loop.mode is None and loop._drift.drift_mps == estimate
    loop.reference(eta=(0.0, offset, 0.0), nu=(0.0, 0.0, 0.0), goal=goal, t=21.0)
    assert loop.mode == NEAR and loop.last["hold_offset_m"] == offset
    # a new run forgets both
    loop.reset()
    assert loop.mode is None and loop._drift.drift_mps == 0.0
    loop.reference(eta=(0.0, 0.0, 0.0), nu=(0.0, 0.04, 0.0), goal=goal, t=0.0)
    assert loop.last["hold_offset_m"] == 0.0


def test_a_restart_while_holding_station_keeps_the_near_mode_and_its_hold_point():
    goal = (0.0, 0.0, 0.0)
    loop = LyapunovOuterLoop(params=OuterLoopParams(upwind_time_s=30.0))
    for k in range(300):   # holding station at the goal, drifting to port at 0.04 m/s
        loop.reference(eta=(0.0, 0.0, 0.0), nu=(0.0, 0.04, 0.0), goal=goal, t=0.1 * k)
    assert loop.mode == NEAR and loop.last["hold_offset_m"] == 0.0  # frozen where the near mode began
    assert loop._drift.offset_m() < -0.5                          # the estimate would move it upwind
    # the drift has carried it 1.7 m to port: inside the hysteresis band (1.5-2.0 m)
    eta = (0.0, 1.7, 0.0)
    loop.reference(eta=eta, nu=(0.0, 0.04, 0.0), goal=goal, t=30.0)
    assert loop.mode == NEAR
    loop.restart()   # the supervisor's restart after an excitation
    u_ref, r_ref = loop.reference(eta=eta, nu=(0.0, 0.04, 0.0), goal=goal, t=30.1)
    assert loop.mode == NEAR and loop.last["hold_offset_m"] == 0.0
    assert loop.last["d_g"] == pytest.approx(1.7)
    assert abs(r_ref) < 1e-9   # no turn toward the goal: the heading is the goal's
    # beyond the band it re-approaches, toward the hold point upwind, as without a restart
    loop.reference(eta=(0.0, 2.1, 0.0), nu=(0.0, 0.04, 0.0), goal=goal, t=30.2)
    loop.reference(eta=(0.0, 2.1, 0.0), nu=(0.0, 0.04, 0.0), goal=goal, t=30.3)
    assert loop.mode == FAR and loop.last["hold_offset_m"] < -0.5
    # a restart in the far mode forgets it: the distance decides again
    loop.restart()
    loop.reference(eta=(0.0, 0.2, 0.0), nu=(0.0, 0.0, 0.0), goal=goal, t=30.4)
    assert loop.mode == NEAR
