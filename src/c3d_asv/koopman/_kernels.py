"""Compiled lifting for :class:`~c3d_asv.koopman.fast.FastKoopman` (numba, no torch).

The MLP is packed into flat arrays: ``dims = (3, h_1, ..., h_L, n_lift)``, weights of layer
``i`` (row-major ``dims[i+1] x dims[i]``) at ``w[w_off[i]:]``, biases at ``b[b_off[i]:]``.
Activation codes: 0 tanh, 1 elu, 2 softplus (as torch's, threshold 20).

The input map (per thruster, piecewise linear on ``knots`` with values ``v0``, ``v1``) is
evaluated with the formula of ``numpy.interp``; ``use_map = False`` is the identity.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from c3d_asv._compiled import interp_scalar as _interp

__all__ = ["lift_packed", "lift_history_packed"]


@numba.njit(cache=True, nogil=True)
def _fill_lift(out, nu, w, b, w_off, b_off, dims, act, inv_scale, n_state):
    """Write ``[nu * inv_scale (if n_state), MLP(nu)]`` into ``out[:n_state + dims[-1]]``."""
    for i in range(n_state):
        out[i] = nu[i] * inv_scale[i]
    n_layers = dims.shape[0] - 1
    if n_layers <= 0:
        return
    width = 0
    for i in range(dims.shape[0]):
        if dims[i] > width:
            width = dims[i]
    h = np.empty(width)
    g = np.empty(width)
    for i in range(dims[0]):
        h[i] = nu[i]
    for layer in range(n_layers):
        n_in = dims[layer]
        n_out = dims[layer + 1]
        wo = w_off[layer]
        bo = b_off[layer]
        last = layer == n_layers - 1
        for j in range(n_out):
            s = b[bo + j]
            base = wo + j * n_in
            for k in range(n_in):
                s += w[base + k] * h[k]
            if last:
                out[n_state + j] = s
            elif act == 0:
                g[j] = math.tanh(s)
            elif act == 1:
                g[j] = s if s > 0.0 else math.expm1(s)
            else:
                g[j] = s if s > 20.0 else math.log1p(math.exp(s))
        if not last:
            for j in range(n_out):
                h[j] = g[j]


@numba.njit(cache=True, nogil=True)
def lift_packed(nu, w, b, w_off, b_off, dims, act, inv_scale, n_state, out_dim):
    """``[nu * inv_scale (if n_state), MLP(nu)]`` as a new (out_dim,) array."""
    out = np.empty(out_dim)
    _fill_lift(out, nu, w, b, w_off, b_off, dims, act, inv_scale, n_state)
    return out


@numba.njit(cache=True, nogil=True)
def _fill_history(out, past, knots, v0, v1, use_map, delay):
    """Write ``h(past[-1]), ..., h(past[0])`` into the last ``2 * delay`` slots of ``out``."""
    base = out.shape[0] - 2 * delay
    for j in range(delay):
        a0 = past[delay - 1 - j, 0]
        a1 = past[delay - 1 - j, 1]
        if use_map:
            out[base + 2 * j] = _interp(a0, knots, v0)
            out[base + 2 * j + 1] = _interp(a1, knots, v1)
        else:
            out[base + 2 * j] = a0
            out[base + 2 * j + 1] = a1


@numba.njit(cache=True, nogil=True)
def lift_history_packed(nu, past, w, b, w_off, b_off, dims, act, inv_scale, n_state, out_dim,
                        knots, v0, v1, use_map, delay):
    """``[g(nu), h(past[-1]), ..., h(past[0])]``: the lifting followed by the mapped past
    commands, most recent first (``past`` is (delay, 2) in time order)."""
    out = np.empty(out_dim)
    _fill_lift(out, nu, w, b, w_off, b_off, dims, act, inv_scale, n_state)
    _fill_history(out, past, knots, v0, v1, use_map, delay)
    return out
