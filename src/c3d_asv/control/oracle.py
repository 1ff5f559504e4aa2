"""The oracle: the cascade with an LQR on the true vessel model (perfect knowledge).

It is the reference for how close C3D comes to what is possible: the same outer loop and the
same LQR-with-integrator design, but the inner loop's model is the simulator's own dynamics
for the vessel's *current* hardware configuration (after any change, from the moment it
happens), linearised:

- *Rigid body and damping.* The simulator's own right-hand side
  (:func:`c3d_asv.vessel.dynamics.derivative` with the effective packed parameters) is
  differentiated by central differences about rest, with a step equal to a typical
  amplitude of each state (``OracleParams.amplitude``). For a quadratic damping
  :math:`d_1 x + d_2 x|x|` this gives the secant :math:`d_1 + d_2 a` at amplitude a (an
  equivalent linearisation over the operating range), for the linear terms it is exact.
  Coriolis terms, quadratic in the velocity, vanish at rest. Wind, waves and current are not
  known to the oracle (it knows the vessel, not the weather).
- *Thrusters.* The model's input is the thrust each motor is asked for, normalised by the
  full forward thrust :math:`T_{max}` (``w = T / T_max``). The command sent is the exact
  inverse of the thrust curve, :math:`a = T_{GLF}^{-1}(w T_{max})`, so the static curve is
  cancelled rather than linearised; ``w`` is saturated to the curve's range
  ``[T(-1), T(1)] / T_max``.
- *Thrust lag and input delay.* The motor thrusts are states (first-order lag, exact
  zero-order-hold discretisation) and the delay is a shift register of past ``w`` (with a
  fractional part handled by splitting the hold interval). These states are not measured:
  the oracle predicts them from the commands it sent, which is exact because they do not
  depend on the water.

The lifted state is ``z = (u, v, r, T_port/T_max, T_stbd/T_max, w_{k-1}, ..., w_{k-n})``, so
:class:`OracleModel` plugs into :class:`~c3d_asv.control.lqr.KoopmanLQR` unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from c3d_asv.control.cascade import CascadeController, CascadeParams
from c3d_asv.control.lqr import KoopmanLQRParams
from c3d_asv.control.outer import OuterLoopParams
from c3d_asv.errors import RiccatiError, ScenarioError
from c3d_asv.vessel.changes import Configuration, pack
from c3d_asv.vessel.dynamics import derivative
from c3d_asv.vessel.params import VesselParams

__all__ = ["OracleParams", "OracleModel", "OracleController", "linearise_vessel", "ThrustInverse", "oracle_unavailable"]


@dataclass(frozen=True)
class OracleParams:
    """How the true model is linearised.

    Parameters
    ----------
    amplitude : tuple of 3 floats
        Typical amplitudes of ``(u, v, r)`` (m/s, m/s, rad/s) used as the central-difference
        step (equivalent linearisation of the quadratic damping).
    """

    amplitude: tuple[float, float, float] = (0.5, 0.2, 0.15)

    def __post_init__(self) -> None:
        amp = np.asarray(self.amplitude, dtype=float)
        if amp.shape != (3,) or not np.all(np.isfinite(amp)) or np.any(amp <= 0):
            raise ScenarioError("oracle.amplitude: must be three finite numbers > 0")


class ThrustInverse:
    """Exact inverse of a thrust curve (monotone table), cmd for a wanted thrust.

    Parameters
    ----------
    curve : ThrustCurve
        The vessel's command-to-thrust map.
    n : int
        Table size.
    """

    def __init__(self, *, curve, n: int = 4001) -> None:
        cmd = np.linspace(-1.0, 1.0, n)
        thrust = np.maximum.accumulate(np.asarray(curve.thrust(cmd), dtype=float))
        # for a flat stretch keep its last command (the least aggressive one for a saturated
        # reverse); np.interp needs strictly increasing abscissae
        last = np.concatenate([np.diff(thrust) > 0.0, [True]])
        self._thrust = thrust[last]
        self._cmd = cmd[last]
        self.t_min = float(thrust[0])
        self.t_max = float(thrust[-1])

    def __call__(self, thrust: np.ndarray) -> np.ndarray:
        """Commands in [-1, 1] for wanted thrusts, N (clipped to the curve's range)."""
        return np.interp(np.clip(thrust, self.t_min, self.t_max), self._thrust, self._cmd)


def _continuous_jacobian(params: VesselParams, config: Configuration, amplitude) -> tuple[np.ndarray, np.ndarray, float]:
    """Jacobians of the simulator's right-hand side on ``(u, v, r, T_p, T_s)`` and on the thrust
    targets, about rest (central differences with the given velocity amplitudes)."""
    p = pack(params, config)
    lag = float(params.thrust_lag_s)

    def f(state5: np.ndarray, tc: np.ndarray) -> np.ndarray:
        s = np.zeros(9)
        s[3:8] = state5
        out = np.zeros(8)
        derivative(s, float(tc[0]), float(tc[1]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, p, out)
        return out[3:8]

    steps = np.concatenate([np.asarray(amplitude, dtype=float), [10.0, 10.0]])
    Ac = np.zeros((5, 5))
    x0 = np.zeros(5)
    tc0 = np.zeros(2)
    for j in range(5):
        dx = np.zeros(5)
        dx[j] = steps[j]
        Ac[:, j] = (f(x0 + dx, tc0) - f(x0 - dx, tc0)) / (2.0 * steps[j])
    Bc = np.zeros((5, 2))
    for j in range(2):
        dt = np.zeros(2)
        dt[j] = 10.0
        Bc[:, j] = (f(x0, tc0 + dt) - f(x0, tc0 - dt)) / 20.0
    return Ac, Bc, lag


def linearise_vessel(
    *, params: VesselParams, config: Configuration, control_dt: float, input_delay_s: float,
    oracle: OracleParams = OracleParams(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Discrete linear model of the vessel, input ``w = T / T_max`` per motor.

    Parameters
    ----------
    params : VesselParams
        Base (nominal) vessel parameters; ``config`` holds the changes.
    config : Configuration
        Current hardware configuration (efficiency, angles, trim, loads, hull drag).
    control_dt : float
        Control period, s.
    input_delay_s : float
        Transport delay, s (the simulator's quantised value).
    oracle : OracleParams
        Linearisation amplitudes.

    Returns
    -------
    A, B, C : numpy.ndarray
        Shapes ``(n, n)``, ``(n, 2)``, ``(3, n)`` with ``n = 5 + 2 * n_delay`` (lag) or
        ``3 + 2 * n_delay`` (no lag).
    n_delay : int
        Number of past inputs held in the shift register.
    """
    Ac5, Bc5, lag = _continuous_jacobian(params, config, oracle.amplitude)
    t_max = float(params.curve.thrust(1.0))
    if lag > 0.0:
        # normalise thrust states: T = t_max * tau -> columns 3,4 scaled, rows 3,4 unchanged
        S = np.diag([1.0, 1.0, 1.0, t_max, t_max])
        Ac = np.linalg.solve(S, Ac5 @ S)
        Bc = np.linalg.solve(S, Bc5 * t_max)
        nx = 5
    else:
        # no lag: the thrust is the target; the force Jacobian w.r.t. the thrust state
        Ac = Ac5[:3, :3]
        Bc = Ac5[:3, 3:5] * t_max
        nx = 3
    # delay = (d + f) * dt; during a period the input is w_{k-d-1} for f*dt, then w_{k-d}
    ratio = input_delay_s / control_dt
    d = int(math.floor(ratio + 1e-9))
    frac = ratio - d
    if frac < 1e-9:
        frac = 0.0

    def zoh(tau: float) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros((nx + 2, nx + 2))
        M[:nx, :nx] = Ac * tau
        M[:nx, nx:] = Bc * tau
        E = scipy.linalg.expm(M)
        return E[:nx, :nx], E[:nx, nx:]

    Phi, _ = zoh(control_dt)
    Phi0, G0 = zoh((1.0 - frac) * control_dt)     # w_{k-d} over the last (1-f) dt
    Phi1, G1 = zoh(frac * control_dt)               # w_{k-d-1} over the first f dt
    G1 = Phi0 @ G1
    n_delay = d + (1 if frac > 0.0 else 0)
    n = nx + 2 * n_delay
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    A[:nx, :nx] = Phi

    def slot(j: int) -> slice:  # w_{k-j} for j = 1..n_delay
        return slice(nx + 2 * (j - 1), nx + 2 * j)

    # contribution of w_{k-d} (G0) and w_{k-d-1} (G1)
    for lag_j, G in ((d, G0), (d + 1, G1)):
        if frac == 0.0 and lag_j == d + 1:
            continue
        if lag_j == 0:
            B[:nx, :] += G
        else:
            A[:nx, slot(lag_j)] += G
    # shift register: w_{k} -> slot 1, slot j -> slot j + 1
    if n_delay >= 1:
        B[slot(1), :] = np.eye(2)
        for j in range(1, n_delay):
            A[slot(j + 1), slot(j)] = np.eye(2)
    C = np.zeros((3, n))
    C[:, :3] = np.eye(3)
    return A, B, C, n_delay


class OracleModel:
    """The linearised true model as a lifted linear model with a state observer.

    ``lift(nu)`` returns the measured velocity with the predicted thrust and delay states;
    :meth:`observe_command` must be told every input ``w`` actually sent.

    Parameters
    ----------
    params : VesselParams
        Base vessel parameters.
    config : Configuration
        Current hardware configuration.
    control_dt, input_delay_s : float
        Control period and transport delay, s.
    oracle : OracleParams
        Linearisation settings.
    """

    def __init__(self, *, params: VesselParams, config: Configuration, control_dt: float,
                 input_delay_s: float, oracle: OracleParams = OracleParams()) -> None:
        self.A, self.B, self.C, self.n_delay = linearise_vessel(
            params=params, config=config, control_dt=control_dt, input_delay_s=input_delay_s,
            oracle=oracle)
        self.config = config
        self.n = self.A.shape[0]
        self._hidden = np.zeros(self.n - 3)

    def reset(self) -> None:
        """Vessel at rest, motors off, empty delay line."""
        self._hidden = np.zeros(self.n - 3)

    def transfer_state(self, other: "OracleModel") -> None:
        """Take over another model's predicted motor and delay states (after a change)."""
        if other.n == self.n:
            self._hidden = other._hidden.copy()

    def lift(self, nu: np.ndarray) -> np.ndarray:
        """``(u, v, r)`` measured, then the predicted hidden states."""
        z = np.empty(self.n)
        z[:3] = nu
        z[3:] = self._hidden
        return z

    def observe_command(self, *, nu: np.ndarray, w: np.ndarray) -> None:
        """Advance the predicted hidden states with the input ``w`` sent at this step."""
        del nu  # the hidden states do not depend on the velocity (A[3:, :3] = 0)
        self._hidden = self.A[3:, 3:] @ self._hidden + self.B[3:] @ np.asarray(w, dtype=float)


_ORACLE_NEEDS = ("base_params", "configuration", "control_dt")


def oracle_unavailable(plant) -> str | None:
    """Why the oracle cannot drive ``plant``, or None if it can.

    The oracle designs its LQR on the plant's true, current model, so it needs what the
    built-in simulator exposes (``base_params``, ``configuration``, ``control_dt``). A plant
    of the user's own, known only through the Plant contract, gives none of it.

    Parameters
    ----------
    plant : object
        The plant the oracle would drive.

    Returns
    -------
    str or None
        One sentence naming the first missing attribute, or None.
    """
    for attr in _ORACLE_NEEDS:
        if not hasattr(plant, attr):
            return (f"the plant does not expose '{attr}' (the built-in simulator does; the oracle needs "
                    f"its true parameters, which a plant of your own does not give)")
    return None


class OracleController(CascadeController):
    """Cascade with an LQR on the true, current vessel model (reads the plant's configuration).

    Parameters
    ----------
    plant : Simulator
        The simulator being controlled; the oracle reads ``plant.base_params``,
        ``plant.configuration``, ``plant.control_dt`` and the quantised input delay
        (``plant.delay_steps * plant.physics_dt``) at every step and re-designs when the
        configuration changes (a configuration whose Riccati equation has no stabilising
        solution, such as a dead motor, is tried once: one ``riccati_failed`` event, the
        previous gain kept until the configuration changes again).
    outer : OuterLoopParams
        Outer-loop settings (the same as the other cascades).
    lqr : KoopmanLQRParams
        Weights; ``a_min``/``a_max`` are replaced by the normalised thrust range.
    cascade : CascadeParams
        Failsafe settings.
    oracle : OracleParams
        Linearisation settings.
    name : str
        Controller name for the log.
    """

    def __init__(self, *, plant, outer: OuterLoopParams = OuterLoopParams(),
                 lqr: KoopmanLQRParams = KoopmanLQRParams(), cascade: CascadeParams = CascadeParams(),
                 oracle: OracleParams = OracleParams(), name: str = "oracle") -> None:
        why = oracle_unavailable(plant)
        if why is not None:
            raise ScenarioError(f"oracle: {why}")
        self.plant = plant
        self.oracle_params = oracle
        base = plant.base_params
        self._inverse = ThrustInverse(curve=base.curve)
        t_max = self._inverse.t_max
        self._t_max = t_max
        # the weights as given; the command range is that of the normalised thrust
        lqr = replace(lqr, a_min=self._inverse.t_min / t_max, a_max=1.0)
        model = self._build(plant.configuration)
        super().__init__(model=model, outer=outer, lqr=lqr, cascade=cascade, name=name)
        #: configuration whose LQR had no stabilising solution (not retried until it changes)
        self._unstabilisable: Configuration | None = None

    def _delay_s(self) -> float:
        plant = self.plant
        if hasattr(plant, "delay_steps") and hasattr(plant, "physics_dt"):
            return plant.delay_steps * plant.physics_dt
        return plant.base_params.input_delay_s

    def _build(self, config: Configuration) -> OracleModel:
        return OracleModel(params=self.plant.base_params, config=config, control_dt=self.plant.control_dt,
                           input_delay_s=self._delay_s(), oracle=self.oracle_params)

    def reset(self, *, goal) -> None:
        config = self.plant.configuration
        if config != self.inner.model.config:
            self.inner.set_model(self._build(config))
        self.inner.model.reset()
        self._unstabilisable = None
        super().reset(goal=goal)

    def _before_step(self, obs) -> None:
        config = self.plant.configuration
        current = self.inner.model
        if config != current.config and config != self._unstabilisable:
            new = self._build(config)
            new.transfer_state(current)
            try:
                self.inner.set_model(new)
            except RiccatiError as exc:
                # e.g. a dead motor: one input left for two integrated channels. The previous
                # gain is kept; the same configuration is not linearised and solved again at
                # every step (one event, not one per period)
                self._unstabilisable = config
                self._event(obs.t, "riccati_failed", {"reason": str(exc)})
            else:
                self._unstabilisable = None
                self._event(obs.t, "model_swap", {"version": "true model", "reason": "configuration changed"})

    def _to_command(self, w: np.ndarray) -> np.ndarray:
        return self._inverse(w * self._t_max)

    def _after_command(self, *, nu: np.ndarray, inner_output: np.ndarray, command: np.ndarray) -> None:
        # the input actually applied, in model units (exact: the curve is known)
        w = np.asarray(self.plant.base_params.curve.thrust(command), dtype=float) / self._t_max
        self.inner.model.observe_command(nu=nu, w=w)
