"""Step-response identification: two poles and an input delay (paper section II.B.1).

To size the excitation's bandwidth the paper applies a forward-thrust step, records the
speed, and fits a linear model with two poles (the vessel's and the thrusters') and an input
delay:

.. math:: G(s) = \\frac{K e^{-L s}}{(\\tau_1 s + 1)(\\tau_2 s + 1)}, \\qquad \\tau_1 \\ge \\tau_2,

whose step response of amplitude :math:`\\Delta a` applied at :math:`t_0` is, with
:math:`t' = t - t_0 - L`,

.. math:: y(t) = y_0 + K \\Delta a \\left(1 - \\frac{\\tau_1 e^{-t'/\\tau_1} - \\tau_2 e^{-t'/\\tau_2}}
          {\\tau_1 - \\tau_2}\\right) \\quad (t' > 0), \\qquad y(t) = y_0 \\quad (t' \\le 0).

The fit is nonlinear least squares (``scipy.optimize.least_squares``) over
:math:`(K, \\log\\tau_1, \\log\\tau_2, L)` from several starting points; the best is kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from c3d_asv.errors import C3DInputError, CommandError, DataError

__all__ = ["StepTest", "StepResponseFit", "run_step_test", "fit_step_response"]


@dataclass(frozen=True)
class StepTest:
    """A recorded step test.

    Attributes
    ----------
    t : numpy.ndarray
        (N,) time, s.
    command : numpy.ndarray
        (N,) command applied to both thrusters during ``[t_k, t_k + dt)``.
    response : numpy.ndarray
        (N,) measured output at ``t_k`` (surge speed, m/s, for the forward-thrust test).
    step_time_s : float
        Time the command stepped, s.
    amplitude : float
        Size of the command step (command units).
    """

    t: np.ndarray
    command: np.ndarray
    response: np.ndarray
    step_time_s: float
    amplitude: float


@dataclass(frozen=True)
class StepResponseFit:
    """Two-pole plus delay model fitted to a step response.

    Attributes
    ----------
    gain : float
        Static gain ``K`` (output units per command unit, e.g. m/s per unit command).
    tau_slow_s, tau_fast_s : float
        Time constants ``tau_1 >= tau_2``, s (the vessel's and the thrusters' poles).
    delay_s : float
        Input delay ``L``, s.
    y0 : float
        Output before the step.
    rmse : float
        Root-mean-square fit residual (output units).
    """

    gain: float
    tau_slow_s: float
    tau_fast_s: float
    delay_s: float
    y0: float
    rmse: float

    @property
    def poles_rad_s(self) -> tuple[float, float]:
        """Pole magnitudes ``1/tau_1, 1/tau_2``, rad/s (the poles are at ``-1/tau``)."""
        return 1.0 / self.tau_slow_s, 1.0 / self.tau_fast_s

    @property
    def poles_hz(self) -> tuple[float, float]:
        """Pole frequencies ``1/(2 pi tau)``, Hz (slow, fast)."""
        return tuple(1.0 / (2.0 * math.pi * tau) for tau in (self.tau_slow_s, self.tau_fast_s))

    def bandwidth_hz(self) -> float:
        """-3 dB bandwidth of ``|G(j 2 pi f)|``, Hz."""
        f = np.logspace(-4, 2, 4000)
        mag = np.abs(self.frequency_response(f))
        idx = np.nonzero(mag < mag[0] / math.sqrt(2.0))[0]
        return float(f[idx[0]]) if idx.size else float(f[-1])

    def response(self, t: np.ndarray, *, step_time_s: float, amplitude: float) -> np.ndarray:
        """Model step response at times ``t`` (s)."""
        return _response(np.asarray(t, dtype=float), self.gain, self.tau_slow_s, self.tau_fast_s, self.delay_s,
                         self.y0, step_time_s, amplitude)

    def frequency_response(self, freqs_hz: np.ndarray) -> np.ndarray:
        """Complex ``G(j 2 pi f)`` at ``freqs_hz``."""
        w = 2.0 * math.pi * np.asarray(freqs_hz, dtype=float)
        s = 1j * w
        return self.gain * np.exp(-self.delay_s * s) / ((self.tau_slow_s * s + 1.0) * (self.tau_fast_s * s + 1.0))

    def to_dict(self) -> dict[str, float]:
        """JSON-ready summary (poles in Hz as well)."""
        slow, fast = self.poles_hz
        return {"gain": self.gain, "tau_slow_s": self.tau_slow_s, "tau_fast_s": self.tau_fast_s,
                "delay_s": self.delay_s, "y0": self.y0, "rmse": self.rmse, "pole_slow_hz": slow,
                "pole_fast_hz": fast, "bandwidth_hz": self.bandwidth_hz()}


def _response(t, k, tau1, tau2, delay, y0, t0, amp):
    tp = np.maximum(t - t0 - delay, 0.0)
    if abs(tau1 - tau2) < 1e-6 * max(tau1, tau2):
        tau = 0.5 * (tau1 + tau2)
        shape = 1.0 - (1.0 + tp / tau) * np.exp(-tp / tau)
    else:
        shape = 1.0 - (tau1 * np.exp(-tp / tau1) - tau2 * np.exp(-tp / tau2)) / (tau1 - tau2)
    return y0 + k * amp * shape


def run_step_test(plant, *, command: float = 1.0, before: float = 0.0, duration_s: float = 40.0,
                  settle_s: float = 5.0, seed: int = 0,
                  initial_pose: Sequence[float] = (0.0, 0.0, 0.0), output: int = 0) -> StepTest:
    """Apply a forward-thrust step to both thrusters and record a measured velocity.

    Parameters
    ----------
    plant : Plant
        ``reset(*, seed, initial_pose)``, ``step(command)``, ``control_dt``.
    command : float
        Command after the step, in [-1, 1].
    before : float
        Command before the step (held for ``settle_s``).
    duration_s : float
        Recording length after the step, s.
    settle_s : float
        Time at ``before`` before the step, s.
    seed : int
        Plant seed.
    initial_pose : sequence of float
        Reset pose ``(x, y, psi)``.
    output : int
        Index into ``Observation.nu`` (0: surge ``u``).
    """
    for name, v in (("command", command), ("before", before)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and -1.0 <= v <= 1.0):
            raise CommandError(f"step {name} must be in [-1, 1], got {v!r}")
    if command == before:
        raise C3DInputError("step command must differ from the command before the step")
    if not (duration_s > 0 and settle_s >= 0):
        raise C3DInputError(f"duration_s must be > 0 and settle_s >= 0, got {duration_s!r}, {settle_s!r}")
    dt = float(plant.control_dt)
    obs = plant.reset(seed=seed, initial_pose=tuple(initial_pose))
    n_pre = int(round(settle_s / dt))
    n_post = int(round(duration_s / dt))
    ts, cmds, ys = [], [], []
    for k in range(n_pre + n_post):
        c = before if k < n_pre else command
        ts.append(float(obs.t))
        cmds.append(c)
        ys.append(float(np.asarray(obs.nu)[output]))
        obs = plant.step(np.array([c, c]))
    t = np.asarray(ts)
    return StepTest(t=t, command=np.asarray(cmds), response=np.asarray(ys), step_time_s=float(t[0] + n_pre * dt),
                    amplitude=float(command - before))


def fit_step_response(test: StepTest, *, max_delay_s: float = 3.0) -> StepResponseFit:
    """Fit ``K e^{-Ls} / ((tau_1 s + 1)(tau_2 s + 1))`` to a step test.

    Parameters
    ----------
    test : StepTest
        The recorded step.
    max_delay_s : float
        Upper bound of the delay search, s.

    Returns
    -------
    StepResponseFit

    Raises
    ------
    DataError
        If the response does not move, or too few samples follow the step.
    """
    t, y = np.asarray(test.t, float), np.asarray(test.response, float)
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    t0, amp = float(test.step_time_s), float(test.amplitude)
    pre = t < t0
    post = ~pre
    if post.sum() < 10:
        raise DataError(f"step response: only {int(post.sum())} samples after the step; need at least 10")
    y0 = float(np.mean(y[pre][-20:])) if pre.any() else float(y[0])
    tail = y[post][-max(5, post.sum() // 10):]
    y_end = float(np.mean(tail))
    noise = float(np.std(np.diff(y))) / math.sqrt(2.0) if len(y) > 2 else 0.0
    if abs(y_end - y0) < max(5.0 * noise, 1e-9) or amp == 0:
        raise DataError("step response: the output did not move measurably after the step")
    k0 = (y_end - y0) / amp
    # time to 63 % of the change after the step, as a scale for the slow pole
    frac = (y[post] - y0) / (y_end - y0)
    tp = t[post] - t0
    above = np.nonzero(frac >= 0.632)[0]
    t63 = float(tp[above[0]]) if above.size else float(tp[-1]) / 3.0
    span = float(tp[-1])

    def resid(x):
        k, l1, l2, delay = x
        return _response(t, k, math.exp(l1), math.exp(l2), delay, y0, t0, amp) - y

    best = None
    lo = [-np.inf, math.log(1e-3), math.log(1e-3), 0.0]
    hi = [np.inf, math.log(10.0 * span), math.log(10.0 * span), max_delay_s]
    for tau2 in (0.05, 0.2, 0.6):
        for delay in (0.0, 0.3, 0.8):
            tau1 = max(t63 - delay - tau2, 2.0 * tau2, 0.05)
            x0 = np.clip([k0, math.log(tau1), math.log(tau2), delay], np.array(lo) + 1e-9, np.array(hi) - 1e-9)
            try:
                sol = optimize.least_squares(resid, x0, bounds=(lo, hi), x_scale=[abs(k0), 1.0, 1.0, 0.2])
            except (ValueError, np.linalg.LinAlgError):
                continue
            if best is None or sol.cost < best.cost:
                best = sol
    if best is None or not np.all(np.isfinite(best.x)):
        raise DataError("step response: the two-pole plus delay fit failed")
    k, l1, l2, delay = best.x
    tau_a, tau_b = sorted((math.exp(l1), math.exp(l2)), reverse=True)
    rmse = float(np.sqrt(np.mean(best.fun**2)))
    return StepResponseFit(gain=float(k), tau_slow_s=tau_a, tau_fast_s=tau_b, delay_s=float(delay), y0=y0, rmse=rmse)
