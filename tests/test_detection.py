"""Change point detectors on seeded switched linear systems (no simulator needed)."""

from __future__ import annotations

import copy
import dataclasses
import functools
import math

import numpy as np
import pytest

from c3d_asv.detection import (
    CompositeDetector,
    DetectorParams,
    ParameterChangeDetector,
    ResidualChangeDetector,
    TrackingErrorDetector,
    calibrate,
)
from c3d_asv.detection._kernels import batch_theta
from c3d_asv.detection.calibration import calibration_report, gumbel_threshold
from c3d_asv.errors import C3DInputError, DetectorInputError

A1 = np.array([[0.9, 0.0, 0.05], [0.0, 0.8, 0.0], [0.02, 0.0, 0.85]])
B1 = np.array([[0.10, 0.10], [0.00, 0.02], [0.05, -0.05]])
A2 = A1.copy()
B2 = B1.copy()
B2[:, 1] *= 0.5  # one actuator loses half its effect


def switched(*, n: int, k_switch: int | None, noise: float, seed: int, delay: int = 0):
    """nu_{k+1} = A nu_k + B a_{k-delay} + noise, with (A2, B2) for transitions k >= k_switch."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1.0, 1.0, size=(n, 2))
    nu = np.zeros((n + 1, 3))
    for k in range(n):
        new = k_switch is not None and k >= k_switch
        A, B = (A2, B2) if new else (A1, B1)
        u = a[k - delay] if k >= delay else np.zeros(2)
        nu[k + 1] = A @ nu[k] + B @ u + noise * rng.normal(size=3)
    return nu, a


def run(det, nu, a, errors=None):
    alarms = []
    for k in range(a.shape[0]):
        e = 0.0 if errors is None else float(errors[k])
        det.update(nu[k], a[k], nu[k + 1], e)
        if det.drift_detected:
            alarms.append(k)
    return alarms


# ---------------------------------------------------------------- the paper's window test
def test_window_test_incremental_equals_batch_recomputation():
    n1, lam = 7, 0.05
    nu, a = switched(n=600, k_switch=300, noise=0.05, seed=3)
    det = ParameterChangeDetector(DetectorParams(n1=n1, lam=lam, w=9, tests=("theta",)))
    xi = np.hstack([nu[:-1], a])
    checked = 0
    for k in range(a.shape[0]):
        det.update(nu[k], a[k], nu[k + 1])
        if k < 2 * n1 - 2:
            assert math.isnan(det.statistic)
            continue
        test = list(range(k - n1 + 2, k + 1))  # paper: xi_{k-N1+2} .. xi_k
        ref = list(range(k - 2 * n1 + 2, k - n1 + 1))  # paper: xi_{k-2N1+2} .. xi_{k-N1}
        th_test = batch_theta(xi[test].T, nu[[j + 1 for j in test]].T, lam)
        th_ref = batch_theta(xi[ref].T, nu[[j + 1 for j in ref]].T, lam)
        expected = np.linalg.norm(th_ref - th_test, "fro")
        assert abs(det.statistic - expected) <= 1e-9 * max(1.0, expected)
        checked += 1
    assert checked == a.shape[0] - (2 * n1 - 2)


def test_window_test_exact_alarm_index_ratio_rule_with_persistence():
    # Nearly noise-free data: before the switch p_k ~ 1e-7 (noise) and its ratio to the
    # moving average stays O(1); the first transition with the new B enters the test window
    # at update k_switch, p jumps by about 1e5 and the ratio to the moving average (which
    # includes p_k) becomes about W / j on the j-th post-change update, far above c1 = 5 for
    # j <= 3. With persistence P the alarm is therefore exactly P - 1 updates later.
    k_switch, persistence = 200, 3
    nu, a = switched(n=260, k_switch=k_switch, noise=1e-7, seed=11)
    p = DetectorParams(n1=6, lam=1e-9, w=30, rule="ratio", c1=5.0, persistence=persistence, tests=("theta",))
    alarms = run(ParameterChangeDetector(p), nu, a)
    assert alarms[0] == k_switch + persistence - 1


def test_window_test_exact_alarm_index_cusum_rule():
    k_switch = 150
    nu, a = switched(n=200, k_switch=k_switch, noise=1e-7, seed=5)
    # Before the switch log(ratio) rarely exceeds the drift of 1 (the noise-only ratio stays
    # near 1); on the first post-change update log(ratio) ~ log(W) = 4.4, and 4.4 - 1 >= h = 3.
    p = DetectorParams(n1=10, lam=1e-9, w=80, rule="cusum", cusum_drift=1.0, cusum_h=3.0, tests=("theta",))
    alarms = run(ParameterChangeDetector(p), nu, a)
    assert alarms[0] == k_switch


def test_window_test_warmup_matches_documented_count():
    p = DetectorParams(n1=7, w=7, input_delay_steps=2, tests=("theta",))
    nu, a = switched(n=60, k_switch=None, noise=0.01, seed=0)
    det = ParameterChangeDetector(p)
    first = None
    for k in range(60):
        det.update(nu[k], a[k], nu[k + 1])
        if det.warmed_up and first is None:
            first = k + 1
    assert first == p.warmup_samples == 2 + 2 * 6 + 7


def test_input_delay_makes_the_window_fit_exact():
    nu, a = switched(n=120, k_switch=None, noise=0.0, seed=2, delay=2)
    stats = {}
    for d in (0, 2):
        det = ParameterChangeDetector(DetectorParams(n1=8, lam=1e-10, w=5, input_delay_steps=d, tests=("theta",)))
        values = []
        for k in range(2, 120):
            det.update(nu[k], a[k], nu[k + 1])
            values.append(det.statistic)
        stats[d] = np.array(values)[np.isfinite(values)]
    # with the true delay both windows fit the noise-free data exactly (p ~ ridge bias only)
    assert stats[2].max() < 1e-2 < stats[0].min()


def test_paper_rule_as_written_false_alarms_and_cusum_default_does_not():
    nu, a = switched(n=20000, k_switch=None, noise=0.01, seed=7)
    paper = ParameterChangeDetector(DetectorParams.paper())
    ours = ParameterChangeDetector(DetectorParams(tests=("theta",)))
    assert len(run(paper, nu, a)) > 10  # c1 = 2 fires again and again on a stationary system
    assert run(ours, nu, a) == []


def test_lifted_window_test_equals_batch_on_lifted_states():
    def lift(x):
        return np.concatenate([x, x[:1] * x[2:3]])

    n1, lam = 6, 0.1
    nu, a = switched(n=80, k_switch=None, noise=0.05, seed=4)
    det = ParameterChangeDetector(DetectorParams(n1=n1, lam=lam, w=5, lift=lift, tests=("theta",)))
    g = np.array([lift(x) for x in nu])
    xi = np.hstack([g[:-1], a])
    for k in range(80):
        det.update(nu[k], a[k], nu[k + 1])
    k = 79
    test = list(range(k - n1 + 2, k + 1))
    ref = list(range(k - 2 * n1 + 2, k - n1 + 1))
    expected = np.linalg.norm(batch_theta(xi[ref].T, g[[j + 1 for j in ref]].T, lam)
                              - batch_theta(xi[test].T, g[[j + 1 for j in test]].T, lam))
    assert det.statistic == pytest.approx(expected, rel=1e-9)


# ---------------------------------------------------------------- the residual test
def _features(x):
    out = list(x) + [1.0]
    for i in range(3):
        out += [abs(x[i]) * x[i], x[i] * x[i]]
    out += [x[0] * x[1], x[0] * x[2], x[1] * x[2]]
    return np.array(out)


def _inputs(u):
    rows = []
    for v in u:
        p, q = max(v, 0.0), min(v, 0.0)
        rows += [p, p * p, p ** 3, q, q * q]
    return np.array(rows)


def test_residual_reference_model_equals_batch_ridge_fit():
    d, lags, lam = 2, 3, 1e-3
    nu, a = switched(n=700, k_switch=None, noise=0.02, seed=8, delay=2)
    p = DetectorParams(input_delay_steps=d, residual_lags=lags, residual_lam=lam, tests=("residual",))
    det = ResidualChangeDetector(p)
    det.prime([(nu, a)])
    start = d + lags - 1
    Z = np.array([np.concatenate([_features(nu[k])] + [_inputs(a[k - d - j]) for j in range(lags)])
                  for k in range(start, 700)])
    X = nu[start + 1:701] - nu[start:700]
    theta = np.linalg.solve(Z.T @ Z + lam * np.eye(Z.shape[1]), Z.T @ X).T
    assert det.reference_size == 700 - start
    np.testing.assert_allclose(det.theta, theta, rtol=0, atol=1e-9)


def test_residual_test_exact_alarm_index_on_switch():
    # Reference learnt on the old system with tiny noise; the first transition made by the
    # new system (update k_switch of the monitored stream) gives an innovation ~1e5 standard
    # deviations away, far above h.
    k_switch = 40
    train, a_train = switched(n=1500, k_switch=None, noise=1e-6, seed=21)
    nu, a = switched(n=80, k_switch=k_switch, noise=1e-6, seed=22)
    p = DetectorParams(residual_features="linear", residual_lags=1, residual_lam=1e-10,
                       residual_h=50.0, tests=("residual",))
    det = ResidualChangeDetector(p)
    det.prime([(train, a_train)])
    alarms = run(det, nu, a)
    assert alarms[0] == k_switch


def drifting(*, n: int, k_switch: int | None, noise: float, seed: int, push: float, dt: float):
    """``switched`` with a constant push fixed in the world frame (a current, a steady wind).

    The third state channel is a yaw rate (rad/s): the heading integrates it over periods of
    ``dt`` s, and the push ``(push, 0)`` of the world frame acts on the first two channels
    rotated into the body frame, as on a vessel.
    """
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1.0, 1.0, size=(n, 2))
    nu = np.zeros((n + 1, 3))
    psi = 0.0
    for k in range(n):
        A, B = (A2, B2) if k_switch is not None and k >= k_switch else (A1, B1)
        push_body = push * np.array([math.cos(psi), -math.sin(psi), 0.0])
        nu[k + 1] = A @ nu[k] + B @ a[k] + push_body + noise * rng.normal(size=3)
        psi += nu[k + 1, 2] * dt
    return nu, a


def test_a_world_fixed_push_is_estimated_not_alarmed_and_a_change_still_is():
    """``push_window_s`` > 0: the observer carries the push along as the heading turns."""
    train, a_train = switched(n=3000, k_switch=None, noise=0.01, seed=41)
    p = DetectorParams(residual_features="linear", residual_lags=1, residual_h=6.0, tests=("residual",),
                       sample_dt_s=1.0)
    nu, a = drifting(n=1500, k_switch=None, noise=0.01, seed=42, push=0.03, dt=1.0)
    assert np.ptp(np.cumsum(nu[1:, 2])) > 2 * math.pi  # the heading covers a revolution at least

    def monitored(window_s, nu, a):
        det = ResidualChangeDetector(dataclasses.replace(p, push_window_s=window_s))
        det.prime([(train, a_train)])
        return run(det, nu, a)

    assert monitored(0.0, nu, a)  # over ground, the push looks like a changed vessel
    assert monitored(20.0, nu, a) == []
    # the same push, and one actuator loses half its effect at update 1200
    nu2, a2 = drifting(n=1500, k_switch=1200, noise=0.01, seed=42, push=0.03, dt=1.0)
    alarms = monitored(20.0, nu2, a2)
    assert alarms and 1200 <= alarms[0] <= 1300  # 1290 without the push and its estimate


def test_discounted_reference_is_the_weighted_ridge_fit():
    """discount_reference(w) then prime(new) == ridge fit with the old rows weighted by w."""
    lags, lam = 2, 1e-3
    old, a_old = switched(n=600, k_switch=None, noise=0.02, seed=3)
    new, a_new = switched(n=300, k_switch=0, noise=0.02, seed=4)
    p = DetectorParams(residual_lags=lags, residual_lam=lam, tests=("residual",))
    start = lags - 1

    def rows(nu, a, n):
        z = np.array([np.concatenate([_features(nu[k])] + [_inputs(a[k - j]) for j in range(lags)])
                      for k in range(start, n)])
        return z, nu[start + 1:n + 1] - nu[start:n]

    z_old, x_old = rows(old, a_old, 600)
    z_new, x_new = rows(new, a_new, 300)
    for w in (0.0, 0.25, 1.0):
        det = ResidualChangeDetector(p)
        det.prime([(old, a_old)])
        det.discount_reference(weight=w)
        det.prime([(new, a_new)])
        gram = w * z_old.T @ z_old + z_new.T @ z_new
        theta = np.linalg.solve(gram + lam * np.eye(gram.shape[0]), w * z_old.T @ x_old + z_new.T @ x_new).T
        np.testing.assert_allclose(det.theta, theta, rtol=0, atol=1e-8)
    fresh = ResidualChangeDetector(p)
    fresh.prime([(new, a_new)])
    det0 = ResidualChangeDetector(p)
    det0.prime([(old, a_old)])
    det0.discount_reference(weight=0.0)
    det0.prime([(new, a_new)])
    np.testing.assert_allclose(det0.theta, fresh.theta, rtol=0, atol=1e-9)
    with pytest.raises(DetectorInputError, match="weight"):
        det0.discount_reference(weight=1.5)


def test_residual_test_warms_up_from_the_stream_itself():
    p = DetectorParams(min_reference=200, gap=20, min_variance=50, tests=("residual",))
    nu, a = switched(n=400, k_switch=None, noise=0.01, seed=1)
    det = ResidualChangeDetector(p)
    first = None
    for k in range(400):
        det.update(nu[k], a[k], nu[k + 1])
        if det.warmed_up and first is None:
            first = k
    # pairs reach the reference `gap` updates late, innovations another `gap` later
    assert first is not None and 200 + 20 + 20 + 50 - 5 <= first <= 200 + 20 + 20 + 50 + 20


# ---------------------------------------------------------------- tracking error
def test_tracking_test_exact_alarm_index():
    n2, c2, k0 = 8, 0.5, 50
    errors = np.full(100, 0.2)
    errors[k0:] = 1.2  # step of 1.0: test mean - ref mean = j / n2 after j samples
    det = TrackingErrorDetector(DetectorParams(n2=n2, c2=c2))
    hits = [k for k in range(100) if det.update(None, None, None, float(errors[k])).drift_detected]
    j = math.floor(c2 * n2 / 1.0) + 1  # smallest j with j / n2 > c2
    assert hits[0] == k0 + j - 1
    assert det.statistic == pytest.approx(0.0)  # both windows at 1.2 by the end


# ---------------------------------------------------------------- composite
def test_composite_defaults_no_alarm_on_long_stationary_stream():
    nu, a = switched(n=40000, k_switch=None, noise=0.01, seed=12)
    rng = np.random.default_rng(12)
    errors = 0.05 + 0.01 * rng.random(40000)  # a steady tracking error
    det = CompositeDetector(DetectorParams())
    assert run(det, nu, a, errors) == []
    assert det.warmed_up


def test_composite_detects_switch_and_names_the_test():
    # the third state of this linear system is no yaw rate: no push estimate (push_window_s)
    params = DetectorParams(push_window_s=0.0)
    nu, a = switched(n=3000, k_switch=2500, noise=0.01, seed=13)
    det = CompositeDetector(params)
    alarms = run(det, nu, a)
    assert alarms and 2500 <= alarms[0] <= 2700
    det2 = CompositeDetector(params)
    for k in range(alarms[0] + 1):
        det2.update(nu[k], a[k], nu[k + 1], 0.0)
    assert det2.drift_detected and det2.alarm_source == "residual"


def test_reset_clears_state_and_replays_identically():
    nu, a = switched(n=900, k_switch=None, noise=0.02, seed=14)
    errors = np.linspace(0.0, 0.3, 900)
    params = DetectorParams(tests=("theta", "residual", "tracking"))
    det = CompositeDetector(params)
    run(det, nu, a, errors)
    assert det.warmed_up and math.isfinite(det.ratio)
    det.reset()
    assert not det.warmed_up and not det.drift_detected
    assert math.isnan(det.statistic) and math.isnan(det.ratio) and math.isnan(det.tracking_statistic)
    assert det.residual_test.reference_size == 0
    fresh = CompositeDetector(params)
    for k in range(900):
        det.update(nu[k], a[k], nu[k + 1], float(errors[k]))
        fresh.update(nu[k], a[k], nu[k + 1], float(errors[k]))
        assert det.ratio == fresh.ratio or (math.isnan(det.ratio) and math.isnan(fresh.ratio))
        assert det.residual_statistic == fresh.residual_statistic
        assert det.drift_detected == fresh.drift_detected


def test_copy_is_independent():
    nu, a = switched(n=500, k_switch=None, noise=0.02, seed=15)
    det = CompositeDetector(DetectorParams(tests=("theta", "residual")))
    for k in range(400):
        det.update(nu[k], a[k], nu[k + 1], 0.0)
    twin = copy.deepcopy(det)
    for k in range(400, 500):
        det.update(nu[k], a[k], nu[k + 1], 0.0)
    assert twin.residual_test.n_updates == 400
    for k in range(400, 500):
        twin.update(nu[k], a[k], nu[k + 1], 0.0)
    assert twin.residual_statistic == det.residual_statistic and twin.statistic == det.statistic


@pytest.mark.parametrize(
    "nu_k, a_k, nu_next, err",
    [
        ([np.nan, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0], 0.0),
        ([0.0, 0.0, 0.0], [np.inf, 0.0], [0.0, 0.0, 0.0], 0.0),
        ([0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0, -np.inf], 0.0),
        ([0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0], 0.0),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0),
        ([[0.0, 0.0, 0.0]], [0.0, 0.0], [0.0, 0.0, 0.0], 0.0),
        ([0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0], np.nan),
        ([0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0], -1.0),
        ([0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0], "big"),
        (["a", 0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0], 0.0),
    ],
)
def test_invalid_samples_raise_and_leave_state_unchanged(nu_k, a_k, nu_next, err):
    nu, a = switched(n=300, k_switch=None, noise=0.02, seed=16)
    params = DetectorParams(tests=("theta", "residual", "tracking"))
    det, ref = CompositeDetector(params), CompositeDetector(params)
    for k in range(250):
        det.update(nu[k], a[k], nu[k + 1], 0.1)
        ref.update(nu[k], a[k], nu[k + 1], 0.1)
    with pytest.raises(DetectorInputError):
        det.update(nu_k, a_k, nu_next, err)
    for k in range(250, 300):
        det.update(nu[k], a[k], nu[k + 1], 0.1)
        ref.update(nu[k], a[k], nu[k + 1], 0.1)
    assert det.residual_statistic == ref.residual_statistic
    assert det.statistic == ref.statistic and det.tracking_statistic == ref.tracking_statistic
    assert isinstance(DetectorInputError("x"), C3DInputError)


@pytest.mark.parametrize(
    "field, value",
    [("n1", 1), ("n1", 2.5), ("n1", True), ("lam", 0.0), ("lam", -1.0), ("w", 0), ("c1", -2.0),
     ("rule", "median"), ("tests", ("theta", "oracle")), ("tests", ()), ("tests", ("theta", "theta")),
     ("observer_gain", 0.0), ("observer_gain", 1.5), ("residual_features", "cubic"),
     ("forgetting", 0.0), ("state_scale", (1.0, -1.0, 1.0)), ("state_scale", (1.0, 1.0)),
     ("input_scale", (1.0,)), ("c2", float("nan")), ("lift", 3), ("gap", 0), ("n1", 5),
     ("residual_weights", (1.0, 1.0)), ("residual_weights", (1.0, 0.0, 1.0)),
     ("push_window_s", -1.0), ("push_window_s", math.nan), ("sample_dt_s", 0.0),
     ("residual_signatures", 1), ("residual_weights", (1.0,) * 5)],
)
def test_invalid_settings_raise_named_error(field, value):
    with pytest.raises(DetectorInputError, match=field):
        DetectorParams(**{field: value})


def test_unknown_setting_is_rejected():
    with pytest.raises(TypeError):
        DetectorParams(window=10)  # type: ignore[call-arg]


# ---------------------------------------------------------------- calibration
def test_gumbel_threshold_matches_closed_form_quantile():
    rng = np.random.default_rng(0)
    mu, beta = 3.0, 0.5
    maxima = mu - beta * np.log(-np.log(rng.random(20000)))
    thr, mu_hat, beta_hat = gumbel_threshold(maxima, exceed_prob=0.01)
    assert mu_hat == pytest.approx(mu, abs=0.02) and beta_hat == pytest.approx(beta, abs=0.02)
    assert thr == pytest.approx(mu - beta * math.log(-math.log(0.99)), abs=0.05)


def test_calibration_sets_scales_delay_and_a_threshold_that_holds_on_new_data():
    streams = [switched(n=3000, k_switch=None, noise=0.01, seed=s, delay=2) for s in range(30, 36)]
    base = DetectorParams(tests=("residual",), residual_lags=1)
    rep = calibration_report(streams, 0.5, base=base, delay_candidates=(0, 1, 2, 3))
    p = rep.params
    assert p.input_delay_steps == 2
    np.testing.assert_allclose(p.state_scale, np.std(np.vstack([s[0] for s in streams]), axis=0))
    (test,) = rep.tests
    assert test.field == "residual_h" and p.residual_h == test.threshold
    assert p.residual_h >= test.observed_max  # < 1 alarm allowed on 0.25 h monitored
    det = ResidualChangeDetector(p)
    det.prime(streams[:3])
    fresh = [switched(n=3000, k_switch=None, noise=0.01, seed=s, delay=2) for s in range(40, 44)]
    alarms = 0
    for nu, a in fresh:
        d = det.copy()
        d._restart_stream()
        alarms += len(run(d, nu, a))
    assert alarms == 0
    nu, a = switched(n=600, k_switch=300, noise=0.01, seed=45, delay=2)
    d = det.copy()
    d._restart_stream()
    hits = run(d, nu, a)
    assert hits and 300 <= hits[0] <= 330


def test_calibrate_rejects_bad_arguments():
    streams = [switched(n=500, k_switch=None, noise=0.01, seed=1)]
    with pytest.raises(DetectorInputError):
        calibrate(streams, 0.0)
    with pytest.raises(DetectorInputError):
        calibrate([], 1.0)
    with pytest.raises(DetectorInputError):
        calibrate([(np.zeros((10, 3)), np.zeros((10, 2)))], 1.0)


def test_tracking_threshold_is_calibrated_from_recorded_errors():
    rng = np.random.default_rng(3)
    streams = []
    for s in range(4):
        nu, a = switched(n=2000, k_switch=None, noise=0.01, seed=50 + s)
        streams.append((nu, a, 0.1 + 0.02 * rng.random(2000)))
    p = calibrate(streams, 1.0, base=DetectorParams(tests=("tracking",), n2=10))
    assert 0.0 < p.c2 < 0.05  # the window-mean difference of U(0, 0.02) noise is small
    assert dataclasses.replace(p, c2=0.15) != p


def test_settings_round_trip_through_json():
    import json

    p = DetectorParams(tests=("theta", "residual"), c2=math.inf, state_scale=(0.5, 0.4, 0.2), residual_h=7.5,
                       residual_weights=(1.5, 1.0, 2.0))
    q = DetectorParams.from_dict(json.loads(json.dumps(p.to_dict())))
    assert q == p and q.c2 == math.inf and q.tests == ("theta", "residual")
    with pytest.raises(DetectorInputError, match="window"):
        DetectorParams.from_dict({"window": 3})


def _gusty(*, n: int, k_switch: int | None, seed: int, amp: float = 0.02):
    """The switched system with gusts on channel 1 only: a force ``amp`` for 30 of every 300
    steps (a beam wind on a light hull pushes its sway, not its surge or yaw)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1.0, 1.0, size=(n, 2))
    nu = np.zeros((n + 1, 3))
    start = int(rng.integers(0, 300))
    for k in range(n):
        A, B = (A2, B2) if k_switch is not None and k >= k_switch else (A1, B1)
        force = np.array([0.0, amp if (k - start) % 300 < 30 else 0.0, 0.0])
        nu[k + 1] = A @ nu[k] + B @ a[k] + force + 0.01 * rng.normal(size=3)
    return nu, a


