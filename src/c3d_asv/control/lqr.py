"""LQR with an integrator on a lifted linear (Koopman) model: the cascade's inner loop.

Paper section II.B.3. The lifted model (eqs. (eqq1)-(eqq2))

.. math:: z_{k+1} = A z_k + B a_k, \\qquad \\hat\\nu_k = C z_k, \\qquad z_k = g(\\nu_k)

is augmented with the integrator :math:`i_{k+1} = i_k + C_i\\hat\\nu_k - \\nu^{ref}_k`, where
:math:`C_i` selects surge speed and yaw rate, giving (eq. (aug_sys))

.. math::
    \\tilde z_{k+1} = \\tilde A\\tilde z_k + \\tilde B a_k - \\tilde B^{ref}\\nu^{ref}_k,\\quad
    \\tilde A = \\begin{bmatrix} I & C_i C \\\\ 0 & A\\end{bmatrix},\\;
    \\tilde B = \\begin{bmatrix} 0 \\\\ B\\end{bmatrix},\\;
    \\tilde B^{ref} = \\begin{bmatrix} I \\\\ 0\\end{bmatrix}.

With :math:`\\tilde Q = \\mathrm{blkdiag}(Q_i, C^T Q C)` the discrete algebraic Riccati
equation is solved (``scipy.linalg.solve_discrete_are``) for
:math:`K = (R + \\tilde B^T P\\tilde B)^{-1}\\tilde B^T P\\tilde A` and the command is
:math:`a_k = -K\\tilde z_k` (eq. (outerloop)), saturated to ``[a_min, a_max]``.

Choices (documented here because the paper leaves them open):

- *Timing.* At step k the command uses :math:`i_k`; the integrator is then advanced with the
  error of step k, exactly as the recursion is written.
- *Anti-windup: conditional integration.* While a command channel is saturated, the
  integrator increment is skipped if it would drive that channel further into saturation
  (its effect on the command, :math:`-K_i\\,\\Delta i`, has the sign of the violated limit).
  The integrator is also clamped to ``±integrator_limit`` per channel. ``anti_windup="none"``
  integrates unconditionally (the paper's literal law); ``"projected"`` (default) drops, once a
  channel has been saturated for ``projection_after_steps`` periods, only the part of the
  increment that pushes it (a dead motor must not stall the working one; see
  :class:`KoopmanLQRParams`).
- *Equilibrium.* The lifted model is used as learned: no reference feedforward and no shift
  of the origin. The integrator supplies the steady command for any constant reference
  (zero steady-state error whenever the closed loop is stable), so a lifting with a
  non-zero :math:`g(0)` or a thrust-curve offset is absorbed by :math:`i`.
- *Bumpless restart* (beyond the paper; :meth:`KoopmanLQR.reset` with ``command``). After a
  reset the integrator is zero, so the first command is the state feedback
  :math:`-K_z z` alone, which brakes a vessel under way. Given the command last sent, the
  next step instead sets the integrator to the least-squares solution of
  :math:`K_i i = -(w + K_z z + K_w w)`, clamped (w is the virtual input of that command,
  also taken as the previous input of the command-rate term), so that its command is that
  command again and the integrator evolves from there.
- *Static input map.* If the model has ``input_inverse`` (a Hammerstein model
  :math:`z_{k+1} = A z_k + B h(a_k)`, e.g. the DKR with a learned monotone input map), the
  LQR plans in the virtual input :math:`w = h(a)`: :math:`w` is saturated to
  :math:`[h(a_{min}), h(a_{max})]` per channel (``model.input_bounds`` for the default
  limits), anti-windup acts on :math:`w`, and the command sent is
  :math:`a = h^{-1}(w)` (``model.input_inverse``).
- *Command-rate weight* (beyond the paper; ``r_rate``, zero gives the paper's law exactly). The
  state is augmented once more with the previous virtual input :math:`w_{k-1}`
  (:math:`\\tilde z = (i, z, w_{k-1})`, :math:`w_{k-1}` advanced by the input itself) and the
  stage cost gains :math:`(w_k - w_{k-1})^T R_\\Delta (w_k - w_{k-1})`, i.e. the cross term
  :math:`2\\tilde z^T S w` with :math:`S = [0; 0; -R_\\Delta]` of the Riccati equation. The
  previous input is the saturated virtual input the loop itself commanded last.
- *Compiled step.* With numba (a dependency) one control period is one compiled call
  (:mod:`c3d_asv.control._kernels`; for a :class:`~c3d_asv.koopman.fast.FastKoopman` given
  no lifted state, the lifting too, :mod:`c3d_asv.control._fused`); it does the same arithmetic as the numpy code of
  :meth:`KoopmanLQR.step`, which stays the reference and the fallback, and gives the same
  floats (a test compares them bit for bit).
- *Stabilising solution.* A solution is accepted only if it is finite and the closed loop
  :math:`\\tilde A - \\tilde B K` has spectral radius below ``1 - stability_margin``;
  otherwise :class:`~c3d_asv.errors.RiccatiError` is raised and the controller keeps its
  previous model and gain.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.linalg

from c3d_asv.errors import C3DInputError, RiccatiError, ScenarioError

__all__ = [
    "LiftedLinearModel",
    "LinearLiftedModel",
    "KoopmanLQRParams",
    "KoopmanLQR",
    "augment",
    "solve_gain",
    "C_I",
]

#: The projection :math:`C_i` selecting surge speed and yaw rate from :math:`\nu = (u, v, r)`.
C_I = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
_NO_PAST = np.zeros((0, 2))  # the command history of a model that carries none (never written)


@runtime_checkable
class LiftedLinearModel(Protocol):
    """What the inner loop needs from a model: ``A (r, r)``, ``B (r, 2)``, ``C (3, r)``, ``lift``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def lift(self, nu: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class LinearLiftedModel:
    """A lifted linear model with a fixed linear (affine) lifting ``z = L nu + z0``.

    Useful for linear plants, tests and the oracle.

    Parameters
    ----------
    A : numpy.ndarray (r, r)
        Lifted state transition per control period.
    B : numpy.ndarray (r, 2)
        Input matrix, lifted units per unit command.
    C : numpy.ndarray (3, r)
        Output matrix, ``nu = C z``.
    L : numpy.ndarray (r, 3), optional
        Lifting matrix; default the first three lifted states are ``nu`` and the rest 0.
    z0 : numpy.ndarray (r,), optional
        Lifting offset; default 0.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    L: np.ndarray | None = None
    z0: np.ndarray | None = None

    def __post_init__(self) -> None:
        A, B, C = _check_model_shapes(self.A, self.B, self.C)
        r = A.shape[0]
        L = np.eye(r, 3) if self.L is None else np.asarray(self.L, dtype=float)
        z0 = np.zeros(r) if self.z0 is None else np.asarray(self.z0, dtype=float).reshape(-1)
        if L.shape != (r, 3):
            raise C3DInputError(f"Incompatible dimensions of L; expected ({r}, 3) but found {L.shape}")
        if z0.shape != (r,):
            raise C3DInputError(f"Incompatible dimensions of z0; expected ({r},) but found {z0.shape}")
        for name, value in (("A", A), ("B", B), ("C", C), ("L", L), ("z0", z0)):
            object.__setattr__(self, name, value)

    def lift(self, nu: np.ndarray) -> np.ndarray:
        """Lifted state ``L nu + z0``."""
        return self.L @ np.asarray(nu, dtype=float) + self.z0


def _matrix(name: str, value, n: int) -> np.ndarray:
    """A weight from a diagonal (n values) or a full (n, n) nested sequence."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ScenarioError(f"lqr.{name}: expected {n} diagonal values or an ({n}, {n}) matrix, "
                            f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"lqr.{name}: must be finite")
    if not np.allclose(arr, arr.T, atol=1e-12):
        raise ScenarioError(f"lqr.{name}: must be symmetric")
    if np.abs(arr).max() > _WEIGHT_MAX:
        raise ScenarioError(f"lqr.{name}: every entry must lie in [-{_WEIGHT_MAX:g}, {_WEIGHT_MAX:g}], "
                            f"got {np.abs(arr).max():g}")
    return arr


