"""The tracking-error change test (paper section II.B.2, second rule).

If the controller tracked its references in nominal conditions, a tracking error that grows
means the plant has changed. Two adjacent windows of :math:`N_2` errors,
:math:`E^{test}_k = \\{e_k, \\dots, e_{k-N_2+1}\\}` and
:math:`E^{ref}_k = \\{e_{k-N_2}, \\dots, e_{k-2N_2+1}\\}`; alarm when
:math:`\\bar E^{test}_k - \\bar E^{ref}_k > c_2`.

One sample cannot raise the alarm on its own (a measurement outlier, not a changed plant):
once both windows are full, each new error is capped at
:math:`\\bar E^{ref}_k + N_2 c_2 / 4`, so that it moves the test mean by at most
:math:`c_2 / 4` (the control loop's own reaction to the outlier, a kick of about a second,
must not make up the rest); a lasting rise of the error still alarms after a few samples.
"""

from __future__ import annotations

import math

from c3d_asv.detection.parameter import check_scalar
from c3d_asv.detection.params import DetectorParams
from c3d_asv.errors import DetectorInputError

__all__ = ["TrackingErrorDetector"]


class TrackingErrorDetector:
    """Mean-shift test on the tracking error with two adjacent windows of ``n2`` samples.

    Running sums make an update O(1). The decision is made only once both windows are full.

    Parameters
    ----------
    params : DetectorParams
        Fields ``n2`` and ``c2`` are used (``c2 = inf`` disables the test).

    Examples
    --------
    >>> from c3d_asv.detection import DetectorParams, TrackingErrorDetector
    >>> det = TrackingErrorDetector(DetectorParams(n2=5, c2=0.3))
    >>> errors = [0.1] * 20 + [0.45] * 5  # a lasting rise of 0.35
    >>> [k for k, e in enumerate(errors) if det.update(None, None, None, e).drift_detected]
    [24]
    >>> det.reset()
    >>> errors = [0.1] * 20 + [50.0] + [0.1] * 4  # one outlier
    >>> [k for k, e in enumerate(errors) if det.update(None, None, None, e).drift_detected]
    []
    """

    def __init__(self, params: DetectorParams | None = None) -> None:
        self._params = DetectorParams() if params is None else params
        if not isinstance(self._params, DetectorParams):
            raise DetectorInputError(f"params: expected DetectorParams, got {type(params).__name__}")
        self.reset()

    def reset(self) -> None:
        """Forget all tracking errors."""
        n2 = self._params.n2
        self._buf = [0.0] * (2 * n2)
        self._count = 0
        self._sum_test = 0.0
        self._sum_ref = 0.0
        self._stat = math.nan
        self._alarm = False

    def update(self, nu_k=None, a_k=None, nu_next=None, tracking_error: float = 0.0) -> "TrackingErrorDetector":
        """Add one tracking error :math:`e_k` (state arguments are ignored).

        Parameters
        ----------
        nu_k, a_k, nu_next : object
            Ignored (shared signature with the other detectors).
        tracking_error : float
            :math:`e_k \\ge 0`, e.g. :math:`\\|(u, r) - (u^*, r^*)\\|` from the inner loop.

        Returns
        -------
        TrackingErrorDetector
            ``self``.
        """
        return self._add(check_scalar("tracking_error", tracking_error))

    def _add(self, e: float) -> "TrackingErrorDetector":
        """:meth:`update` for an error already checked (a finite float >= 0)."""
        n2 = self._params.n2
        size = 2 * n2
        k = self._count
        buf = self._buf
        if k >= size and math.isfinite(self._params.c2):
            e = min(e, self._sum_ref / n2 + 0.25 * n2 * self._params.c2)
        self._sum_test += e
        if k >= n2:
            moved = buf[(k - n2) % size]
            self._sum_test -= moved
            self._sum_ref += moved
        if k >= size:
            self._sum_ref -= buf[k % size]
        buf[k % size] = e
        self._count = k + 1
        if self._count >= size:
            self._stat = (self._sum_test - self._sum_ref) / n2
            self._alarm = self._stat > self._params.c2
        else:
            self._stat = math.nan
            self._alarm = False
        return self

    @property
    def params(self) -> DetectorParams:
        """The settings."""
        return self._params

    @property
    def drift_detected(self) -> bool:
        """Whether the last update raised an alarm."""
        return self._alarm

    @property
    def statistic(self) -> float:
        """:math:`\\bar E^{test}_k - \\bar E^{ref}_k` (NaN until both windows are full)."""
        return self._stat

    @property
    def warmed_up(self) -> bool:
        """Whether both windows are full."""
        return self._count >= 2 * self._params.n2

    def __repr__(self) -> str:
        return f"TrackingErrorDetector(n2={self._params.n2}, c2={self._params.c2})"