def test_channel_weights_give_each_channel_its_own_threshold():
    """w_i scales channel i's CUSUM in the decision: the same bias alarms with weight 1 and
    not with a small weight on its channel."""
    train, a_train = switched(n=2000, k_switch=None, noise=0.01, seed=81)
    nu, a = switched(n=400, k_switch=None, noise=0.01, seed=82)
    nu = nu.copy()
    nu[200:, 1] += np.linspace(0.0, 0.5, nu.shape[0] - 200)  # channel 1 drifts away
    # the state channels alone; the drift takes channel 1 where the reference has no data, which
    # the leverage gate would hold (see the gate's own test)
    base = DetectorParams(residual_features="linear", residual_lags=1, residual_h=10.0, tests=("residual",),
                          residual_signatures=False, leverage_gate=math.inf)
    alarms = {}
    for w in (None, (1.0, 0.01, 1.0)):
        det = ResidualChangeDetector(dataclasses.replace(base, residual_weights=w))
        det.prime([(train, a_train)])
        alarms[w] = run(det, nu, a)
    assert alarms[None] and alarms[None][0] >= 200
    assert not alarms[(1.0, 0.01, 1.0)]


def _monitored(det, make):
    """False alarms of ``det`` on six nominal streams ``make(n=3000, k_switch=None, seed=60..65)``
    and its median delay on ten changed ones (seeds 70-79, change at update 400; 400 if missed)."""
    false_alarms = 0
    for s in range(60, 66):
        d = det.copy()
        d._restart_stream()
        false_alarms += len(run(d, *make(n=3000, k_switch=None, seed=s)))
    delays = []
    for s in range(70, 80):
        d = det.copy()
        d._restart_stream()
        hits = [k for k in run(d, *make(n=800, k_switch=400, seed=s)) if k >= 400]
        delays.append(hits[0] - 400 if hits else 400)
    return false_alarms, float(np.median(delays))


