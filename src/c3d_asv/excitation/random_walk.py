"""Random-walk excitation of the two thrusters (paper section II.B.1, after eq. (13)).

The paper excites the vessel with a "random walk" produced by a small linear system driven
by standard Gaussian noise, held at 1 Hz, one per thruster, and tuned so that its bandwidth
covers the vessel's while little energy goes above it:

.. math::

    \\zeta_{t+1} = A_\\zeta \\zeta_t + B_\\zeta w_t, \\qquad \\xi_t = C_\\zeta \\zeta_t,
    \\qquad w_t \\sim \\mathcal{N}(0, 1).

Choice of :math:`A_\\zeta, B_\\zeta, C_\\zeta` (documented here because the paper tuned them by
hand and does not print them):

* A pure random walk (:math:`A_\\zeta = 1`) is not stationary: once saturated to [-1, 1] it
  spends long stretches pinned at a limit, which explores the input space badly. We use a
  *leaky* walk instead: the zero-order-hold discretisation, at the hold period
  :math:`T` (1 s), of a critically-to-lightly damped second-order low-pass filter

  .. math:: H(s) = \\frac{\\omega_c^2}{s^2 + 2 \\delta \\omega_c s + \\omega_c^2},
     \\qquad \\omega_c = 2 \\pi f_c,

  in the companion state :math:`\\zeta = (\\xi, \\dot\\xi)`, so
  :math:`A_\\zeta = e^{A_c T}`, :math:`B_\\zeta = s \\int_0^T e^{A_c \\tau} d\\tau\\, b_c`,
  :math:`C_\\zeta = [1, 0]` with :math:`A_c = [[0, 1], [-\\omega_c^2, -2 \\delta \\omega_c]]`,
  :math:`b_c = (0, \\omega_c^2)`.
* The scale :math:`s` is set so that the stationary standard deviation of :math:`\\xi` is
  ``std`` (solved from the discrete Lyapunov equation); with ``std`` = 0.55 about 7 % of the
  samples saturate, so the whole command range is visited.
* The second-order roll-off (-40 dB/decade above :math:`f_c`) keeps energy out of the
  thrusters' band; holding the value for one period (the paper's 1 Hz) adds the sinc
  roll-off of a zero-order hold. The default :math:`f_c` = 0.2 Hz lies above the WAM-V's
  surge and yaw poles (0.03-0.15 Hz) and below its thruster pole (about 0.6 Hz); use
  :meth:`RandomWalkParams.covering` to place it from a fitted step response of another vessel.

Port and starboard are independent walks (independent noise), so surge and yaw are both
excited. The initial state is drawn from the stationary distribution, so the signal is
stationary from its first sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import linalg

from c3d_asv.errors import C3DInputError

__all__ = ["RandomWalkParams", "RandomWalk", "RandomWalkSource"]


@dataclass(frozen=True)
class RandomWalkParams:
    """Parameters of the random-walk excitation.

    Parameters
    ----------
    corner_hz : float
        Corner frequency :math:`f_c` of the second-order low-pass, Hz. Must be below the
        Nyquist frequency ``0.5 / hold_s``.
    damping : float
        Damping ratio :math:`\\delta` of the low-pass (0.7: flat pass band, no resonance).
    std : float
        Stationary standard deviation of the unsaturated signal :math:`\\xi` (command units).
    hold_s : float
        Hold period :math:`T` of each value, s (paper: 1 Hz, so 1.0).
    mean : tuple of float
        Offset added to ``(port, starboard)`` before saturation (command units).

    Examples
    --------
    >>> p = RandomWalkParams()
    >>> p.A_z.shape, p.B_z.shape, p.C_z.shape
    ((2, 2), (2, 1), (1, 2))
    >>> round(p.stationary_std(), 6)
    0.55
    """

    corner_hz: float = 0.2
    damping: float = 0.7
    std: float = 0.55
    hold_s: float = 1.0
    mean: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("corner_hz", "damping", "std", "hold_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise C3DInputError(f"RandomWalkParams.{name} must be a positive finite number, got {value!r}")
        nyquist = 0.5 / self.hold_s
        if self.corner_hz >= nyquist:
            raise C3DInputError(
                f"RandomWalkParams.corner_hz must be below the Nyquist frequency 0.5/hold_s = {nyquist:g} Hz,"
                f" got {self.corner_hz:g}"
            )
        if len(self.mean) != 2 or not all(math.isfinite(m) and -1.0 <= m <= 1.0 for m in self.mean):
            raise C3DInputError(f"RandomWalkParams.mean must be two numbers in [-1, 1], got {self.mean!r}")
        object.__setattr__(self, "mean", (float(self.mean[0]), float(self.mean[1])))

    @cached_property
    def _matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        wc = 2.0 * math.pi * self.corner_hz
        ac = np.array([[0.0, 1.0], [-wc * wc, -2.0 * self.damping * wc]])
        bc = np.array([[0.0], [wc * wc]])
        # Zero-order-hold discretisation via the augmented matrix exponential.
        aug = np.zeros((3, 3))
        aug[:2, :2] = ac
        aug[:2, 2:] = bc
        ed = linalg.expm(aug * self.hold_s)
        a_z, b_z = ed[:2, :2], ed[:2, 2:]
        c_z = np.array([[1.0, 0.0]])
        p = linalg.solve_discrete_lyapunov(a_z, b_z @ b_z.T)
        scale = self.std / math.sqrt(float((c_z @ p @ c_z.T)[0, 0]))
        return a_z, b_z * scale, c_z

    @property
    def A_z(self) -> np.ndarray:  # noqa: N802 - the paper's symbol
        """State matrix :math:`A_\\zeta` (2, 2) of the excitation system, per hold period."""
        return self._matrices[0].copy()

    @property
    def B_z(self) -> np.ndarray:  # noqa: N802
        """Noise input matrix :math:`B_\\zeta` (2, 1)."""
        return self._matrices[1].copy()

    @property
    def C_z(self) -> np.ndarray:  # noqa: N802
        """Output matrix :math:`C_\\zeta` (1, 2)."""
        return self._matrices[2].copy()

    def stationary_cov(self) -> np.ndarray:
        """Stationary covariance of :math:`\\zeta` (2, 2)."""
        a, b, _ = self._matrices
        return linalg.solve_discrete_lyapunov(a, b @ b.T)

    def stationary_std(self) -> float:
        """Stationary standard deviation of the unsaturated :math:`\\xi` (equals ``std``)."""
        c = self._matrices[2]
        return math.sqrt(float((c @ self.stationary_cov() @ c.T)[0, 0]))

    def spectrum(self, freqs_hz: np.ndarray) -> np.ndarray:
        """Two-sided power spectral density of the held, unsaturated signal, 1/Hz.

        ``S(f) = T |C (e^{j 2 pi f T} I - A)^{-1} B|^2 sinc^2(f T)``, the discrete spectrum of
        :math:`\\xi` shaped by the zero-order hold of length :math:`T`.
        """
        a, b, c = self._matrices
        f = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
        t = self.hold_s
        out = np.empty(f.shape)
        eye = np.eye(2)
        for i, fi in enumerate(f):
            zf = np.exp(2j * math.pi * fi * t)
            h = (c @ np.linalg.solve(zf * eye - a, b))[0, 0]
            out[i] = t * abs(h) ** 2 * np.sinc(fi * t) ** 2
        return out

    def bandwidth_hz(self) -> float:
        """Frequency where the held signal's spectrum falls 3 dB below its zero-frequency level, Hz."""
        f = np.linspace(0.0, 0.5 / self.hold_s, 2001)
        s = self.spectrum(f)
        below = np.nonzero(s < 0.5 * s[0])[0]
        return float(f[below[0]]) if below.size else float(f[-1])

    @classmethod
    def covering(cls, *, vessel_pole_hz: float, thruster_pole_hz: float | None = None,
                 std: float = 0.55, hold_s: float = 1.0) -> "RandomWalkParams":
        """Parameters whose bandwidth covers a vessel pole, from a step-response fit.

        The corner is placed at twice the vessel pole frequency (so the vessel's band is in
        the flat part of the spectrum), but at most at the geometric mean of the vessel and
        thruster poles and below 0.9 x Nyquist, so little energy reaches the thruster band.

        Parameters
        ----------
        vessel_pole_hz : float
            Slow (vessel) pole of the fitted step response, Hz.
        thruster_pole_hz : float, optional
            Fast (thruster) pole, Hz.
        std : float
            Stationary standard deviation of the signal (command units).
        hold_s : float
            Hold period, s.
        """
        if not (math.isfinite(vessel_pole_hz) and vessel_pole_hz > 0):
            raise C3DInputError(f"vessel_pole_hz must be positive, got {vessel_pole_hz!r}")
        corner = 2.0 * vessel_pole_hz
        if thruster_pole_hz is not None and thruster_pole_hz > vessel_pole_hz:
            corner = min(corner, math.sqrt(vessel_pole_hz * thruster_pole_hz))
        corner = min(corner, 0.45 / hold_s)
        return cls(corner_hz=corner, std=std, hold_s=hold_s)


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise C3DInputError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _check_dt(control_dt: object) -> float:
    if not isinstance(control_dt, (int, float)) or not math.isfinite(control_dt) or control_dt <= 0:
        raise C3DInputError(f"control_dt must be a positive number of seconds, got {control_dt!r}")
    return float(control_dt)