#: Largest weight entry, and smallest eigenvalue of the weights that must be positive definite:
#: beyond these the Riccati equation is too badly scaled to solve in double precision.
_WEIGHT_MAX = 1e9
_WEIGHT_MIN = 1e-9


@dataclass(frozen=True)
class KoopmanLQRParams:
    """Weights and limits of the inner loop.

    Parameters
    ----------
    q_i : sequence of 2 floats or 2x2
        :math:`Q_i`, weight of the integrator states (surge, yaw rate), positive definite.
    q : sequence of 3 floats or 3x3
        :math:`Q`, weight of :math:`\\hat\\nu = (u, v, r)`, positive semi-definite
        (enters :math:`\\tilde Q` as :math:`C^T Q C`).
    r : sequence of 2 floats or 2x2
        :math:`R`, weight of the commands (port, starboard), positive definite.
    r_rate : sequence of 2 floats or 2x2
        :math:`R_\\Delta`, weight of the change of the commands from one period to the next,
        positive semi-definite (zero: the paper's cost; module notes).
    a_min, a_max : float
        Command saturation (the thruster range is [-1, 1]).
    anti_windup : {"projected", "conditional", "none"}
        Integrator handling while saturated (see the module notes). ``"conditional"``: while a
        channel is saturated, an increment that would push it further is dropped whole.
        ``"projected"`` (default): the same, except once a channel has been saturated for
        ``projection_after_steps`` periods in a row: then only the part of the increment that
        pushes that channel is dropped (the increment is projected onto the null space of its
        row of :math:`K_i`), so the other thruster keeps integrating; with both channels pushed
        further nothing is integrated. A motor that has died (or is fouled) stays saturated,
        and under the conditional rule it stalls the working one with it. Measured with a dead
        port motor (0 % at 60 s while holding station in a 1.5 m/s breeze, seeds 0-5; last
        60 s of the run): C3D nominal 1.34 m / 8.8 deg conditional, 0.58 m / 17.8 deg projected
        at once, 0.53 m / 16.6 deg after 50 periods (the working motor keeps position at the
        cost of heading); the oracle 1.07 / 13.3 -> 0.63 / 17.9 (at once). On the tuning
        problems (seeds 1000-1047, C3D nominal, objective m + rad over the paper's window;
        last 60 s) conditional 1.723 / 1.761, projected at once 1.922 / 2.048 (a thruster
        saturated for a moment in a turn lets the other wind up), after 30 periods 1.722 /
        1.794, after 50 periods 1.727 / 1.764; the study and the held-out files are the same
        with 50 periods as with the conditional rule (every figure of the study to the second
        decimal; the held-out files' summed C3D error 19.64 -> 19.66 m): nothing there stays
        saturated for 5 s.
    projection_after_steps : int
        Control periods a channel must have been saturated in a row before ``"projected"``
        projects instead of dropping the increment (0: at once; 50 = 5 s at the 10 Hz loop).
    integrator_limit : float
        Clamp on each integrator state (units of the integrated error, m/s and rad/s summed
        per control period); ``inf`` disables it.
    stability_margin : float
        The closed loop must have spectral radius below ``1 - stability_margin``.

    Notes
    -----
    Defaults. ``q_i`` and ``r`` come from ``benchmarks/tune_lqr.py`` (tuning seeds only, with
    the paper's cost). The command-rate weight ``r_rate = (2, 2)``
    with the yaw-rate weight raised from 100 to 400 was chosen with C3D nominal on tuning
    problems (:mod:`c3d_asv.control.tuning`, nominal and changed vessels; objective mean
    distance m + mean heading rad over the paper's window; "last 60 s" the same over the end
    of each 150 s run; command change: mean :math:`|a_k - a_{k-1}|` from the arrival on):
    on seeds 1048-1095 (96 problems) 1.649 -> 1.593, last 60 s 1.728 -> 1.713, command change
    0.29 -> 0.16 (``r_rate`` 1: 1.632 / 1.772 / 0.19; 4: 1.616 / 1.749 / 0.13; 2 with a yaw
    weight of 800: 1.642 / 1.763 / 0.17); held out, seeds 1096-1127 (64 problems): 1.819 ->
    1.815, last 60 s 1.861 -> 1.897, command change 0.28 -> 0.15. The same accuracy within the
    noise with half the thruster chatter: the LQR inverts the thrusters' soft dead band, and
    without the rate weight the sensor noise makes the commands jump across it.

    While holding station C3D nominal's surge swings by about 0.2 m/s at 0.4 Hz (the oracle's
    by 0.03 m/s) and its mean command magnitude is 0.54 against the oracle's 0.40. Heavier
    command weights damp it, but did not hold up on other seeds (C3D nominal, nominal /
    changed / launch-changed tuning problems, summed objective over the paper's window /
    last 60 s): seeds 1000-1031 4.581 / 4.145 with the defaults, ``r = (4, 4)`` 4.486 /
    4.083, ``(8, 8)`` 4.420 / 4.079, ``(16, 16)`` 4.844 / 4.509, surge weight ``q[0] = 20``
    4.521 / 4.140, ``r_rate = (6, 6)`` 4.554 / 4.191; on seeds 1032-1095 the defaults 4.367 /
    4.271, ``(4, 4)`` 4.534 / 4.428, ``(8, 8)`` 4.639 / 4.409. The defaults stay.
    """

    q_i: tuple = (1.0, 8.0)
    q: tuple = (2.0, 0.0, 400.0)
    r: tuple = (1.0, 1.0)
    r_rate: tuple = (2.0, 2.0)
    a_min: float = -1.0
    a_max: float = 1.0
    anti_windup: str = "projected"
    projection_after_steps: int = 50
    integrator_limit: float = 50.0
    stability_margin: float = 1e-9

    def __post_init__(self) -> None:
        qi = _matrix("q_i", self.q_i, 2)
        q = _matrix("q", self.q, 3)
        r = _matrix("r", self.r, 2)
        if np.linalg.eigvalsh(_matrix("r_rate", self.r_rate, 2)).min() < -1e-12:
            raise ScenarioError("lqr.r_rate: must be positive semi-definite")
        if np.linalg.eigvalsh(qi).min() < _WEIGHT_MIN:
            raise ScenarioError(f"lqr.q_i: must be positive definite, its eigenvalues >= {_WEIGHT_MIN:g}")
        if np.linalg.eigvalsh(q).min() < -1e-12:
            raise ScenarioError("lqr.q: must be positive semi-definite")
        if np.linalg.eigvalsh(r).min() < _WEIGHT_MIN:
            raise ScenarioError(f"lqr.r: must be positive definite, its eigenvalues >= {_WEIGHT_MIN:g}")
        for name in ("a_min", "a_max", "integrator_limit", "stability_margin"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
                raise ScenarioError(f"lqr.{name}: must be a number, got {value!r}")
        if not (math.isfinite(self.a_min) and math.isfinite(self.a_max) and self.a_min < self.a_max):
            raise ScenarioError(f"lqr.a_min/a_max: need finite a_min < a_max, got "
                                f"{self.a_min!r}, {self.a_max!r}")
        if not self.integrator_limit > 0.0:
            raise ScenarioError(f"lqr.integrator_limit: must be > 0, got {self.integrator_limit!r}")
        if not (0.0 <= self.stability_margin < 1.0):
            raise ScenarioError(f"lqr.stability_margin: must be in [0, 1), got {self.stability_margin!r}")
        n = self.projection_after_steps
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ScenarioError(f"lqr.projection_after_steps: must be an integer >= 0, got {n!r}")
        if self.anti_windup not in ("conditional", "projected", "none"):
            raise ScenarioError(f"lqr.anti_windup: must be 'conditional', 'projected' or 'none', "
                                f"got {self.anti_windup!r}")

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q_i, Q, R)`` as arrays."""
        return _matrix("q_i", self.q_i, 2), _matrix("q", self.q, 3), _matrix("r", self.r, 2)

    def rate_matrix(self) -> np.ndarray:
        """:math:`R_\\Delta` as a (2, 2) array."""
        return _matrix("r_rate", self.r_rate, 2)


def _check_model_shapes(A, B, C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise C3DInputError(f"Incompatible dimensions of A; expected (r, r) but found {A.shape}")
    r = A.shape[0]
    if B.shape != (r, 2):
        raise C3DInputError(f"Incompatible dimensions of B; expected ({r}, 2) but found {B.shape}")
    if C.shape != (3, r):
        raise C3DInputError(f"Incompatible dimensions of C; expected (3, {r}) but found {C.shape}")
    for name, m in (("A", A), ("B", B), ("C", C)):
        if not np.all(np.isfinite(m)):
            raise C3DInputError(f"model matrix {name} holds NaN or inf")
    return A, B, C


def augment(*, A, B, C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The augmented system of eq. (aug_sys).

    Returns
    -------
    (A_tilde, B_tilde, B_ref) : tuple of numpy.ndarray
        Shapes ``(2 + r, 2 + r)``, ``(2 + r, 2)`` and ``(2 + r, 2)``.
    """
    A, B, C = _check_model_shapes(A, B, C)
    r = A.shape[0]
    At = np.zeros((2 + r, 2 + r))
    At[:2, :2] = np.eye(2)
    At[:2, 2:] = C_I @ C
    At[2:, 2:] = A
    Bt = np.zeros((2 + r, 2))
    Bt[2:, :] = B
    Bref = np.zeros((2 + r, 2))
    Bref[:2, :] = np.eye(2)
    return At, Bt, Bref


