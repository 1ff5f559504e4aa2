"""The Hammerstein extension of the DKR: learned monotone input map, input-delay shift register,
their inverse, fast path, files, and the LQR planning in the virtual input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from c3d_asv.control.lqr import KoopmanLQR, KoopmanLQRParams
from c3d_asv.errors import C3DInputError, DegenerateDataError
from c3d_asv.excitation import RandomWalk
from c3d_asv.koopman import DeepKoopman, DKRParams, DMDc, TransitionSet, collect, load_model, prediction_rmse
from c3d_asv.koopman.input_map import MonotoneInputMap, TorchInputMap
from c3d_asv.koopman.toys import HammersteinToy

SMALL = dict(hidden=(8,), n_lift=2, epochs=150, patience=60, seed=0)


def _episodes(plant, seeds, n_steps=300):
    rw = RandomWalk()
    return TransitionSet.concat(
        [collect(plant, rw.generate(n_steps=n_steps, control_dt=plant.control_dt, seed=s), seed=s) for s in seeds])


def _normalised_phi(plant, a):
    """The toy's nonlinearity normalised like the learned map: h(0) = 0, h(1) - h(-1) = 2."""
    ph = plant.phi(a)
    return 2.0 * ph / (plant.phi(1.0) - plant.phi(-1.0))


@pytest.fixture(scope="module")
def ham_data():
    plant = HammersteinToy()
    return plant, _episodes(plant, [0, 1]), _episodes(plant, [50])


@pytest.fixture(scope="module")
def ham_models(ham_data):
    _, train, _ = ham_data
    linear = DeepKoopman(DKRParams(**SMALL)).fit(train)
    mono = DeepKoopman(DKRParams(**SMALL, input_map="monotone")).fit(train)
    return linear, mono


@pytest.fixture(scope="module")
def delayed():
    plant = HammersteinToy(delay_steps=3)
    train, test = _episodes(plant, [0, 1]), _episodes(plant, [50])
    model = DeepKoopman(DKRParams(**SMALL, input_map="monotone", input_delay_steps=3)).fit(train)
    return plant, train, test, model


# ------------------------------------------------------------------ the map itself
def test_torch_map_starts_as_identity_and_matches_numpy_after_random_slopes():
    tmap = TorchInputMap(n_segments=8).double()
    a = torch.linspace(-1, 1, 101, dtype=torch.float64)[:, None].repeat(1, 2)
    np.testing.assert_allclose(tmap(a).detach().numpy(), a.numpy(), atol=1e-14)
    with torch.no_grad():
        tmap.log_slope.copy_(torch.tensor(np.random.default_rng(0).normal(0, 2, (2, 8))))
    a_np = np.random.default_rng(1).uniform(-1, 1, (500, 2))
    np.testing.assert_allclose(tmap(torch.tensor(a_np)).detach().numpy(), tmap.to_numpy()(a_np), atol=1e-13)
    values = tmap.to_numpy().values
    assert np.all(np.diff(values, axis=1) > 0)
    np.testing.assert_allclose(values[:, 4], 0.0, atol=1e-15)  # h(0) = 0
    np.testing.assert_allclose(values[:, -1] - values[:, 0], 2.0, atol=1e-12)


def test_learned_map_is_strictly_monotone_and_inverse_exact(ham_models):
    _, mono = ham_models
    a = np.linspace(-1, 1, 2001)
    w = mono.input_map(np.stack([a, a], axis=1))
    assert np.all(np.diff(w, axis=0) > 0)
    rng = np.random.default_rng(3)
    a_rand = rng.uniform(-1, 1, (4, 50, 2))  # any leading shape
    np.testing.assert_allclose(mono.input_inverse(mono.input_map(a_rand)), a_rand, atol=1e-9)
    lo, hi = mono.input_bounds
    w_rand = rng.uniform(lo, hi, (1000, 2))
    np.testing.assert_allclose(mono.input_map(mono.input_inverse(w_rand)), w_rand, atol=1e-9)
    # outside the bounds the inverse saturates at the command limits
    np.testing.assert_array_equal(mono.input_inverse(np.array([[hi[0] + 5, lo[1] - 5]])), [[1.0, -1.0]])
    np.testing.assert_allclose(mono.input_map(np.array([-1.0, 1.0])), [lo[0], hi[1]])


