"""What every lifted linear model shares: the contract, closed-form least squares, rank checks.

A lifted linear model (eqs. (3)-(4)) is

.. math:: z_k = g(\\nu_k), \\qquad z_{k+1} = A z_k + B a_k, \\qquad \\nu_k = C z_k,

and the inner-loop LQR needs exactly ``A`` (r, r), ``B`` (r, 2), ``C`` (3, r) and ``lift(nu)``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from c3d_asv.errors import C3DInputError, DegenerateDataError, NotFittedError

__all__ = ["MAX_INPUT_DELAY_STEPS", "LiftedLinearModel", "PredictorMixin", "closed_form_ab", "check_training_data", "check_lifted_rank",
           "history_rows", "assemble_shift", "append_history", "STATE_NAMES", "INPUT_NAMES"]

#: Most past commands a model's lifted state may carry (``input_delay_steps``).
MAX_INPUT_DELAY_STEPS = 50

STATE_NAMES = ("u", "v", "r")
INPUT_NAMES = ("a_port", "a_stbd")

#: Smallest acceptable ratio of the smallest to the largest singular value of a data
#: matrix that must have full row rank (eqs. (12)-(13)).
RANK_RTOL = 1e-9


@runtime_checkable
class LiftedLinearModel(Protocol):
    """Anything the Koopman LQR inner loop can use."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def lift(self, nu: np.ndarray) -> np.ndarray: ...


