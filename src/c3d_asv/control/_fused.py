"""The lifting and the LQR step in one compiled call (numba).

:func:`lift_lqr_step` lifts the velocity with the compiled lifting of
:class:`~c3d_asv.koopman.fast.FastKoopman` (with its command history) and then takes
:func:`~c3d_asv.control._kernels.lqr_step`: the same floats as lifting and stepping one after
the other. Imported only for a FastKoopman model (so the Koopman package is loaded already).
"""

from __future__ import annotations

import numba
import numpy as np

from c3d_asv.control._kernels import lqr_step
from c3d_asv.koopman._kernels import _fill_history, _fill_lift

__all__ = ["lift_lqr_step"]


@numba.njit(cache=True, nogil=True)
def lift_lqr_step(nu, past, state, nu_ref, sat_steps, w, b, w_off, b_off, dims, act, inv_scale, n_state, out_dim,
                  knots, v0, v1, use_map, delay, Ki, Kz, Kw, has_kw, CiC, bounds, mode, project_after, limit,
                  inv_code):
    """:func:`lqr_step` on ``z = [g(nu), h(past[-1]), ..., h(past[0])]``.

    The loop's changing values come first (``nu``, ``past``, ``state``, ``nu_ref``,
    ``sat_steps``), then the constants of the model in use: those of ``lift_history_packed``
    from ``w`` to ``delay`` (the input map's tables serve the inverse), then those of
    :func:`lqr_step`; the caller keeps the constants in one tuple.
    """
    z = np.empty(out_dim)
    _fill_lift(z, nu, w, b, w_off, b_off, dims, act, inv_scale, n_state)
    _fill_history(z, past, knots, v0, v1, use_map, delay)
    return lqr_step(Ki, Kz, Kw, has_kw, CiC, z, state, nu_ref, bounds, sat_steps, mode, project_after, limit,
                    inv_code, knots, v0, v1)