def test_per_channel_calibration_lets_gusts_on_one_channel_not_blunt_the_others():
    streams = [_gusty(n=3000, k_switch=None, seed=s) for s in range(50, 58)]
    base = DetectorParams(tests=("residual",), residual_lags=1, residual_features="linear")
    one = calibration_report(streams, 0.5, base=base).params
    per = calibration_report(streams, 0.5, base=base, per_channel=True).params
    assert one.residual_weights is None
    w = per.residual_weights
    assert w[1] == 1.0 and w[0] > 1.3 and w[2] > 1.3  # the gusty channel sets h, the others alarm lower
    results = {}
    for name, p in (("one", one), ("per", per)):
        det = ResidualChangeDetector(p)
        det.prime(streams[:4])
        results[name] = _monitored(det, _gusty)
    # no more false alarms on new nominal streams (0.5 h, target 0.5 per hour), faster detection
    assert results["per"][0] <= max(1, results["one"][0])
    assert results["per"][1] < 0.7 * results["one"][1]


def test_per_channel_calibration_without_warm_data_gives_no_weights():
    """A monitored stream too short to warm up: no per-channel figures, as with one threshold."""
    streams = [switched(n=3000, k_switch=None, noise=0.01, seed=90), switched(n=50, k_switch=None, noise=0.01, seed=91)]
    base = DetectorParams(tests=("residual",), residual_lags=1)
    one = calibration_report(streams, 0.5, base=base).params
    per = calibration_report(streams, 0.5, base=base, per_channel=True).params
    assert per.residual_weights is None and per.residual_h == one.residual_h


