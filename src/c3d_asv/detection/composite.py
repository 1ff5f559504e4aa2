"""The paper's composite change point detector: parameter test OR tracking-error test."""

from __future__ import annotations

import math

import numpy as np

from c3d_asv.detection.parameter import ParameterChangeDetector, check_scalar
from c3d_asv.detection.params import DetectorParams
from c3d_asv.detection.residual import ResidualChangeDetector
from c3d_asv.detection.tracking import TrackingErrorDetector
from c3d_asv.errors import DetectorInputError

__all__ = ["CompositeDetector"]


class CompositeDetector:
    """Composite online change point detector (paper section II.B.2).

    Feeds every sample to the tests named in ``params.tests`` and claims a change point when
    any fires: the paper's window test (:class:`ParameterChangeDetector`, ``"theta"``), the
    model-residual test (:class:`ResidualChangeDetector`, ``"residual"``, the default
    parameter test) and the tracking-error test (:class:`TrackingErrorDetector`,
    ``"tracking"``). :meth:`DetectorParams.paper` selects the paper's composition as written.
    River style: ``update(...)`` returns ``self``; read :attr:`drift_detected`.
    Call :meth:`reset` after the model has been retrained (and :meth:`prime` with the data
    the new model was trained on, so that the residual test is ready at once). An update
    whose ``nu_k`` is not the previous ``nu_next`` (samples were skipped, e.g. during a sensor
    dropout) starts a new stream: the residual test restarts its observer and the tracking
    test its windows.

    Parameters
    ----------
    params : DetectorParams
        Settings of both tests and of the decision rule.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.detection import CompositeDetector, DetectorParams
    >>> det = CompositeDetector(DetectorParams())
    >>> rng = np.random.default_rng(1)
    >>> nu = np.zeros(3)
    >>> alarms = []
    >>> for k in range(1500):
    ...     a = rng.uniform(-1, 1, size=2)
    ...     gain = 0.1 if k < 1000 else 0.05  # an actuator loses half its effect at k = 1000
    ...     nu_next = 0.9 * nu + np.array([gain * a.sum(), 0.0, 0.1 * (a[0] - a[1])])
    ...     nu_next = nu_next + 0.01 * rng.normal(size=3)
    ...     if det.update(nu, a, nu_next, 0.0).drift_detected:
    ...         alarms.append((k, det.alarm_source))
    ...     nu = nu_next
    >>> alarms[0][0] >= 1000, alarms[0][1]
    (True, 'residual')
    """

    def __init__(self, params: DetectorParams | None = None) -> None:
        self._params = DetectorParams() if params is None else params
        if not isinstance(self._params, DetectorParams):
            raise DetectorInputError(f"params: expected DetectorParams, got {type(params).__name__}")
        tests = self._params.tests
        self.parameter_test = ParameterChangeDetector(self._params) if "theta" in tests else None
        self.residual_test = ResidualChangeDetector(self._params) if "residual" in tests else None
        self.tracking_test = TrackingErrorDetector(self._params) if "tracking" in tests else None
        self._alarm = False
        self._source = ""
        self._last_next: list[float] | None = None

    def update(self, nu_k, a_k, nu_next, tracking_error: float) -> "CompositeDetector":
        """Add one transition and one tracking error.

        Parameters
        ----------
        nu_k, nu_next : array_like, shape (n_state,)
            Measured velocity :math:`\\nu_k = (u, v, r)` (m/s, m/s, rad/s) at steps k and k+1.
        a_k : array_like, shape (n_input,)
            Command :math:`a_k = (a_p, a_s)` applied at step k.
        tracking_error : float
            Inner-loop velocity tracking error :math:`\\|(u, r) - (u^*, r^*)\\|` at step k;
            pass 0.0 when no controller is tracking (pure excitation).

        Returns
        -------
        CompositeDetector
            ``self``.

        Raises
        ------
        DetectorInputError
            Wrong shapes, NaN or inf, or a negative tracking error. The detector state is
            unchanged when this is raised.
        """
        e = check_scalar("tracking_error", tracking_error)
        broken = self._broken(nu_k)
        source = ""
        if self.residual_test is not None:
            self.residual_test.update(nu_k, a_k, nu_next)
            if self.residual_test.drift_detected:
                source = "residual"
        if self.parameter_test is not None:
            self.parameter_test.update(nu_k, a_k, nu_next)
            if self.parameter_test.drift_detected and not source:
                source = "theta"
        if self.tracking_test is not None:
            if broken:  # errors before a gap in the stream are no reference for those after it
                self.tracking_test.reset()
            self.tracking_test._add(e)
            if self.tracking_test.drift_detected and not source:
                source = "tracking"
        self._alarm = bool(source)
        self._source = source
        if nu_next is not None:
            self._last_next = np.asarray(nu_next, dtype=float).tolist()
        return self

    def _broken(self, nu_k) -> bool:
        """Whether ``nu_k`` does not continue the previous update (samples were skipped)."""
        if self._last_next is None or nu_k is None:
            return False
        try:
            # bit for bit (NaN never equal), as np.array_equal, at a tenth of its cost
            return np.asarray(nu_k, dtype=float).tolist() != self._last_next
        except (TypeError, ValueError):
            return False

    def prime(self, streams) -> None:
        """Prime the residual test with recorded nominal streams ``[(nu, a), ...]``.

        See :meth:`ResidualChangeDetector.prime`; the other tests need no priming.
        """
        if self.residual_test is not None:
            self.residual_test.prime(streams)

    def discount_reference(self, *, weight: float) -> None:
        """Down-weight the residual test's reference before priming with new data
        (:meth:`ResidualChangeDetector.discount_reference`)."""
        if self.residual_test is not None:
            self.residual_test.discount_reference(weight=weight)

    def mute_signatures(self) -> None:
        """:meth:`ResidualChangeDetector.mute_signatures` of the residual test, if it runs."""
        if self.residual_test is not None:
            self.residual_test.mute_signatures()

    def reset(self) -> None:
        """Clear every test (call after a retrain, then :meth:`prime`)."""
        for test in (self.parameter_test, self.residual_test, self.tracking_test):
            if test is not None:
                test.reset()
        self._alarm = False
        self._source = ""
        self._last_next = None

    @property
    def params(self) -> DetectorParams:
        """The settings."""
        return self._params

    @property
    def drift_detected(self) -> bool:
        """Whether the last update claimed a change point."""
        return self._alarm

    @property
    def alarm_source(self) -> str:
        """``"residual"``, ``"theta"``, ``"tracking"`` or ``""`` for the last update."""
        return self._source

    @property
    def statistic(self) -> float:
        """:math:`p_k = \\|\\hat\\Theta^{ref}_k - \\hat\\Theta^{test}_k\\|_F` of the window
        test (NaN if ``"theta"`` is not among the tests or its windows are not full)."""
        return self.parameter_test.statistic if self.parameter_test is not None else math.nan

    @property
    def ratio(self) -> float:
        """:math:`\\rho_k = p_k / \\bar p_k` of the window test (NaN if not computed)."""
        return self.parameter_test.ratio if self.parameter_test is not None else math.nan

    @property
    def residual_statistic(self) -> float:
        """Largest CUSUM of the residual test, standard deviations (NaN if not computed)."""
        return self.residual_test.statistic if self.residual_test is not None else math.nan

    @property
    def tracking_statistic(self) -> float:
        """:math:`\\bar E^{test}_k - \\bar E^{ref}_k` (NaN if not computed or not full)."""
        return self.tracking_test.statistic if self.tracking_test is not None else math.nan

    @property
    def decision_statistic(self) -> float:
        """Statistic of the main parameter test (residual if present, else window test)."""
        main = self._main()
        return main.decision_statistic if main is not None else math.nan

    @property
    def threshold(self) -> float:
        """Threshold of the main parameter test (``residual_h``, ``cusum_h`` or ``c1``)."""
        main = self._main()
        return main.threshold if main is not None else math.nan

    @property
    def warmed_up(self) -> bool:
        """Whether every parameter test present can alarm (tracking-only: its windows full)."""
        tests = [t for t in (self.residual_test, self.parameter_test) if t is not None]
        if not tests:
            return self.tracking_test.warmed_up if self.tracking_test is not None else False
        return all(t.warmed_up for t in tests)

    def copy(self) -> "CompositeDetector":
        """An independent copy with the same state (e.g. a primed detector per stream)."""
        import copy as _copy

        return _copy.deepcopy(self)

    def _main(self):
        return self.residual_test if self.residual_test is not None else self.parameter_test

    def __repr__(self) -> str:
        return f"CompositeDetector({self._params!r})"
