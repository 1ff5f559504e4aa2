"""Static monotone input map of the Hammerstein form of the DKR (extension of eq. (3)).

The paper's lifted model (eq. (3)) is linear in the commands, ``z' = A z + B a``. A thruster
with a strongly convex, asymmetric thrust curve (almost no thrust near zero command, weak
reverse) is better described by a *Hammerstein* model: a static, per-thruster nonlinearity
``w = h(a)`` in front of the linear lifted dynamics,

.. math:: g(\\nu_{k+1}) = A\\, g(\\nu_k) + B\\, h(a_k) \\; (+\\, d), \\qquad
          h(a) = (h_1(a_1), h_2(a_2)).

Each ``h_j`` here is a continuous piecewise-linear function on a fixed, uniform grid of
knots ``t_0 = -1 < t_1 < ... < t_K = 1`` with strictly positive slopes
``s_i = s_min + exp(p_i)`` (so ``h_j`` is strictly increasing and exactly invertible),
normalised so that

* ``h_j(0) = 0``: zero command is zero virtual input (the equilibrium at rest is kept);
* ``h_j(1) - h_j(-1) = 2``: the same range length as the commands (the scale of ``h`` and
  ``B`` are otherwise interchangeable).

With all slopes equal ``h`` is the identity, which is how training starts. The closed form
of eq. (12) is then computed with ``U`` replaced by ``h(U)``, and the LQR of the inner loop
plans in the virtual input ``w`` and sends ``a = h^{-1}(w)``.

:class:`MonotoneInputMap` is the numpy form used after training (evaluation by ``np.interp``
on the knot values, exact inverse by interpolating the other way); :class:`TorchInputMap`
is the trainable module.
"""

from __future__ import annotations

import numpy as np
import torch

from c3d_asv.errors import C3DInputError

__all__ = ["MonotoneInputMap", "TorchInputMap", "MIN_SLOPE"]

#: Floor of every segment's slope (relative to the mean slope 1 of the identity map); keeps
#: the map strictly increasing and its inverse's slope below ``1 / MIN_SLOPE``.
MIN_SLOPE = 0.01