def test_fault_signatures_find_an_actuator_loss_sooner_at_the_same_false_alarm_rate():
    """``residual_signatures``: the innovations projected on each thruster's part of the
    prediction see a lost actuator whose effect changes sign with its command, which the
    per-channel sums, fed alternately up and down, see late or not at all."""
    streams = [switched(n=3000, k_switch=None, noise=0.01, seed=s) for s in range(50, 58)]
    results = {}
    for sig in (False, True):
        base = DetectorParams(tests=("residual",), residual_lags=1, residual_features="linear",
                              residual_signatures=sig)
        p = calibration_report(streams, 0.5, base=base, per_channel=True).params
        assert len(p.residual_weights) == (6 if sig else 3)  # one weight per channel of the decision
        det = ResidualChangeDetector(p)
        det.prime(streams[:4])
        results[sig] = _monitored(det, functools.partial(switched, noise=0.01))
    # 0.5 h of new nominal data at a target of 0.5 per hour: no more false alarms, and the
    # actuator that lost half its effect is seen sooner (median 14 against 30.5 updates)
    assert results[True][0] <= max(1, results[False][0])
    assert results[True][1] < 0.7 * results[False][1]


def test_muted_signatures_leave_the_decision_to_the_state_channels():
    """mute_signatures(): the signatures' sums no longer decide; the alarms are those of the
    detector without signatures, to the update."""
    train, a_train = switched(n=3000, k_switch=None, noise=0.01, seed=41)
    nu, a = drifting(n=600, k_switch=300, noise=0.01, seed=1, push=0.0, dt=1.0)
    alarms = {}
    for name, sig, mute in (("with", True, False), ("muted", True, True), ("without", False, False)):
        det = ResidualChangeDetector(DetectorParams(residual_features="linear", residual_lags=1, residual_h=8.0,
                                                    tests=("residual",), sample_dt_s=1.0, residual_signatures=sig))
        det.prime([(train, a_train)])
        if mute:
            det.mute_signatures()
        alarms[name] = run(det, nu, a)
    assert alarms["with"] and 300 <= alarms["with"][0] < 400  # the signatures see the lost actuator
    assert alarms["muted"] == alarms["without"] and alarms["muted"] != alarms["with"]