class RandomWalkSource:
    """Stateful random walk, one command per control period (for online excitation).

    Parameters
    ----------
    params : RandomWalkParams
        Signal parameters.
    seed : int
        Seed of the noise; the same seed gives the same sequence as :meth:`RandomWalk.generate`.
    control_dt : float
        Control period, s; each held value lasts ``hold_s`` seconds of control periods.

    Examples
    --------
    >>> src = RandomWalkSource(RandomWalkParams(), seed=1, control_dt=0.1)
    >>> a = [src.next() for _ in range(20)]
    >>> bool((a[0] == a[9]).all()), a[0].shape
    (True, (2,))
    """

    def __init__(self, params: RandomWalkParams, *, seed: int, control_dt: float) -> None:
        if not isinstance(params, RandomWalkParams):
            raise C3DInputError(f"params must be RandomWalkParams, got {type(params).__name__}")
        self.params = params
        self.control_dt = _check_dt(control_dt)
        self._rng = np.random.default_rng(_check_seed(seed))
        a_z, b_z, c_z = params._matrices
        self._a, self._b, self._c = a_z, b_z[:, 0], c_z[0]
        chol = np.linalg.cholesky(params.stationary_cov() + 1e-15 * np.eye(2))
        # State per thruster, columns = (port, starboard); drawn from the stationary law.
        self._zeta = chol @ self._rng.standard_normal((2, 2))
        self._mean = np.asarray(params.mean)
        self._k = 0
        self._period = 0
        self._value = self._output()

    def _output(self) -> np.ndarray:
        return np.clip(self._mean + self._c @ self._zeta, -1.0, 1.0)

    def _advance_period(self) -> None:
        w = self._rng.standard_normal(2)
        self._zeta = self._a @ self._zeta + np.outer(self._b, w)
        self._period += 1
        self._value = self._output()

    def next(self) -> np.ndarray:
        """Command ``(a_port, a_starboard)`` in [-1, 1] for the next control period."""
        period = int(math.floor(self._k * self.control_dt / self.params.hold_s + 1e-9))
        while self._period < period:
            self._advance_period()
        self._k += 1
        return self._value.copy()


