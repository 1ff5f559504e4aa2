"""Compiled step of :class:`~c3d_asv.control.lqr.KoopmanLQR` (numba).

One control period of the LQR with integrator, its anti-windup and the inverse input map, in
one call: the same arithmetic as the numpy path of ``KoopmanLQR.step`` (``numpy.dot`` for the
products, as numpy's ``@``; the clipping and clamping written as its ``min``/``max``), so the
two give the same floats. The numpy path stays the reference and the fallback.

Anti-windup codes: 0 none, 1 conditional, 2 projected. Inverse codes: 0 none (the command is
the virtual input), 1 clip to [-1, 1] (identity input map), 2 piecewise-linear tables
``knots`` / ``v0``, ``v1`` (the monotone input map, inverted as ``numpy.interp(w, v, knots)``).

This module imports no other layer (``c3d_asv.control._fused`` adds the lifting).
"""

from __future__ import annotations

import numba
import numpy as np

from c3d_asv._compiled import interp_scalar as _interp

__all__ = ["lqr_step"]


@numba.njit(cache=True, nogil=True)
def _clip(x, lo, hi):
    """``min(max(x, lo), hi)`` with Python's comparisons (a NaN stays NaN)."""
    if lo > x:
        x = lo
    if hi < x:
        x = hi
    return x


@numba.njit(cache=True, nogil=True)
def _inverse(w, code, knots, v0, v1, j):
    if code == 0:
        return w
    if w != w:
        return w
    if code == 1:
        return _clip(w, -1.0, 1.0)
    return _interp(w, v0 if j == 0 else v1, knots)


@numba.njit(cache=True, nogil=True)
def lqr_step(Ki, Kz, Kw, has_kw, CiC, z, state, nu_ref, bounds, sat_steps, mode, project_after,
             limit, inv_code, knots, v0, v1):
    """One period from the loop's ``state`` (at least 8 values), returning the next one (9):
    ``(command, a_raw, integrator, w, 1)``, ``w`` the saturated virtual input (the next
    period's previous input); the step reads the integrator ``state[4:6]`` and the previous
    input ``state[6:8]``.

    ``sat_steps`` (int64 (2,)) is advanced in place; nothing else is changed. A non-finite
    lifted state ``z`` returns NaN in the first 8 values and 0 in the last, and changes nothing.
    """
    out = np.empty(9)
    for j in range(z.shape[0]):
        if not np.isfinite(z[j]):
            out[:8] = np.nan
            out[8] = 0.0
            return out
    lo0, lo1, hi0, hi1 = bounds[0], bounds[1], bounds[2], bounds[3]
    i = state[4:6]
    w_prev = state[6:8]
    a_raw = -np.dot(Ki, i) - np.dot(Kz, z)
    if has_kw:
        a_raw = a_raw - np.dot(Kw, w_prev)
    r0 = a_raw[0]
    r1 = a_raw[1]
    s0 = _clip(r0, lo0, hi0)
    s1 = _clip(r1, lo1, hi1)
    e = np.dot(CiC, z) - nu_ref
    sat0 = r0 > hi0 or r0 < lo0
    sat1 = r1 > hi1 or r1 < lo1
    sat_steps[0] = sat_steps[0] + 1 if sat0 else 0
    sat_steps[1] = sat_steps[1] + 1 if sat1 else 0
    if mode > 0 and (sat0 or sat1):
        push = -np.dot(Ki, e)
        p0 = push[0]
        p1 = push[1]
        v0_ = (r0 > hi0 and p0 > 0.0) or (r0 < lo0 and p0 < 0.0)
        v1_ = (r1 > hi1 and p1 > 0.0) or (r1 < lo1 and p1 < 0.0)
        if v0_ and v1_:
            e = np.zeros(2)
        elif v0_ or v1_:
            ch = 0 if v0_ else 1
            row = np.ascontiguousarray(Ki[ch])
            nn = np.dot(row, row)
            if mode == 2 and sat_steps[ch] >= project_after and nn > 0.0:
                e = e - row * (np.dot(row, e) / nn)
            else:
                e = np.zeros(2)
    out[0] = _inverse(s0, inv_code, knots, v0, v1, 0)
    out[1] = _inverse(s1, inv_code, knots, v0, v1, 1)
    out[2] = r0
    out[3] = r1
    n0 = i[0] + e[0]
    n1 = i[1] + e[1]
    if limit < np.inf:
        n0 = _clip(n0, -limit, limit)
        n1 = _clip(n1, -limit, limit)
    out[4] = n0
    out[5] = n1
    out[6] = s0
    out[7] = s1
    out[8] = 1.0
    return out

