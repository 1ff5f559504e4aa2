"""LQR with integrator on a lifted linear model: gain, tracking, anti-windup, failures."""

from __future__ import annotations

import numpy as np
import pytest

from c3d_asv.control.lqr import (
    C_I,
    KoopmanLQR,
    KoopmanLQRParams,
    LinearLiftedModel,
    augment,
    solve_gain,
)
from c3d_asv.errors import C3DInputError, RiccatiError, ScenarioError


def _vessel_like(dt=0.1):
    """A linear surge/sway/yaw model with a first-order thrust lag (5 states, lifted = nu + thrust)."""
    # states: u, v, r, Tp, Ts (thrust normalised); nu = first three
    m, iz, xu, yv, nr, lag, arm, tmax = 258.0, 704.0, 80.0, 40.0, 400.0, 0.25, 1.03, 150.0
    Ac = np.zeros((5, 5))
    Ac[0, 0], Ac[1, 1], Ac[2, 2] = -xu / m, -yv / m, -nr / iz
    Ac[0, 3] = Ac[0, 4] = tmax / m
    Ac[2, 3], Ac[2, 4] = -arm * tmax / iz, arm * tmax / iz
    Ac[3, 3] = Ac[4, 4] = -1.0 / lag
    Bc = np.zeros((5, 2))
    Bc[3, 0] = Bc[4, 1] = 1.0 / lag
    M = np.zeros((7, 7))
    M[:5, :5], M[:5, 5:] = Ac * dt, Bc * dt
    E = _expm(M)
    A, B = E[:5, :5], E[:5, 5:]
    C = np.hstack([np.eye(3), np.zeros((3, 2))])
    return A, B, C


def _expm(M):
    import scipy.linalg
    return scipy.linalg.expm(M)


class _Plant:
    """The linear plant itself, simulated with its true (hidden) state."""

    def __init__(self, A, B, C):
        self.A, self.B, self.C = A, B, C
        self.x = np.zeros(A.shape[0])

    def nu(self):
        return self.C @ self.x

    def step(self, a):
        self.x = self.A @ self.x + self.B @ a


class _StateModel:
    """Lifted model whose lift reads the plant's full state (perfect state knowledge)."""

    def __init__(self, plant):
        self.A, self.B, self.C, self.plant = plant.A, plant.B, plant.C, plant

    def lift(self, nu):
        return self.plant.x.copy()


def _riccati_iteration(A, B, Q, R, *, S=None, iterations):
    """Independent solution: iterate P <- A'PA - (A'PB + S)(R + B'PB)^-1 (B'PA + S') + Q from
    P = Q to convergence (cost x'Qx + u'Ru + 2x'Su); returns (P, K)."""
    S = np.zeros((A.shape[0], B.shape[1])) if S is None else S
    Pk = Q.copy()
    for _ in range(iterations):
        G = np.linalg.solve(R + B.T @ Pk @ B, B.T @ Pk @ A + S.T)
        Pn = A.T @ Pk @ A - (A.T @ Pk @ B + S) @ G + Q
        if np.max(np.abs(Pn - Pk)) < 1e-12 * np.max(np.abs(Pn)):
            Pk = Pn
            break
        Pk = Pn
    else:
        pytest.fail("Riccati iteration did not converge")
    return Pk, np.linalg.solve(R + B.T @ Pk @ B, B.T @ Pk @ A + S.T)


def test_augmented_matrices_have_the_paper_structure():
    A, B, C = _vessel_like()
    At, Bt, Bref = augment(A=A, B=B, C=C)
    assert At.shape == (7, 7) and Bt.shape == (7, 2) and Bref.shape == (7, 2)
    np.testing.assert_array_equal(At[:2, :2], np.eye(2))
    np.testing.assert_allclose(At[:2, 2:], C_I @ C)
    np.testing.assert_array_equal(At[2:, :2], 0.0)
    np.testing.assert_allclose(At[2:, 2:], A)
    np.testing.assert_array_equal(Bt[:2], 0.0)
    np.testing.assert_allclose(Bt[2:], B)
    np.testing.assert_array_equal(Bref, np.vstack([np.eye(2), np.zeros((5, 2))]))