def closed_form_ab(g: np.ndarray, g_next: np.ndarray, u: np.ndarray, *, ridge: float = 0.0,
                   affine: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[A, B] = Gbar [G; U]^+`` (eq. (12)), with an optional relative Tikhonov term.

    Parameters
    ----------
    g, g_next : numpy.ndarray
        (N, r) lifted states ``g(nu_k)`` and ``g(nu_{k+1})`` (rows are samples, the transpose
        of the paper's column stacking).
    u : numpy.ndarray
        (N, m) inputs.
    ridge : float
        ``lambda``: solves ``(V^T V + lambda tr(V^T V)/(r+m) I) K = V^T Gbar`` with
        ``V = [G, U]``; 0 gives the pseudo-inverse solution.
    affine : bool
        Append a row of ones to ``U`` and return its column as the constant term ``d``.

    Returns
    -------
    A, B, d : numpy.ndarray
        (r, r), (r, m) and (r,) (zeros unless ``affine``).
    """
    parts = [g, u] + ([np.ones((g.shape[0], 1))] if affine else [])
    v = np.hstack(parts)
    r, m = g.shape[1], u.shape[1]
    if ridge > 0:
        gram = v.T @ v
        lam = ridge * np.trace(gram) / gram.shape[0]
        k = np.linalg.solve(gram + lam * np.eye(gram.shape[0]), v.T @ g_next)
    else:
        k = np.linalg.lstsq(v, g_next, rcond=None)[0]
    d = k[r + m].copy() if affine else np.zeros(g_next.shape[1])
    return k[:r].T.copy(), k[r:r + m].T.copy(), d


def history_rows(segments: list[tuple[int, int]], n: int, delay: int) -> np.ndarray:
    """(n, delay) row indices of ``a_{i-1}, ..., a_{i-delay}`` inside row i's segment (-1 before its start)."""
    start = np.zeros(n, dtype=np.int64)
    for s, e in segments:
        start[s:e] = s
    rows = np.arange(n)[:, None] - np.arange(1, delay + 1)[None, :]
    return np.where(rows >= start[:, None], rows, -1)


def assemble_shift(a_top: np.ndarray, b_top: np.ndarray, d_top: np.ndarray,
                   delay: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full ``A, B, d`` of a lifted state ``[g; w_{k-1}; ...; w_{k-delay}]``.

    ``a_top`` (r_g, r_g + 2 delay), ``b_top`` (r_g, 2) and ``d_top`` (r_g,) are the regressed
    rows; the past-input slots form an exact shift register (slot 1 <- ``w_k``, slot j+1 <-
    slot j).
    """
    if delay == 0:
        return a_top, b_top, d_top
    r_g = a_top.shape[0]
    r = r_g + 2 * delay
    a_m = np.zeros((r, r))
    a_m[:r_g] = a_top
    for j in range(1, delay):
        a_m[r_g + 2 * j:r_g + 2 * j + 2, r_g + 2 * (j - 1):r_g + 2 * j] = np.eye(2)
    b_m = np.zeros((r, 2))
    b_m[:r_g] = b_top
    b_m[r_g:r_g + 2] = np.eye(2)
    return a_m, b_m, np.concatenate([d_top, np.zeros(2 * delay)])


def append_history(g: np.ndarray, past_actions: np.ndarray, delay: int, inputs) -> np.ndarray:
    """``[g, h(a_{t-1}), ..., h(a_{t-delay})]`` from lifted ``g`` (r_g,) or (N, r_g) and the past
    commands (delay, 2) or (N, delay, 2) **in time order** (the last row is ``a_{t-1}``)."""
    past = np.asarray(past_actions, dtype=float)
    single = g.ndim == 1
    want = (delay, 2) if single else (g.shape[0], delay, 2)
    if past.shape != want:
        raise C3DInputError(f"past_actions must have shape {want} (the last {delay} commands in time order),"
                            f" got {past.shape}")
    if delay == 0:
        return g
    w = inputs(past[..., ::-1, :])
    return np.concatenate([g, w.reshape(w.shape[:-2] + (2 * delay,))], axis=-1)


def _sv_ratio(m: np.ndarray) -> float:
    s = np.linalg.svd(m, compute_uv=False)
    return float(s[-1] / s[0]) if s.size and s[0] > 0 else 0.0


def check_training_data(nu: np.ndarray, a: np.ndarray, *, r: int, what: str = "training data") -> None:
    """Raise :class:`DegenerateDataError` if the data cannot satisfy eqs. (12)-(13)'s rank assumption.

    Checks: at least ``r + m + 1`` transitions; every command channel and every velocity
    component varied; ``[nu; a]`` has full row rank (relative singular-value tolerance
    :data:`RANK_RTOL` after scaling each row to unit RMS).
    """
    n = nu.shape[0]
    m = a.shape[1]
    if n < r + m + 1:
        raise DegenerateDataError(
            f"{what}: too few transitions ({n}); a lifted model of dimension {r} with {m} inputs needs at"
            f" least {r + m + 1} so that [G; U] can have full row rank (eqs. (12)-(13))"
        )
    for j, name in enumerate(INPUT_NAMES[:m]):
        if np.std(a[:, j]) < 1e-6:
            raise DegenerateDataError(
                f"{what}: command {name} never moved (std {np.std(a[:, j]):.2g}); B cannot be identified"
                " (the rows of U in eq. (12) are not linearly independent)"
            )
    for j, name in enumerate(STATE_NAMES[: nu.shape[1]]):
        if np.std(nu[:, j]) < 1e-9:
            raise DegenerateDataError(f"{what}: velocity {name} is constant; G cannot have full row rank")
    stack = np.hstack([nu, a])
    stack = stack / np.sqrt(np.mean(stack**2, axis=0))
    ratio = _sv_ratio(stack)
    if ratio < RANK_RTOL:
        raise DegenerateDataError(
            f"{what}: velocities and commands are linearly dependent (singular value ratio {ratio:.2g});"
            " excite both thrusters independently"
        )


def check_lifted_rank(g: np.ndarray, u: np.ndarray, *, affine: bool = False, what: str = "lifted data") -> None:
    """Raise :class:`DegenerateDataError` unless ``G`` and ``[G; U]`` (``[G; U; 1]`` when
    ``affine``) have full row rank (eqs. (12)-(13))."""
    full = np.hstack([g, u] + ([np.ones((g.shape[0], 1))] if affine else []))
    for label, mat in (("G", g), ("[G; U; 1]" if affine else "[G; U]", full)):
        scale = np.sqrt(np.mean(mat**2, axis=0))
        if np.any(scale == 0):
            raise DegenerateDataError(f"{what}: {label} has an all-zero row (a lifted feature that is always 0)")
        ratio = _sv_ratio(mat / scale)
        if ratio < RANK_RTOL:
            raise DegenerateDataError(
                f"{what}: {label} is not of full row rank (singular value ratio {ratio:.2g} < {RANK_RTOL:g})"
            )


def as_nu(nu: np.ndarray) -> tuple[np.ndarray, bool]:
    """Velocity as (N, 3) and whether the input was a single (3,) vector."""
    arr = np.asarray(nu, dtype=float)
    if arr.ndim == 1:
        if arr.shape != (3,):
            raise C3DInputError(f"nu must have shape (3,) or (N, 3), got {arr.shape}")
        return arr[None, :], True
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise C3DInputError(f"nu must have shape (3,) or (N, 3), got {arr.shape}")
    return arr, False


class PredictorMixin:
    """The matrices of eqs. (3)-(4) (``A``, ``B``, ``C``, ``d`` from ``_A``, ``_B``, ``_C``,
    ``_d``; :class:`NotFittedError` before a fit) and ``step``, ``predict`` and batched
    rollouts from them and ``lift``."""

    def _require_fitted(self) -> None:
        if getattr(self, "_A", None) is None:
            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit(data) first")

    @property
    def A(self) -> np.ndarray:  # noqa: N802
        """Lifted state matrix (r, r), eq. (3)."""
        self._require_fitted()
        return self._A

    @property
    def B(self) -> np.ndarray:  # noqa: N802
        """Lifted input matrix (r, 2), eq. (3)."""
        self._require_fitted()
        return self._B

    @property
    def C(self) -> np.ndarray:  # noqa: N802
        """Output matrix (3, r), eq. (4): ``nu = C z``."""
        self._require_fitted()
        return self._C

    @property
    def d(self) -> np.ndarray:
        """Affine term (r,) of eq. (3); zeros for a purely linear model."""
        self._require_fitted()
        d = getattr(self, "_d", None)
        return np.zeros(self.A.shape[0]) if d is None else d

    def _inputs(self, a: np.ndarray) -> np.ndarray:
        """What ``B`` multiplies: the commands themselves (eq. (3)); models with a static
        input map (the Hammerstein form) return ``h(a)``."""
        return a

    def step(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        """One lifted step ``A z + B a + d`` (eq. (3); ``B h(a)`` with an input map)."""
        return self.A @ z + self.B @ self._inputs(np.asarray(a, dtype=float)) + self.d

    #: Number of past commands the lifted state carries (0: ``z = g(nu)``).
    input_delay_steps: int = 0

    def predict(self, nu0: np.ndarray, actions: np.ndarray, *, past_actions: np.ndarray | None = None) -> np.ndarray:
        """Open-loop multi-step prediction (eqs. (3)-(4)).

        Parameters
        ----------
        nu0 : numpy.ndarray
            (3,) initial velocity ``(u, v, r)``.
        actions : numpy.ndarray
            (H, 2) commands ``a_0 .. a_{H-1}``.
        past_actions : numpy.ndarray, optional
            (k, 2) the ``k = input_delay_steps`` commands before ``a_0``, in time order
            (required when ``k > 0``).

        Returns
        -------
        numpy.ndarray
            (H, 3) predicted ``nu_1 .. nu_H``.
        """
        self._require_fitted()
        acts = np.asarray(actions, dtype=float)
        if acts.ndim != 2 or acts.shape[1] != 2:
            raise C3DInputError(f"actions must have shape (H, 2), got {acts.shape}")
        nu0 = np.asarray(nu0, dtype=float)
        if nu0.shape != (3,):
            raise C3DInputError(f"nu0 must have shape (3,), got {nu0.shape}")
        past = None if past_actions is None else np.asarray(past_actions, dtype=float)[None]
        return self.rollout(nu0[None, :], acts[None, :, :], past_actions=past)[0]

    def rollout(self, nu0: np.ndarray, actions: np.ndarray, *, past_actions: np.ndarray | None = None) -> np.ndarray:
        """Batched open-loop predictions: ``nu0`` (M, 3), ``actions`` (M, H, 2) -> (M, H, 3).

        The commands go through the model's input map (identity for eq. (3)). A model whose
        lifted state carries ``k = input_delay_steps > 0`` past commands needs
        ``past_actions`` (M, k, 2), in time order (the last one just before ``actions[:, 0]``).
        """
        self._require_fitted()
        a_mat, b_mat, c_mat, d_vec = self.A, self.B, self.C, self.d
        nu0 = np.asarray(nu0, dtype=float)
        if self.input_delay_steps:
            if past_actions is None:
                raise C3DInputError(f"this model carries the last {self.input_delay_steps} commands in its lifted"
                                    " state: rollout needs past_actions")
            z = self.lift_with_history(nu0, past_actions)
        else:
            z = self.lift(nu0)
        z = np.asarray(z, dtype=float).reshape(len(nu0), -1)
        h = actions.shape[1]
        w = self._inputs(np.asarray(actions, dtype=float))
        out = np.empty((len(nu0), h, c_mat.shape[0]))
        for j in range(h):
            z = z @ a_mat.T + w[:, j, :] @ b_mat.T + d_vec
            out[:, j, :] = z @ c_mat.T
        return out