def solve_gain(*, A, B, C, params: KoopmanLQRParams) -> tuple[np.ndarray, np.ndarray]:
    """Solve the DARE for the augmented system and return ``(K, P)``.

    Parameters
    ----------
    A, B, C : array_like
        Lifted model, shapes ``(r, r)``, ``(r, 2)``, ``(3, r)``.
    params : KoopmanLQRParams
        Weights.

    Returns
    -------
    K : numpy.ndarray (2, 2 + r) or (2, 4 + r)
        Feedback gain on :math:`\\tilde z = (i, z)`, or on :math:`(i, z, w_{k-1})` with a
        command-rate weight (module notes).
    P : numpy.ndarray
        Riccati solution, of the same order.

    Raises
    ------
    RiccatiError
        No finite stabilising solution exists (e.g. an unstable mode that the thrusters
        cannot reach), or the closed loop is not strictly stable.
    """
    A, B, C = _check_model_shapes(A, B, C)
    At, Bt, _ = augment(A=A, B=B, C=C)
    Qi, Q, R = params.matrices()
    r = A.shape[0]
    Qt = np.zeros((2 + r, 2 + r))
    Qt[:2, :2] = Qi
    Qt[2:, 2:] = C.T @ Q @ C
    Rd = params.rate_matrix()
    cross = None
    if np.any(Rd != 0.0):                       # (i, z, w_prev): module notes
        n = 2 + r
        At2 = np.zeros((n + 2, n + 2))
        At2[:n, :n] = At
        Bt2 = np.zeros((n + 2, 2))
        Bt2[:n] = Bt
        Bt2[n:] = np.eye(2)
        Qt2 = np.zeros((n + 2, n + 2))
        Qt2[:n, :n] = Qt
        Qt2[n:, n:] = Rd
        cross = np.zeros((n + 2, 2))
        cross[n:] = -Rd
        At, Bt, Qt, R = At2, Bt2, Qt2, R + Rd
    try:
        P = scipy.linalg.solve_discrete_are(At, Bt, Qt, R, s=cross)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"discrete Riccati equation has no stabilising solution: {exc}") from exc
    if not np.all(np.isfinite(P)):
        raise RiccatiError("discrete Riccati equation solution is not finite")
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R + Bt.T @ P @ Bt, Bt.T @ P @ At + (cross.T if cross is not None else 0.0))
    rho = float(np.max(np.abs(np.linalg.eigvals(At - Bt @ K))))
    if not math.isfinite(rho) or rho >= 1.0 - params.stability_margin:
        raise RiccatiError(f"LQR closed loop is not stable (spectral radius {rho:.6f})")
    return K, P