class MonotoneInputMap:
    """Per-thruster strictly increasing piecewise-linear map ``w = h(a)`` and its inverse.

    Parameters
    ----------
    knots : numpy.ndarray
        (K + 1,) strictly increasing command values from -1 to 1.
    values : numpy.ndarray
        (2, K + 1) ``h_j(knots)``, strictly increasing along each row.

    Examples
    --------
    >>> import numpy as np
    >>> m = MonotoneInputMap(knots=np.array([-1.0, 0.0, 1.0]), values=np.array([[-0.5, 0.0, 1.5]] * 2))
    >>> m(np.array([0.5, -1.0]))
    array([ 0.75, -0.5 ])
    >>> m.inverse(np.array([0.75, -0.5]))
    array([ 0.5, -1. ])
    """

    def __init__(self, *, knots: np.ndarray, values: np.ndarray) -> None:
        t = np.ascontiguousarray(knots, dtype=float)
        v = np.ascontiguousarray(values, dtype=float)
        if t.ndim != 1 or t.size < 2 or t[0] != -1.0 or t[-1] != 1.0 or np.any(np.diff(t) <= 0):
            raise C3DInputError("input map knots must increase strictly from -1 to 1")
        if v.shape != (2, t.size):
            raise C3DInputError(f"input map values must have shape (2, {t.size}), got {v.shape}")
        if not np.all(np.isfinite(v)) or np.any(np.diff(v, axis=1) <= 0):
            raise C3DInputError("input map values must be finite and strictly increasing")
        self.knots = t
        self.values = v
        self._v0 = v[0].copy()
        self._v1 = v[1].copy()

    @property
    def is_identity(self) -> bool:
        """True when ``h(a) = a`` on [-1, 1] (to 1e-12)."""
        return bool(np.allclose(self.values, self.knots[None, :], rtol=0.0, atol=1e-12))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(w_min, w_max)``, (2,) each: ``h(-1)`` and ``h(1)``."""
        return self.values[:, 0].copy(), self.values[:, -1].copy()

    def __call__(self, a: np.ndarray) -> np.ndarray:
        """``w = h(a)`` for ``a`` of shape (..., 2); commands are clipped to [-1, 1] first."""
        a = np.asarray(a, dtype=float)
        if a.shape[-1:] != (2,):
            raise C3DInputError(f"commands must have shape (..., 2), got {a.shape}")
        out = np.empty(a.shape)
        out[..., 0] = np.interp(a[..., 0], self.knots, self._v0)
        out[..., 1] = np.interp(a[..., 1], self.knots, self._v1)
        return out

    def inverse(self, w: np.ndarray) -> np.ndarray:
        """``a = h^{-1}(w)`` for ``w`` of shape (..., 2), clipped to ``[w_min, w_max]`` (so ``a`` in [-1, 1])."""
        w = np.asarray(w, dtype=float)
        if w.shape[-1:] != (2,):
            raise C3DInputError(f"virtual inputs must have shape (..., 2), got {w.shape}")
        out = np.empty(w.shape)
        out[..., 0] = np.interp(w[..., 0], self._v0, self.knots)
        out[..., 1] = np.interp(w[..., 1], self._v1, self.knots)
        return out

    @classmethod
    def identity(cls) -> "MonotoneInputMap":
        """``h(a) = a`` (the paper's eq. (3))."""
        t = np.array([-1.0, 1.0])
        return cls(knots=t, values=np.vstack([t, t]))

    def __repr__(self) -> str:
        return f"MonotoneInputMap(knots={self.knots.size}, bounds=({self.values[:, 0]}, {self.values[:, -1]}))"


class TorchInputMap(torch.nn.Module):
    """Trainable form of :class:`MonotoneInputMap` (float64).

    Parameters
    ----------
    n_segments : int
        Number ``K`` of segments of the uniform knot grid on [-1, 1] (even, so 0 is a knot).

    Notes
    -----
    Parameter ``log_slope`` (2, K): ``s = MIN_SLOPE + exp(log_slope)``; it starts at
    ``log(1 - MIN_SLOPE)`` (all slopes 1, ``h`` the identity).
    """

    def __init__(self, *, n_segments: int) -> None:
        super().__init__()
        if isinstance(n_segments, bool) or not isinstance(n_segments, int) or n_segments < 2 or n_segments % 2:
            raise C3DInputError(f"input map needs an even number of segments >= 2, got {n_segments!r}")
        self.n_segments = n_segments
        knots = torch.linspace(-1.0, 1.0, n_segments + 1, dtype=torch.float64)
        knots[n_segments // 2] = 0.0
        self.register_buffer("knots", knots)
        init = torch.full((2, n_segments), float(np.log(1.0 - MIN_SLOPE)), dtype=torch.float64)
        self.log_slope = torch.nn.Parameter(init)

    def knot_values(self) -> torch.Tensor:
        """(2, K + 1) ``h(knots)``, normalised (``h(0) = 0``, ``h(1) - h(-1) = 2``)."""
        s = MIN_SLOPE + torch.exp(self.log_slope)
        dt = self.knots[1:] - self.knots[:-1]
        inc = s * dt
        cum = torch.cat([torch.zeros(2, 1, dtype=inc.dtype), torch.cumsum(inc, dim=1)], dim=1)
        mid = self.n_segments // 2
        return 2.0 * (cum - cum[:, mid:mid + 1]) / cum[:, -1:]

    def forward(self, a: torch.Tensor) -> torch.Tensor:
        """``h(a)`` for ``a`` (N, 2) in [-1, 1] (clipped), differentiable in ``log_slope``."""
        v = self.knot_values()
        k = self.n_segments
        a = a.clamp(-1.0, 1.0)
        pos = (a + 1.0) * (k / 2.0)
        idx = pos.floor().long().clamp(0, k - 1)
        frac = pos - idx.to(a.dtype)
        cols = []
        for j in range(2):
            vj = v[j]
            i = idx[:, j]
            cols.append(vj[i] + frac[:, j] * (vj[i + 1] - vj[i]))
        return torch.stack(cols, dim=1)

    def to_numpy(self) -> MonotoneInputMap:
        """The numpy map with the current knot values."""
        with torch.no_grad():
            return MonotoneInputMap(knots=self.knots.numpy().copy(), values=self.knot_values().numpy().copy())