def test_gain_matches_riccati_difference_iteration():
    A, B, C = _vessel_like()
    params = KoopmanLQRParams(q_i=(0.5, 2.0), q=(2.0, 0.5, 20.0), r=(1.0, 1.5), r_rate=(0.0, 0.0))  # the paper's
    K, P = solve_gain(A=A, B=B, C=C, params=params)
    # independent: Riccati iteration from P = Q to convergence
    At, Bt, _ = augment(A=A, B=B, C=C)
    Qi, Q, R = params.matrices()
    Qt = np.zeros((7, 7))
    Qt[:2, :2], Qt[2:, 2:] = Qi, C.T @ Q @ C
    Pk, Kk = _riccati_iteration(At, Bt, Qt, R, iterations=20000)
    np.testing.assert_allclose(P, Pk, rtol=1e-6, atol=1e-8 * np.max(np.abs(Pk)))
    np.testing.assert_allclose(K, Kk, rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(At - Bt @ K))) < 1.0


def test_command_rate_gain_matches_the_input_increment_formulation():
    """With ``r_rate``, the gain on (i, z, w_prev) equals the LQR whose input is the increment
    dw = w - w_prev (state (i, z, w_prev), w_prev advanced by dw), solved by Riccati
    iteration: the same cost, parametrised the other way."""
    A, B, C = _vessel_like()
    params = KoopmanLQRParams(q_i=(0.5, 2.0), q=(2.0, 0.5, 20.0), r=(1.0, 1.5), r_rate=(3.0, 2.0))
    K, _ = solve_gain(A=A, B=B, C=C, params=params)
    assert K.shape == (2, 9)
    At, Bt, _ = augment(A=A, B=B, C=C)
    Qi, Q, R = params.matrices()
    Rd = params.rate_matrix()
    Qt = np.zeros((7, 7))
    Qt[:2, :2], Qt[2:, 2:] = Qi, C.T @ Q @ C
    Ax = np.block([[At, Bt], [np.zeros((2, 7)), np.eye(2)]])
    Bx = np.vstack([Bt, np.eye(2)])
    Qx = np.zeros((9, 9))
    Qx[:7, :7], Qx[7:, 7:] = Qt, R
    Sx = np.vstack([np.zeros((7, 2)), R])          # 2 w_prev' R dw
    Rx = R + Rd
    _, Kx = _riccati_iteration(Ax, Bx, Qx, Rx, S=Sx, iterations=50000)
    # dw = -Kx x  <=>  w = w_prev - Kx x = -(Kx - [0 I]) x
    expected = Kx - np.hstack([np.zeros((2, 7)), np.eye(2)])
    np.testing.assert_allclose(K, expected, rtol=1e-6, atol=1e-8)
    # zero weight: exactly the paper's gain
    K0, _ = solve_gain(A=A, B=B, C=C, params=KoopmanLQRParams(q_i=(0.5, 2.0), q=(2.0, 0.5, 20.0), r=(1.0, 1.5),
                                                               r_rate=(0.0, 0.0)))
    assert K0.shape == (2, 7)
    with pytest.raises(ScenarioError, match="r_rate"):
        KoopmanLQRParams(r_rate=(-1.0, 1.0))


def test_command_rate_weight_smooths_the_commands_and_keeps_zero_steady_state_error():
    """On a linear plant with measurement noise the rate weight makes the commands change less
    from one period to the next, and a constant reference is still tracked exactly."""
    A, B, C = _vessel_like()
    steps = {}
    for rate in (0.0, 3.0):
        plant = _Plant(A, B, C)
        lqr = KoopmanLQR(model=_StateModel(plant), params=KoopmanLQRParams(r_rate=(rate, rate),
                                                                        integrator_limit=float("inf")))
        rng = np.random.default_rng(5)
        ref = np.array([0.4, 0.05])
        cmds = []
        for _ in range(3000):
            noisy = plant.x.copy()
            noisy[:3] += rng.normal(0.0, 0.01, size=3)
            cmds.append(lqr.step(nu=noisy[:3], nu_ref=ref, z=noisy))
            plant.step(cmds[-1])
        steps[rate] = float(np.abs(np.diff(np.array(cmds[1000:]), axis=0)).mean())
        quiet = _Plant(A, B, C)
        lqr.reset()
        for _ in range(3000):
            quiet.step(lqr.step(nu=quiet.nu(), nu_ref=ref, z=quiet.x.copy()))
        np.testing.assert_allclose(C_I @ quiet.nu(), ref, atol=1e-6)
    assert steps[3.0] < 0.7 * steps[0.0], steps


