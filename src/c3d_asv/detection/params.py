"""Settings of the composite change point detector (paper section II.B.2).

One frozen dataclass holds every knob of the parameter-estimation test, the tracking-error
test and the false-alarm control rule, so that a configuration can be stored, compared and
printed verbatim.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from c3d_asv.errors import DetectorInputError

__all__ = ["DetectorParams", "RULES", "TESTS", "FEATURES", "N_SIGNATURES"]

#: Fault signatures of the residual test's decision for a vessel (``residual_signatures``):
#: the port inputs' part, the starboard inputs' part, the whole predicted change.
N_SIGNATURES = 3

#: Decision rules of the window (paper) test, see :class:`DetectorParams`.
RULES = ("cusum", "ratio")
#: Tests a composite detector can combine (alarm when any fires).
TESTS = ("theta", "residual", "tracking")
#: Feature sets of the residual test's reference model.
FEATURES = ("poly", "linear")


def _int(name: str, value: object, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise DetectorInputError(f"detector.{name}: must be an integer >= {lo}, got {value!r}")
    return int(value)


def _num(name: str, value: object, lo: float, *, strict: bool, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise DetectorInputError(f"detector.{name}: must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) and v != hi:
        raise DetectorInputError(f"detector.{name}: must be finite, got {value!r}")
    if (strict and not v > lo) or (not strict and not v >= lo) or v > hi:
        op = ">" if strict else ">="
        raise DetectorInputError(f"detector.{name}: must be {op} {lo}, got {value!r}")
    return v


def _scale(name: str, value: object) -> tuple[float, ...] | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise DetectorInputError(f"detector.{name}: must be a sequence of positive numbers") from None
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise DetectorInputError(
            f"detector.{name}: must be a non-empty sequence of finite positive numbers, got {value!r}"
        )
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class DetectorParams:
    """Settings of :class:`~c3d_asv.detection.CompositeDetector` and its two tests.

    Parameter-estimation test (paper eqs. for :math:`X^{ref}_k, X^{test}_k, Z^{ref}_k,
    Z^{test}_k` and the ridge estimates :math:`\\hat\\Theta^{ref}_k, \\hat\\Theta^{test}_k`):

    .. math::

        \\hat\\Theta_k = X_k Z_k^T (Z_k Z_k^T + \\lambda I)^{-1},\\qquad
        p_k = \\|\\hat\\Theta^{ref}_k - \\hat\\Theta^{test}_k\\|_F,\\qquad
        \\rho_k = p_k / \\bar p_k,

    with :math:`\\bar p_k` the mean of the last ``w`` values of :math:`p` (including
    :math:`p_k`). The norm is the Frobenius norm. States and inputs are divided by
    ``state_scale`` and ``input_scale`` before the regression, so that :math:`\\Theta` and
    :math:`p_k` are unit-free.

    Decision rule (false-alarm control, beyond the paper):

    - ``rule="ratio"``: the paper's rule :math:`\\rho_k \\ge c_1`, held for ``persistence``
      consecutive samples (``persistence=1`` is the paper's rule as written).
    - ``rule="cusum"`` (default): a one-sided cumulative sum on the log-ratio,
      :math:`S_k = \\max(0, S_{k-1} + \\ln\\rho_k - \\kappa)`, alarm when
      :math:`S_k \\ge h`; :math:`S` restarts at 0 after an alarm. Under no change
      :math:`\\ln\\rho_k` has mean about 0 (slightly negative), so with drift
      :math:`\\kappa > 0` the sum stays near zero; after a change :math:`\\rho_k` grows and
      :math:`S` climbs. ``cusum_h`` sets the false-alarm rate; pick it with
      :func:`~c3d_asv.detection.calibrate` for a target number of false alarms per hour.

    Tracking-error test: two windows of ``n2`` tracking errors,
    alarm when :math:`\\bar E^{test}_k - \\bar E^{ref}_k > c_2`.

    Model-residual test (beyond the paper, the default parameter test; see
    :class:`~c3d_asv.detection.ResidualChangeDetector`): a reference model
    :math:`\\nu_{k+1} - \\nu_k = \\Theta^T [\\psi(\\nu_k); \\phi(a_{k-d}); \\dots;
    \\phi(a_{k-d-J+1})]`, fitted by ridge regression on every pair older than ``gap``
    samples (running sums, so the reference grows without bound, or forgets with
    ``forgetting < 1``), drives a low-gain observer; its innovations, standardised by their
    own past RMS, feed a two-sided CUSUM per state channel with drift ``residual_drift``;
    alarm when the largest sum reaches ``residual_h``.

    Parameters
    ----------
    n1 : int
        Window size :math:`N_1` of the paper: each of the reference and test windows holds
        :math:`N_1 - 1` regression pairs :math:`(\\xi_j, \\nu_{j+1})`, with one pair between
        them, exactly as the paper's index ranges. :math:`N_1 - 1 \\ge n + m` (full row rank
        of :math:`Z_k`).
    lam : float
        Ridge regularisation :math:`\\lambda > 0` (on the scaled data).
    w : int
        Length :math:`W` of the moving average :math:`\\bar p_k`, samples.
    c1 : float
        Ratio threshold :math:`c_1` of ``rule="ratio"`` (paper: 2).
    persistence : int
        Consecutive samples with :math:`\\rho_k \\ge c_1` needed by ``rule="ratio"``.
    rule : str
        ``"cusum"`` or ``"ratio"``.
    cusum_drift : float
        Drift :math:`\\kappa \\ge 0` subtracted from each log-ratio.
    cusum_h : float
        CUSUM threshold :math:`h > 0`.
    n2 : int
        Window size :math:`N_2` of the tracking-error test, samples.
    c2 : float
        Tracking-error threshold :math:`c_2 > 0` (units of the tracking error; with the
        velocity tracking error :math:`\\|(u, r) - (u^*, r^*)\\|` it is mixed m/s and rad/s).
        ``math.inf`` disables the test.
    input_delay_steps : int
        Pair :math:`\\nu_{k+1}` with :math:`a_{k-d}` instead of :math:`a_k` (``d`` control
        periods; 0 is the paper). A plant with a transport delay is fitted far better with
        the delayed input.
    min_history : int or None
        Number of :math:`p` values needed before an alarm may be raised (``None``: ``w``).
    state_scale, input_scale : tuple of float or None
        Divisors of the regression state (after lifting, if ``lift`` is set) and of the
        input, in their units; ``None`` means 1.
    n_state, n_input : int
        Sizes of :math:`\\nu` (3: u, v, r) and :math:`a` (2: port, starboard).
    tests : tuple of str
        Tests combined by :class:`~c3d_asv.detection.CompositeDetector` (alarm if any
        fires), from :data:`TESTS`: ``"theta"`` (the paper's window test),
        ``"residual"`` and ``"tracking"``.
    residual_lags : int
        Number :math:`J` of delayed input samples in the reference model.
    residual_features : str
        ``"poly"``: :math:`\\psi(x) = [x, 1, |x|x, x^2, x_i x_j]` and, per input channel,
        :math:`\\phi(a) = [a^+, (a^+)^2, (a^+)^3, a^-, (a^-)^2]` (thrust curves are
        asymmetric and nonlinear); ``"linear"``: :math:`[x, 1]` and :math:`a`.
    residual_lam : float
        Ridge regularisation of the reference model (on scaled data).
    observer_gain : float
        Gain :math:`g \\in (0, 1]` of the observer
        :math:`\\hat x_{k+1} = \\hat x^-_{k+1} + g (x_{k+1} - \\hat x^-_{k+1})`;
        :math:`g = 1` gives plain one-step residuals, a small :math:`g` accumulates the
        effect of a changed model over about :math:`1/g` samples.
    residual_drift : float
        CUSUM drift :math:`\\kappa` (in standard deviations of the innovation).
    residual_h : float
        CUSUM threshold (in standard deviations); sets the false-alarm rate.
    residual_weights : tuple of float or None
        Per-channel weights :math:`w_i > 0` of the CUSUMs in the decision: the statistic is
        :math:`\\max_i w_i \\max(S^+_i, S^-_i)`, so channel i alarms at
        :math:`h / w_i` (``None``: all 1, one threshold for every channel); one per state
        channel, or with ``residual_signatures`` one more per fault signature (n + 3; n alone
        leaves the signatures at 1). Set by
        :func:`~c3d_asv.detection.calibrate` (``per_channel=True``) so that each channel gets
        the threshold of its own nominal behaviour: a channel that wanders under the weather
        (the sway of a light hull in a breeze) then no longer sets the threshold of the
        others (surge and yaw, where a thruster change shows first).
    residual_h_relearned : float or None
        Threshold for a detector whose reference was relearned from little data (after a
        retrain the supervisor primes a fresh detector with about a minute of the vessel as
        it is now, with the nominal data as a down-weighted prior: a reference model that is
        less certain, whose innovations are larger where the vessel later goes), one for
        every channel (``residual_weights`` do not apply to it); ``None``: ``residual_h``. Set by the supervisor's calibration
        (:func:`~c3d_asv.control.supervisor.calibrated_detector`).
    residual_h_provisional : float or None
        Threshold of the provisional detector that watches the minute after a retrain, while
        the supervisor records the data of the relearned reference: its reference is the
        excitation's data alone (about 15 s, with the nominal data as a down-weighted prior),
        one threshold for every channel; ``None``: no detector watches that minute. Set by
        the supervisor's calibration like ``residual_h_relearned``.
    gap : int
        Samples a pair waits before it joins the reference (so that a change is not
        learnt before it can be detected), also applied to the innovation variance.
    refit_every : int
        Updates between refits of the reference model (Cholesky of the Gram matrix).
    min_reference : int
        Reference pairs needed before the model is first fitted.
    min_variance : int
        Innovations needed in the variance estimate before an alarm may be raised.
    forgetting : float
        Exponential forgetting factor of the reference sums, in (0, 1] (1: grow forever).
    push_window_s : float
        Window of the observer's estimate of a push fixed in the world frame (a current, the
        mean wind, wave drift), s; 0 turns the estimate off. The reference model describes
        the hull over ground in the weather it was primed in; a current or a steadier wind
        adds an acceleration on surge and sway that turns with the vessel, which the test
        would otherwise take for a changed vessel. The observer carries an estimate of it,
        rotated each step by minus the heading change :math:`r\\,\\Delta t` (paper eq. (1)),
        corrected by the mean of the innovations since the observer started, then over the
        last ``push_window_s`` seconds: slow enough that an abrupt change of the vessel is
        not explained away before the CUSUM sees it. Used only for the vessel state
        (u, v, r) without ``lift``.
    residual_signatures : bool
        Add three channels to the residual test's decision (beyond the paper): the
        innovations projected on the signature of a fault, each as the observer would see
        it (filtered like an innovation, :math:`\\tilde s_{k+1} = (1 - g)\\tilde s_k + s_k`)
        and in units of the innovations' own spread,
        :math:`t = \\sum_i \\tilde s_i e_i / \\sigma_i^2 / \\sqrt{\\sum_i \\tilde s_i^2 / \\sigma_i^2}`,
        each with its own two-sided CUSUM. The signatures are the reference model's own
        prediction: the part due to the port thruster's inputs, the part due to the
        starboard one's (a motor that loses efficiency scales its part, whatever its sign),
        and the whole predicted change (a load scales the accelerations). A channel sum fed
        by a fault whose effect changes sign with the command (a random walk, station
        keeping) rises and falls; its projection rises. Used for a vessel state (u, v, r)
        with two inputs, without ``lift`` or ``input_map``; the calibration gives each its
        own threshold (``residual_weights`` of length n + 3).
    sample_dt_s : float
        Period between updates, s (set by :func:`~c3d_asv.detection.calibrate` from the
        streams' ``dt``); turns the yaw rate into the heading change of one step.
    leverage_gate : float
        Residual test (beyond the paper): a transition whose regressor :math:`z_k` has a
        leverage on the reference above ``leverage_gate`` times the reference samples' mean,
        :math:`z_k^T (S_{zz} + \\lambda I)^{-1} z_k \\, N / D > ` ``leverage_gate`` (:math:`S_{zz}`
        the reference's Gram matrix of N pairs, D features; the Cholesky factor of the refit),
        adds nothing to the CUSUMs: the reference model extrapolates there, and its error is
        no evidence of a change (``math.inf``: every sample counts). Holding station, a
        re-approach that spins the hull at the yaw-rate limit with a thruster at full astern
        (rare in the random walk the reference learned from) drove the statistic to the
        threshold. The cost: a change that takes the vessel where the reference has no data
        is not seen by this test while it stays there (the tracking-error test still watches).
        Measured with 5 against ``inf`` (seeds 0-9): the thirteen held-out files drew 3 false
        alarms against 13 (``long_transit`` 7 -> 0, ``heavy_forward_load`` 4 -> 2,
        ``cross_current_motor`` 2 -> 1), C3D 13.81 -> 13.76 m summed, the delays the same but
        ``far_goal_waves`` (6.2 -> 7.9 s); the study the same within the noise (C3D 5.87 ->
        5.90 m summed, delays 2.07 / 1.90 / 0.73 -> 2.05 / 1.91 / 0.75 s, ``real_motor`` 16.0
        s with 1 missed -> 13.7 s with 2 missed, no false alarm either way); ``c3d bench
        detection`` the same delays, 10.2 -> 11.0 us per update, and while holding station the
        motor loss seen in 11 of 20 runs (7 of 20); C3D on the tuning problems (seeds
        1000-1031, nominal / changed / launch-changed, summed objective m + rad over the
        paper's window / last 60 s) 4.443 / 4.183 -> 4.463 / 4.234, no false alarm either way,
        the 32 changes seen 1.0 s after them (median) either way. Regression diagnostics flag
        a leverage above 2-3 times the mean; 5 flags only clear extrapolation. Compared on the
        study's tests with ``lag_history = 0.4`` (whose calmer loop has lower thresholds): its
        false alarm in ``nominal`` went away with 5 and with 2, where ``motor``'s delay rose
        from 2.3 to 8.3 s; with 10 nothing changed.
    lift : callable or None
        Optional Koopman lifting :math:`g(\\nu)`, mapping a ``(n_state,)`` array to a
        ``(n_lift,)`` array; the window and residual regressions then run on the lifted
        state (the paper's suggested variant). Not compared in equality.
    input_map : callable or None
        Optional map from a command ``(n_input,)`` to input features (e.g. the thrust curve
        of the vessel, N), replacing ``phi`` in the residual test. Not compared in equality.

    Examples
    --------
    >>> from c3d_asv.detection import DetectorParams
    >>> DetectorParams(n1=10, w=40).n1
    10
    """

    n1: int = 12
    lam: float = 1e-2
    w: int = 40
    c1: float = 2.0
    persistence: int = 1
    rule: str = "cusum"
    cusum_drift: float = 0.5
    cusum_h: float = 6.0
    n2: int = 10
    c2: float = 0.15
    input_delay_steps: int = 0
    min_history: int | None = None
    state_scale: tuple[float, ...] | None = None
    input_scale: tuple[float, ...] | None = None
    n_state: int = 3
    n_input: int = 2
    tests: tuple[str, ...] = ("residual", "tracking")
    residual_lags: int = 6
    residual_features: str = "poly"
    residual_lam: float = 1e-3
    observer_gain: float = 0.3
    residual_drift: float = 1.0
    residual_h: float = 12.0
    residual_h_relearned: float | None = None
    residual_h_provisional: float | None = None
    residual_weights: tuple[float, ...] | None = None
    gap: int = 50
    refit_every: int = 50
    min_reference: int = 300
    min_variance: int = 100
    forgetting: float = 1.0
    push_window_s: float = 10.0
    residual_signatures: bool = True
    sample_dt_s: float = 0.1
    leverage_gate: float = 5.0
    lift: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False)
    input_map: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        _int("n1", self.n1, 2)
        _num("lam", self.lam, 0.0, strict=True)
        _int("w", self.w, 1)
        _num("c1", self.c1, 0.0, strict=True, hi=math.inf)
        _int("persistence", self.persistence, 1)
        if self.rule not in RULES:
            raise DetectorInputError(f"detector.rule: must be one of {', '.join(RULES)}; got {self.rule!r}")
        _num("cusum_drift", self.cusum_drift, 0.0, strict=False)
        _num("cusum_h", self.cusum_h, 0.0, strict=True, hi=math.inf)
        _int("n2", self.n2, 1)
        _num("c2", self.c2, 0.0, strict=True, hi=math.inf)
        _int("input_delay_steps", self.input_delay_steps, 0)
        if self.min_history is not None:
            _int("min_history", self.min_history, 1)
        _int("n_state", self.n_state, 1)
        _int("n_input", self.n_input, 1)
        object.__setattr__(self, "state_scale", _scale("state_scale", self.state_scale))
        object.__setattr__(self, "input_scale", _scale("input_scale", self.input_scale))
        object.__setattr__(self, "residual_weights", _scale("residual_weights", self.residual_weights))
        n_w = (self.n_state,) + ((self.n_state + N_SIGNATURES,) if self.residual_signatures else ())
        if self.lift is None and self.residual_weights is not None and len(self.residual_weights) not in n_w:
            raise DetectorInputError(
                f"detector.residual_weights: expected {' or '.join(map(str, n_w))} values, got {len(self.residual_weights)}"
            )
        if self.input_scale is not None and len(self.input_scale) != self.n_input:
            raise DetectorInputError(
                f"detector.input_scale: expected {self.n_input} values, got {len(self.input_scale)}"
            )
        if self.lift is None and self.state_scale is not None and len(self.state_scale) != self.n_state:
            raise DetectorInputError(
                f"detector.state_scale: expected {self.n_state} values, got {len(self.state_scale)}"
            )
        if self.lift is not None and not callable(self.lift):
            raise DetectorInputError("detector.lift: must be callable or None")
        if self.lift is None and self.n1 - 1 < self.n_state + self.n_input:
            raise DetectorInputError(
                f"detector.n1: each window holds n1 - 1 pairs and must determine the "
                f"{self.n_state + self.n_input} regressors (full row rank), so n1 >= "
                f"{self.n_state + self.n_input + 1}; got {self.n1}"
            )
        if self.input_map is not None and not callable(self.input_map):
            raise DetectorInputError("detector.input_map: must be callable or None")
        tests = tuple(self.tests) if isinstance(self.tests, (tuple, list)) else None
        if not tests or any(t not in TESTS for t in tests) or len(set(tests)) != len(tests):
            raise DetectorInputError(
                f"detector.tests: must be a non-empty selection of {', '.join(TESTS)}; got {self.tests!r}"
            )
        object.__setattr__(self, "tests", tests)
        _int("residual_lags", self.residual_lags, 1)
        if self.residual_features not in FEATURES:
            raise DetectorInputError(
                f"detector.residual_features: must be one of {', '.join(FEATURES)}; got {self.residual_features!r}"
            )
        _num("residual_lam", self.residual_lam, 0.0, strict=True)
        _num("observer_gain", self.observer_gain, 0.0, strict=True, hi=1.0)
        _num("residual_drift", self.residual_drift, 0.0, strict=False)
        _num("residual_h", self.residual_h, 0.0, strict=True, hi=math.inf)
        for name in ("residual_h_relearned", "residual_h_provisional"):
            if getattr(self, name) is not None:
                _num(name, getattr(self, name), 0.0, strict=True, hi=math.inf)
        _int("gap", self.gap, 1)
        _int("refit_every", self.refit_every, 1)
        _int("min_reference", self.min_reference, 1)
        _int("min_variance", self.min_variance, 1)
        _num("forgetting", self.forgetting, 0.0, strict=True, hi=1.0)
        _num("push_window_s", self.push_window_s, 0.0, strict=False, hi=1e6)
        if not isinstance(self.residual_signatures, (bool, np.bool_)):
            raise DetectorInputError(
                f"detector.residual_signatures: must be true or false, got {self.residual_signatures!r}")
        _num("sample_dt_s", self.sample_dt_s, 0.0, strict=True, hi=60.0)
        _num("leverage_gate", self.leverage_gate, 0.0, strict=True, hi=math.inf)

    @classmethod
    def paper(cls) -> "DetectorParams":
        """The paper's detector as written: window test with :math:`\\rho_k \\ge c_1 = 2`
        (no persistence) OR the tracking-error test; change fields with
        :func:`dataclasses.replace`."""
        return cls(tests=("theta", "tracking"), rule="ratio", c1=2.0, persistence=1)

    @property
    def history_needed(self) -> int:
        """Number of :math:`p` values before an alarm may be raised."""
        return self.w if self.min_history is None else self.min_history

    @property
    def warmup_samples(self) -> int:
        """Updates after a reset before the parameter test can alarm (delay, windows, history)."""
        return self.input_delay_steps + 2 * (self.n1 - 1) + self.history_needed

    def to_dict(self) -> dict:
        """JSON-serialisable settings (callables reported only as present or not)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("lift", "input_map")}
        for k in ("state_scale", "input_scale", "tests", "residual_weights"):
            if out[k] is not None:
                out[k] = list(out[k])
        for k in ("c2", "cusum_h", "residual_h", "c1", "residual_h_relearned", "residual_h_provisional"):
            if out[k] is not None and math.isinf(out[k]):
                out[k] = "inf"
        out["lift"] = self.lift is not None
        out["input_map"] = self.input_map is not None
        return out

    @classmethod
    def from_dict(cls, data: dict, *, lift: Callable | None = None,
                  input_map: Callable | None = None) -> "DetectorParams":
        """Inverse of :meth:`to_dict` (``"inf"`` strings and lists accepted; callables given
        separately). Unknown keys raise :class:`~c3d_asv.errors.DetectorInputError`."""
        if not isinstance(data, dict):
            raise DetectorInputError(f"detector: expected a mapping, got {type(data).__name__}")
        known = set(cls.__dataclass_fields__) - {"lift", "input_map"}
        values = {}
        for key, value in data.items():
            if key in ("lift", "input_map"):
                continue
            if key not in known:
                raise DetectorInputError(f"detector.{key}: unknown setting; allowed: {', '.join(sorted(known))}")
            if value == "inf":
                value = math.inf
            if key in ("tests", "state_scale", "input_scale", "residual_weights") and isinstance(value, list):
                value = tuple(value)
            values[key] = value
        return cls(**values, lift=lift, input_map=input_map)
