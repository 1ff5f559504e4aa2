"""Thresholds for a target false-alarm rate, calibrated on nominal data.

The paper's ratio rule :math:`\\rho_k \\ge c_1` fixes the per-sample exceedance
probability only if :math:`p_k` were i.i.d. exponential (:math:`e^{-c_1}`, 13.5 % at
:math:`c_1 = 2`); real statistics are correlated over the window length and heavy-tailed
under nonlinearity, so no fixed constant gives a known rate per hour. :func:`calibrate`
instead measures each test's decision statistic on nominal streams and sets its threshold
from the distribution of block maxima:

1. The streams are split: the first part primes the residual test's reference model (as the
   data a model was trained on would), the rest is monitored with every threshold at
   infinity and the decision statistics are recorded (the reference keeps learning after
   its ``gap``, as it does online).
2. The warm part of each monitored stream is cut into blocks of ``block_s`` seconds; the
   block maxima :math:`M_j` are fitted with a Gumbel law by moments,
   :math:`\\beta = s_M \\sqrt 6 / \\pi`, :math:`\\mu = \\bar M - 0.5772 \\beta`.
3. A block holds an alarm with probability :math:`q = r \\cdot b / 3600` for the target rate
   :math:`r` per hour and block length :math:`b` s, so the threshold is the Gumbel quantile
   :math:`h = \\mu - \\beta \\ln(-\\ln(1 - q))`, and never below the largest observed block
   maximum times ``margin`` when fewer than one alarm is allowed on the monitored hours.

4. Per channel (``per_channel=True``, what the C3D supervisor uses): the residual test's
   channels (surge, sway, yaw rate of a vessel) wander differently under the weather, and
   with one threshold the channel that wanders most sets it for all. Each channel i then gets
   its own threshold :math:`h_i` by steps 2-3 at the rate ``target / n`` (the channels
   together keep the target by the union bound), stored as :math:`h = \\max_i h_i` and the
   weights :math:`w_i = h / h_i` of :attr:`DetectorParams.residual_weights`. Measured: on a
   3 m, 150 kg boat (two 150 N motors) the calibration runs' sway in a breeze reached a CUSUM
   of 127 where surge and yaw stayed below 20, and the single threshold (148) never saw a
   40 % motor loss (0 of 5 runs); per channel (surge 17, yaw 24) it was seen in 5 of 5. On
   the WAM-V 16 the channels are alike (thresholds 8.5 / 6.7 / 10.9 against one of 10.0) and
   the study's delays went from 2.36 / 2.15 / 0.88 s to 2.25 / 2.10 / 0.81 s.

Scales (``state_scale``, ``input_scale``) are set to the standard deviations of the
nominal data, so statistics are unit-free; optionally the input delay is chosen as the one
that minimises the reference model's one-step residual.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from c3d_asv.detection import _residual_kernels as rk
from c3d_asv.detection.parameter import ParameterChangeDetector
from c3d_asv.detection.params import DetectorParams
from c3d_asv.detection.residual import ResidualChangeDetector, _check_stream
from c3d_asv.detection.tracking import TrackingErrorDetector
from c3d_asv.errors import DetectorInputError

__all__ = ["NominalStream", "CalibrationReport", "TestCalibration", "calibrate",
           "calibration_report", "gumbel_threshold", "record_statistics", "threshold_for_rate"]

_EULER = 0.5772156649015329


@dataclass(frozen=True)
class NominalStream:
    """A recorded stream of nominal operation.

    Attributes
    ----------
    nu : numpy.ndarray, shape (T + 1, n_state)
        Measured velocities :math:`\\nu_0 \\dots \\nu_T` (m/s, m/s, rad/s).
    a : numpy.ndarray, shape (T, n_input)
        Commands; ``a[k]`` acts between ``nu[k]`` and ``nu[k + 1]``.
    tracking_error : numpy.ndarray or None, shape (T,)
        Tracking error at each step (``None``: no controller was tracking, all zero).
    dt : float
        Sample period, s.
    """

    nu: np.ndarray
    a: np.ndarray
    tracking_error: np.ndarray | None = None
    dt: float = 0.1

    def __post_init__(self) -> None:
        nu = np.asarray(self.nu, dtype=np.float64)
        a = np.asarray(self.a, dtype=np.float64)
        if a.ndim != 2 or nu.ndim != 2 or nu.shape[0] != a.shape[0] + 1:
            raise DetectorInputError(
                f"NominalStream: expected nu (T+1, n) and a (T, m), got {nu.shape} and {a.shape}"
            )
        if not (np.all(np.isfinite(nu)) and np.all(np.isfinite(a))):
            raise DetectorInputError("NominalStream: nu and a must be finite")
        e = None
        if self.tracking_error is not None:
            e = np.asarray(self.tracking_error, dtype=np.float64)
            if e.shape != (a.shape[0],) or not np.all(np.isfinite(e)) or np.any(e < 0):
                raise DetectorInputError("NominalStream: tracking_error must be (T,) finite and >= 0")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise DetectorInputError(f"NominalStream: dt must be a positive number of seconds, got {self.dt!r}")
        object.__setattr__(self, "nu", nu)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "tracking_error", e)
        object.__setattr__(self, "dt", float(self.dt))

    @property
    def n_steps(self) -> int:
        """Number of transitions T."""
        return int(self.a.shape[0])

    @property
    def errors(self) -> np.ndarray:
        """Tracking errors (zeros when none were recorded)."""
        return self.tracking_error if self.tracking_error is not None else np.zeros(self.n_steps)


@dataclass(frozen=True)
class TestCalibration:
    """How one test's threshold was chosen.

    Attributes
    ----------
    test : str
        ``"residual"``, ``"theta"`` or ``"tracking"``.
    field : str
        The :class:`DetectorParams` field that was set.
    threshold : float
        Its value (``inf`` when the test never produced a statistic).
    blocks : int
        Number of block maxima.
    hours : float
        Monitored (warm) hours.
    observed_max : float
        Largest statistic seen.
    gumbel_mu, gumbel_beta : float
        Fitted Gumbel location and scale of the block maxima.
    """

    test: str
    field: str
    threshold: float
    blocks: int
    hours: float
    observed_max: float
    gumbel_mu: float
    gumbel_beta: float


@dataclass(frozen=True)
class CalibrationReport:
    """Result of :func:`calibration_report`.

    Attributes
    ----------
    params : DetectorParams
        Calibrated settings.
    target_per_hour : float
        Requested false-alarm rate, 1/h.
    tests : tuple of TestCalibration
        One entry per calibrated test.
    delay_residuals : dict
        Mean squared one-step residual (scaled units) per candidate input delay, if searched.
    prime_streams, monitor_streams : int
        How the streams were split.
    """

    params: DetectorParams
    target_per_hour: float
    tests: tuple[TestCalibration, ...]
    delay_residuals: dict = field(default_factory=dict)
    prime_streams: int = 0
    monitor_streams: int = 0

    def to_dict(self) -> dict:
        """JSON-serialisable summary."""
        return {
            "params": self.params.to_dict(),
            "target_per_hour": self.target_per_hour,
            "tests": [
                {k: (("inf" if isinstance(v, float) and math.isinf(v) else v))
                 for k, v in dataclasses.asdict(t).items()}
                for t in self.tests
            ],
            "delay_residuals": {str(k): v for k, v in self.delay_residuals.items()},
            "prime_streams": self.prime_streams,
            "monitor_streams": self.monitor_streams,
        }


def gumbel_threshold(block_maxima: np.ndarray, *, exceed_prob: float) -> tuple[float, float, float]:
    """Gumbel (moment fit) quantile with exceedance probability ``exceed_prob`` per block.

    Returns ``(threshold, mu, beta)``.
    """
    m = np.asarray(block_maxima, dtype=float)
    if m.size == 0:
        return math.inf, math.nan, math.nan
    beta = float(np.std(m) * math.sqrt(6.0) / math.pi) if m.size > 1 else 0.0
    mu = float(np.mean(m) - _EULER * beta)
    q = min(max(exceed_prob, 1e-300), 1.0 - 1e-12)
    return mu - beta * math.log(-math.log1p(-q)), mu, beta


def _as_streams(streams: Sequence[object], params: DetectorParams) -> list[NominalStream]:
    out = []
    for i, s in enumerate(streams):
        if isinstance(s, NominalStream):
            ns = s
        elif isinstance(s, Sequence) and len(s) in (2, 3):
            nu, a = _check_stream(i, (s[0], s[1]), params)
            ns = NominalStream(nu=nu, a=a, tracking_error=s[2] if len(s) == 3 else None)
        else:
            raise DetectorInputError(f"stream {i}: expected NominalStream or (nu, a[, tracking_error])")
        if ns.nu.shape[1] != params.n_state or ns.a.shape[1] != params.n_input:
            raise DetectorInputError(
                f"stream {i}: expected {params.n_state} states and {params.n_input} inputs, "
                f"got {ns.nu.shape[1]} and {ns.a.shape[1]}"
            )
        out.append(ns)
    if not out:
        raise DetectorInputError("calibrate: needs at least one nominal stream")
    dts = {s.dt for s in out}
    if len(dts) != 1:
        raise DetectorInputError(f"calibrate: all streams must share one dt, got {sorted(dts)}")
    return out


def record_statistics(params: DetectorParams, prime: Sequence[NominalStream],
                      monitor: Sequence[NominalStream], *,
                      per_channel: bool = False) -> dict[str, list[np.ndarray]]:
    """Decision statistics of each test on the monitored streams, thresholds disabled.

    Returns ``{test: [array per stream]}`` with NaN where the test could not alarm. For the
    ratio rule with persistence P, the statistic is the running minimum of the last P
    ratios (the rule fires when it reaches ``c1``). With ``per_channel``, the residual test's
    entry holds arrays of shape ``(T, n)``: each channel's CUSUM :math:`\\max(S^+_i, S^-_i)`
    without weights.
    """
    free = dataclasses.replace(params, residual_h=math.inf, cusum_h=math.inf, c1=math.inf, c2=math.inf,
                               residual_weights=None if per_channel else params.residual_weights)
    out: dict[str, list[np.ndarray]] = {t: [] for t in params.tests}
    residual = None
    if "residual" in params.tests:
        residual = ResidualChangeDetector(free)
        residual.prime([(s.nu, s.a) for s in prime])
    for s in monitor:
        T = s.n_steps
        if residual is not None:
            det = residual.copy()
            det._restart_stream()
            vals = None
            for k in range(T):
                det.update(s.nu[k], s.a[k], s.nu[k + 1])
                if vals is None:
                    vals = np.full((T, det.channel_statistics.size) if per_channel else T, np.nan)
                if det.warmed_up:
                    if per_channel:
                        vals[k] = det.channel_statistics
                    else:
                        vals[k] = det.statistic
            out["residual"].append(vals if vals is not None else np.full(T, np.nan))
        if "theta" in params.tests:
            det_t = ParameterChangeDetector(free)
            vals = np.full(T, np.nan)
            run: list[float] = []
            for k in range(T):
                det_t.update(s.nu[k], s.a[k], s.nu[k + 1])
                if not det_t.warmed_up:
                    continue
                if params.rule == "cusum":
                    vals[k] = det_t.cusum
                else:
                    run.append(det_t.ratio)
                    if len(run) > params.persistence:
                        run.pop(0)
                    if len(run) == params.persistence:
                        vals[k] = min(run)
            out["theta"].append(vals)
        if "tracking" in params.tests:
            det_e = TrackingErrorDetector(free)
            vals = np.full(T, np.nan)
            errs = s.errors
            for k in range(T):
                det_e.update(None, None, None, float(errs[k]))
                vals[k] = det_e.statistic
            out["tracking"].append(vals)
    return out


def _block_maxima(series: Sequence[np.ndarray], block: int) -> tuple[np.ndarray, int]:
    maxima = []
    warm = 0
    for vals in series:
        ok = np.isfinite(vals)
        warm += int(ok.sum())
        v = vals[ok]
        for start in range(0, v.size - block + 1, block):
            maxima.append(float(v[start:start + block].max()))
        rest = v.size % block
        if rest >= block // 2 and v.size >= block:
            maxima.append(float(v[-rest:].max()))
    return np.asarray(maxima), warm


def threshold_for_rate(series: Sequence[np.ndarray], *, dt: float, target_per_hour: float,
                       block_s: float = 60.0, margin: float = 1.1) -> tuple[float, float, float, int, float, float]:
    """Threshold of a decision statistic for ``target_per_hour`` false alarms (module notes 2-3).

    Parameters
    ----------
    series : sequence of numpy.ndarray
        The statistic along each monitored stream (NaN where it could not alarm).
    dt : float
        Sample period, s.
    target_per_hour : float
        False alarms per hour.
    block_s, margin : float
        Block length of the maxima, s, and the factor on the largest observed value that
        floors the threshold when the monitored time allows less than one alarm.

    Returns
    -------
    (threshold, mu, beta, n_maxima, hours, observed) : tuple
        The threshold, the Gumbel fit, the number of block maxima, the monitored (warm)
        hours and the largest observed value (``-inf`` if none).
    """
    block = max(1, int(round(block_s / dt)))
    maxima, warm = _block_maxima(series, block)
    hours = warm * dt / 3600.0
    finite = [v[np.isfinite(v)] for v in series]
    observed = max((float(v.max()) for v in finite if v.size), default=-math.inf)
    thr, mu, beta = gumbel_threshold(maxima, exceed_prob=target_per_hour * block * dt / 3600.0)
    if math.isfinite(observed) and target_per_hour * hours < 1.0:
        thr = max(thr, observed * margin if observed > 0 else observed + 1e-9)
    return thr, mu, beta, int(maxima.size), hours, observed


def _row_max(v: np.ndarray) -> np.ndarray:
    """Largest value of each row, NaN for a row of NaN only."""
    out = np.full(v.shape[0], np.nan)
    ok = ~np.all(np.isnan(v), axis=1)
    out[ok] = np.nanmax(v[ok], axis=1)
    return out


def _per_channel_threshold(series: Sequence[np.ndarray], *, dt: float, target_per_hour: float,
                           block_s: float, margin: float) -> tuple:
    """Threshold and channel weights of the residual test from per-channel CUSUM series.

    Each of the n channels gets the threshold :math:`h_i` of :func:`threshold_for_rate` for a
    rate of ``target_per_hour / n`` (so that the channels together keep the target, by the
    union bound); the common threshold is :math:`h = \\max_i h_i` and the weights are
    :math:`w_i = h / h_i` (:attr:`DetectorParams.residual_weights`). Returns the tuple of
    :func:`threshold_for_rate` for the weighted statistic (the Gumbel fit of the channel that
    sets ``h``) and the weights.
    """
    n = next((v.shape[1] for v in series if v.ndim == 2), 0)
    fits = [threshold_for_rate([v[:, i] for v in series if v.ndim == 2], dt=dt,
                               target_per_hour=target_per_hour / n, block_s=block_s, margin=margin)
            for i in range(n)]
    if n == 0 or not all(math.isfinite(f[0]) for f in fits):
        # a stream too short to warm up: no per-channel figures, the statistic as one series
        joint = [_row_max(v) if v.ndim == 2 else v for v in series]
        thr, mu, beta, n_maxima, hours, observed = threshold_for_rate(
            joint, dt=dt, target_per_hour=target_per_hour, block_s=block_s, margin=margin)
        return thr, mu, beta, n_maxima, hours, observed, None
    thresholds = [max(f[0], 1e-9) for f in fits]
    h = max(thresholds)
    top = fits[int(np.argmax(thresholds))]
    weights = tuple(h / t for t in thresholds)
    observed = max((f[5] * w for f, w in zip(fits, weights) if math.isfinite(f[5])), default=-math.inf)
    return h, top[1], top[2], top[3], top[4], observed, weights


def _scales(streams: Sequence[NominalStream]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    nu = np.vstack([s.nu for s in streams])
    a = np.vstack([s.a for s in streams])
    sx = np.std(nu, axis=0)
    su = np.std(a, axis=0)
    sx = np.where(sx > 1e-12, sx, 1.0)
    su = np.where(su > 1e-12, su, 1.0)
    return tuple(float(v) for v in sx), tuple(float(v) for v in su)


def _delay_score(params: DetectorParams, streams: Sequence[NominalStream]) -> float:
    """Mean squared one-step residual of the reference model (scaled units, in sample)."""
    p = dataclasses.replace(params, observer_gain=1.0, tests=("residual",))
    det = ResidualChangeDetector(p)
    det.prime([(s.nu, s.a) for s in streams])
    count = max(int(det._ints[rk.K_VAR]), 1)
    return float(np.sum(det._views["esum"]) / count)


def calibration_report(
    nominal_streams: Sequence[object],
    target_per_hour: float,
    *,
    base: DetectorParams | None = None,
    prime_fraction: float = 0.5,
    block_s: float = 60.0,
    margin: float = 1.1,
    delay_candidates: Sequence[int] | None = None,
    set_scales: bool = True,
    prime_streams: Sequence[object] | None = None,
    per_channel: bool = False,
) -> CalibrationReport:
    """Calibrate thresholds (and scales, optionally the input delay) on nominal streams.

    Parameters
    ----------
    nominal_streams : sequence of NominalStream or (nu, a[, tracking_error])
        Nominal operation, no change inside.
    target_per_hour : float
        Target false-alarm rate, alarms per hour (> 0).
    base : DetectorParams, optional
        Settings to start from (default :class:`DetectorParams()`).
    prime_fraction : float
        Fraction of the streams (at least one, at most all but one) that prime the residual
        test's reference; the others are monitored. With one stream, it is used for both.
    block_s : float
        Block length for the block maxima, s.
    margin : float
        Factor on the largest observed maximum used as a floor when the monitored data
        allow fewer than one alarm at the target rate.
    delay_candidates : sequence of int, optional
        Input delays (samples) to try; the one with the smallest one-step residual is kept.
    set_scales : bool
        Set ``state_scale`` / ``input_scale`` to the data's standard deviations
        (only where ``base`` leaves them ``None``; not for a lifted state).
    prime_streams : sequence, optional
        Streams that prime the reference (e.g. the excitation data a model was trained on);
        then every stream of ``nominal_streams`` is monitored (e.g. station keeping) and
        ``prime_fraction`` is not used. Scales and delay come from ``prime_streams``.
    per_channel : bool
        Calibrate the residual test per state channel (:func:`_per_channel_threshold`):
        sets ``residual_weights`` as well as ``residual_h``.

    Returns
    -------
    CalibrationReport
    """
    params = DetectorParams() if base is None else base
    if not isinstance(params, DetectorParams):
        raise DetectorInputError(f"base: expected DetectorParams, got {type(base).__name__}")
    rate = float(target_per_hour)
    if not (math.isfinite(rate) and rate > 0):
        raise DetectorInputError(f"target_per_hour: must be a positive number, got {target_per_hour!r}")
    if not (math.isfinite(block_s) and block_s > 0):
        raise DetectorInputError(f"block_s: must be positive, got {block_s!r}")
    if not (0.0 < prime_fraction < 1.0):
        raise DetectorInputError(f"prime_fraction: must be in (0, 1), got {prime_fraction!r}")
    streams = _as_streams(nominal_streams, params)
    primers = None if prime_streams is None else _as_streams(prime_streams, params)
    dt = streams[0].dt
    if primers is not None and primers[0].dt != dt:
        raise DetectorInputError("prime_streams: must share dt with nominal_streams")
    if params.sample_dt_s != dt:
        params = dataclasses.replace(params, sample_dt_s=float(dt))
    if set_scales:
        sx, su = _scales(streams if primers is None else primers)
        changes: dict = {}
        if params.state_scale is None and params.lift is None:
            changes["state_scale"] = sx
        if params.input_scale is None:
            changes["input_scale"] = su
        if changes:
            params = dataclasses.replace(params, **changes)
    if primers is not None:
        prime, monitor = primers, streams
    elif len(streams) == 1:
        prime, monitor = streams, streams
    else:
        n_prime = min(max(1, int(round(prime_fraction * len(streams)))), len(streams) - 1)
        prime, monitor = streams[:n_prime], streams[n_prime:]
    delay_scores: dict[int, float] = {}
    if delay_candidates is not None:
        for d in delay_candidates:
            cand = dataclasses.replace(params, input_delay_steps=int(d))
            delay_scores[int(d)] = _delay_score(cand, prime)
        if not delay_scores:
            raise DetectorInputError("delay_candidates: must not be empty")
        best = min(delay_scores, key=delay_scores.get)
        params = dataclasses.replace(params, input_delay_steps=best)
    stats = record_statistics(params, prime, monitor, per_channel=per_channel)
    fields_of = {"residual": "residual_h", "theta": "cusum_h" if params.rule == "cusum" else "c1",
                 "tracking": "c2"}
    results = []
    updates: dict = {}
    for test, series in stats.items():
        if test == "residual" and per_channel:
            thr, mu, beta, n_maxima, hours, observed, weights = _per_channel_threshold(
                series, dt=dt, target_per_hour=rate, block_s=block_s, margin=margin)
            updates["residual_weights"] = weights
        else:
            thr, mu, beta, n_maxima, hours, observed = threshold_for_rate(
                series, dt=dt, target_per_hour=rate, block_s=block_s, margin=margin)
        if test == "tracking" and not (math.isfinite(observed) and observed > 0):
            thr = params.c2  # no tracking errors in the data: keep the given threshold
        if test != "tracking":
            thr = max(thr, 1e-9)
        results.append(TestCalibration(test, fields_of[test], float(thr), n_maxima, hours,
                                       observed, mu, beta))
        updates[fields_of[test]] = float(thr)
    params = dataclasses.replace(params, **updates)
    return CalibrationReport(params=params, target_per_hour=rate, tests=tuple(results),
                             delay_residuals=delay_scores, prime_streams=len(prime),
                             monitor_streams=len(monitor))


def calibrate(nominal_streams: Sequence[object], target_per_hour: float, *,
              base: DetectorParams | None = None, prime_fraction: float = 0.5,
              block_s: float = 60.0, margin: float = 1.1,
              delay_candidates: Sequence[int] | None = None,
              set_scales: bool = True,
              prime_streams: Sequence[object] | None = None,
              per_channel: bool = False) -> DetectorParams:
    """Settings whose thresholds give ``target_per_hour`` false alarms on nominal data.

    See :func:`calibration_report` (this returns its ``params``) and the module docstring
    for the method.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.detection import DetectorParams, calibrate
    >>> rng = np.random.default_rng(0)
    >>> def stream(n):
    ...     a = rng.uniform(-1, 1, size=(n, 1))
    ...     x = np.zeros((n + 1, 1))
    ...     for k in range(n):
    ...         x[k + 1] = 0.9 * x[k] + 0.5 * a[k] + 0.01 * rng.normal(size=1)
    ...     return (x, a)
    >>> base = DetectorParams(n_state=1, n_input=1, tests=("residual",), residual_lags=1)
    >>> p = calibrate([stream(3000) for _ in range(4)], 0.1, base=base)
    >>> p.residual_h > 0
    True
    """
    return calibration_report(nominal_streams, target_per_hour, base=base,
                              prime_fraction=prime_fraction, block_s=block_s, margin=margin,
                              delay_candidates=delay_candidates, set_scales=set_scales,
                              prime_streams=prime_streams, per_channel=per_channel).params