def test_linear_map_is_the_papers_form(ham_models):
    linear, _ = ham_models
    assert not any("input_map" in k for k in linear._net.state_dict())
    a = np.random.default_rng(0).uniform(-1, 1, (20, 2))
    np.testing.assert_array_equal(linear.input_map(a), a)
    np.testing.assert_array_equal(linear.input_inverse(a * 3), np.clip(a * 3, -1, 1))
    np.testing.assert_array_equal(linear.input_bounds[0], [-1, -1])


def test_map_rejects_bad_knot_values():
    with pytest.raises(C3DInputError):
        MonotoneInputMap(knots=np.array([-1.0, 0.0, 1.0]), values=np.array([[0.0, 0.0, 1.0]] * 2))
    with pytest.raises(C3DInputError):
        DKRParams(input_map="cubic")
    with pytest.raises(C3DInputError):
        DKRParams(input_map="monotone", input_segments=7)


# ------------------------------------------------------------------ what it buys
def test_learned_map_predicts_hammerstein_toy_far_better(ham_data, ham_models):
    plant, _, test = ham_data
    linear, mono = ham_models
    e_lin = prediction_rmse(linear, test, horizons=(10, 50))
    e_mono = prediction_rmse(mono, test, horizons=(10, 50))
    assert e_mono[10] < 0.25 * e_lin[10]
    assert e_mono[50] < 0.25 * e_lin[50]
    # and the map is the toy's nonlinearity (up to the normalisation), not just any fit
    a = np.linspace(-1, 1, 201)
    err = np.abs(mono.input_map(np.stack([a, a], axis=1)) - _normalised_phi(plant, a)[:, None]).max()
    assert err < 0.2


def test_delay_register_predicts_delayed_toy_far_better(delayed):
    _, train, test, model = delayed
    no_delay = DeepKoopman(DKRParams(**SMALL, input_map="monotone")).fit(train)
    e_d = prediction_rmse(model, test, horizons=(10,))[10]
    e_0 = prediction_rmse(no_delay, test, horizons=(10,))[10]
    assert e_d < 0.3 * e_0
    assert model.r == 3 + 2 + 2 * 3
    # the shift register is exact: slot j+1 <- slot j, slot 1 <- w_k
    np.testing.assert_array_equal(model.A[7:, 5:9], np.eye(4))
    np.testing.assert_array_equal(model.B[5:7], np.eye(2))
    np.testing.assert_array_equal(model.B[7:], 0.0)


def test_dmdc_with_delay_recovers_delayed_linear_system():
    plant = HammersteinToy(delay_steps=2, reverse=1.0)
    plant.phi = lambda a: np.asarray(a, dtype=float)  # a linear system behind a 2-step delay
    train, test = _episodes(plant, [0, 1]), _episodes(plant, [9])
    assert prediction_rmse(DMDc(input_delay_steps=2).fit(train), test, horizons=(50,))[50] < 1e-8
    assert prediction_rmse(DMDc().fit(train), test, horizons=(50,))[50] > 0.05


def test_lift_needs_history_when_delayed(delayed):
    _, _, test, model = delayed
    with pytest.raises(C3DInputError):
        model.lift(test.nu[0])
    with pytest.raises(C3DInputError):
        model.to_fast().lift(test.nu[0])
    with pytest.raises(C3DInputError):
        model.lift_with_history(test.nu[0], np.zeros((2, 2)))
    with pytest.raises(C3DInputError):
        model.predict(test.nu[0], test.a[:5])


