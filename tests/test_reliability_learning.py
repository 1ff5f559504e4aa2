"""Failed learning: the supervisor keeps the previous model and gain, says why, keeps station.

Each test triggers a retrain by hand (the scenario's ``manual_retrain_s``) on the simulator
and breaks the learning in one way: degenerate excitation data (a thruster command stuck,
too few samples, NaN measurements), a training run that diverges, or a retrained model
whose Riccati equation has no stabilising solution. The retrain must end rejected
(``retrain_done`` with ``accepted: false`` and the reason), the model and LQR gain in use
must be the nominal ones, no command may be NaN, and the vessel must come back to its goal
(within 4 m over the last 10 s of the run).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import reliability_support as rs
from c3d_asv.control.cascade import CascadeController
from c3d_asv.experiments.run import run_scenario
from c3d_asv.vessel.sensors import SensorFault

TRIGGER = 10.0  # s
EXCITATION = 20.0  # s
DURATION = 100.0  # s


def _run(*, faults=(), model=None, excitation_s: float = EXCITATION, seed: int = 0, **settings):
    sc = replace(rs.station_scenario(duration_s=DURATION), manual_retrain_s=(TRIGGER,), faults=tuple(faults))
    # both kinds of candidate (closed-form refit and network retrain) must fail safely
    settings = {"adaptation": "both", **settings}
    sup = rs.supervisor(model=model, detector=rs.SILENT_DETECTOR, excitation_s=excitation_s, rehearsal_s=(0.0,),
                        **settings)
    res = run_scenario(sc, sup, seed=seed)
    return sup, res


def _check_kept_and_station(sup, res, *, reason: str):
    done = [e for e in res.events if e.kind == "retrain_done"]
    assert len(done) == 1, [e.kind for e in res.events]
    detail = done[0].detail
    assert detail["accepted"] is False
    why = " ".join([str(detail.get("reason"))] + [str(c) for c in detail.get("candidates", [])])
    assert reason in why, why
    assert not any(e.kind == "model_swap" and e.t > 0 for e in res.events)
    # the nominal model and its gain are still in use
    nominal, _ = rs.small_nominal()
    assert sup.model is not None and sup.status()["model_version"] == 0
    reference = CascadeController(model=nominal.to_fast())
    np.testing.assert_array_equal(sup.cascade.inner.K, reference.inner.K)
    np.testing.assert_array_equal(sup.cascade.inner.model.A, nominal.to_fast().A)
    # never a NaN command, and back at the goal after the failed retrain
    assert np.all(np.isfinite(res.commands))
    gx, gy, _ = rs.station_scenario().goal
    d = np.hypot(res.true_eta[:, 0] - gx, res.true_eta[:, 1] - gy)
    last = res.t >= res.t[-1] - 10.0
    assert d[last].max() <= 4.0, d[last].max()  # inside the paper's 4 m circle
    return detail


def test_a_stuck_thruster_command_in_the_excitation_is_refused(monkeypatch):
    """The excitation's starboard command never moves: B cannot be identified (eq. (12))."""
    from c3d_asv.excitation.random_walk import RandomWalkSource

    rs.small_nominal()  # the nominal model is trained before the excitation is broken
    real_next = RandomWalkSource.next

    def stuck(self):
        a = np.array(real_next(self), dtype=float)
        a[1] = 0.2
        return a

    monkeypatch.setattr(RandomWalkSource, "next", stuck)
    sup, res = _run(excitation_mode="random_walk")  # the random walk alone drives the thrusters
    _check_kept_and_station(sup, res, reason="never moved")


def test_too_few_excitation_samples_are_refused():
    sup, res = _run(excitation_s=2.0)
    _check_kept_and_station(sup, res, reason="excitation samples")


def test_nan_measurements_during_the_excitation_leave_too_little_data():
    """Every sensor reports NaN for most of the excitation: the NaN rows never reach the
    training set (the record breaks there), and what is left is too little."""
    nan = SensorFault(kind="nan", channel="all", start_s=TRIGGER + 0.5, duration_s=EXCITATION - 1.5)
    sup, res = _run(faults=[nan])
    detail = _check_kept_and_station(sup, res, reason="excitation samples")
    assert detail.get("new_error") is None


