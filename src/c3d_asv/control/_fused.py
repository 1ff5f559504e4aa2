"""The lifting and the LQR step in one compiled call (numba).

:func:`lift_lqr_step` lifts the velocity with the compiled lifting of
:class:`~c3d_asv.koopman.fast.FastKoopman` (with its command history) and then takes
:func:`~c3d_asv.control._kernels.lqr_step`: the same floats as lifting and stepping one after
the other. Imported only for a FastKoopman model (so the Koopman package is loaded already).

The model's constants (the network's weights, the input map's tables, the gains, the limits)
travel packed in two arrays made once per model by :func:`pack_constants`: a call then
passes seven arguments instead of twenty-nine, and the call's own cost (each argument's type
is checked and unboxed) falls by about two thirds.
"""

from __future__ import annotations

import numba
import numpy as np

from c3d_asv.control._kernels import lqr_step
from c3d_asv.koopman._kernels import _fill_history, _fill_lift

__all__ = ["lift_lqr_step", "pack_constants"]

# the int pack: scalars, then the offsets of the float pack's parts (w, b, inv_scale, knots,
# v0, v1, Ki, Kz, Kw, CiC, bounds, limit, and its end), then the network's weight offsets,
# bias offsets and layer sizes (their lengths at I_NW, I_NB, I_ND)
(I_N_STATE, I_OUT_DIM, I_USE_MAP, I_DELAY, I_HAS_KW, I_MODE, I_PROJECT_AFTER, I_INV_CODE, I_ACT, I_R, I_NW, I_NB,
 I_ND) = range(13)
I_OFFSETS = I_ND + 1
_N_PARTS = 12  # the float pack's parts, listed above
I_NET = I_OFFSETS + _N_PARTS + 1  # (the parts' offsets and the end)


def pack_constants(*, lifting: tuple, Ki: np.ndarray, Kz: np.ndarray, Kw: np.ndarray, has_kw: bool,
                   CiC: np.ndarray, bounds: np.ndarray, mode: int, project_after: int, limit: float,
                   inv_code: int) -> tuple[np.ndarray, np.ndarray]:
    """``(floats, ints)``: the constants of :func:`lift_lqr_step` for one model.

    Parameters
    ----------
    lifting : tuple
        ``FastKoopman.lift_kernel_arguments``: ``(w, b, w_off, b_off, dims, act, inv_scale,
        n_state, out_dim, knots, v0, v1, use_map, delay)``.
    Ki, Kz, Kw, has_kw, CiC, bounds, mode, project_after, limit, inv_code
        Those of :func:`~c3d_asv.control._kernels.lqr_step` (``Ki``, ``Kw`` (2, 2), ``Kz`` and
        ``CiC`` (2, r), ``bounds`` (4,)).
    """
    w, b, w_off, b_off, dims, act, inv_scale, n_state, out_dim, knots, v0, v1, use_map, delay = lifting
    parts = [np.asarray(p, dtype=np.float64).reshape(-1)
             for p in (w, b, inv_scale, knots, v0, v1, Ki, Kz, Kw, CiC, bounds, [limit])]
    assert len(parts) == _N_PARTS
    net = [np.asarray(p, dtype=np.int64).reshape(-1) for p in (w_off, b_off, dims)]
    head = [int(n_state), int(out_dim), int(bool(use_map)), int(delay), int(bool(has_kw)), int(mode),
            int(project_after), int(inv_code), int(act), int(Kz.shape[1]), *(p.size for p in net)]
    offsets = np.cumsum([0] + [p.size for p in parts])
    return np.concatenate(parts), np.concatenate([np.array(head, dtype=np.int64), offsets.astype(np.int64), *net])


@numba.njit(cache=True, nogil=True)
def _part(floats, ints, k):
    return floats[ints[I_OFFSETS + k]:ints[I_OFFSETS + k + 1]]


@numba.njit(cache=True, nogil=True)
def lift_lqr_step(nu, past, state, nu_ref, sat_steps, floats, ints):
    """:func:`lqr_step` on ``z = [g(nu), h(past[-1]), ..., h(past[0])]``.

    ``nu``, ``past`` (delay, 2), the loop's ``state``, ``nu_ref`` and ``sat_steps`` change
    every period; ``floats`` and ``ints`` are the model's constants (:func:`pack_constants`).
    """
    n_state = ints[I_N_STATE]
    out_dim = ints[I_OUT_DIM]
    r = ints[I_R]
    o = I_NET
    w_off = ints[o:o + ints[I_NW]]
    o += ints[I_NW]
    b_off = ints[o:o + ints[I_NB]]
    o += ints[I_NB]
    dims = ints[o:o + ints[I_ND]]
    knots = _part(floats, ints, 3)
    v0 = _part(floats, ints, 4)
    v1 = _part(floats, ints, 5)
    z = np.empty(out_dim)
    _fill_lift(z, nu, _part(floats, ints, 0), _part(floats, ints, 1), w_off, b_off, dims, ints[I_ACT],
               _part(floats, ints, 2), n_state)
    _fill_history(z, past, knots, v0, v1, ints[I_USE_MAP] == 1, ints[I_DELAY])
    Ki = _part(floats, ints, 6).reshape((2, 2))
    Kz = _part(floats, ints, 7).reshape((2, r))
    Kw = _part(floats, ints, 8).reshape((2, 2))
    CiC = _part(floats, ints, 9).reshape((2, r))
    return lqr_step(Ki, Kz, Kw, ints[I_HAS_KW] == 1, CiC, z, state, nu_ref, _part(floats, ints, 10), sat_steps,
                    ints[I_MODE], ints[I_PROJECT_AFTER], _part(floats, ints, 11)[0], ints[I_INV_CODE], knots, v0, v1)