class RandomWalk:
    """Random-walk excitation generator (paper section II.B.1).

    Parameters
    ----------
    params : RandomWalkParams, optional
        Signal parameters (defaults documented in :mod:`c3d_asv.excitation.random_walk`).

    Examples
    --------
    >>> a = RandomWalk().generate(n_steps=600, control_dt=0.1, seed=0)
    >>> a.shape, bool(abs(a).max() <= 1.0)
    ((600, 2), True)
    """

    def __init__(self, params: RandomWalkParams | None = None) -> None:
        self.params = params if params is not None else RandomWalkParams()
        if not isinstance(self.params, RandomWalkParams):
            raise C3DInputError(f"params must be RandomWalkParams, got {type(self.params).__name__}")

    def generate(self, *, n_steps: int, control_dt: float, seed: int) -> np.ndarray:
        """Commands for ``n_steps`` control periods.

        Parameters
        ----------
        n_steps : int
            Number of control periods.
        control_dt : float
            Control period, s.
        seed : int
            Noise seed.

        Returns
        -------
        numpy.ndarray
            ``(n_steps, 2)`` commands ``(a_port, a_starboard)`` in [-1, 1], piecewise constant
            over each hold period.
        """
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
            raise C3DInputError(f"n_steps must be a non-negative integer, got {n_steps!r}")
        src = RandomWalkSource(self.params, seed=seed, control_dt=control_dt)
        out = np.empty((int(n_steps), 2))
        for k in range(int(n_steps)):
            out[k] = src.next()
        return out

    def source(self, *, seed: int, control_dt: float) -> RandomWalkSource:
        """A stateful per-step source with these parameters."""
        return RandomWalkSource(self.params, seed=seed, control_dt=control_dt)