def test_a_diverged_observer_restarts_with_its_fault_signatures():
    """An observer whose state has run away restarts from the measurement, its push estimate
    and its signature filters at zero, as at a stream's start (the signatures filtered the
    runaway prediction too, and would carry it into the decision)."""
    train, a_train = switched(n=3000, k_switch=None, noise=0.01, seed=41)
    nu, a = switched(n=200, k_switch=None, noise=0.01, seed=42)
    det = ResidualChangeDetector(DetectorParams(residual_features="linear", residual_lags=1, residual_h=8.0,
                                                tests=("residual",), sample_dt_s=1.0))
    det.prime([(train, a_train)])
    for k in range(100):
        det.update(nu[k], a[k], nu[k + 1])
    views = det._views
    assert np.any(views["sig"] != 0.0)  # the filters carry the prediction's parts
    views["xhat"][:] = 1e7              # the observer has run away
    det.update(nu[100], a[100], nu[101])
    assert np.all(views["sig"] == 0.0) and np.all(views["bias"] == 0.0)
    assert np.allclose(views["xhat"] * det._views["sx"], nu[101])
    # it then follows the stream again and raises no alarm on the nominal system
    hits = [k for k in range(101, 200) if det.update(nu[k], a[k], nu[k + 1]).drift_detected]
    assert not hits and np.all(np.isfinite(views["xhat"]))