def _state_slot(at: int, doc: str) -> property:
    """A (2,) view of :class:`KoopmanLQR`'s state vector at ``at``; setting it makes a new vector
    (values read before, views of the old one, do not change)."""

    def get(self) -> np.ndarray:
        return self._s[at:at + 2]

    def put(self, value: np.ndarray) -> None:
        s = self._s.copy()
        s[at:at + 2] = np.asarray(value, dtype=float).reshape(2)
        self._s = s

    return property(get, put, doc=doc)


class KoopmanLQR:
    """The inner loop: LQR with integrator on a lifted linear model.

    Parameters
    ----------
    model : LiftedLinearModel
        Any object with ``A (r, r)``, ``B (r, 2)``, ``C (3, r)`` and ``lift(nu) -> (r,)``.
    params : KoopmanLQRParams
        Weights and limits.

    Raises
    ------
    RiccatiError
        The first model has no stabilising LQR (there is no previous gain to keep).

    Examples
    --------
    >>> import numpy as np
    >>> plant = LinearLiftedModel(A=np.diag([0.9, 0.8, 0.85]),
    ...                           B=np.array([[0.1, 0.1], [0.0, 0.0], [-0.05, 0.05]]),
    ...                           C=np.eye(3))
    >>> lqr = KoopmanLQR(model=plant, params=KoopmanLQRParams())
    >>> lqr.K.shape  # on (i, z, w_prev): the default weighs the command change too
    (2, 7)
    >>> a0 = lqr.step(nu=np.zeros(3), nu_ref=np.array([0.5, 0.0]))
    >>> bool(np.all(a0 == 0.0))  # the integrator starts at zero: no command yet
    True
    >>> a1 = lqr.step(nu=np.zeros(3), nu_ref=np.array([0.5, 0.0]))
    >>> bool(a1[0] > 0.0 and a1[1] > 0.0)  # then both thrusters push forward
    True
    """

    def __init__(self, *, model: LiftedLinearModel, params: KoopmanLQRParams = KoopmanLQRParams()) -> None:
        if not isinstance(params, KoopmanLQRParams):
            raise ScenarioError(f"lqr: expected KoopmanLQRParams, got {type(params).__name__}")
        self.params = params
        self._lo = float(params.a_min)
        self._hi = float(params.a_max)
        self._limit = float(params.integrator_limit)
        self._conditional = params.anti_windup in ("conditional", "projected")
        self._projected = params.anti_windup == "projected"
        self._project_after = int(params.projection_after_steps)
        self._sat_steps = np.zeros(2, dtype=np.int64)  # periods each channel has been saturated in a row
        self._mode = 2 if self._projected else (1 if self._conditional else 0)
        try:
            from c3d_asv.control._kernels import lqr_step
        except ImportError:  # numba missing: the numpy path
            lqr_step = None
        self._kernel = lqr_step
        self._fused = self._pack = None  # lift_lqr_step and pack_constants, loaded with the first FastKoopman model
        # the loop's state: command (2), unsaturated input (2), integrator (2), previous input (2),
        # then 1 (the compiled step's output, see _kernels.lqr_step)
        self._s = np.zeros(9)
        self._bumpless: np.ndarray | None = None
        self._bundle: tuple | None = None
        self.set_model(model)

    # -- model management ---------------------------------------------------------------
    def set_model(self, model: LiftedLinearModel) -> None:
        """Re-solve the Riccati equation for a new model and swap it in atomically.

        Raises
        ------
        RiccatiError
            No stabilising solution; the previous model and gain stay in use.
        """
        A, B, C = _check_model_shapes(model.A, model.B, model.C)
        K, P = solve_gain(A=A, B=B, C=C, params=self.params)
        r = A.shape[0]
        Ki = np.ascontiguousarray(K[:, :2])
        Kz = np.ascontiguousarray(K[:, 2:2 + r])
        Kw = np.ascontiguousarray(K[:, 2 + r:]) if K.shape[1] > 2 + r else None
        CiC = np.ascontiguousarray(C_I @ C)
        inverse = getattr(model, "input_inverse", None)
        input_map = getattr(model, "input_map", None)
        if callable(inverse) and callable(input_map):  # plan in w = h(a), send h^{-1}(w)
            lo_w = np.asarray(input_map(np.full(2, self._lo)), dtype=float).reshape(2)
            hi_w = np.asarray(input_map(np.full(2, self._hi)), dtype=float).reshape(2)
            bounds = (float(lo_w[0]), float(lo_w[1]), float(hi_w[0]), float(hi_w[1]))
        else:
            inverse = None
            bounds = (self._lo, self._lo, self._hi, self._hi)
        compiled = self._kernel_args(model, bounds, inverse, Kw) if self._kernel is not None else None
        if compiled is not None:  # compile (or load the cached kernels) now, not in the loop
            self._kernel(Ki, Kz, compiled[0], Kw is not None, CiC, np.zeros(r), np.zeros(9), np.zeros(2),
                         compiled[1], np.zeros(2, dtype=np.int64), self._mode, self._project_after, self._limit,
                         *compiled[2:6])
        fused = None  # (delay, the packed constants of lift_lqr_step) for a model lifted in the same call
        if compiled is not None and compiled[6] is not None:
            if self._fused is None:
                from c3d_asv.control._fused import lift_lqr_step, pack_constants
                self._fused, self._pack = lift_lqr_step, pack_constants
            lifting = compiled[6]
            fused = (lifting[-1], self._pack(lifting=lifting, Ki=Ki, Kz=Kz, Kw=compiled[0], has_kw=Kw is not None,
                                             CiC=CiC, bounds=compiled[1], mode=self._mode,
                                             project_after=self._project_after, limit=self._limit,
                                             inv_code=compiled[2]))
            self._fused(np.zeros(3), np.zeros((fused[0], 2)), np.zeros(9), np.zeros(2), np.zeros(2, dtype=np.int64),
                        *fused[1])
        # one assignment: a concurrent reader sees either the old or the new bundle
        self._bundle = (model, K, P, Ki, Kz, CiC, bounds, inverse, Kw, fused, compiled)

    @staticmethod
    def _kernel_args(model, bounds, inverse, Kw):
        """``(Kw, bounds, inverse code, knots, v0, v1, lifting)`` for the compiled step (see
        :mod:`c3d_asv.control._kernels`; ``lifting``: the model's compiled lifting arguments for
        :func:`~c3d_asv.control._fused.lift_lqr_step`, or None), or None if the model's
        inverse map is not one the kernel knows (the numpy path then runs)."""
        kw = np.zeros((2, 2)) if Kw is None else Kw
        b = np.array(bounds, dtype=float)
        unit = np.array([-1.0, 1.0])
        if inverse is None:
            return kw, b, 0, unit, unit, unit, None
        # (a FastKoopman exists only once its module is loaded: no import of the Koopman
        # package, and so of torch, for other models)
        fast = sys.modules.get("c3d_asv.koopman.fast")
        if fast is None or not isinstance(model, fast.FastKoopman):
            return None
        lifting = model.lift_kernel_arguments
        tables = model.input_map_tables
        if tables is None:
            return kw, b, 1, unit, unit, unit, lifting
        knots, v0, v1 = tables
        return kw, b, 2, knots, v0, v1, lifting

    @property
    def model(self) -> LiftedLinearModel:
        """The model in use."""
        return self._bundle[0]

    @property
    def K(self) -> np.ndarray:
        """Feedback gain (2, 2 + r) on :math:`(i, z)` (with a command-rate weight (2, 4 + r) on
        :math:`(i, z, w_{k-1})`)."""
        return self._bundle[1]

    @property
    def P(self) -> np.ndarray:
        """Riccati solution."""
        return self._bundle[2]

    @property
    def reverse_ratio(self) -> float:
        """Astern authority of the model in use: the smaller over the two thrusters of
        ``(h(0) - h(a_min)) / (h(a_max) - h(0))``, the thrust a full astern command gives as a
        fraction of full ahead, as the LQR plans it (its input map ``h``, or the identity).
        About 0.45 for the WAM-V 16's learnt map (its motors give 100 N astern and 250 N
        ahead), 0.05 for the same hull on motors that give no thrust astern."""
        model, bounds = self._bundle[0], self._bundle[6]
        input_map = getattr(model, "input_map", None) if self._bundle[7] is not None else None
        zero = np.asarray(input_map(np.zeros(2)), dtype=float).reshape(2) if input_map is not None else np.zeros(2)
        lo, hi = np.array(bounds[:2], dtype=float), np.array(bounds[2:], dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = (zero - lo) / (hi - zero)
        return float(np.min(np.where(np.isfinite(ratio), ratio, 0.0)))

    integrator = _state_slot(4, "The integrator state :math:`i_k` (2,), (m/s, rad/s) x periods.")
    last_unsaturated = _state_slot(2, "The last step's input before saturation (2,) (the virtual input for a model "
                                      "with an input map).")
    _w_prev = _state_slot(6, "The previous (saturated virtual) input of the command-rate term (2,).")

    def reset(self, *, command: np.ndarray | None = None) -> None:
        """Restart the loop: zero the integrator (``i_0 = 0``) and the remembered previous input.

        Parameters
        ----------
        command : numpy.ndarray (2,), optional
            The command last sent to the thrusters, in [-1, 1] (bumpless transfer, beyond the
            paper; module notes). The next :meth:`step` then sets the integrator so that its
            command equals this one (before the integrator update), and the previous input of
            the command-rate weight is this command: the restart does not jump the thrusters.
            ``None``: the integrator starts at zero, the paper's :math:`i_0 = 0`.
        """
        self._s = np.zeros(9)
        self._bumpless = None
        self._sat_steps = np.zeros(2, dtype=np.int64)
        if command is not None:
            a = np.asarray(command, dtype=float).reshape(-1)
            if a.shape != (2,) or not np.all(np.isfinite(a)):
                raise C3DInputError(f"command: need two finite numbers, got {command!r}")
            a = np.clip(a, self._lo, self._hi)
            model, inverse = self._bundle[0], self._bundle[7]
            w = a if inverse is None else np.asarray(model.input_map(a), dtype=float).reshape(2)
            self._w_prev = w
            self._bumpless = w

    # -- control ------------------------------------------------------------------------
    def step(self, *, nu: np.ndarray, nu_ref: np.ndarray, z: np.ndarray | None = None,
             past: np.ndarray | None = None) -> np.ndarray:
        """One control period: command from the current state, then integrator update.

        Parameters
        ----------
        nu : numpy.ndarray (3,)
            Measured body velocity ``(u, v, r)``, m/s, m/s, rad/s.
        nu_ref : numpy.ndarray (2,)
            Reference ``(u_ref, r_ref)``, m/s and rad/s.
        z : numpy.ndarray (r,), optional
            Lifted state if already computed; otherwise ``model.lift(nu)``, or
            ``model.lift_with_history(nu, past)`` if ``past`` is given (lifted in the same
            compiled call as the step for a :class:`~c3d_asv.koopman.fast.FastKoopman`).
        past : numpy.ndarray (k, 2), optional
            The last ``k = model.input_delay_steps`` commands in time order, for a model that
            carries past commands in its lifted state (used only when ``z`` is None).

        Returns
        -------
        numpy.ndarray (2,)
            Saturated command ``(a_port, a_starboard)`` (``model.input_inverse`` of the
            saturated virtual input for a model with an input map); NaN if the lifted state
            is not finite, and then the loop's state (integrator, previous input) is unchanged.
        """
        bundle = self._bundle
        fused = bundle[9]
        if z is None and fused is not None and self._bumpless is None:
            nu = np.asarray(nu, dtype=float)
            past = _NO_PAST if past is None else np.asarray(past, dtype=float)
            if nu.shape == (3,) and past.shape == (fused[0], 2):
                return self._took(self._fused(nu, past, self._s, np.asarray(nu_ref, dtype=float), self._sat_steps,
                                              *fused[1]))
        model, _, _, Ki, Kz, CiC, (lo0, lo1, hi0, hi1), inverse, Kw, _, compiled = bundle
        if z is None:
            z = model.lift(nu) if past is None else model.lift_with_history(nu, past)
        if self._bumpless is not None and np.all(np.isfinite(z)):
            self.integrator = self._bumpless_integrator(Ki, Kz, Kw, z, self._bumpless)
            self._bumpless = None
        if compiled is not None:
            out = self._kernel(Ki, Kz, compiled[0], Kw is not None, CiC, np.asarray(z, dtype=float), self._s,
                               np.asarray(nu_ref, dtype=float), compiled[1], self._sat_steps,
                               self._mode, self._project_after, self._limit, compiled[2], compiled[3],
                               compiled[4], compiled[5])
            return self._took(out)
        if not np.all(np.isfinite(z)):
            return np.full(2, np.nan)
        i = self.integrator
        a_raw = -(Ki @ i) - (Kz @ z)
        if Kw is not None:
            a_raw = a_raw - Kw @ self._w_prev
        r0, r1 = float(a_raw[0]), float(a_raw[1])
        a = np.array([min(max(r0, lo0), hi0), min(max(r1, lo1), hi1)])
        e = CiC @ z - nu_ref
        sat0 = r0 > hi0 or r0 < lo0
        sat1 = r1 > hi1 or r1 < lo1
        self._sat_steps[0] = self._sat_steps[0] + 1 if sat0 else 0
        self._sat_steps[1] = self._sat_steps[1] + 1 if sat1 else 0
        if self._conditional and (sat0 or sat1):
            push = -(Ki @ e)
            p0, p1 = float(push[0]), float(push[1])
            v0 = (r0 > hi0 and p0 > 0.0) or (r0 < lo0 and p0 < 0.0)
            v1 = (r1 > hi1 and p1 > 0.0) or (r1 < lo1 and p1 < 0.0)
            if v0 and v1:
                e = np.zeros(2)
            elif v0 or v1:
                e = self._without_push(e, Ki[0 if v0 else 1], self._sat_steps[0 if v0 else 1])
        command = a if inverse is None else np.asarray(inverse(a), dtype=float)
        self._s = np.concatenate([command.reshape(2), a_raw, self._clamped(i + e), a, [1.0]])
        return command

    def _took(self, out: np.ndarray) -> np.ndarray:
        """The command of a compiled step's output, whose state it keeps (see ``lqr_step``)."""
        if out[8] == 1.0:  # (0: a non-finite lifted state, nothing changed)
            self._s = out
        return out[0:2]

    def _without_push(self, e: np.ndarray, row: np.ndarray, saturated_steps: int) -> np.ndarray:
        """The integrator increment ``e`` without what pushes a saturated channel further (its
        row of :math:`K_i` is ``row``): all of it (conditional rule), or, with the projected
        rule once the channel has been saturated ``projection_after_steps`` periods, only its
        component along ``row``, so the other channel keeps integrating."""
        nn = float(row @ row)
        if not (self._projected and saturated_steps >= self._project_after and nn > 0.0):
            return np.zeros(2)
        return e - row * (float(row @ e) / nn)

    def _clamped(self, i: np.ndarray) -> np.ndarray:
        """``i`` clamped to ``±integrator_limit`` per channel."""
        if self._limit < math.inf:
            return np.minimum(np.maximum(i, -self._limit), self._limit)
        return i

    def _bumpless_integrator(self, Ki, Kz, Kw, z, w) -> np.ndarray:
        """The integrator state for which :math:`-K_i i - K_z z - K_w w_{k-1} = w` (least
        squares if :math:`K_i` is singular), clamped to ``integrator_limit``."""
        rhs = -(np.asarray(w, dtype=float) + Kz @ z)
        if Kw is not None:
            rhs = rhs - Kw @ self._w_prev
        i, *_ = np.linalg.lstsq(Ki, rhs, rcond=None)
        return self._clamped(i) if np.all(np.isfinite(i)) else np.zeros(2)
