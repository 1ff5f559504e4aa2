"""Numpy-only Koopman model for the control loop (no torch on the hot path).

:class:`FastKoopman` holds ``A, B, C`` and the lifting MLP exported to numpy arrays, with the
input normalisation folded into the first layer and the origin anchor ``f(0)`` folded into the
last bias, so ``lift`` is a handful of small matrix-vector products, run by a compiled numba
kernel (:mod:`c3d_asv.koopman._kernels`, compiled or loaded from its cache when the model is
built, never inside the control loop) with a plain numpy fallback. It equals
:meth:`DeepKoopman.lift <c3d_asv.koopman.dkr.DeepKoopman.lift>` to rounding (about 1e-15).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from c3d_asv.errors import C3DInputError
from c3d_asv.koopman.base import PredictorMixin, append_history, as_nu
from c3d_asv.koopman.input_map import MonotoneInputMap

__all__ = ["FastKoopman"]


def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


def _softplus(x: np.ndarray) -> np.ndarray:
    # torch.nn.Softplus(beta=1, threshold=20)
    return np.where(x > 20.0, x, np.log1p(np.exp(np.minimum(x, 20.0))))


_ACT = {"tanh": np.tanh, "elu": _elu, "softplus": _softplus}


class FastKoopman(PredictorMixin):
    """Lifted linear model ``z' = A z + B h(a) + d``, ``nu = C z`` with a numpy lifting.

    ``h`` is the static input map of the Hammerstein form (the identity for the paper's
    eq. (3)); the LQR plans in ``w = h(a)`` and sends :meth:`input_inverse` of it.

    Build it with :meth:`DeepKoopman.to_fast <c3d_asv.koopman.dkr.DeepKoopman.to_fast>`.

    Attributes
    ----------
    A : numpy.ndarray
        (r, r).
    B : numpy.ndarray
        (r, 2).
    C : numpy.ndarray
        (3, r).
    d : numpy.ndarray
        (r,) affine term (zeros for a purely linear model).

    Parameters
    ----------
    input_knots, input_values : numpy.ndarray, optional
        (K + 1,) knots and (2, K + 1) knot values of the monotone input map
        (:class:`~c3d_asv.koopman.input_map.MonotoneInputMap`); both omitted: ``h(a) = a``.
    input_delay_steps : int
        Number ``k`` of past virtual inputs at the end of the lifted state (an exact shift
        register; see :mod:`c3d_asv.koopman.dkr`); then use :meth:`lift_with_history`.
    """

    name = "dkr-fast"

    def __init__(self, *, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], activation: str,
                 inv_scale: np.ndarray | None, A: np.ndarray, B: np.ndarray, C: np.ndarray,  # noqa: N803
                 d: np.ndarray | None = None, input_knots: np.ndarray | None = None,
                 input_values: np.ndarray | None = None, input_delay_steps: int = 0) -> None:
        if activation not in _ACT:
            raise C3DInputError(f"unknown activation {activation!r}")
        self._w = [np.ascontiguousarray(w, dtype=float) for w in weights]
        self._b = [np.ascontiguousarray(b, dtype=float) for b in biases]
        self._act = _ACT[activation]
        self._inv_scale = None if inv_scale is None else np.ascontiguousarray(inv_scale, dtype=float)
        self._A = np.ascontiguousarray(A, dtype=float)
        self._B = np.ascontiguousarray(B, dtype=float)
        self._C = np.ascontiguousarray(C, dtype=float)
        self._d = np.zeros(self._A.shape[0]) if d is None else np.ascontiguousarray(d, dtype=float)
        self._n_state = 0 if self._inv_scale is None else 3
        self._r = self._A.shape[0]
        if isinstance(input_delay_steps, bool) or not isinstance(input_delay_steps, int) or input_delay_steps < 0:
            raise C3DInputError(f"input_delay_steps must be an integer >= 0, got {input_delay_steps!r}")
        self._delay = input_delay_steps
        n_lift = self._w[-1].shape[0] if self._w else 0
        self._r_g = self._n_state + n_lift
        if (self._r != self._r_g + 2 * self._delay or self._B.shape != (self._r, 2) or self._C.shape != (3, self._r)
                or self._d.shape != (self._r,)):
            raise C3DInputError(
                f"inconsistent FastKoopman shapes: A {self._A.shape}, B {self._B.shape}, C {self._C.shape},"
                f" {self._n_state} state + {n_lift} learned features + {self._delay} past commands"
            )
        self._hidden = list(zip(self._w[:-1], self._b[:-1]))
        self._w_out, self._b_out = (self._w[-1], self._b[-1]) if self._w else (None, None)
        if (input_knots is None) != (input_values is None):
            raise C3DInputError("input_knots and input_values must be given together")
        self._imap = (None if input_knots is None
                      else MonotoneInputMap(knots=input_knots, values=input_values))
        self._pack(activation)

    @classmethod
    def from_mlp(cls, *, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], activation: str,
                 mean: np.ndarray, scale: np.ndarray, include_state: bool,
                 A: np.ndarray, B: np.ndarray, C: np.ndarray, d: np.ndarray | None = None,  # noqa: N803
                 input_knots: np.ndarray | None = None, input_values: np.ndarray | None = None,
                 input_delay_steps: int = 0) -> "FastKoopman":
        """Fold the normalisation ``(nu - mean) / scale`` and the anchor ``f(0)`` into the weights."""
        mean = np.asarray(mean, dtype=float)
        inv = 1.0 / np.asarray(scale, dtype=float)
        w = [np.asarray(x, dtype=float).copy() for x in weights]
        b = [np.asarray(x, dtype=float).copy() for x in biases]
        if w and w[-1].shape[0] > 0:
            # f(0): evaluate the network at nu = 0 (normalised input -mean/scale).
            h = -mean * inv
            for wi, bi in zip(w[:-1], b[:-1]):
                h = _ACT[activation](wi @ h + bi)
            f0 = w[-1] @ h + b[-1]
            b0 = b[0] - w[0] @ (mean * inv)
            w[0] = w[0] * inv[None, :]
            b[0] = b0
            b[-1] = b[-1] - f0
        else:
            w, b = [], []
        return cls(weights=w, biases=b, activation=activation, inv_scale=inv if include_state else None,
                   A=A, B=B, C=C, d=d, input_knots=input_knots, input_values=input_values,
                   input_delay_steps=input_delay_steps)

    @property
    def r(self) -> int:
        """Lifted dimension."""
        return self._r

    @property
    def input_delay_steps(self) -> int:
        """Number of past commands carried in the lifted state."""
        return self._delay

    # ------------------------------------------------------------------ input map
    def input_map(self, a: np.ndarray) -> np.ndarray:
        """Virtual input ``w = h(a)`` for commands ``a`` (..., 2) (the identity for eq. (3))."""
        arr = np.asarray(a, dtype=float)
        if arr.shape[-1:] != (2,):
            raise C3DInputError(f"commands must have shape (..., 2), got {arr.shape}")
        return arr.copy() if self._imap is None else self._imap(arr)

    def input_inverse(self, w: np.ndarray) -> np.ndarray:
        """Commands ``a = h^{-1}(w)`` (..., 2), exact inverse of :meth:`input_map`, clipped to [-1, 1]."""
        arr = np.asarray(w, dtype=float)
        if arr.shape[-1:] != (2,):
            raise C3DInputError(f"virtual inputs must have shape (..., 2), got {arr.shape}")
        return np.clip(arr, -1.0, 1.0) if self._imap is None else self._imap.inverse(arr)

    @property
    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(w_min, w_max)``, (2,) each: the virtual inputs of commands -1 and +1."""
        return (-np.ones(2), np.ones(2)) if self._imap is None else self._imap.bounds

    @property
    def lift_kernel_arguments(self) -> tuple | None:
        """The constant arguments of the compiled lifting with history (``lift_history_packed``
        after ``nu`` and the past commands), or None without the compiler; for compiled code
        that lifts and then uses the lifted state in the same call."""
        return self._hist_args if self._kernel is not None else None

    @property
    def input_map_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(knots, v_port, v_starboard)`` of the monotone input map (copies), or None for
        the identity (eq. (3)); for compiled code that evaluates :meth:`input_inverse`."""
        if self._imap is None:
            return None
        return self._knots.copy(), self._v0.copy(), self._v1.copy()

    def _inputs(self, a: np.ndarray) -> np.ndarray:
        return a if self._imap is None else self._imap(a)

    # ------------------------------------------------------------------ lifting
    def lift(self, nu: np.ndarray) -> np.ndarray:
        """``g(nu)``: (3,) -> (r,), or (N, 3) -> (N, r).

        Raises
        ------
        C3DInputError
            If the lifted state carries past commands (use :meth:`lift_with_history`).
        """
        if self._delay:
            raise C3DInputError(f"this model carries the last {self._delay} commands in its lifted state;"
                                " use lift_with_history(nu, past_actions)")
        nu = np.asarray(nu, dtype=float)
        if nu.ndim == 1 and nu.shape == (3,):
            return self._lift1(nu)
        return self._lift_batch(nu)

    def lift_with_history(self, nu: np.ndarray, past_actions: np.ndarray) -> np.ndarray:
        """``z = [g(nu); h(a_{t-1}); ...; h(a_{t-k})]``.

        Parameters
        ----------
        nu : numpy.ndarray
            (3,) or (N, 3) velocity at time t.
        past_actions : numpy.ndarray
            (k, 2) or (N, k, 2): the last ``k = input_delay_steps`` commands in time order
            (the last row is the command of the previous period).

        Returns
        -------
        numpy.ndarray
            (r,) or (N, r).
        """
        nu = np.asarray(nu, dtype=float)
        past = np.asarray(past_actions, dtype=float)
        if nu.shape == (3,) and past.shape == (self._delay, 2) and self._kernel is not None:
            return self._kernel_hist(nu, past, *self._hist_args)
        g = self._lift1(nu) if nu.shape == (3,) else self._lift_batch(nu)
        return append_history(g, past, self._delay, self._inputs)

    def _lift_batch(self, nu: np.ndarray) -> np.ndarray:
        arr, _ = as_nu(nu)
        out = np.empty((len(arr), self._r_g))
        if self._n_state:
            out[:, :3] = arr * self._inv_scale
        if self._w_out is not None:
            h = arr
            for w, b in self._hidden:
                h = self._act(h @ w.T + b)
            out[:, self._n_state:] = h @ self._w_out.T + self._b_out
        return out

    def _pack(self, activation: str) -> None:
        """Flat arrays for the compiled kernel; compiles (or loads the cached kernel) now, not in the loop."""
        dims = [3] + [w.shape[0] for w in self._w] if self._w else [3]
        self._dims = np.asarray(dims, dtype=np.int64)
        self._wf = np.concatenate([w.ravel() for w in self._w]) if self._w else np.zeros(1)
        self._bf = np.concatenate([b.ravel() for b in self._b]) if self._b else np.zeros(1)
        self._woff = np.cumsum([0] + [w.size for w in self._w], dtype=np.int64)
        self._boff = np.cumsum([0] + [b.size for b in self._b], dtype=np.int64)
        self._act_code = {"tanh": 0, "elu": 1, "softplus": 2}[activation]
        self._inv = np.ones(3) if self._inv_scale is None else self._inv_scale
        if self._imap is not None:
            self._knots, self._v0, self._v1 = self._imap.knots, self._imap.values[0].copy(), self._imap.values[1].copy()
        else:
            self._knots, self._v0, self._v1 = np.array([-1.0, 1.0]), np.array([-1.0, 1.0]), np.array([-1.0, 1.0])
        self._kernel = None
        self._hist_args = None
        try:
            from c3d_asv.koopman._kernels import lift_history_packed, lift_packed
        except ImportError:  # numba missing: numpy path
            return
        self._kernel = lift_packed
        self._kernel_hist = lift_history_packed
        self._hist_args = (self._wf, self._bf, self._woff, self._boff, self._dims, self._act_code, self._inv,
                           self._n_state, self._r, self._knots, self._v0, self._v1, self._imap is not None,
                           self._delay)
        if self._delay:
            self.lift_with_history(np.zeros(3), np.zeros((self._delay, 2)))
        else:
            self._lift1(np.zeros(3))

    def _lift1(self, nu: np.ndarray) -> np.ndarray:
        if self._kernel is not None:
            return self._kernel(nu, self._wf, self._bf, self._woff, self._boff, self._dims, self._act_code,
                                self._inv, self._n_state, self._r_g)
        return self._lift1_numpy(nu)

    def _lift1_numpy(self, nu: np.ndarray) -> np.ndarray:
        out = np.empty(self._r_g)
        if self._n_state:
            np.multiply(nu, self._inv_scale, out=out[:3])
        if self._w_out is not None:
            h = nu
            act = self._act
            for w, b in self._hidden:
                h = act(w @ h + b)
            out[self._n_state:] = self._w_out @ h + self._b_out
        return out

    def step(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``A z + B h(a) + d`` (eq. (3), with the input map)."""
        return self._A @ z + self._B @ self._inputs(np.asarray(a, dtype=float)) + self._d

    def output(self, z: np.ndarray) -> np.ndarray:
        """``C z`` (eq. (4))."""
        return self._C @ z

    def _require_fitted(self) -> None:  # always fitted
        return None
