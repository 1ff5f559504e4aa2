"""Per-sample drift detectors from ``river`` on a standardised prediction residual.

The baselines see one scalar per update: the root mean square over the state channels of
the standardised one-step prediction residual of the same reference model the residual test
uses (:class:`~c3d_asv.detection.ResidualChangeDetector` with ``observer_gain = 1``, i.e.
:math:`e_{k+1} = \\nu_{k+1} - \\hat\\nu_{k+1|k}` from the *measured* :math:`\\nu_k`, divided
by its nominal standard deviation). ``residual="observer"`` feeds them the residual test's
own low-gain observer innovations instead, which separates what the observer contributes from
what the decision rule contributes.

- ``"adwin"``: :class:`river.drift.ADWIN` (``delta``; checked every sample, ``clock=1``).
- ``"page_hinkley"``: :class:`river.drift.PageHinkley` (``threshold``; upward changes).
- ``"kswin"``: :class:`river.drift.KSWIN` (``alpha``; seeded).

:func:`tune_baseline` picks, for each, the most sensitive setting of a grid whose number of
alarms on nominal tuning streams stays within a target rate per hour, so that all detectors
are compared at the same false-alarm rate. Tuning streams must be disjoint from the streams
the result is reported on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from c3d_asv.detection.params import DetectorParams
from c3d_asv.detection.residual import ResidualChangeDetector
from c3d_asv.errors import C3DInputError, DetectorInputError

__all__ = ["BASELINES", "DEFAULT_GRIDS", "RiverBaseline", "residual_source", "tune_baseline"]

BASELINES = ("adwin", "page_hinkley", "kswin")

#: Grids of the tuned parameter, from least to most sensitive.
DEFAULT_GRIDS: dict[str, tuple[float, ...]] = {
    "adwin": (1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-5, 1e-4, 1e-3, 2e-3, 1e-2, 5e-2),
    "page_hinkley": (400.0, 200.0, 100.0, 60.0, 40.0, 30.0, 20.0, 15.0, 10.0, 7.0, 5.0, 3.0),
    "kswin": (1e-14, 1e-12, 1e-10, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 5e-3),
}
_PARAM_NAME = {"adwin": "delta", "page_hinkley": "threshold", "kswin": "alpha"}


def _river(kind: str, value: float, seed: int):
    try:
        from river import drift
    except ImportError:  # pragma: no cover - river is a declared extra
        raise C3DInputError('the baselines need river: pip install "c3d-asv[baselines]"') from None
    if kind == "adwin":
        return drift.ADWIN(delta=float(value), clock=1)
    if kind == "page_hinkley":
        return drift.PageHinkley(min_instances=30, delta=0.05, threshold=float(value), alpha=1 - 1e-4, mode="up")
    if kind == "kswin":
        return drift.KSWIN(alpha=float(value), window_size=100, stat_size=30, seed=int(seed))
    raise DetectorInputError(f"baseline: must be one of {', '.join(BASELINES)}; got {kind!r}")


def residual_source(params: DetectorParams, *, residual: str = "one_step") -> ResidualChangeDetector:
    """The residual provider of the baselines (not primed), from the residual test's settings.

    Parameters
    ----------
    params : DetectorParams
        Settings of the reference model (features, lags, delay, scales).
    residual : str
        ``"one_step"`` (observer gain 1) or ``"observer"`` (the settings' own gain).
    """
    if residual not in ("one_step", "observer"):
        raise DetectorInputError(f"residual: must be 'one_step' or 'observer', got {residual!r}")
    gain = 1.0 if residual == "one_step" else params.observer_gain
    return ResidualChangeDetector(dataclasses.replace(params, observer_gain=gain, residual_h=math.inf,
                                                      tests=("residual",)))


class RiverBaseline:
    """A river drift detector behind the detectors' ``update`` interface.

    Parameters
    ----------
    kind : str
        ``"adwin"``, ``"page_hinkley"`` or ``"kswin"``.
    value : float
        Its tuned parameter (``delta``, ``threshold`` or ``alpha``).
    residual : ResidualChangeDetector
        Provider of the standardised residual (usually primed, see :func:`residual_source`).
    seed : int
        Seed of KSWIN's sampling.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.detection import DetectorParams
    >>> from c3d_asv.detection.baselines import RiverBaseline, residual_source
    >>> p = DetectorParams(n_state=1, n_input=1, residual_lags=1, residual_features="linear")
    >>> rng = np.random.default_rng(0)
    >>> def stream(gain, n):
    ...     a = rng.uniform(-1, 1, size=(n, 1)); x = np.zeros((n + 1, 1))
    ...     for k in range(n):
    ...         x[k + 1] = 0.9 * x[k] + gain * a[k] + 0.01 * rng.normal(size=1)
    ...     return x, a
    >>> src = residual_source(p); src.prime([stream(0.5, 3000)])
    >>> det = RiverBaseline(kind="page_hinkley", value=20.0, residual=src)
    >>> nu, a = stream(1.0, 300)
    >>> any(det.update(nu[k], a[k], nu[k + 1], 0.0).drift_detected for k in range(300))
    True
    """

    def __init__(self, *, kind: str, value: float, residual: ResidualChangeDetector, seed: int = 0) -> None:
        if kind not in BASELINES:
            raise DetectorInputError(f"baseline: must be one of {', '.join(BASELINES)}; got {kind!r}")
        if not isinstance(residual, ResidualChangeDetector):
            raise DetectorInputError("residual: expected a ResidualChangeDetector")
        self.kind = kind
        self.value = float(value)
        self.seed = int(seed)
        self.residual = residual
        self._river = _river(kind, value, seed)
        self._alarm = False
        self._x = math.nan

    @property
    def name(self) -> str:
        """``kind(param=value)``."""
        return f"{self.kind}({_PARAM_NAME[self.kind]}={self.value:g})"

    def update(self, nu_k, a_k, nu_next, tracking_error: float = 0.0) -> "RiverBaseline":
        """Update the residual model and feed the river detector one scalar."""
        self.residual.update(nu_k, a_k, nu_next)
        self._alarm = False
        if self.residual.warmed_up:
            r = self.residual.innovation
            x = float(np.sqrt(np.mean(r * r)))
            self._x = x
            self._river.update(x)
            self._alarm = bool(self._river.drift_detected)
        else:
            self._x = math.nan
        return self

    def prime(self, streams) -> None:
        """Prime the residual model (see :meth:`ResidualChangeDetector.prime`)."""
        self.residual.prime(streams)

    def reset(self) -> None:
        """A new river detector and an empty residual model."""
        self._river = _river(self.kind, self.value, self.seed)
        self.residual.reset()
        self._alarm = False
        self._x = math.nan

    @property
    def drift_detected(self) -> bool:
        """Whether the river detector flagged a drift at the last update."""
        return self._alarm

    @property
    def warmed_up(self) -> bool:
        """Whether the residual is being fed to the river detector."""
        return self.residual.warmed_up

    @property
    def statistic(self) -> float:
        """Last scalar fed to the river detector (RMS standardised residual)."""
        return self._x

    decision_statistic = statistic

    def __deepcopy__(self, memo: dict) -> "RiverBaseline":
        import copy

        new = object.__new__(RiverBaseline)
        new.kind, new.value, new.seed = self.kind, self.value, self.seed
        new.residual = self.residual.copy()
        new._river = copy.deepcopy(self._river, memo)
        new._alarm, new._x = self._alarm, self._x
        return new

    def __repr__(self) -> str:
        return f"RiverBaseline({self.name})"


def tune_baseline(kind: str, residual: ResidualChangeDetector, streams: Sequence, *,
                  target_per_hour: float, grid: Sequence[float] | None = None,
                  seed: int = 0) -> tuple[float, list[dict]]:
    """Most sensitive grid value whose alarms on nominal ``streams`` stay within the target.

    Parameters
    ----------
    kind : str
        Baseline name.
    residual : ResidualChangeDetector
        Primed residual provider (copied for each stream).
    streams : sequence of evaluation.Stream
        Nominal tuning streams.
    target_per_hour : float
        Allowed alarms per hour of warm monitoring (``floor(target * hours)`` alarms in all).
    grid : sequence of float, optional
        Values from least to most sensitive (default :data:`DEFAULT_GRIDS`).
    seed : int
        KSWIN seed.

    Returns
    -------
    value, trials
        The chosen value (the least sensitive one if even it exceeds the target) and, per
        value tried, ``{"value", "alarms", "hours"}``. The search stops at the first value
        that exceeds the target (alarms grow with sensitivity).
    """
    from c3d_asv.detection.evaluation import run_stream

    values = tuple(DEFAULT_GRIDS[kind] if grid is None else grid)
    if not values:
        raise DetectorInputError("grid: must not be empty")
    trials: list[dict] = []
    chosen = values[0]
    for value in values:
        template = RiverBaseline(kind=kind, value=value, residual=residual, seed=seed)
        alarms = 0
        hours = 0.0
        for s in streams:
            r, _ = run_stream(template, s)
            alarms += r.early_alarms
            hours += r.warm_hours
        trials.append({"value": value, "alarms": alarms, "hours": round(hours, 4)})
        if alarms > math.floor(target_per_hour * hours):
            break
        chosen = value
    return chosen, trials
