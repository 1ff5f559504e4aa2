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
from c3d_asv.koopman.base import PredictorMixin, as_nu

__all__ = ["FastKoopman"]


def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


def _softplus(x: np.ndarray) -> np.ndarray:
    # torch.nn.Softplus(beta=1, threshold=20)
    return np.where(x > 20.0, x, np.log1p(np.exp(np.minimum(x, 20.0))))


_ACT = {"tanh": np.tanh, "elu": _elu, "softplus": _softplus}


class FastKoopman(PredictorMixin):
    """Lifted linear model ``z' = A z + B a``, ``nu = C z`` with a numpy lifting.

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
    """

    name = "dkr-fast"

    def __init__(self, *, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], activation: str,
                 inv_scale: np.ndarray | None, A: np.ndarray, B: np.ndarray, C: np.ndarray,  # noqa: N803
                 d: np.ndarray | None = None) -> None:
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
        n_lift = self._w[-1].shape[0] if self._w else 0
        if (self._r != self._n_state + n_lift or self._B.shape != (self._r, 2) or self._C.shape != (3, self._r)
                or self._d.shape != (self._r,)):
            raise C3DInputError(
                f"inconsistent FastKoopman shapes: A {self._A.shape}, B {self._B.shape}, C {self._C.shape},"
                f" {self._n_state} state + {n_lift} learned features"
            )
        self._hidden = list(zip(self._w[:-1], self._b[:-1]))
        self._w_out, self._b_out = (self._w[-1], self._b[-1]) if self._w else (None, None)
        self._pack(activation)

    @classmethod
    def from_mlp(cls, *, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], activation: str,
                 mean: np.ndarray, scale: np.ndarray, include_state: bool,
                 A: np.ndarray, B: np.ndarray, C: np.ndarray, d: np.ndarray | None = None) -> "FastKoopman":  # noqa: N803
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
                   A=A, B=B, C=C, d=d)

    @property
    def A(self) -> np.ndarray:  # noqa: N802
        return self._A

    @property
    def B(self) -> np.ndarray:  # noqa: N802
        return self._B

    @property
    def C(self) -> np.ndarray:  # noqa: N802
        return self._C

    @property
    def d(self) -> np.ndarray:
        """Affine term (r,) of eq. (3)."""
        return self._d

    @property
    def r(self) -> int:
        """Lifted dimension."""
        return self._r

    def lift(self, nu: np.ndarray) -> np.ndarray:
        """``g(nu)``: (3,) -> (r,), or (N, 3) -> (N, r)."""
        nu = np.asarray(nu, dtype=float)
        if nu.ndim == 1 and nu.shape == (3,):
            return self._lift1(nu)
        arr, _ = as_nu(nu)
        out = np.empty((len(arr), self._r))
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
        self._kernel = None
        try:
            from c3d_asv.koopman._kernels import lift_packed
        except ImportError:  # numba missing: numpy path
            return
        self._kernel = lift_packed
        self._lift1(np.zeros(3))

    def _lift1(self, nu: np.ndarray) -> np.ndarray:
        if self._kernel is not None:
            return self._kernel(nu, self._wf, self._bf, self._woff, self._boff, self._dims, self._act_code,
                                self._inv, self._n_state, self._r)
        return self._lift1_numpy(nu)

    def _lift1_numpy(self, nu: np.ndarray) -> np.ndarray:
        out = np.empty(self._r)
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
        """``A z + B a + d`` (eq. (3))."""
        return self._A @ z + self._B @ a + self._d

    def output(self, z: np.ndarray) -> np.ndarray:
        """``C z`` (eq. (4))."""
        return self._C @ z

    def _require_fitted(self) -> None:  # always fitted
        return None
