"""What a controller sees (measurements) and what metrics use (truth), kept apart."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Observation", "Truth"]


@dataclass(frozen=True, slots=True)
class Observation:
    """One measurement, as a controller receives it.

    Attributes
    ----------
    t : float
        Time of the control step, s.
    eta : numpy.ndarray
        Measured pose ``(x, y, psi)``: east m, north m, heading rad (ENU, counter-clockwise
        from east, wrapped to (-pi, pi]). May hold NaN or inf when a sensor fault is active.
    nu : numpy.ndarray
        Measured body velocity ``(u, v, r)``: surge m/s, sway m/s (positive to port),
        yaw rate rad/s.
    pose_stamp : float
        Time the pose sample was taken, s (older than ``t`` when the sensor is slower than
        the control loop, or frozen / dropped out).
    velocity_stamp : float
        Time the velocity sample was taken, s.
    """

    t: float
    eta: np.ndarray
    nu: np.ndarray
    pose_stamp: float
    velocity_stamp: float


@dataclass(frozen=True, slots=True)
class Truth:
    """The true vessel state, for metrics only (never given to a controller).

    Attributes
    ----------
    t : float
        Time, s.
    eta : numpy.ndarray
        True pose ``(x, y, psi)``, m, m, rad (psi not wrapped).
    nu : numpy.ndarray
        True body velocity ``(u, v, r)``, m/s, m/s, rad/s.
    thrust : numpy.ndarray
        Thrust delivered by ``(port, starboard)`` propellers after delay, lag and efficiency, N.
    """

    t: float
    eta: np.ndarray
    nu: np.ndarray
    thrust: np.ndarray
