"""The parameter-estimation change test (paper section II.B.2, after Xin et al.).

Two sliding windows of regression pairs :math:`(\\xi_j, \\nu_{j+1})`, with
:math:`\\xi_j = [\\nu_j; a_j]`, give two ridge estimates of the one-step linear model
:math:`\\nu_{j+1} \\approx \\Theta \\xi_j`. Their Frobenius distance :math:`p_k` rises when the
dynamics change. Both windows are kept as running sums :math:`Z Z^T` and :math:`X Z^T`,
updated and downdated by rank-one terms, so an update costs :math:`O((n+m)^3)` and nothing
proportional to the window length.
"""

from __future__ import annotations

import math

import numpy as np

from c3d_asv.detection import _kernels
from c3d_asv.detection._packed import PackedStateCopy
from c3d_asv.detection.params import DetectorParams
from c3d_asv.errors import DegenerateDataError, DetectorInputError

__all__ = ["ParameterChangeDetector", "check_vector", "check_scalar"]

_RULE_CODE = {"cusum": 0, "ratio": 1}


def check_vector(name: str, value: object, size: int) -> np.ndarray:
    """``value`` as a finite float64 array of shape ``(size,)``; DetectorInputError otherwise."""
    arr = _as_vector(name, value, size)
    if not math.isfinite(float(arr.sum())) or not np.all(np.isfinite(arr)):
        raise DetectorInputError(f"{name}: must be finite, got {arr.tolist()}")
    return arr