@pytest.mark.parametrize("ref", [(0.8, 0.0), (0.3, 0.1), (-0.2, -0.05)])
def test_constant_reference_tracked_with_zero_steady_state_error(ref):
    A, B, C = _vessel_like()
    plant = _Plant(A, B, C)
    lqr = KoopmanLQR(model=_StateModel(plant), params=KoopmanLQRParams(integrator_limit=float("inf")))
    ref = np.array(ref)
    for _ in range(3000):
        a = lqr.step(nu=plant.nu(), nu_ref=ref)
        assert np.all(np.abs(a) <= 1.0)
        plant.step(a)
    np.testing.assert_allclose(C_I @ plant.nu(), ref, atol=1e-6)


def test_model_mismatch_still_gives_zero_steady_state_error():
    # the controller's model is wrong (20 % weaker starboard thruster, 30 % more drag), the
    # lift reads only nu (the thrust states are not measured): the integrator removes the error
    A, B, C = _vessel_like()
    plant_B = B.copy()
    plant_B[:, 1] *= 0.8
    plant_A = A.copy()
    plant_A[0, 0] = 1 - (1 - A[0, 0]) * 1.3
    plant = _Plant(plant_A, plant_B, C)
    model = LinearLiftedModel(A=A, B=B, C=C)   # lift = (u, v, r, 0, 0)
    lqr = KoopmanLQR(model=model, params=KoopmanLQRParams())
    ref = np.array([0.5, 0.05])
    for _ in range(4000):
        plant.step(lqr.step(nu=plant.nu(), nu_ref=ref))
    np.testing.assert_allclose(C_I @ plant.nu(), ref, atol=1e-5)


def _overshoot_after_saturation(anti_windup):
    A, B, C = _vessel_like()
    plant = _Plant(A, B, C)
    lqr = KoopmanLQR(model=_StateModel(plant),
                     params=KoopmanLQRParams(anti_windup=anti_windup, integrator_limit=float("inf")))
    # an unreachable surge reference for 60 s saturates both thrusters
    for _ in range(600):
        plant.step(lqr.step(nu=plant.nu(), nu_ref=np.array([20.0, 0.0])))
    saturated_i = lqr.integrator.copy()
    settle = None
    for k in range(600):
        plant.step(lqr.step(nu=plant.nu(), nu_ref=np.array([0.5, 0.0])))
        if settle is None and abs(plant.nu()[0] - 0.5) < 0.05:
            settle = k
    return saturated_i, 600 if settle is None else settle, plant.nu()[0]


def test_conditional_integration_limits_windup():
    i_cond, settle_cond, final_cond = _overshoot_after_saturation("conditional")
    i_none, settle_none, final_none = _overshoot_after_saturation("none")
    assert np.abs(i_none[0]) > 10 * np.abs(i_cond[0])
    # without anti-windup the vessel stays at full speed long after the reference drops
    assert settle_cond < 150 and settle_none > 2 * settle_cond
    # 60 s after the drop, the conditional version has settled; the other has not
    assert abs(final_cond - 0.5) < 1e-3
    assert abs(final_none - 0.5) > abs(final_cond - 0.5)


def test_projected_integration_keeps_integrating_the_unsaturated_channel():
    """A dead port motor under a model that thinks it works: the port command saturates. The
    conditional rule then stops integrating whenever the increment would push port further,
    and the starboard command stalls with it; the projected rule keeps the part of the
    increment that leaves the port command as it is, so starboard does what it can."""
    A, B, C = _vessel_like()
    dead = B.copy()
    dead[:, 0] = 0.0
    ref = np.array([0.3, 0.0])
    out = {}
    for rule in ("conditional", "projected"):
        plant = _Plant(A, dead, C)
        # the model has both motors; the plant's full state is passed as the lifted state
        lqr = KoopmanLQR(model=LinearLiftedModel(A=A, B=B, C=C), params=KoopmanLQRParams(anti_windup=rule))
        ki_port = lqr.K[0, :2]
        port_push = []
        for k in range(600):
            i_before = lqr.integrator.copy()
            a = lqr.step(nu=plant.nu(), nu_ref=ref, z=plant.x.copy())
            plant.step(a)
            if lqr.last_unsaturated[0] > 1.0:
                port_push.append(float(-ki_port @ (lqr.integrator - i_before)))
        out[rule] = (C_I @ plant.nu(), a, np.array(port_push))
    (nu_c, a_c, _), (nu_p, a_p, push_p) = out["conditional"], out["projected"]
    assert a_c[0] == pytest.approx(1.0) and a_p[0] == pytest.approx(1.0)   # port saturated
    assert len(push_p) > 500 and np.all(push_p < 1e-9)       # never pushed further into saturation
    assert nu_c[0] < 0.6 * ref[0]                               # conditional: stalls at half speed
    assert nu_p[0] > 0.9 * ref[0]                               # projected: starboard alone gets there