# ------------------------------------------------------------------ fast path and files
def test_fast_model_equals_torch_with_map_and_history(delayed):
    _, _, test, model = delayed
    fast = model.to_fast()
    rng = np.random.default_rng(5)
    nu, past = test.nu[:40], rng.uniform(-1, 1, (40, 3, 2))
    ref = model.lift_with_history(nu, past)
    np.testing.assert_allclose(fast.lift_with_history(nu, past), ref, atol=1e-12)
    single = np.array([fast.lift_with_history(nu[i], past[i]) for i in range(40)])  # compiled kernel
    np.testing.assert_allclose(single, ref, atol=1e-12)
    # most recent command first in the lifted state, through h
    np.testing.assert_allclose(ref[:, 5:7], model.input_map(past[:, -1]), atol=1e-14)
    a = rng.uniform(-1, 1, (100, 2))
    np.testing.assert_allclose(fast.input_map(a), model.input_map(a), atol=1e-15)
    np.testing.assert_allclose(fast.input_inverse(fast.input_map(a)), a, atol=1e-9)
    np.testing.assert_allclose(prediction_rmse(fast, test, horizons=(20,))[20],
                               prediction_rmse(model, test, horizons=(20,))[20], rtol=1e-9)


def test_save_load_round_trip_keeps_map_and_delay(delayed, tmp_path):
    _, _, test, model = delayed
    path = model.save(tmp_path / "ham.dkr")
    torch.load(path, weights_only=True)  # plain tensors and data only
    back = load_model(path)
    assert back.params == model.params
    a = np.random.default_rng(2).uniform(-1, 1, (50, 2))
    np.testing.assert_array_equal(back.input_map(a), model.input_map(a))
    np.testing.assert_array_equal(back.input_bounds[1], model.input_bounds[1])
    past = test.a[:3]
    np.testing.assert_array_equal(back.predict(test.nu[3], test.a[3:40], past_actions=past),
                                  model.predict(test.nu[3], test.a[3:40], past_actions=past))
    np.testing.assert_array_equal(back.A, model.A)


def test_retrain_warm_starts_the_map(ham_data, ham_models):
    _, train, _ = ham_data
    _, mono = ham_models
    new = mono.retrain(train.subset(np.arange(len(train)) < 300))
    assert new.params.input_map == "monotone"
    a = np.linspace(-1, 1, 101)
    w = new.input_map(np.stack([a, a], axis=1))
    assert np.all(np.diff(w, axis=0) > 0)


def test_rank_check_applies_with_map():
    plant = HammersteinToy()
    cmds = RandomWalk().generate(n_steps=200, control_dt=0.1, seed=0)
    cmds[:, 1] = 0.3  # a thruster that never moved
    data = collect(plant, cmds, seed=0)
    with pytest.raises(DegenerateDataError):
        DeepKoopman(DKRParams(**SMALL, input_map="monotone")).fit(data)


def test_dkr_without_features_is_affine_dmdc_with_delay():
    plant = HammersteinToy(delay_steps=2)
    train, test = _episodes(plant, [0]), _episodes(plant, [7])
    dkr = DeepKoopman(DKRParams(n_lift=0, input_delay_steps=2, ridge=1e-8)).fit(train)
    dmdc = DMDc(affine=True, ridge=1e-8, input_delay_steps=2).fit(train)
    past = test.a[:2]
    np.testing.assert_allclose(dkr.predict(test.nu[2], test.a[2:60], past_actions=past),
                               dmdc.predict(test.nu[2], test.a[2:60], past_actions=past), atol=1e-8)