def test_a_new_stream_clears_the_lower_sums_of_every_channel_and_signature_too():
    """A break in the stream (skipped samples) restarts every CUSUM, the one-sided lower sums of
    the fault signatures included: the compiled step once cleared only the first 2 n of the
    2 (n + 3) sums, so a signature's lower sum of 12.6 outlived the restart."""
    train, a_train = switched(n=3000, k_switch=None, noise=0.01, seed=41)
    nu, a = switched(n=400, k_switch=100, noise=0.01, seed=5)
    det = ResidualChangeDetector(DetectorParams(residual_features="linear", residual_lags=1, residual_h=1e9,
                                                tests=("residual",), sample_dt_s=1.0))
    det.prime([(train, a_train)])
    for k in range(200):
        det.update(nu[k], a[k], nu[k + 1])
    cus = det._views["cus"]
    assert cus.size == 2 * (3 + 3) and cus[6:].max() > 5.0   # a lower sum has grown after the switch
    det.update(nu[250], a[250], nu[251])                    # does not continue nu[200]: a new stream
    assert np.all(cus == 0.0)


def _soft_plant(a: np.ndarray, *, seed: int, k_switch: int | None = None) -> np.ndarray:
    """(A1, B1) plus a damping that acts only beyond |nu_0| = 0.6 (where small commands never
    take the state): a reference learned at small commands extrapolates wrongly out there."""
    rng = np.random.default_rng(seed)
    nu = np.zeros((a.shape[0] + 1, 3))
    for k in range(a.shape[0]):
        A, B = (A2, B2) if k_switch is not None and k >= k_switch else (A1, B1)
        x = nu[k]
        extra = np.array([-0.5 * np.sign(x[0]) * max(0.0, abs(x[0]) - 0.6), 0.0, 0.0])
        nu[k + 1] = A @ x + B @ a[k] + extra + 0.005 * rng.normal(size=3)
    return nu