def _as_vector(name: str, value: object, size: int) -> np.ndarray:
    """Fast path: a float64 array of shape ``(size,)`` (finiteness is checked by the kernel)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DetectorInputError(f"{name}: expected {size} numbers, got {value!r}") from None
    if arr.shape != (size,):
        raise DetectorInputError(f"{name}: expected shape ({size},), got {arr.shape}")
    return arr


def check_scalar(name: str, value: object) -> float:
    """``value`` as a finite, non-negative float; DetectorInputError otherwise."""
    if isinstance(value, (bool, np.bool_)):
        raise DetectorInputError(f"{name}: must be a number, got {value!r}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise DetectorInputError(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise DetectorInputError(f"{name}: must be finite and >= 0, got {value!r}")
    return v


class ParameterChangeDetector(PackedStateCopy):
    """Sliding-window ridge-regression change test with a false-alarm-controlled decision rule.

    At every update the pair :math:`(\\xi_k, \\nu_{k+1})` enters the test window; the
    reference window holds the :math:`N_1 - 1` pairs that ended :math:`N_1` samples ago
    (the paper's :math:`X^{ref}_k, Z^{ref}_k, X^{test}_k, Z^{test}_k`). Once both are full,

    .. math::

        \\hat\\Theta = X Z^T (Z Z^T + \\lambda I)^{-1},\\quad
        p_k = \\|\\hat\\Theta^{ref}_k - \\hat\\Theta^{test}_k\\|_F,\\quad
        \\rho_k = p_k / \\bar p_k

    and the decision rule of :class:`DetectorParams` (``"cusum"`` or ``"ratio"``) decides.

    Parameters
    ----------
    params : DetectorParams
        Settings; fields ``n1, lam, w, c1, persistence, rule, cusum_drift, cusum_h,
        input_delay_steps, min_history, state_scale, input_scale, n_state, n_input, lift``
        are used.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.detection import DetectorParams, ParameterChangeDetector
    >>> rng = np.random.default_rng(0)
    >>> det = ParameterChangeDetector(DetectorParams(n1=8, w=20, n_state=1, n_input=1))
    >>> x = np.zeros(1)
    >>> alarms = []
    >>> for k in range(400):
    ...     a = rng.normal(size=1)
    ...     gain = 0.5 if k < 200 else 1.5
    ...     x_next = 0.8 * x + gain * a + 0.01 * rng.normal(size=1)
    ...     if det.update(x, a, x_next).drift_detected:
    ...         alarms.append(k)
    ...     x = x_next
    >>> alarms[0] >= 200
    True
    """

    def __init__(self, params: DetectorParams | None = None) -> None:
        self._params = DetectorParams() if params is None else params
        if not isinstance(self._params, DetectorParams):
            raise DetectorInputError(f"params: expected DetectorParams, got {type(params).__name__}")
        self._rule = _RULE_CODE[self._params.rule]
        self._allocated_dim = -1
        self._out = np.array([np.nan, np.nan, 0.0, 0.0, 0.0])
        self._lift_cache_key: list[float] | None = None  # the last lifted sample, bit for bit
        self._lift_cache_val: np.ndarray | None = None
        self.reset()

    # ------------------------------------------------------------------ state
    def _allocate(self, n: int) -> None:
        p = self._params
        m = p.n_input
        layout, size = _kernels.state_layout(n, m, p.n1, p.input_delay_steps, p.w)
        self._fs = np.zeros(size)
        views = {}
        for name, (off, shape) in layout.items():
            count = int(np.prod(shape))
            views[name] = self._fs[off:off + count].reshape(shape)
        self._views = views
        self._ints = np.zeros(_kernels.I_OFF + len(_kernels._FIELDS), dtype=np.int64)
        k = _kernels
        for slot, value in ((k.C_N, n), (k.C_M, m), (k.C_WIN, p.n1 - 1), (k.C_DELAY, p.input_delay_steps),
                            (k.C_RULE, self._rule), (k.C_PERSIST, p.persistence), (k.C_HISTORY, p.history_needed),
                            (k.C_W, p.w), (k.C_LENGTH, 2 * (p.n1 - 1) + 2)):
            self._ints[slot] = value
        for i, name in enumerate(_kernels._FIELDS):
            self._ints[_kernels.I_OFF + i] = layout[name][0]
        self._cfg = np.zeros(4)
        self._cfg[[k.F_LAM, k.F_C1, k.F_DRIFT, k.F_H]] = (p.lam, p.c1, p.cusum_drift, p.cusum_h)
        if p.state_scale is not None and len(p.state_scale) != n:
            raise DetectorInputError(
                f"detector.state_scale: expected {n} values (regression state size), "
                f"got {len(p.state_scale)}"
            )
        self._out = views["out"]
        self._allocated_dim = n
        self._clear()

    def _clear(self) -> None:
        p = self._params
        self._fs.fill(0.0)
        v = self._views
        v["sx"][:] = 1.0 if p.state_scale is None else np.asarray(p.state_scale)
        v["su"][:] = 1.0 if p.input_scale is None else np.asarray(p.input_scale)
        v["out"][:] = (np.nan, np.nan, 0.0, 0.0, 0.0)
        self._ints[_kernels.I_PAIRS:_kernels.I_OFF] = 0

    def reset(self) -> None:
        """Forget all samples (after a retrain): windows, moving average, CUSUM, delay line."""
        if self._allocated_dim > 0:
            self._clear()
        elif self._params.lift is None:
            self._allocate(self._params.n_state)
        self._n_updates = 0
        self._lift_cache_key = None
        self._lift_cache_val = None

    # ------------------------------------------------------------------ lifting
    def _lift(self, nu: np.ndarray) -> np.ndarray:
        key = self._lift_cache_key
        if key is not None and nu.tolist() == key:  # (NaN never equal)
            return self._lift_cache_val  # type: ignore[return-value]
        raw = self._params.lift(nu.copy())  # type: ignore[misc]
        g = np.asarray(raw, dtype=np.float64).reshape(-1)
        if g.size == 0 or not np.all(np.isfinite(g)):
            raise DetectorInputError("lift: returned an empty or non-finite lifted state")
        if self._allocated_dim < 0:
            self._allocate(g.size)
        elif g.size != self._allocated_dim:
            raise DetectorInputError(f"lift: returned {g.size} values, expected {self._allocated_dim}")
        return g

    # ------------------------------------------------------------------ update
    def update(self, nu_k, a_k, nu_next, tracking_error: float = 0.0) -> "ParameterChangeDetector":
        """Add the transition ``nu_k --a_k--> nu_next``; ``tracking_error`` is ignored here.

        Parameters
        ----------
        nu_k, nu_next : array_like, shape (n_state,)
            Measured state at steps k and k+1 (u m/s, v m/s, r rad/s for a vessel).
        a_k : array_like, shape (n_input,)
            Command applied at step k (dimensionless, in [-1, 1] for the WAM-V).
        tracking_error : float
            Unused (accepted so that all detectors share one signature).

        Returns
        -------
        ParameterChangeDetector
            ``self``; read :attr:`drift_detected` for this update's decision.

        Raises
        ------
        DetectorInputError
            Wrong shapes or non-finite values.
        DegenerateDataError
            The ridge systems lost positive definiteness (raise ``lam``).
        """
        p = self._params
        n_state = p.n_state
        s_k = _as_vector("nu_k", nu_k, n_state)
        a = _as_vector("a_k", a_k, p.n_input)
        s_n = _as_vector("nu_next", nu_next, n_state)
        if p.lift is not None:
            for name, v in (("nu_k", s_k), ("a_k", a), ("nu_next", s_n)):
                check_vector(name, v, v.shape[0])
            g_k = self._lift(s_k)
            g_n = self._lift(s_n)
            self._lift_cache_key = s_n.tolist()
            self._lift_cache_val = g_n
            s_k, s_n = g_k, g_n
        _kernels.param_update(s_k, a, s_n, self._fs, self._ints, self._cfg)
        status = self._out[4]
        if status < 0.0:
            if status == -2.0:
                for name, v in (("nu_k", s_k), ("a_k", a), ("nu_next", s_n)):
                    check_vector(name, v, v.shape[0])
            raise DegenerateDataError(
                "detector: window Gram matrix Z Z^T + lam I is not positive definite; increase lam"
            )
        self._n_updates += 1
        return self

    # ------------------------------------------------------------------ read-only state
    @property
    def params(self) -> DetectorParams:
        """The settings."""
        return self._params

    @property
    def drift_detected(self) -> bool:
        """Whether the last update raised an alarm."""
        return bool(self._out[3] > 0.5)

    @property
    def statistic(self) -> float:
        """:math:`p_k = \\|\\hat\\Theta^{ref}_k - \\hat\\Theta^{test}_k\\|_F` (NaN until the windows fill)."""
        return float(self._out[0])

    @property
    def ratio(self) -> float:
        """:math:`\\rho_k = p_k / \\bar p_k` (NaN until the windows fill)."""
        return float(self._out[1])

    @property
    def cusum(self) -> float:
        """CUSUM :math:`S_k` of the log-ratio (``rule="cusum"``), or the current run length of
        :math:`\\rho_k \\ge c_1` (``rule="ratio"``)."""
        return float(self._out[2])

    @property
    def decision_statistic(self) -> float:
        """The value compared with :attr:`threshold`: :math:`S_k` (cusum) or :math:`\\rho_k` (ratio)."""
        return self.cusum if self._rule == 0 else self.ratio

    @property
    def threshold(self) -> float:
        """:math:`h` (cusum) or :math:`c_1` (ratio)."""
        return self._params.cusum_h if self._rule == 0 else self._params.c1

    @property
    def warmed_up(self) -> bool:
        """Whether windows and moving-average history are full, so an alarm is possible."""
        return bool(self._out[4] > 0.5)

    @property
    def n_updates(self) -> int:
        """Updates since the last reset."""
        return self._n_updates

    @property
    def theta(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the last :math:`(\\hat\\Theta^{ref}_k, \\hat\\Theta^{test}_k)` on scaled data."""
        if self._allocated_dim < 0:
            raise DetectorInputError("theta: no data yet")
        return self._views["theta_ref"].copy(), self._views["theta_test"].copy()

    def __repr__(self) -> str:
        return f"ParameterChangeDetector({self._params!r})"