# ------------------------------------------------------------------ the LQR plans in w
class _MappedModel:
    """A lifted linear model in the virtual input w = h(a) with a known monotone h."""

    def __init__(self, values):
        self.A = np.diag([0.9, 0.8, 0.85])
        self.B = np.array([[0.1, 0.1], [0.0, 0.0], [-0.05, 0.05]])
        self.C = np.eye(3)
        self._map = MonotoneInputMap(knots=np.array([-1.0, 0.0, 1.0]), values=np.asarray(values, dtype=float))

    def lift(self, nu):
        return np.asarray(nu, dtype=float)

    def input_map(self, a):
        return self._map(a)

    def input_inverse(self, w):
        return self._map.inverse(w)


def test_lqr_saturates_virtual_input_and_sends_its_inverse():
    model = _MappedModel([[-0.4, 0.0, 1.6], [-0.6, 0.0, 1.4]])
    lqr = KoopmanLQR(model=model, params=KoopmanLQRParams())
    plain = KoopmanLQR(model=model, params=KoopmanLQRParams(anti_windup="none"))
    seen_hi = seen_lo = False
    for k in range(60):
        ref = np.array([3.0, 0.0]) if k < 30 else np.array([-3.0, 0.0])  # far beyond reach: saturates
        plain.step(nu=np.zeros(3), nu_ref=ref)
        a = lqr.step(nu=np.zeros(3), nu_ref=ref)
        w_raw = lqr.last_unsaturated
        w_sat = np.clip(w_raw, [-0.4, -0.6], [1.6, 1.4])
        np.testing.assert_allclose(model.input_map(a), w_sat, atol=1e-12)
        assert np.all(np.abs(a) <= 1.0)
        seen_hi |= bool(np.any(w_raw > [1.6, 1.4]))
        seen_lo |= bool(np.any(w_raw < [-0.4, -0.6]))
    assert seen_hi and seen_lo
    # conditional anti-windup on w: the integrator stops growing while w is saturated
    assert np.abs(lqr.integrator[0]) < 0.25 * np.abs(plain.integrator[0])


