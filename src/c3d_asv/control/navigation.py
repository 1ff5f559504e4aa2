"""Pose filter: GPS-grade position fused with the body velocity (a complementary filter).

The outer loops (the Lyapunov law and the PID) act on the pose. A raw position fix with the
paper's noise (0.18 m standard deviation) moves the distance to the goal by a few tenths of a
metre from one control period to the next, so near the switching distance the loop flips
between its far and near laws (each asking for a different heading) and the position gain
turns the noise into thrust. The velocity measurement is far better (0.013 m/s); integrated
over a few seconds it carries the pose from one fix to the next with centimetre drift. The
filter predicts with the measured body velocity and corrects toward each new fix:

.. math::
    \\hat p^-_k = \\hat p_{k-1} + \\Delta t\\,R(\\hat\\psi_{k-1})\\,[u, v]^T, \\quad
    \\hat\\psi^-_k = \\hat\\psi_{k-1} + \\Delta t\\, r,

.. math::
    \\hat p_k = \\hat p^-_k + \\lambda_p (p_k - \\hat p^-_k), \\quad
    \\hat\\psi_k = \\hat\\psi^-_k + \\lambda_\\psi\\,\\mathrm{wrap}(\\psi_k - \\hat\\psi^-_k),

with :math:`\\lambda = 1 - e^{-\\Delta t_{fix} / \\tau}` for the time :math:`\\Delta t_{fix}`
since the previous fix (paper eq. (1) for the kinematics). For white fix noise of standard
deviation :math:`\\sigma` the estimate's noise is :math:`\\sigma\\sqrt{\\lambda / (2 - \\lambda)}`
(0.18 m -> 0.029 m for ``tau = 2 s`` at 10 Hz); a velocity bias :math:`b` gives a position
bias :math:`b\\,\\tau`. A fix more than ``reset_distance_m`` from the prediction (a restart,
a jump of the reference) re-initialises the filter; so does :meth:`PoseFilter.reset`.

Between fixes (a fix whose stamp did not advance: a GPS slower than the control loop, a
short loss of the fix) the filter predicts only. Disabled, it still does that, and uses each
new fix as it is (:math:`\\lambda = 1`): with a fix every control period the raw measurement
passes through unchanged.

Off by default: on the built-in tests nominal, motor and motor_rudder (seeds 1000-1003,
mean distance m + mean heading rad, before the outer loop's approach along the goal line)
the filter gave 0.954 against 0.871 without it for the oracle cascade, 0.927 against 0.867
for C3D nominal and 1.888 against 1.589 for the PID: with the paper's 0.18 m fixes the
errors come from the lateral drift of an underactuated hull, not from the position noise.
It is there for position fixes noisier than the paper's (``CascadeParams.pose_filter``,
used by the cascade and the PID alike): with 1 m of position noise on the ``nominal`` test
(seeds 1000-1001) it took C3D nominal's mean heading error from 9.7 deg to 1.1 deg (distance
0.76 -> 0.85 m) and the PID's from 53 deg to 5.0 deg (distance 1.84 -> 1.33 m).
Re-measured with the upwind hold point, against the noise-triggered exits from the near mode
(C3D nominal on the nominal, changed and launch-changed tuning problems of seeds 1000-1031,
summed objective over the paper's window / the last 60 s): 4.581 / 4.145 without the filter,
4.648 / 4.679 with ``position_tau_s`` 1 s, 4.733 / 4.826 with 2 s. Still off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from c3d_asv.control.outer import wrap_angle
from c3d_asv.errors import ScenarioError

__all__ = ["PoseFilterParams", "PoseFilter"]


@dataclass(frozen=True)
class PoseFilterParams:
    """Settings of :class:`PoseFilter`.

    Parameters
    ----------
    enabled : bool
        Filter the pose (``False``: each new fix is used as it is, as in the paper; between
        fixes the pose is still carried forward with the velocity, the prediction above).
    position_tau_s : float
        Time constant :math:`\\tau_p` of the position correction, s.
    heading_tau_s : float
        Time constant :math:`\\tau_\\psi` of the heading correction, s.
    reset_distance_m : float
        A fix farther than this from the prediction re-initialises the filter, m.
    """

    enabled: bool = False
    position_tau_s: float = 2.0
    heading_tau_s: float = 1.0
    reset_distance_m: float = 5.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ScenarioError("pose_filter.enabled: must be true or false")
        for name in ("position_tau_s", "heading_tau_s", "reset_distance_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v < math.inf):
                raise ScenarioError(f"pose_filter.{name}: must be a finite number > 0, got {v!r}")


class PoseFilter:
    """Complementary pose filter (module notes).

    Parameters
    ----------
    params : PoseFilterParams

    Examples
    --------
    >>> f = PoseFilter(params=PoseFilterParams())
    >>> f.update(t=0.0, eta=(1.0, 2.0, 0.0), nu=(1.0, 0.0, 0.0), pose_stamp=0.0)
    (1.0, 2.0, 0.0)
    >>> x, y, psi = f.update(t=0.1, eta=(1.1, 2.0, 0.0), nu=(1.0, 0.0, 0.0), pose_stamp=0.1)
    >>> round(x, 6), y, psi  # prediction 1.1 m and fix 1.1 m agree
    (1.1, 2.0, 0.0)
    """

    def __init__(self, *, params: PoseFilterParams = PoseFilterParams()) -> None:
        if not isinstance(params, PoseFilterParams):
            raise ScenarioError(f"pose_filter: expected PoseFilterParams, got {type(params).__name__}")
        self.params = params
        self._enabled = params.enabled
        self.reset()

    def reset(self) -> None:
        """Forget the estimate (the next fix initialises it)."""
        self._x = self._y = self._psi = math.nan
        self._t = math.nan
        self._stamp = -math.inf

    def update(self, *, t: float, eta, nu, pose_stamp: float) -> tuple[float, float, float]:
        """The filtered pose ``(x m, y m, psi rad)`` after the measurement of time ``t``.

        Parameters
        ----------
        t : float
            Time of the control step, s.
        eta : array_like (3,)
            Measured pose (finite), m, m, rad.
        nu : array_like (3,)
            Measured body velocity (finite), m/s, m/s, rad/s.
        pose_stamp : float
            Time of the pose fix, s; a fix whose stamp did not advance is not used again.
        """
        xm, ym, psim = float(eta[0]), float(eta[1]), float(eta[2])
        t = float(t)
        stamp = float(pose_stamp)
        if not self._enabled and (stamp > self._stamp or not (t >= self._t)):
            # a new fix (or none yet, or time went back) is used as it is
            self._x, self._y, self._psi, self._t, self._stamp = xm, ym, psim, t, stamp
            return xm, ym, psim
        u, v, r = float(nu[0]), float(nu[1]), float(nu[2])
        if not math.isfinite(self._x) or not (t > self._t):
            if not math.isfinite(self._x) or t < self._t:
                self._init(t, xm, ym, psim, stamp)
            return self._x, self._y, self._psi
        dt = t - self._t
        c, s = math.cos(self._psi), math.sin(self._psi)
        x = self._x + dt * (c * u - s * v)
        y = self._y + dt * (s * u + c * v)
        psi = self._psi + dt * r
        if stamp > self._stamp:
            if math.hypot(xm - x, ym - y) > self.params.reset_distance_m:
                self._init(t, xm, ym, psim, stamp)
                return self._x, self._y, self._psi
            dt_fix = stamp - self._stamp if math.isfinite(self._stamp) else dt
            lam_p = 1.0 - math.exp(-dt_fix / self.params.position_tau_s)
            lam_h = 1.0 - math.exp(-dt_fix / self.params.heading_tau_s)
            x += lam_p * (xm - x)
            y += lam_p * (ym - y)
            psi += lam_h * wrap_angle(psim - psi)
            self._stamp = stamp
        self._x, self._y, self._psi, self._t = x, y, wrap_angle(psi), t
        return self._x, self._y, self._psi

    def _init(self, t: float, x: float, y: float, psi: float, stamp: float) -> None:
        self._x, self._y, self._psi, self._t = x, y, wrap_angle(psi), t
        self._stamp = float(stamp)

    @property
    def estimate(self) -> np.ndarray:
        """The current estimate ``(x, y, psi)`` (NaN before the first fix)."""
        return np.array([self._x, self._y, self._psi])
