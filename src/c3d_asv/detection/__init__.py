"""Online change point detectors, one sample at a time (paper section II.B.2).

- :class:`CompositeDetector`: the paper's detector, parameter test OR tracking-error test.
- :class:`ParameterChangeDetector`: sliding-window ridge estimates, statistic
  :math:`p_k = \\|\\hat\\Theta^{ref}_k - \\hat\\Theta^{test}_k\\|_F`, ratio to its moving
  average, and a decision rule with a settable false-alarm rate (CUSUM on the log-ratio,
  or the paper's ratio rule with persistence).
- :class:`ResidualChangeDetector`: a growing reference model run as a low-gain observer,
  two-sided CUSUM on its standardised innovations (the default parameter test).
- :class:`TrackingErrorDetector`: mean shift of the inner-loop tracking error.
- :func:`calibrate`: thresholds for a target false-alarm rate per hour from nominal streams.
- :mod:`c3d_asv.detection.baselines`: river's ADWIN, PageHinkley and KSWIN on a standardised
  one-step prediction residual, behind the same ``update`` interface.
"""

from c3d_asv.detection.calibration import CalibrationReport, NominalStream, calibrate
from c3d_asv.detection.composite import CompositeDetector
from c3d_asv.detection.parameter import ParameterChangeDetector
from c3d_asv.detection.params import FEATURES, RULES, TESTS, DetectorParams
from c3d_asv.detection.residual import ResidualChangeDetector
from c3d_asv.detection.tracking import TrackingErrorDetector

__all__ = [
    "CompositeDetector",
    "ParameterChangeDetector",
    "ResidualChangeDetector",
    "TrackingErrorDetector",
    "DetectorParams",
    "RULES",
    "TESTS",
    "FEATURES",
    "calibrate",
    "CalibrationReport",
    "NominalStream",
    "plot_detector",
]


def __getattr__(name: str):
    if name == "plot_detector":  # matplotlib is imported only when a figure is asked for
        from c3d_asv.detection.figures import plot_detector

        return plot_detector
    raise AttributeError(f"module 'c3d_asv.detection' has no attribute {name!r}")