def test_projection_waits_for_a_persistently_saturated_channel():
    """Saturated for fewer than projection_after_steps periods in a row, "projected" integrates
    exactly as "conditional" (a thruster saturated for a moment in a turn); after that it
    projects."""
    A, B, C = _vessel_like()
    dead = B.copy()
    dead[:, 0] = 0.0
    runs = {}
    for name, params in (("conditional", KoopmanLQRParams(anti_windup="conditional")),
                         ("projected", KoopmanLQRParams(anti_windup="projected", projection_after_steps=40))):
        plant = _Plant(A, dead, C)
        lqr = KoopmanLQR(model=LinearLiftedModel(A=A, B=B, C=C), params=params)
        ints, sat = [], []
        for _ in range(200):
            a = lqr.step(nu=plant.nu(), nu_ref=np.array([0.3, 0.0]), z=plant.x.copy())
            plant.step(a)
            ints.append(lqr.integrator.copy())
            sat.append(lqr.last_unsaturated[0] > 1.0)
        runs[name] = (np.array(ints), np.array(sat))
    (i_c, sat_c), (i_p, _) = runs["conditional"], runs["projected"]
    # the first step at which the port channel has been saturated for 40 periods in a row
    runs_of = np.array([sat_c[max(0, k - 39):k + 1].all() and k >= 39 for k in range(len(sat_c))])
    k40 = int(np.argmax(runs_of))
    assert runs_of.any() and k40 > 45              # it saturated earlier, but not for long
    np.testing.assert_array_equal(i_p[:k40], i_c[:k40])
    assert np.abs(i_p[-1] - i_c[-1]).max() > 0.1
    with pytest.raises(ScenarioError, match="projection_after_steps"):
        KoopmanLQRParams(projection_after_steps=-1)


def test_integrator_clamp():
    A, B, C = _vessel_like()
    plant = _Plant(A, B, C)
    lqr = KoopmanLQR(model=_StateModel(plant), params=KoopmanLQRParams(anti_windup="none", integrator_limit=5.0))
    for _ in range(200):
        plant.step(lqr.step(nu=plant.nu(), nu_ref=np.array([20.0, 3.0])))
    assert np.all(np.abs(lqr.integrator) <= 5.0)
    assert np.max(np.abs(lqr.integrator)) == pytest.approx(5.0)
    lqr.reset()
    np.testing.assert_array_equal(lqr.integrator, 0.0)


def test_unstabilisable_model_raises_and_keeps_previous_gain():
    A, B, C = _vessel_like()
    lqr = KoopmanLQR(model=LinearLiftedModel(A=A, B=B, C=C), params=KoopmanLQRParams())
    K_before = lqr.K.copy()
    # an unstable mode (eigenvalue 1.2) the inputs cannot reach and the cost sees
    bad_A = np.zeros((6, 6))
    bad_A[:5, :5] = A
    bad_A[5, 5] = 1.2
    bad_B = np.vstack([B, np.zeros((1, 2))])
    bad_C = np.hstack([C, np.array([[1.0], [0.0], [0.0]])])
    bad = LinearLiftedModel(A=bad_A, B=bad_B, C=bad_C)
    with pytest.raises(RiccatiError):
        lqr.set_model(bad)
    np.testing.assert_array_equal(lqr.K, K_before)
    assert lqr.model.A.shape == (5, 5)
    with pytest.raises(RiccatiError):
        KoopmanLQR(model=bad, params=KoopmanLQRParams())
    # no input at all: the integrator cannot be stabilised
    with pytest.raises(RiccatiError):
        solve_gain(A=A, B=np.zeros((5, 2)), C=C, params=KoopmanLQRParams())


