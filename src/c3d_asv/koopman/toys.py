"""Small plants with known dynamics, for testing the learners (not vessel models of record).

Both follow the Plant contract (``reset(*, seed, initial_pose)``, ``step(command)``,
``control_dt``) and return :class:`~c3d_asv.vessel.observation.Observation` objects, so
:func:`~c3d_asv.koopman.data.collect` drives them like the simulator.

- :class:`LinearToy`: ``nu_{k+1} = A nu_k + B a_k`` exactly (optionally with measurement
  noise). A Koopman learner must recover its input-output behaviour.
- :class:`HammersteinToy`: the linear system behind a known static, convex, asymmetric
  input nonlinearity ``phi`` per input (and an optional transport delay of whole periods):
  ``nu_{k+1} = A nu_k + B phi(a_{k-delay})``. Every model linear in the commands misses it;
  a learned monotone input map can represent it exactly.
- :class:`PolynomialToy`: a nonlinear system with inputs that has an exact finite
  Koopman-invariant lifting (the classic slow-manifold example extended to three states and
  two inputs), so a learned lifting can beat a linear model by a wide margin.
- :class:`NonlinearToy`: a surface-vessel-like system with quadratic surge drag, a
  surge-yaw coupling, an asymmetric (stronger forward than reverse) thrust map and a
  first-order thrust lag, integrated with RK4. Linear models in ``nu`` miss its
  speed-dependent gains; a good lifting captures them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from c3d_asv.errors import CommandError
from c3d_asv.vessel.observation import Observation

__all__ = ["HammersteinToy", "LinearToy", "NonlinearToy", "NonlinearToyParams", "PolynomialToy"]


def _check_command(command: np.ndarray) -> np.ndarray:
    a = np.asarray(command, dtype=float).reshape(-1)
    if a.shape != (2,) or not np.isfinite(a).all():
        raise CommandError(f"command must be two finite numbers, got {command!r}")
    return np.clip(a, -1.0, 1.0)


class LinearToy:
    """A stable linear system ``nu_{k+1} = A nu_k + B a_k`` with three states and two inputs.

    Parameters
    ----------
    A : numpy.ndarray, optional
        (3, 3) state matrix (default: a stable, lightly coupled matrix).
    B : numpy.ndarray, optional
        (3, 2) input matrix.
    control_dt : float
        Period, s.
    noise_std : float
        Standard deviation of additive measurement noise on ``nu``.
    """

    def __init__(self, *, A: np.ndarray | None = None, B: np.ndarray | None = None,  # noqa: N803
                 control_dt: float = 0.1, noise_std: float = 0.0) -> None:
        self.A = np.array([[0.95, 0.02, 0.0], [-0.03, 0.90, 0.05], [0.0, -0.04, 0.85]]) if A is None else np.asarray(A, float)
        self.B = np.array([[0.05, 0.05], [0.01, -0.01], [0.04, -0.04]]) if B is None else np.asarray(B, float)
        self.control_dt = float(control_dt)
        self.noise_std = float(noise_std)
        self._x = np.zeros(3)
        self._k = 0
        self._rng = np.random.default_rng(0)

    def _obs(self) -> Observation:
        t = self._k * self.control_dt
        nu = self._x + self.noise_std * self._rng.standard_normal(3)
        return Observation(t=t, eta=np.zeros(3), nu=nu, pose_stamp=t, velocity_stamp=t)

    def reset(self, *, seed: int, initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Observation:
        self._rng = np.random.default_rng(seed)
        self._x = np.zeros(3)
        self._k = 0
        return self._obs()

    def step(self, command: np.ndarray) -> Observation:
        a = _check_command(command)
        self._x = self.A @ self._x + self.B @ a
        self._k += 1
        return self._obs()


class HammersteinToy(LinearToy):
    """``nu_{k+1} = A nu_k + B phi(a_{k-delay})`` with a convex, asymmetric ``phi``.

    ``phi(a) = a^2`` for ``a >= 0`` and ``-reverse a^2`` for ``a < 0`` on each input (almost
    nothing near zero, weak reverse: the shape of a propeller's thrust curve).

    Parameters
    ----------
    reverse : float
        Reverse gain relative to forward, in (0, 1].
    delay_steps : int
        Transport delay, whole control periods (commands before the first are 0).
    A, B, control_dt, noise_std
        As :class:`LinearToy`.
    """

    def __init__(self, *, reverse: float = 0.4, delay_steps: int = 0, A: np.ndarray | None = None,  # noqa: N803
                 B: np.ndarray | None = None, control_dt: float = 0.1, noise_std: float = 0.0) -> None:  # noqa: N803
        super().__init__(A=A, B=B, control_dt=control_dt, noise_std=noise_std)
        self.reverse = float(reverse)
        self.delay_steps = int(delay_steps)
        self._queue = np.zeros((self.delay_steps, 2))

    def phi(self, a: np.ndarray) -> np.ndarray:
        """The input nonlinearity, elementwise."""
        a = np.asarray(a, dtype=float)
        return np.where(a >= 0.0, a * a, -self.reverse * a * a)

    def reset(self, *, seed: int, initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Observation:
        self._queue = np.zeros((self.delay_steps, 2))
        return super().reset(seed=seed, initial_pose=initial_pose)

    def step(self, command: np.ndarray) -> Observation:
        a = _check_command(command)
        if self.delay_steps:
            acting = self._queue[0].copy()
            self._queue = np.vstack([self._queue[1:], a[None, :]])
        else:
            acting = a
        self._x = self.A @ self._x + self.B @ self.phi(acting)
        self._k += 1
        return self._obs()


@dataclass(frozen=True)
class NonlinearToyParams:
    """Parameters of :class:`NonlinearToy` (SI units, loosely WAM-V sized).

    Surge ``m u' = -d1 u - d2 u|u| + m v r + X``, sway ``m v' = -dv v - m u r``,
    yaw ``Iz r' = -dr r + N``, with ``X = T_p + T_s``, ``N = half_beam (T_s - T_p)``,
    and ``T`` following a target through a first-order lag ``lag_s``. The target thrust per
    side is ``fwd a`` (``thrust="linear"``, input-affine: the nonlinearity is all in the
    state, which a lifting of ``nu`` can capture) or ``fwd a^2`` for ``a > 0`` and
    ``rev a |a|`` otherwise (``thrust="quadratic"``, a nonlinearity in the input that no
    model with ``B a`` can represent).
    """

    mass: float = 250.0
    izz: float = 600.0
    d1: float = 50.0
    d2: float = 75.0
    dv: float = 60.0
    dr: float = 400.0
    half_beam: float = 1.0
    fwd: float = 240.0
    rev: float = 100.0
    lag_s: float = 0.25
    thrust: str = "linear"
    control_dt: float = 0.1
    substeps: int = 10


class NonlinearToy:
    """The nonlinear vessel-like toy of :class:`NonlinearToyParams` (Plant contract).

    Parameters
    ----------
    params : NonlinearToyParams, optional
        Dynamics parameters.
    noise_std : tuple of float
        Measurement noise standard deviations of ``(u, v, r)``.
    """

    def __init__(self, params: NonlinearToyParams | None = None, *,
                 noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.params = params or NonlinearToyParams()
        self.control_dt = self.params.control_dt
        self.noise_std = np.asarray(noise_std, dtype=float)
        self._x = np.zeros(5)  # u, v, r, T_port, T_stbd
        self._k = 0
        self._rng = np.random.default_rng(0)

    def _thrust_target(self, a: np.ndarray) -> np.ndarray:
        p = self.params
        if p.thrust == "linear":
            return p.fwd * a
        return np.where(a > 0, p.fwd * a * a, p.rev * a * np.abs(a))

    def _f(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        p = self.params
        u, v, r, tp, ts = x
        du = (-p.d1 * u - p.d2 * u * abs(u) + p.mass * v * r + tp + ts) / p.mass
        dv = (-p.dv * v - p.mass * u * r) / p.mass
        dr = (-p.dr * r + p.half_beam * (ts - tp)) / p.izz
        dt_ = (target - x[3:]) / p.lag_s
        return np.array([du, dv, dr, dt_[0], dt_[1]])

    def _obs(self) -> Observation:
        t = self._k * self.control_dt
        nu = self._x[:3] + self.noise_std * self._rng.standard_normal(3)
        return Observation(t=t, eta=np.zeros(3), nu=nu, pose_stamp=t, velocity_stamp=t)

    @property
    def true_nu(self) -> np.ndarray:
        """True ``(u, v, r)``."""
        return self._x[:3].copy()

    def reset(self, *, seed: int, initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Observation:
        self._rng = np.random.default_rng(seed)
        self._x = np.zeros(5)
        self._k = 0
        return self._obs()

    def step(self, command: np.ndarray) -> Observation:
        target = self._thrust_target(_check_command(command))
        h = self.control_dt / self.params.substeps
        x = self._x
        for _ in range(self.params.substeps):
            k1 = self._f(x, target)
            k2 = self._f(x + 0.5 * h * k1, target)
            k3 = self._f(x + 0.5 * h * k2, target)
            k4 = self._f(x + h * k3, target)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        self._x = x
        self._k += 1
        return self._obs()


class PolynomialToy:
    """Nonlinear system with inputs and an exact polynomial Koopman lifting.

    .. math::

        x_{1,k+1} = \\mu x_{1,k}, \\quad
        x_{2,k+1} = \\lambda x_{2,k} + (1 - \\lambda) x_{1,k}^2 + b\\, a_{1,k}, \\quad
        x_{3,k+1} = \\lambda x_{3,k} + (1 - \\lambda) x_{1,k}^3 + b\\, a_{2,k}.

    ``z = (x_1, x_2, x_3, x_1^2, x_1^3)`` evolves exactly linearly with the inputs entering
    linearly (``x_1`` is not driven, so its powers stay closed). ``x_1`` starts at a value
    drawn from the reset seed, uniform in ``[-x1_max, x1_max]``; ``x_2 = x_3 = 0``.

    Parameters
    ----------
    mu, lam, b : float
        Coefficients above.
    x1_max : float
        Range of the initial ``x_1``.
    control_dt : float
        Period, s (labels only).
    """

    def __init__(self, *, mu: float = 0.98, lam: float = 0.9, b: float = 0.1, x1_max: float = 1.5,
                 control_dt: float = 0.1) -> None:
        self.mu, self.lam, self.b, self.x1_max = float(mu), float(lam), float(b), float(x1_max)
        self.control_dt = float(control_dt)
        self._x = np.zeros(3)
        self._k = 0

    def _obs(self) -> Observation:
        t = self._k * self.control_dt
        return Observation(t=t, eta=np.zeros(3), nu=self._x.copy(), pose_stamp=t, velocity_stamp=t)

    def reset(self, *, seed: int, initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Observation:
        rng = np.random.default_rng(seed)
        self._x = np.array([rng.uniform(-self.x1_max, self.x1_max), 0.0, 0.0])
        self._k = 0
        return self._obs()

    def step(self, command: np.ndarray) -> Observation:
        a = _check_command(command)
        x1, x2, x3 = self._x
        lam = self.lam
        self._x = np.array([self.mu * x1,
                            lam * x2 + (1 - lam) * x1**2 + self.b * a[0],
                            lam * x3 + (1 - lam) * x1**3 + self.b * a[1]])
        self._k += 1
        return self._obs()