def test_a_diverging_training_run_is_refused(monkeypatch):
    """The retrain's loss becomes non-finite after a few epochs (as a diverging run does)."""
    from c3d_asv.koopman.dkr import DeepKoopman

    rs.small_nominal()  # the nominal model is trained before the loss is broken
    real_loss = DeepKoopman._loss
    calls = {"n": 0}

    def diverging(self, *args, **kwargs):
        loss, l1 = real_loss(self, *args, **kwargs)
        calls["n"] += 1
        return (loss * float("inf") if calls["n"] > 3 else loss), l1

    monkeypatch.setattr(DeepKoopman, "_loss", diverging)
    sup, res = _run(adaptation="retrain")  # only the network training has a loss to diverge
    assert calls["n"] > 3  # the retrain really ran into the divergence
    _check_kept_and_station(sup, res, reason="diverged")


class _Unstabilisable:
    """A model plus one lifted state ``z' = 1.5 z``, unreachable and unobserved.

    Its predictions of ``nu`` are those of the wrapped model (the extra state starts at 0 and
    stays there), but no gain can stabilise it: the Riccati equation has no stabilising
    solution.
    """

    def __init__(self, fast) -> None:
        self._fast = fast
        r = fast.A.shape[0]
        self.A = np.zeros((r + 1, r + 1))
        self.A[:r, :r] = fast.A
        self.A[r, r] = 1.5
        self.B = np.vstack([fast.B, np.zeros((1, fast.B.shape[1]))])
        self.C = np.hstack([fast.C, np.zeros((fast.C.shape[0], 1))])
        self.d = np.append(np.asarray(fast.d, dtype=float), 0.0)

    def lift(self, nu):
        z = np.asarray(self._fast.lift(nu), dtype=float)
        return np.append(z, 0.0) if z.ndim == 1 else np.hstack([z, np.zeros((z.shape[0], 1))])

    def rollout(self, nu0, actions):
        return self._fast.rollout(nu0, actions)

    def __getattr__(self, name):
        return getattr(self._fast, name)


class _RetrainsToUnstabilisable:
    """A deep Koopman model whose retrains come out with an unstabilisable lifted model."""

    def __init__(self, dkr) -> None:
        self._dkr = dkr

    def retrain(self, data, *, max_wall_s=None, progress=False):
        return _Retrained(self._dkr.retrain(data, max_wall_s=max_wall_s, progress=progress))

    def refit(self, data, *, prior=None, prior_weight=0.0):
        return _Retrained(self._dkr.refit(data, prior=prior, prior_weight=prior_weight))

    def __getattr__(self, name):
        return getattr(self._dkr, name)


class _Retrained:
    def __init__(self, dkr) -> None:
        self._dkr = dkr

    def to_fast(self):
        return _Unstabilisable(self._dkr.to_fast())

    def __getattr__(self, name):
        return getattr(self._dkr, name)


@pytest.mark.parametrize("validate", [True, False], ids=["validated in simulation", "Riccati check only"])
def test_a_retrained_model_without_a_stabilising_lqr_is_refused(validate):
    from c3d_asv.control.lqr import KoopmanLQRParams, solve_gain
    from c3d_asv.errors import RiccatiError

    nominal, _ = rs.small_nominal()
    broken = _Unstabilisable(nominal.to_fast())
    with pytest.raises(RiccatiError):  # the premise: no stabilising solution
        solve_gain(A=broken.A, B=broken.B, C=broken.C, params=KoopmanLQRParams())
    sup, res = _run(model=_RetrainsToUnstabilisable(nominal), validate=validate)
    _check_kept_and_station(sup, res, reason="stabilising")


class _NoRefit:
    """A model that can be retrained but not refitted (e.g. one of the user's own)."""

    def __init__(self, dkr) -> None:
        self._dkr = dkr

    def __getattr__(self, name):
        if name == "refit":
            raise AttributeError(name)
        return getattr(self._dkr, name)


def test_a_model_that_cannot_refit_is_refused_by_name():
    nominal, _ = rs.small_nominal()
    sup, res = _run(model=_NoRefit(nominal), adaptation="refit")
    _check_kept_and_station(sup, res, reason="has no refit()")