def test_the_leverage_gate_holds_the_sums_where_the_reference_extrapolates():
    """The reference is learned at small commands. A burst of full commands takes the state
    where the plant is not what the reference extrapolates: without the gate that alarms
    (no change happened), with the default gate it does not. A real change at small commands
    is seen at the same update either way."""
    rng = np.random.default_rng(90)
    a_train = rng.uniform(-0.3, 0.3, size=(3000, 2))
    train = _soft_plant(a_train, seed=91)
    a = rng.uniform(-0.3, 0.3, size=(600, 2))
    a[300:340] = (1.0, 1.0)                       # 4 s at full ahead: far outside the reference
    nu = _soft_plant(a, seed=92)
    assert np.abs(nu[300:340, 0]).max() > 0.7 > 2 * np.abs(train[:, 0]).max()
    a_chg = rng.uniform(-0.3, 0.3, size=(600, 2))
    nu_chg = _soft_plant(a_chg, seed=93, k_switch=300)
    # (no world-fixed push in this plant: its estimate off, so that it does not absorb the error)
    base = DetectorParams(residual_features="linear", residual_lags=1, residual_h=3.0, tests=("residual",),
                          residual_signatures=False, push_window_s=0.0)
    found = {}
    for gate in (math.inf, DetectorParams().leverage_gate):
        det = ResidualChangeDetector(dataclasses.replace(base, leverage_gate=gate))
        det.prime([(train, a_train)])
        burst = run(copy.deepcopy(det), nu, a)
        change = run(copy.deepcopy(det), nu_chg, a_chg)
        found[gate] = (burst, change[:1])
    assert found[math.inf][0] and 300 <= found[math.inf][0][0] < 345, found
    assert found[5.0][0] == [], found
    assert found[5.0][1] == found[math.inf][1] and found[5.0][1][0] >= 300, found
    with pytest.raises(DetectorInputError, match="detector.leverage_gate"):
        DetectorParams(leverage_gate=0.0)
