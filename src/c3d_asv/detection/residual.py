"""The model-residual change test: a growing reference model, a low-gain observer, CUSUM.

Why a second parameter test. The paper's window test compares two ridge estimates from
:math:`N_1 - 1` samples each. With a random-walk excitation held for 1 s at a 10 Hz control
rate, a window of one to a few seconds sees one or two input levels, so the input columns of
:math:`\\Theta` are barely identifiable, and :math:`\\hat\\Theta^{ref}_k, \\hat\\Theta^{test}_k`
wander far more under noise than a 20 % thrust loss moves them (measured in the detection
benchmark). This test keeps the paper's idea (estimate the model on a reference window by
ridge regression; test whether recent data still follow it) but

1. fits the reference on *all* data older than ``gap`` samples (running sums
   :math:`\\sum z z^T, \\sum x z^T`, each pair added once by a rank-one update; optional
   exponential forgetting), with features that a 3-DOF vessel needs: delayed inputs
   :math:`a_{k-d}, \\dots, a_{k-d-J+1}` (transport delay and thrust lag), an asymmetric
   polynomial thrust map, quadratic damping and Coriolis products;
2. runs that model as a low-gain observer
   :math:`\\hat x^-_{k+1} = \\hat x_k + \\Theta^T z(\\hat x_k, a),\\;
   e_{k+1} = x_{k+1} - \\hat x^-_{k+1},\\; \\hat x_{k+1} = \\hat x^-_{k+1} + g e_{k+1}`,
   so that a changed plant shows as a growing, persistent innovation (a one-step residual
   is dominated by the sensor noise of two consecutive samples; the observer accumulates
   the model error over about :math:`1/g` samples). For a vessel the prediction adds an
   estimate :math:`\\hat b_k` of a push fixed in the world frame (current, mean wind, wave
   drift) on surge and sway, turned into the next body frame by the heading change
   :math:`r_{k+1} \\Delta t` and corrected by
   :math:`\\hat b \\leftarrow R(-r\\Delta t)\\hat b + g\\,w_k e` with
   :math:`w_k = \\max(1/k, \\Delta t / T_b)` (``push_window_s`` :math:`= T_b`): the mean
   evidence since the observer started, then a window of :math:`T_b`. Pairs join the
   reference with the push removed;
3. decides with a two-sided CUSUM per channel on the innovations standardised by their
   own RMS (measured ``gap`` samples late):
   :math:`S^\\pm_i \\leftarrow \\max(0, S^\\pm_i \\pm e_i/\\sigma_i - \\kappa)`, alarm at
   :math:`\\max S \\ge h`. The threshold :math:`h` sets the false-alarm rate; see
   :func:`~c3d_asv.detection.calibrate`. For a vessel (``residual_signatures``, beyond the
   paper) three more CUSUMs run on the innovations projected on fault signatures taken
   from the reference model's own prediction: the port thruster's part, the starboard
   one's, and the whole predicted change (a lost motor scales its part, a load the whole),
   each filtered as the observer filters a model error. A motor loss under commands that
   change sign moves a channel's innovation up and down; its projection on that motor's
   part keeps one sign.

Extrapolation (``leverage_gate``, beyond the paper). A transition whose regressor :math:`z_k`
lies far from every reference pair, :math:`z_k^T (S_{zz} + \\lambda I)^{-1} z_k` above
``leverage_gate`` times the reference pairs' mean ``D / N``, adds nothing to the CUSUMs (they
hold): the reference model extrapolates there, and a large innovation says more about the
model than about the vessel. The leverage costs one forward substitution with the Cholesky
factor of the last refit.

Broken streams and outliers (sensor faults). The observer and the delay line assume that
each update continues the previous one. An update whose ``nu_k`` is not the previous
update's ``nu_next`` (the caller skipped samples, e.g. during a sensor dropout) starts a new
stream: delay line, observer and CUSUM restart (the reference model is kept), exactly as
between the streams of :meth:`ResidualChangeDetector.prime`. A single sample that is
both surprising (standardised innovation above :data:`OUTLIER_SIGMA` on some channel) and a
jump no reference transition came near (a one-step change of the state above
:data:`OUTLIER_STEP` times its RMS over the reference pairs) is taken as a measurement
outlier, not a change of the plant: a change of thrust or mass changes the acceleration, not
the velocity itself, so the steps stay in their usual range (on the simulator's changed
vessels the innovations stay below 8 standard deviations, while one 1 m/s surge outlier
gives about 70 and a step about 25 times the RMS). Such a sample raises no alarm, the
stream restarts, and the pair never joins the reference. A second one within two warm-up
lengths of the first is processed normally, so a persistent error still raises the alarm.

Cost per update: one rank-one update of a :math:`D \\times D` Gram matrix (lower triangle),
one :math:`n \\times D` product, and every ``refit_every`` updates a Cholesky solve;
nothing depends on how many samples the reference holds.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from c3d_asv.detection import _residual_kernels as rk
from c3d_asv.detection.parameter import _as_vector, check_vector
from c3d_asv.detection._packed import PackedStateCopy
from c3d_asv.detection.params import N_SIGNATURES, DetectorParams
from c3d_asv.errors import DegenerateDataError, DetectorInputError

__all__ = ["ResidualChangeDetector", "OUTLIER_SIGMA", "OUTLIER_STEP"]

#: Standardised innovation above which a single sample may be a measurement outlier.
OUTLIER_SIGMA = 20.0
#: One-step state change, in RMS steps of the reference pairs, above which it may be one.
OUTLIER_STEP = 10.0


class ResidualChangeDetector(PackedStateCopy):
    """Online test: do recent transitions still follow the reference model?

    Parameters
    ----------
    params : DetectorParams
        Fields ``residual_*``, ``observer_gain``, ``gap``, ``refit_every``,
        ``min_reference``, ``min_variance``, ``forgetting``, ``input_delay_steps``,
        ``state_scale``, ``input_scale``, ``n_state``, ``n_input``, ``lift`` and
        ``input_map`` are used.

    Notes
    -----
    Without :meth:`prime`, the detector learns its reference from the stream itself and can
    alarm after about ``min_reference + gap + min_variance`` updates. :meth:`prime` with
    recorded nominal data (e.g. the data the Koopman model was trained on) makes it ready
    from the first updates of a stream.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.detection import DetectorParams, ResidualChangeDetector
    >>> rng = np.random.default_rng(0)
    >>> def run(gain, n):
    ...     x, xs = np.zeros(1), [np.zeros(1)]
    ...     a = rng.uniform(-1, 1, size=(n, 1))
    ...     for k in range(n):
    ...         x = 0.9 * x + gain * a[k]
    ...         xs.append(x + 0.01 * rng.normal(size=1))
    ...     return np.array(xs), a
    >>> p = DetectorParams(n_state=1, n_input=1, residual_lags=1, residual_features="linear",
    ...                    residual_h=8.0, tests=("residual",))
    >>> det = ResidualChangeDetector(p)
    >>> det.prime([run(0.5, 2000)])
    >>> nu, a = run(0.6, 50)
    >>> hits = [k for k in range(50) if det.update(nu[k], a[k], nu[k + 1]).drift_detected]
    >>> 0 < len(hits) and hits[0] < 20
    True
    """

    def __init__(self, params: DetectorParams | None = None) -> None:
        self._params = DetectorParams() if params is None else params
        if not isinstance(self._params, DetectorParams):
            raise DetectorInputError(f"params: expected DetectorParams, got {type(params).__name__}")
        self._allocated = False
        self._out = np.array([0.0, 0.0, 0.0])
        self._lift_key: list[float] | None = None  # the last lifted sample, bit for bit
        self._lift_val: np.ndarray | None = None
        self._phi_dummy = np.zeros(1)
        self._n_updates = 0
        if self._params.lift is None and self._params.input_map is None:
            self._allocate(self._params.n_state, rk.n_input_features(
                self._params.n_input, self._params.residual_features == "poly"))

    # ------------------------------------------------------------------ state
    def _allocate(self, n: int, q: int) -> None:
        p = self._params
        m = p.n_input
        poly = p.residual_features == "poly"
        dz = rk.n_state_features(n, poly) + p.residual_lags * q
        ms = self._n_signatures(n, m)
        layout, size = rk.residual_layout(n, m, q, p.residual_lags, p.input_delay_steps, p.gap, dz, ms)
        self._fs = np.zeros(size)
        self._views = {}
        for name, (off, shape) in layout.items():
            cnt = int(np.prod(shape))
            self._views[name] = self._fs[off:off + cnt].reshape(shape)
        self._ints = np.zeros(rk.I_OFF + len(rk._FIELDS), dtype=np.int64)
        cfg = self._ints
        cfg[rk.C_N], cfg[rk.C_M], cfg[rk.C_Q] = n, m, q
        cfg[rk.C_J], cfg[rk.C_D], cfg[rk.C_G] = p.residual_lags, p.input_delay_steps, p.gap
        cfg[rk.C_R], cfg[rk.C_MINREF], cfg[rk.C_MINVAR] = p.refit_every, p.min_reference, p.min_variance
        cfg[rk.C_SFEAT] = 1 if poly else 0
        cfg[rk.C_UFEAT] = 1 if (poly and p.input_map is None) else 0
        cfg[rk.C_DZ] = dz
        for i, name in enumerate(rk._FIELDS):
            cfg[rk.I_OFF + i] = layout[name][0]
        if p.residual_weights is not None and len(p.residual_weights) not in (n, n + ms):
            raise DetectorInputError(
                f"detector.residual_weights: expected {n} values (regression state size)"
                + (f" or {n + ms} (with the fault signatures)" if ms else "")
                + f", got {len(p.residual_weights)}"
            )
        weights = tuple(p.residual_weights) if p.residual_weights is not None else ()
        weights = weights + (1.0,) * (n + ms - len(weights))
        # in the order of rk.F_LAM .. rk.F_W (the weights) and then rk.G_PUSH .. rk.G_SIG_W
        self._cfg = np.array([p.residual_lam, p.observer_gain, p.residual_drift, p.residual_h,
                              p.forgetting, OUTLIER_SIGMA, OUTLIER_STEP, *weights[:n],
                              self._push_rate(n), p.sample_dt_s, float(ms), p.leverage_gate, *weights[n:]],
                             dtype=np.float64)
        assert self._cfg.shape[0] == rk.F_W + n + rk.G_SIG_W + ms
        if p.state_scale is not None and len(p.state_scale) != n:
            raise DetectorInputError(
                f"detector.state_scale: expected {n} values (regression state size), got {len(p.state_scale)}"
            )
        self._n, self._q, self._dz = n, q, dz
        self._out = self._views["out"]
        self._allocated = True
        self.reset()

    def mute_signatures(self) -> None:
        """Let the fault signatures' sums run without deciding (their weights set to 0).

        For a stream whose steps between two velocity samples are filled in by interpolation
        (a sensor slower than the updates): within a sensor period the filled-in steps do not
        follow the commands, and the projections on the thrusters' parts take that for a
        fault (on the simulator, a 2.5 Hz velocity at a 10 Hz loop alarmed 8 s into a run of
        the unchanged vessel). The velocity channels decide as before.
        """
        if self._allocated:
            n = self._n
            ms = int(self._cfg[rk.F_W + n + rk.G_MS])
            first = rk.F_W + n + rk.G_SIG_W
            self._cfg[first:first + ms] = 0.0

    def _n_signatures(self, n: int, m: int) -> int:
        """Fault signatures of the decision: 3 (port input, starboard input, inertia) for a
        vessel state (u, v, r) driven by two thrusters without ``lift`` or ``input_map``."""
        p = self._params
        if not p.residual_signatures or n != 3 or m != 2 or p.lift is not None or p.input_map is not None:
            return 0
        return N_SIGNATURES

    def _push_rate(self, n: int) -> float:
        """1 / the push estimate's window in samples; 0 without a vessel state (u, v, r)."""
        p = self._params
        if p.push_window_s <= 0.0 or p.lift is not None or n != 3:
            return 0.0
        return min(1.0, p.sample_dt_s / p.push_window_s)

    def reset(self) -> None:
        """Forget everything: reference model, variance, observer, CUSUM, delay line."""
        self._n_updates = 0
        self._lift_key = None
        self._lift_val = None
        if not self._allocated:
            return
        p = self._params
        self._fs.fill(0.0)
        self._views["sx"][:] = 1.0 if p.state_scale is None else np.asarray(p.state_scale)
        self._views["su"][:] = 1.0 if p.input_scale is None else np.asarray(p.input_scale)
        self._ints[rk.K_INPUTS:rk.K_SETTLE + 1] = 0
        self._ints[rk.K_PREV] = 0
        self._ints[rk.K_SETTLE] = int(np.ceil(3.0 / p.observer_gain))
        self._ints[rk.K_HASLAST] = 0
        self._ints[rk.K_STEPN] = 0
        self._ints[rk.K_SINCEOUT] = 1 << 40
        self._ints[rk.C_OUTLIM] = 2 * (p.input_delay_steps + p.residual_lags + int(self._ints[rk.K_SETTLE]) + 1)
        self._ints[rk.C_MODE] = 0

    def _restart_stream(self) -> None:
        """Start a new, unconnected stream: delay line, gaps, observer and CUSUM restart."""
        if not self._allocated:
            return
        self._ints[rk.K_HASLAST] = 0
        self._ints[rk.K_INPUTS] = 0
        self._ints[rk.K_GAPP] = 0
        self._ints[rk.K_GAPE] = 0
        self._ints[rk.K_OBS] = 0
        self._ints[rk.K_AGE] = 0
        self._ints[rk.K_PREV] = 0
        self._views["cus"][:] = 0.0
        self._lift_key = None
        self._lift_val = None

    # ------------------------------------------------------------------ helpers
    def _lift(self, nu: np.ndarray) -> np.ndarray:
        if self._lift_key is not None and nu.tolist() == self._lift_key:  # (NaN never equal)
            return self._lift_val  # type: ignore[return-value]
        g = np.asarray(self._params.lift(nu.copy()), dtype=np.float64).reshape(-1)  # type: ignore[misc]
        if g.size == 0 or not np.all(np.isfinite(g)):
            raise DetectorInputError("lift: returned an empty or non-finite lifted state")
        return g

    def _phi(self, a: np.ndarray) -> np.ndarray:
        raw = self._params.input_map(a.copy())  # type: ignore[misc]
        phi = np.asarray(raw, dtype=np.float64).reshape(-1)
        if phi.size == 0 or not np.all(np.isfinite(phi)):
            raise DetectorInputError("input_map: returned an empty or non-finite feature vector")
        return phi

    def _step(self, nu_k, a_k, nu_next, mode: int) -> None:
        p = self._params
        s_k = _as_vector("nu_k", nu_k, p.n_state)
        a = _as_vector("a_k", a_k, p.n_input)
        s_n = _as_vector("nu_next", nu_next, p.n_state)
        if p.lift is None and p.input_map is None:  # the plain state and inputs
            phi, use_phi = self._phi_dummy, False
        else:
            s_k, s_n, phi, use_phi = self._custom_features(s_k, a, s_n)
        if not self._allocated:
            q = phi.size if use_phi else rk.n_input_features(p.n_input, p.residual_features == "poly")
            self._allocate(s_k.size, q)
        if s_k.size != self._n or (use_phi and phi.size != self._q):
            raise DetectorInputError("lift/input_map: output size changed between calls")
        self._ints[rk.C_MODE] = mode
        rk.residual_update(s_k, a, s_n, phi, use_phi, self._fs, self._ints, self._cfg)
        if self._out[2] < 0.0:
            self._raise_kernel_error(s_k, a, s_n)

    def _custom_features(self, s_k: np.ndarray, a: np.ndarray, s_n: np.ndarray):
        """``(g_k, g_n, phi, use_phi)`` of a detector with its own ``lift`` / ``input_map``."""
        p = self._params
        for name, v in (("nu_k", s_k), ("a_k", a), ("nu_next", s_n)):
            check_vector(name, v, v.shape[0])
        if p.lift is not None:
            g_k = self._lift(s_k)
            g_n = self._lift(s_n)
            self._lift_key, self._lift_val = s_n.tolist(), g_n
            s_k, s_n = g_k, g_n
        if p.input_map is not None:
            return s_k, s_n, self._phi(a), True
        return s_k, s_n, self._phi_dummy, False

    def _raise_kernel_error(self, s_k: np.ndarray, a: np.ndarray, s_n: np.ndarray) -> None:
        """Raise the error the kernel reported (status -2: non-finite data; -1: degenerate Gram)."""
        if self._out[2] == -2.0:
            for name, v in (("nu_k", s_k), ("a_k", a), ("nu_next", s_n)):
                check_vector(name, v, v.shape[0])
        raise DegenerateDataError("detector: reference Gram matrix is not positive definite; increase residual_lam")

    # ------------------------------------------------------------------ public
    def update(self, nu_k, a_k, nu_next, tracking_error: float = 0.0) -> "ResidualChangeDetector":
        """Add the transition ``nu_k --a_k--> nu_next`` (``tracking_error`` is ignored).

        Parameters
        ----------
        nu_k, nu_next : array_like, shape (n_state,)
            Measured state at steps k and k+1 (u m/s, v m/s, r rad/s for a vessel).
        a_k : array_like, shape (n_input,)
            Command at step k.
        tracking_error : float
            Unused (shared signature).

        Returns
        -------
        ResidualChangeDetector
            ``self``.
        """
        self._step(nu_k, a_k, nu_next, 0)
        self._n_updates += 1
        return self

    def prime(self, streams: Iterable[tuple[np.ndarray, np.ndarray]]) -> None:
        """Learn the reference model and innovation scale from recorded nominal streams.

        Each stream is ``(nu, a)`` with ``nu`` of shape ``(T + 1, n_state)`` and ``a`` of
        shape ``(T, n_input)`` (``a[k]`` applied between ``nu[k]`` and ``nu[k + 1]``).
        Streams are not joined to each other or to later updates. Priming adds to what the
        detector already knows; call :meth:`reset` first to start over.

        Raises
        ------
        DetectorInputError
            Malformed streams.
        DegenerateDataError
            Too little or too poorly excited data for the reference model.
        """
        data = [_check_stream(i, s, self._params) for i, s in enumerate(streams)]
        if not data:
            raise DetectorInputError("prime: needs at least one stream")
        for mode in (1, 2):
            for nu, a in data:
                self._restart_stream()
                for k in range(a.shape[0]):
                    self._step(nu[k], a[k], nu[k + 1], mode)
            if mode == 1:
                if not rk.residual_refit(self._fs, self._ints, self._cfg):
                    raise DegenerateDataError("prime: reference Gram matrix is not positive definite")
        self._restart_stream()
        self._ints[rk.C_MODE] = 0
        self._out[:] = 0.0

    def discount_reference(self, *, weight: float) -> None:
        """Scale the reference sums by ``weight`` and forget the innovation scale.

        Used before priming with data of a changed vessel: the earlier data then count as
        ``weight`` times their number of samples in the reference regression (a prior that
        fills what the new data do not determine), while the innovation scale and the
        observer are learnt again from the new data alone (:meth:`prime` after this).

        Parameters
        ----------
        weight : float
            Factor in [0, 1] on the reference sums (0: forget the reference entirely).
        """
        w = float(weight)
        if not (0.0 <= w <= 1.0):
            raise DetectorInputError(f"weight: must be in [0, 1], got {weight!r}")
        if not self._allocated:
            return
        self._views["szz"][:] *= w
        self._views["sxz"][:] *= w
        self._ints[rk.K_REF] = int(round(w * int(self._ints[rk.K_REF])))
        self._views["esum"][:] = 0.0
        self._ints[rk.K_VAR] = 0
        self._restart_stream()

    # ------------------------------------------------------------------ read-only state
    @property
    def params(self) -> DetectorParams:
        """The settings."""
        return self._params

    @property
    def drift_detected(self) -> bool:
        """Whether the last update raised an alarm."""
        return bool(self._out[1] > 0.5)

    @property
    def channel_statistics(self) -> np.ndarray:
        """Each channel's CUSUM :math:`\\max(S^+_i, S^-_i)` without its weight: the state's
        channels, then the fault signatures' (a copy; empty before the first update)."""
        if not self._allocated:
            return np.zeros(0)
        cus = self._views["cus"]
        half = cus.shape[0] // 2
        return np.maximum(cus[:half], cus[half:])

    @property
    def statistic(self) -> float:
        """Largest of the per-channel CUSUMs :math:`w_i S^\\pm_i` (standard deviations)."""
        return float(self._out[0])

    @property
    def decision_statistic(self) -> float:
        """Same as :attr:`statistic` (compared with :attr:`threshold`)."""
        return float(self._out[0])

    @property
    def threshold(self) -> float:
        """``residual_h``."""
        return self._params.residual_h

    @property
    def innovation(self) -> np.ndarray:
        """Last standardised innovations :math:`e_i / \\sigma_i` (NaN when not warm)."""
        if not self._allocated:
            return np.full(self._params.n_state, np.nan)
        return self._out[3:].copy()

    @property
    def warmed_up(self) -> bool:
        """Whether the last update could have raised an alarm."""
        return bool(self._out[2] > 0.5)

    @property
    def reference_size(self) -> int:
        """Number of pairs in the reference model."""
        return int(self._ints[rk.K_REF]) if self._allocated else 0

    @property
    def theta(self) -> np.ndarray:
        """Copy of the reference model :math:`\\Theta^T`, shape ``(n, D)`` on scaled data."""
        if not self._allocated:
            raise DetectorInputError("theta: no data yet")
        return self._views["theta"].copy()

    @property
    def n_updates(self) -> int:
        """Updates since the last reset (priming excluded)."""
        return self._n_updates

    def __repr__(self) -> str:
        return f"ResidualChangeDetector({self._params!r})"


def _check_stream(i: int, stream: object, params: DetectorParams) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(stream, Sequence) or len(stream) != 2:
        raise DetectorInputError(f"stream {i}: expected a pair (nu, a)")
    try:
        nu = np.asarray(stream[0], dtype=np.float64)
        a = np.asarray(stream[1], dtype=np.float64)
    except (TypeError, ValueError):
        raise DetectorInputError(f"stream {i}: nu and a must be numeric arrays") from None
    if a.ndim != 2 or a.shape[1] != params.n_input:
        raise DetectorInputError(f"stream {i}: a must have shape (T, {params.n_input}), got {a.shape}")
    if nu.shape != (a.shape[0] + 1, params.n_state):
        raise DetectorInputError(
            f"stream {i}: nu must have shape ({a.shape[0] + 1}, {params.n_state}), got {nu.shape}"
        )
    if not (np.all(np.isfinite(nu)) and np.all(np.isfinite(a))):
        raise DetectorInputError(f"stream {i}: contains NaN or inf")
    return nu, a
