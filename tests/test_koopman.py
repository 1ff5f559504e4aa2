"""Koopman learners: recovery of linear systems, DKR on a nonlinear toy, save/load, fast path, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from c3d_asv.errors import C3DInputError, DegenerateDataError, ModelFileError, NotFittedError
from c3d_asv.excitation import RandomWalk
from c3d_asv.koopman import (
    DeepKoopman,
    DKRParams,
    DMDc,
    EDMDc,
    EDMDcParams,
    FastKoopman,
    TransitionSet,
    collect,
    load_model,
    prediction_report,
    prediction_rmse,
)
from c3d_asv.koopman.metrics import linear_input_floor
from c3d_asv.koopman.toys import LinearToy, PolynomialToy

QUICK = DKRParams(hidden=(16, 16), n_lift=4, epochs=150, patience=60, seed=0)


def _episodes(plant, seeds, n_steps=300):
    rw = RandomWalk()
    return TransitionSet.concat(
        [collect(plant, rw.generate(n_steps=n_steps, control_dt=plant.control_dt, seed=s), seed=s) for s in seeds])


@pytest.fixture(scope="module")
def linear_data():
    plant = LinearToy()
    return plant, _episodes(plant, [0, 1], 400), _episodes(plant, [50], 400)


@pytest.fixture(scope="module")
def poly_data():
    plant = PolynomialToy()
    return _episodes(plant, range(8)), _episodes(plant, range(100, 104))


@pytest.fixture(scope="module")
def poly_dkr(poly_data):
    train, _ = poly_data
    return DeepKoopman(QUICK).fit(train)


# ------------------------------------------------------------------ linear recovery
def test_dmdc_recovers_linear_system_exactly(linear_data):
    plant, train, test = linear_data
    m = DMDc().fit(train)
    # z = nu / s, so C A C^-1 is the system matrix in velocity coordinates.
    c_inv = np.linalg.inv(m.C)
    np.testing.assert_allclose(m.C @ m.A @ c_inv, plant.A, atol=1e-9)
    np.testing.assert_allclose(m.C @ m.B, plant.B, atol=1e-9)
    assert prediction_rmse(m, test, horizons=(100,))[100] < 1e-8


def test_dkr_recovers_linear_system_predictions(linear_data):
    plant, train, test = linear_data
    m = DeepKoopman(QUICK).fit(train)
    # Compare with the true system's open-loop prediction (similarity transform is irrelevant).
    nu0 = test.nu[10]
    acts = test.a[10:110]
    truth = np.empty((100, 3))
    x = nu0.copy()
    for k, a in enumerate(acts):
        x = plant.A @ x + plant.B @ a
        truth[k] = x
    pred = m.predict(nu0, acts)
    assert np.max(np.abs(pred - truth)) < 0.02 * np.std(test.nu, axis=0).max()
    assert prediction_rmse(m, test, horizons=(100,))[100] < 0.02


def test_affine_dmdc_recovers_offset(linear_data):
    plant, train, _ = linear_data
    offset = np.array([0.05, -0.02, 0.01])
    nu_next = train.nu @ plant.A.T + train.a @ plant.B.T + offset
    shifted = TransitionSet(t=train.t, nu=train.nu, a=train.a, nu_next=nu_next, episode=train.episode)
    m = DMDc(affine=True).fit(shifted)
    np.testing.assert_allclose(m.C @ m.d, offset, atol=1e-9)
    np.testing.assert_allclose(m.C @ m.A @ np.linalg.inv(m.C), plant.A, atol=1e-9)
    plain = DMDc().fit(shifted)  # without d the fit of A is biased by the offset
    assert np.abs(plain.C @ plain.A @ np.linalg.inv(plain.C) - plant.A).max() > 1e-3


def test_edmdc_poly_is_exact_on_polynomial_toy(poly_data):
    train, test = poly_data
    m = EDMDc(EDMDcParams(degree=3)).fit(train)
    assert prediction_rmse(m, test, horizons=(100,))[100] < 1e-4


# ------------------------------------------------------------------ DKR training
def test_dkr_training_loss_decreases_to_tolerance(poly_dkr):
    h = poly_dkr.history
    # Documented tolerance for this seeded problem: the loss falls by > 95 % and below 1e-3.
    assert h.train_loss[-1] < 0.05 * h.train_loss[0]
    assert h.train_loss[-1] < 1e-3
    assert 1 <= h.best_epoch <= len(h.train_loss)


def test_dkr_beats_dmdc_at_10s_on_nonlinear_toy(poly_data, poly_dkr):
    train, test = poly_data
    dkr = prediction_rmse(poly_dkr, test, horizons=(100,))[100]
    dmdc = prediction_rmse(DMDc().fit(train), test, horizons=(100,))[100]
    assert dkr < 0.3 * dmdc


def test_dkr_is_deterministic_for_a_seed(linear_data):
    _, train, _ = linear_data
    p = DKRParams(hidden=(8,), n_lift=2, epochs=30, patience=30, seed=3)
    a1 = DeepKoopman(p).fit(train).A
    a2 = DeepKoopman(p).fit(train).A
    np.testing.assert_array_equal(a1, a2)


def test_dkr_c_reads_the_state_exactly(poly_dkr, poly_data):
    _, test = poly_data
    z = poly_dkr.lift(test.nu)
    np.testing.assert_allclose(z @ poly_dkr.C.T, test.nu, atol=1e-12)
    # the lifting is anchored: g(0) = 0
    np.testing.assert_allclose(poly_dkr.lift(np.zeros(3)), 0.0, atol=1e-12)


def test_dkr_without_state_uses_closed_form_c(poly_data):
    train, test = poly_data
    p = DKRParams(hidden=(16, 16), n_lift=8, include_state=False, epochs=60, patience=60)
    m = DeepKoopman(p).fit(train)
    z = m.lift(train.nu)
    c_ls = np.linalg.lstsq(z, train.nu, rcond=None)[0].T
    np.testing.assert_allclose(m.C, c_ls, rtol=1e-4, atol=1e-6)


def test_retrain_returns_new_model_and_keeps_original(poly_dkr, poly_data):
    _, test = poly_data
    a_before = poly_dkr.A.copy()
    z_before = poly_dkr.lift(test.nu[:5])
    new = poly_dkr.retrain(test, max_wall_s=5.0)
    assert new is not poly_dkr
    np.testing.assert_array_equal(poly_dkr.A, a_before)
    np.testing.assert_array_equal(poly_dkr.lift(test.nu[:5]), z_before)
    assert not np.array_equal(new.A, a_before)
    assert new.meta["warm_start"] is True
    # warm start: the new model predicts its own training data at least as well as the old one
    assert prediction_rmse(new, test, horizons=(50,))[50] <= prediction_rmse(poly_dkr, test, horizons=(50,))[50] * 1.05


# ------------------------------------------------------------------ fast path
def test_fast_koopman_equals_torch(poly_dkr, poly_data):
    _, test = poly_data
    fast = poly_dkr.to_fast()
    assert isinstance(fast, FastKoopman)
    for nu in test.nu[::97]:
        np.testing.assert_allclose(fast.lift(nu), poly_dkr.lift(nu), atol=1e-10, rtol=0)
        np.testing.assert_allclose(fast._lift1_numpy(nu), poly_dkr.lift(nu), atol=1e-10, rtol=0)  # fallback
    np.testing.assert_allclose(fast.lift(test.nu), poly_dkr.lift(test.nu), atol=1e-10, rtol=0)
    z = fast.lift(test.nu[3])
    np.testing.assert_allclose(fast.step(z, test.a[3]), poly_dkr.A @ z + poly_dkr.B @ test.a[3] + poly_dkr.d,
                               atol=1e-12)
    assert np.abs(poly_dkr.d).max() > 0  # the affine term is fitted (default) and carried over
    np.testing.assert_allclose(fast.predict(test.nu[0], test.a[:50]), poly_dkr.predict(test.nu[0], test.a[:50]),
                               atol=1e-10)


def test_fast_lift_uses_no_torch(poly_dkr, monkeypatch):
    fast = poly_dkr.to_fast()

    def boom(*args, **kwargs):  # any torch call on the hot path would fail
        raise AssertionError("torch used")

    monkeypatch.setattr(torch, "tensor", boom)
    monkeypatch.setattr(torch, "as_tensor", boom)
    z = fast.lift(np.array([0.1, -0.2, 0.05]))
    assert z.shape == (poly_dkr.r,)


@pytest.mark.parametrize("activation", ["elu", "softplus"])
def test_fast_koopman_other_activations(linear_data, activation):
    _, train, _ = linear_data
    m = DeepKoopman(DKRParams(hidden=(8,), n_lift=2, epochs=5, activation=activation)).fit(train)
    np.testing.assert_allclose(m.to_fast().lift(train.nu[:20]), m.lift(train.nu[:20]), atol=1e-10)


# ------------------------------------------------------------------ save / load
def test_dkr_save_load_round_trip(tmp_path, poly_dkr, poly_data):
    _, test = poly_data
    path = poly_dkr.save(tmp_path / "model.pt")
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]  # no temporary file left
    loaded = DeepKoopman.load(path)
    np.testing.assert_array_equal(loaded.A, poly_dkr.A)
    np.testing.assert_array_equal(loaded.predict(test.nu[0], test.a[:100]), poly_dkr.predict(test.nu[0], test.a[:100]))
    np.testing.assert_array_equal(loaded.normalisation[1], poly_dkr.normalisation[1])
    assert loaded.params == poly_dkr.params
    assert loaded.history.best_epoch == poly_dkr.history.best_epoch
    assert isinstance(load_model(path), DeepKoopman)
    # the file loads under weights_only=True (no pickled objects)
    assert torch.load(path, weights_only=True)["format"] == "c3d-dkr-1"


def test_linear_models_save_load(tmp_path, poly_data):
    train, test = poly_data
    for model in (DMDc().fit(train), EDMDc(EDMDcParams(degree=2)).fit(train), EDMDc(EDMDcParams(kind="rbf")).fit(train)):
        path = model.save(tmp_path / f"{model.name}.npz")
        loaded = load_model(path)
        assert type(loaded) is type(model)
        np.testing.assert_array_equal(loaded.predict(test.nu[0], test.a[:30]), model.predict(test.nu[0], test.a[:30]))


def test_corrupted_model_file_raises(tmp_path, poly_dkr):
    path = poly_dkr.save(tmp_path / "m.pt")
    raw = path.read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match="cut.pt"):
        DeepKoopman.load(tmp_path / "cut.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a model at all")
    with pytest.raises(ModelFileError, match="junk.pt"):
        load_model(tmp_path / "junk.pt")
    with pytest.raises(ModelFileError, match="no such"):
        DeepKoopman.load(tmp_path / "missing.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="format"):
        DeepKoopman.load(tmp_path / "other.pt")
    payload = torch.load(path, weights_only=True)
    payload["A"] = payload["A"][:2]
    torch.save(payload, tmp_path / "shape.pt")
    with pytest.raises(ModelFileError, match="shape"):
        DeepKoopman.load(tmp_path / "shape.pt")


# ------------------------------------------------------------------ degenerate data
def test_thruster_that_never_moved_raises(linear_data):
    _, train, _ = linear_data
    a = train.a.copy()
    a[:, 1] = 0.0
    bad = TransitionSet(t=train.t, nu=train.nu, a=a, nu_next=train.nu_next, episode=train.episode)
    for model in (DeepKoopman(QUICK), DMDc(), EDMDc()):
        with pytest.raises(DegenerateDataError, match="a_stbd never moved"):
            model.fit(bad)


def test_too_few_samples_raises(linear_data):
    _, train, _ = linear_data
    with pytest.raises(DegenerateDataError, match="too few transitions"):
        DeepKoopman(QUICK).fit(train.subset(np.arange(6)))


def test_dependent_inputs_raise(linear_data):
    _, train, _ = linear_data
    a = np.column_stack([train.a[:, 0], train.a[:, 0]])
    bad = TransitionSet(t=train.t, nu=train.nu, a=a, nu_next=train.nu_next, episode=train.episode)
    with pytest.raises(DegenerateDataError, match="linearly dependent"):
        DMDc().fit(bad)


def test_not_fitted_and_bad_arguments():
    with pytest.raises(NotFittedError):
        DeepKoopman().A
    with pytest.raises(NotFittedError):
        DMDc().predict(np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(C3DInputError):
        DKRParams(w=1.0)
    with pytest.raises(C3DInputError):
        DKRParams(hidden=())
    with pytest.raises(C3DInputError, match="unknown DKRParams"):
        DKRParams.from_dict({"hidden": [4], "bogus": 1})
    with pytest.raises(TypeError):
        DeepKoopman().fit(None, True)  # keyword-only progress


# ------------------------------------------------------------------ metrics
def test_prediction_report_definition(linear_data):
    plant, _, test = linear_data

    class Zero:  # predicts nu = 0 always
        A = np.zeros((3, 3))
        B = np.zeros((3, 2))
        C = np.eye(3)

        def lift(self, nu):
            return np.asarray(nu)

        def rollout(self, nu0, actions):
            return np.zeros((len(nu0), actions.shape[1], 3))

    rep = prediction_report(Zero(), test, horizons=(1, 10))
    std = np.std(test.nu, axis=0)
    expected_u = np.sqrt(np.mean((test.nu_next[:, 0] / std[0]) ** 2))
    assert rep["horizons"][1]["u"] == pytest.approx(expected_u, rel=1e-12)
    assert rep["horizons"][10]["n"] == len(test) - 9
    assert rep["horizons"][10]["seconds"] == pytest.approx(1.0)


def test_linear_input_floor_is_zero_for_linear_system(linear_data):
    _, train, test = linear_data
    assert linear_input_floor(train, test, horizon=20, degree=1)["rmse"] < 1e-8


# ------------------------------------------------------------------ closed-form adaptation
def test_refit_recovers_a_changed_linear_system_in_closed_form(linear_data):
    """With the lifting kept, eq. (12) on data of a changed system (the second input at 60 %)
    gives that system's predictions; the prior pulls toward the old one by its weight."""
    plant, train, _ = linear_data
    nominal = DeepKoopman(QUICK).fit(train)
    b_changed = plant.B * np.array([1.0, 0.6])
    changed = LinearToy(B=b_changed)
    new_data = _episodes(changed, [7], 300)
    test = _episodes(changed, [60], 300)
    refit = nominal.refit(new_data)
    assert refit is not nominal and refit.meta["refit"] is True
    # the network is untouched: identical lifted features
    np.testing.assert_array_equal(refit.lift(test.nu[5]), nominal.lift(test.nu[5]))
    err_old = prediction_rmse(nominal, test, horizons=(50,))[50]
    err_new = prediction_rmse(refit, test, horizons=(50,))[50]
    assert err_new < 0.1 * err_old
    # a heavy prior (the nominal data) keeps the model near the nominal one
    heavy = nominal.refit(new_data, prior=train, prior_weight=100.0)
    assert prediction_rmse(heavy, test, horizons=(50,))[50] > 5 * err_new
    between = nominal.refit(new_data, prior=train, prior_weight=0.3)
    assert err_new <= prediction_rmse(between, test, horizons=(50,))[50] < err_old


def test_refit_rejects_bad_arguments(linear_data):
    plant, train, _ = linear_data
    nominal = DeepKoopman(QUICK).fit(train)
    for bad in (-0.1, float("nan"), float("inf"), True):
        with pytest.raises(C3DInputError, match="prior_weight"):
            nominal.refit(train, prior=train, prior_weight=bad)
    with pytest.raises(C3DInputError, match="prior"):
        nominal.refit(train, prior=np.zeros((3, 3)), prior_weight=1.0)
    with pytest.raises(NotFittedError):
        DeepKoopman(QUICK).refit(train)