def test_set_model_swaps_gain():
    A, B, C = _vessel_like()
    lqr = KoopmanLQR(model=LinearLiftedModel(A=A, B=B, C=C), params=KoopmanLQRParams())
    K1 = lqr.K.copy()
    lqr.set_model(LinearLiftedModel(A=A, B=0.5 * B, C=C))
    assert lqr.K.shape == K1.shape
    assert not np.allclose(lqr.K, K1)
    # a weaker actuator needs a larger gain
    assert np.abs(lqr.K).max() > np.abs(K1).max()


def test_shape_and_parameter_validation():
    A, B, C = _vessel_like()

    class OneInput:
        def __init__(self):
            self.A, self.B, self.C = A, B[:, :1], C

        def lift(self, nu):
            return np.zeros(5)

    with pytest.raises(C3DInputError, match="dimensions of B"):
        KoopmanLQR(model=OneInput(), params=KoopmanLQRParams())
    with pytest.raises(C3DInputError, match="dimensions of C"):
        LinearLiftedModel(A=A, B=B, C=C[:, :4])
    with pytest.raises(C3DInputError, match="NaN"):
        LinearLiftedModel(A=np.full((5, 5), np.nan), B=B, C=C)
    with pytest.raises(ScenarioError, match="lqr.r"):
        KoopmanLQRParams(r=(1.0, 0.0))
    with pytest.raises(ScenarioError, match="lqr.q_i"):
        KoopmanLQRParams(q_i=(1.0, 2.0, 3.0))
    with pytest.raises(ScenarioError, match="lqr.q"):
        KoopmanLQRParams(q=(1.0, -1.0, 1.0))
    with pytest.raises(ScenarioError, match="lqr.anti_windup"):
        KoopmanLQRParams(anti_windup="clamp")
    full = KoopmanLQRParams(q=((2.0, 0.1, 0.0), (0.1, 1.0, 0.0), (0.0, 0.0, 3.0)))
    assert full.matrices()[1][0, 1] == 0.1


def test_bumpless_restart_continues_the_last_command_and_still_tracks():
    """reset(command=a): the first command after the restart is a (a plain reset jumps), and the
    loop still converges to the reference with zero steady-state error."""
    A, B, C = _vessel_like()
    plant = _Plant(A, B, C)
    lqr = KoopmanLQR(model=_StateModel(plant), params=KoopmanLQRParams())
    ref = np.array([0.4, 0.05])
    for _ in range(150):
        a = lqr.step(nu=plant.nu(), nu_ref=ref)
        plant.step(a)
    last = a.copy()
    assert np.abs(last).max() > 0.1                  # a cruise command, away from zero

    plain = KoopmanLQR(model=_StateModel(plant), params=KoopmanLQRParams())
    plain.reset()
    jump = plain.step(nu=plant.nu(), nu_ref=ref) - last
    assert np.abs(jump).max() > 0.05                  # the zero integrator drops the command

    lqr.reset(command=last)
    first = lqr.step(nu=plant.nu(), nu_ref=ref)
    np.testing.assert_allclose(first, last, atol=1e-9)
    plant.step(first)
    for _ in range(300):
        plant.step(lqr.step(nu=plant.nu(), nu_ref=ref))
    np.testing.assert_allclose(C_I @ plant.nu(), ref, atol=1e-4)



def test_the_compiled_lqr_on_a_plain_model_does_not_load_the_koopman_package():
    """A linear model (or the oracle's) in the LQR loads only the controller's kernel: torch,
    which the Koopman package imports, stays out of the process."""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from c3d_asv.control.lqr import KoopmanLQR, LinearLiftedModel\n"
            "m = LinearLiftedModel(A=np.diag([0.9, 0.8, 0.85]), B=np.array([[0.1, 0.1], [0, 0], [-0.05, 0.05]]),"
            " C=np.eye(3))\n"
            "lqr = KoopmanLQR(model=m)\n"
            "assert lqr._bundle[-1] is not None  # the compiled step is in use\n"
            "a = [lqr.step(nu=np.zeros(3), nu_ref=np.array([0.5, 0.0])) for _ in range(3)][-1]\n"
            "assert a[0] > 0 and a[1] > 0\n"
            "print('torch' in sys.modules, 'c3d_asv.koopman' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]
