"""Small compiled (numba) helpers shared by the kernels of several layers.

Kept outside the layers' packages so that importing one (e.g. the controller's kernel) does
not import another's package (the Koopman package imports torch).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["interp_scalar"]


@numba.njit(cache=True, nogil=True)
def interp_scalar(x, xp, fp):
    """``numpy.interp(x, xp, fp)`` for one value (``xp`` strictly increasing), with its formula."""
    n = xp.shape[0]
    if x <= xp[0]:
        return fp[0]
    if x >= xp[n - 1]:
        return fp[n - 1]
    j = np.searchsorted(xp, x, side="right") - 1
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]