def test_lqr_with_identity_map_equals_lqr_without():
    mapped = _MappedModel([[-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])

    class Plain:
        A, B, C = mapped.A, mapped.B, mapped.C

        def lift(self, nu):
            return np.asarray(nu, dtype=float)

    l1, l2 = KoopmanLQR(model=mapped), KoopmanLQR(model=Plain())
    rng = np.random.default_rng(0)
    for _ in range(40):
        nu, ref = rng.normal(0, 0.5, 3), rng.normal(0, 1.0, 2)
        np.testing.assert_allclose(l1.step(nu=nu, nu_ref=ref), l2.step(nu=nu, nu_ref=ref), atol=1e-12)


def test_bumpless_restart_on_a_mapped_model_works_in_the_virtual_input():
    model = _MappedModel([[-0.4, 0.0, 1.6], [-0.6, 0.0, 1.4]])
    lqr = KoopmanLQR(model=model, params=KoopmanLQRParams())
    last = np.array([0.3, -0.2])
    lqr.reset(command=last)
    np.testing.assert_allclose(lqr.step(nu=np.array([0.2, 0.0, 0.01]), nu_ref=np.array([0.2, 0.0])),
                               last, atol=1e-9)
    with pytest.raises(C3DInputError, match="command"):
        lqr.reset(command=np.array([np.nan, 0.0]))


@pytest.mark.parametrize("anti_windup", ["none", "conditional", "projected"])
def test_compiled_lqr_step_gives_the_same_floats_as_the_numpy_path(ham_models, delayed, anti_windup):
    """The compiled step (control/_kernels.py) against the numpy reference, bit for bit, on
    models with the identity map, a learned map and a delay register, through saturation."""
    rng = np.random.default_rng(3)
    for model in (ham_models[0].to_fast(), ham_models[1].to_fast(), delayed[3].to_fast()):
        for params in (KoopmanLQRParams(anti_windup=anti_windup, projection_after_steps=2),
                       KoopmanLQRParams(anti_windup=anti_windup, r_rate=(0.0, 0.0), integrator_limit=0.5)):
            fast = KoopmanLQR(model=model, params=params)
            ref = KoopmanLQR(model=model, params=params)
            ref._kernel = None
            ref.set_model(model)  # the numpy path
            assert fast._bundle[-1] is not None and ref._bundle[-1] is None
            r = model.A.shape[0]
            saturated = 0
            for k in range(120):
                z = rng.normal(0.0, 1.5, r)
                nu_ref = rng.normal(0.0, 2.0, 2)
                if k == 60:
                    last = rng.uniform(-1.0, 1.0, 2)
                    fast.reset(command=last)
                    ref.reset(command=last)
                a_fast = fast.step(nu=z[:3], nu_ref=nu_ref, z=z)
                a_ref = ref.step(nu=z[:3], nu_ref=nu_ref, z=z)
                assert a_fast.tolist() == a_ref.tolist()
                assert fast.integrator.tolist() == ref.integrator.tolist()
                assert fast.last_unsaturated.tolist() == ref.last_unsaturated.tolist()
                saturated += bool(np.any(np.abs(a_fast) >= 1.0 - 1e-12))
            assert saturated > 10  # the anti-windup branches were exercised


@pytest.mark.parametrize("anti_windup", ["none", "projected"])
def test_the_fused_lift_and_step_gives_the_same_floats_as_lifting_then_the_numpy_step(ham_models, delayed,
                                                                                     anti_windup):
    """The one-call lifting and LQR step (control/_fused.py, its constants packed per model)
    against the model's own lifting followed by the numpy step, bit for bit, with and without
    a command history, through saturation."""
    rng = np.random.default_rng(4)
    fused_models = 0
    for model in (ham_models[0].to_fast(), ham_models[1].to_fast(), delayed[3].to_fast()):
        k = int(getattr(model, "input_delay_steps", 0) or 0)
        params = KoopmanLQRParams(anti_windup=anti_windup, projection_after_steps=2)
        fast = KoopmanLQR(model=model, params=params)
        ref = KoopmanLQR(model=model, params=params)
        ref._kernel = None
        ref.set_model(model)  # the numpy path
        fused_models += fast._bundle[9] is not None
        past = np.zeros((k, 2))
        saturated = 0
        for _ in range(100):
            nu = rng.normal(0.0, [1.0, 0.3, 0.4])
            nu_ref = rng.normal(0.0, 1.0, 2)
            a_fast = fast.step(nu=nu, nu_ref=nu_ref, past=past if k else None)
            z = model.lift_with_history(nu, past) if k else model.lift(nu)
            a_ref = ref.step(nu=nu, nu_ref=nu_ref, z=z)
            assert a_fast.tolist() == a_ref.tolist()
            assert fast.integrator.tolist() == ref.integrator.tolist()
            saturated += bool(np.any(np.abs(a_fast) >= 1.0 - 1e-12))
            if k:
                past = np.vstack([past[1:], a_fast])
        assert saturated > 5
    assert fused_models == 3  # every FastKoopman lifts in the same call as the step


def test_lqr_step_on_a_non_finite_lifted_state_returns_nan_and_changes_nothing(ham_models):
    model = ham_models[1].to_fast()
    for compiled in (True, False):
        lqr = KoopmanLQR(model=model, params=KoopmanLQRParams())
        if not compiled:
            lqr._kernel = None
            lqr.set_model(model)
        r = model.A.shape[0]
        for _ in range(5):
            lqr.step(nu=np.zeros(3), nu_ref=np.array([0.5, 0.1]), z=np.full(r, 0.3))
        before = (lqr.integrator.tolist(), lqr.last_unsaturated.tolist(), lqr._w_prev.tolist())
        z = np.full(r, 0.3)
        z[r - 1] = np.inf
        assert np.all(np.isnan(lqr.step(nu=np.zeros(3), nu_ref=np.array([0.5, 0.1]), z=z)))
        assert (lqr.integrator.tolist(), lqr.last_unsaturated.tolist(), lqr._w_prev.tolist()) == before
