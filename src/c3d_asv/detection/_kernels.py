"""Compiled inner loops of the parameter-estimation test.

All arrays are preallocated by the caller; nothing here allocates, so one update costs a few
small dense operations on (n + m)-sized matrices, independent of the window length.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["window_step", "ridge_theta", "batch_theta"]


@numba.njit(cache=True, nogil=True)
def _rank_one(szz: np.ndarray, sxz: np.ndarray, z: np.ndarray, x: np.ndarray, sign: float) -> None:
    d = z.shape[0]
    for i in range(d):
        zi = sign * z[i]
        for j in range(d):
            szz[i, j] += zi * z[j]
    for i in range(x.shape[0]):
        xi = sign * x[i]
        for j in range(d):
            sxz[i, j] += xi * z[j]


@numba.njit(cache=True, nogil=True)
def ridge_theta(szz: np.ndarray, sxz: np.ndarray, lam: float, chol: np.ndarray, theta: np.ndarray) -> bool:
    """Theta = Sxz (Szz + lam I)^-1 by Cholesky; returns False if not positive definite."""
    d = szz.shape[0]
    for i in range(d):
        for j in range(i + 1):
            s = szz[i, j]
            if i == j:
                s += lam
            for k in range(j):
                s -= chol[i, k] * chol[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                chol[i, i] = math.sqrt(s)
            else:
                chol[i, j] = s / chol[j, j]
    n = sxz.shape[0]
    for r in range(n):
        # forward: L y = b
        for i in range(d):
            s = sxz[r, i]
            for k in range(i):
                s -= chol[i, k] * theta[r, k]
            theta[r, i] = s / chol[i, i]
        # backward: L^T t = y
        for i in range(d - 1, -1, -1):
            s = theta[r, i]
            for k in range(i + 1, d):
                s -= chol[k, i] * theta[r, k]
            theta[r, i] = s / chol[i, i]
    return True


@numba.njit(cache=True, nogil=True)
def window_step(
    zbuf: np.ndarray,
    xbuf: np.ndarray,
    counters: np.ndarray,
    szz_ref: np.ndarray,
    sxz_ref: np.ndarray,
    szz_test: np.ndarray,
    sxz_test: np.ndarray,
    z: np.ndarray,
    x: np.ndarray,
    n_win: int,
    lam: float,
    chol: np.ndarray,
    theta_ref: np.ndarray,
    theta_test: np.ndarray,
) -> float:
    """Push the pair (z, x) and return p = ||Theta_ref - Theta_test||_F (or -1 if not full).

    Pair j (0-based count ``counters[0]``) is stored at slot ``j % L`` with
    ``L = 2 n_win + 2``. The test window holds pairs ``j-n_win+1 .. j``, the reference window
    ``j-2 n_win .. j-n_win-1``; pair ``j-n_win`` sits between them (the paper's indexing with
    ``n_win = N1 - 1``).
    """
    length = zbuf.shape[0]
    j = counters[0]
    slot = j % length
    for i in range(z.shape[0]):
        zbuf[slot, i] = z[i]
    for i in range(x.shape[0]):
        xbuf[slot, i] = x[i]
    _rank_one(szz_test, sxz_test, z, x, 1.0)
    if j - n_win >= 0:
        s = (j - n_win) % length
        _rank_one(szz_test, sxz_test, zbuf[s], xbuf[s], -1.0)
    if j - n_win - 1 >= 0:
        s = (j - n_win - 1) % length
        _rank_one(szz_ref, sxz_ref, zbuf[s], xbuf[s], 1.0)
    if j - 2 * n_win - 1 >= 0:
        s = (j - 2 * n_win - 1) % length
        _rank_one(szz_ref, sxz_ref, zbuf[s], xbuf[s], -1.0)
    counters[0] = j + 1
    if j < 2 * n_win:
        return -1.0
    ok1 = ridge_theta(szz_ref, sxz_ref, lam, chol, theta_ref)
    ok2 = ridge_theta(szz_test, sxz_test, lam, chol, theta_test)
    if not (ok1 and ok2):
        return math.nan
    acc = 0.0
    for r in range(theta_ref.shape[0]):
        for c in range(theta_ref.shape[1]):
            diff = theta_ref[r, c] - theta_test[r, c]
            acc += diff * diff
    return math.sqrt(acc)


def batch_theta(z_cols: np.ndarray, x_cols: np.ndarray, lam: float) -> np.ndarray:
    """Reference implementation of the paper's ridge estimate from explicit window matrices.

    Parameters
    ----------
    z_cols : numpy.ndarray, shape (n + m, N1 - 1)
        :math:`Z_k` (regressors as columns).
    x_cols : numpy.ndarray, shape (n, N1 - 1)
        :math:`X_k` (next states as columns).
    lam : float
        :math:`\\lambda`.
    """
    d = z_cols.shape[0]
    gram = z_cols @ z_cols.T + lam * np.eye(d)
    return np.linalg.solve(gram, (x_cols @ z_cols.T).T).T


# Layout of the packed state (offsets into one float64 vector), see ``state_layout``.
_FIELDS = ("sx", "su", "ubuf", "zbuf", "xbuf", "szz_ref", "sxz_ref", "szz_test", "sxz_test",
           "chol", "theta_ref", "theta_test", "pbuf", "acc", "zw", "xw", "out")
# ints: the sizes and settings (state size, inputs, window length N1 - 1, input delay, rule
#       code, persistence, p values needed before an alarm, moving-average length W, buffer
#       length), then the counters (pairs pushed, inputs seen, p values seen, run length),
#       then the offsets of the packed state's fields from I_OFF
C_N, C_M, C_WIN, C_DELAY, C_RULE, C_PERSIST, C_HISTORY, C_W, C_LENGTH = range(9)
I_PAIRS, I_INPUTS, I_PCOUNT, I_RUN, I_OFF = 9, 10, 11, 12, 13
# cfg: ridge lambda, ratio threshold c1, CUSUM drift, CUSUM threshold h
F_LAM, F_C1, F_DRIFT, F_H = range(4)
# acc: 0 sum of p buffer, 1 Kahan compensation, 2 CUSUM
# out: 0 p, 1 ratio, 2 cusum/run length, 3 alarm, 4 status (1 warm, 0 not warm, -1 not PD,
#      -2 non-finite input)


def state_layout(n: int, m: int, n1: int, delay: int, w: int) -> tuple[dict[str, tuple], int]:
    """Offsets and shapes of the packed state; returns (layout, total size)."""
    d = n + m
    length = 2 * (n1 - 1) + 2
    shapes = {
        "sx": (n,), "su": (m,), "ubuf": (delay + 1, m), "zbuf": (length, d), "xbuf": (length, n),
        "szz_ref": (d, d), "sxz_ref": (n, d), "szz_test": (d, d), "sxz_test": (n, d),
        "chol": (d, d), "theta_ref": (n, d), "theta_test": (n, d), "pbuf": (w,), "acc": (3,),
        "zw": (d,), "xw": (n,), "out": (5,),
    }
    layout = {}
    off = 0
    for name in _FIELDS:
        shape = shapes[name]
        size = int(np.prod(shape))
        layout[name] = (off, shape)
        off += size
    return layout, off


@numba.njit(cache=True, nogil=True)
def _all_finite(v: np.ndarray) -> bool:
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def param_update(s_k: np.ndarray, a_k: np.ndarray, s_next: np.ndarray, fs: np.ndarray,
                 ints: np.ndarray, cfg: np.ndarray) -> None:
    """One update of the parameter-estimation test (see ``ParameterChangeDetector``).

    ``fs`` is the packed float state (``state_layout``), ``ints`` the sizes, counters and
    offsets, ``cfg`` the float settings. Results go to the ``out`` field of ``fs``:
    [p, ratio, cusum or run length, alarm (0/1), status]. Inputs are checked first; on a
    non-finite value nothing but ``out[4] = -2`` is written.
    """
    n = ints[C_N]
    m = ints[C_M]
    n_win = ints[C_WIN]
    delay = ints[C_DELAY]
    rule = ints[C_RULE]
    w = ints[C_W]
    length = ints[C_LENGTH]
    d = n + m
    o = I_OFF
    out = fs[ints[o + 16]:ints[o + 16] + 5]
    if not (_all_finite(s_k) and _all_finite(a_k) and _all_finite(s_next)):
        out[4] = -2.0
        return
    sx = fs[ints[o + 0]:ints[o + 0] + n]
    su = fs[ints[o + 1]:ints[o + 1] + m]
    ubuf = fs[ints[o + 2]:ints[o + 2] + (delay + 1) * m].reshape((delay + 1, m))
    zbuf = fs[ints[o + 3]:ints[o + 3] + length * d].reshape((length, d))
    xbuf = fs[ints[o + 4]:ints[o + 4] + length * n].reshape((length, n))
    szz_ref = fs[ints[o + 5]:ints[o + 5] + d * d].reshape((d, d))
    sxz_ref = fs[ints[o + 6]:ints[o + 6] + n * d].reshape((n, d))
    szz_test = fs[ints[o + 7]:ints[o + 7] + d * d].reshape((d, d))
    sxz_test = fs[ints[o + 8]:ints[o + 8] + n * d].reshape((n, d))
    chol = fs[ints[o + 9]:ints[o + 9] + d * d].reshape((d, d))
    theta_ref = fs[ints[o + 10]:ints[o + 10] + n * d].reshape((n, d))
    theta_test = fs[ints[o + 11]:ints[o + 11] + n * d].reshape((n, d))
    pbuf = fs[ints[o + 12]:ints[o + 12] + w]
    acc = fs[ints[o + 13]:ints[o + 13] + 3]
    zw = fs[ints[o + 14]:ints[o + 14] + d]
    xw = fs[ints[o + 15]:ints[o + 15] + n]

    # input delay line: a_{k-d} is the input paired with s_k -> s_{k+1}
    du = delay + 1
    k = ints[I_INPUTS]
    slot = k % du
    for i in range(m):
        ubuf[slot, i] = a_k[i] / su[i]
    ints[I_INPUTS] = k + 1
    out[3] = 0.0
    out[2] = acc[2] if rule == 0 else float(ints[I_RUN])
    if k < delay:
        out[0] = math.nan
        out[1] = math.nan
        out[4] = 0.0
        return
    old = (k - delay) % du
    for i in range(n):
        zw[i] = s_k[i] / sx[i]
        xw[i] = s_next[i] / sx[i]
    for i in range(m):
        zw[n + i] = ubuf[old, i]
    p = window_step(zbuf, xbuf, ints[I_PAIRS:I_PAIRS + 1], szz_ref, sxz_ref, szz_test, sxz_test,
                    zw, xw, n_win, cfg[F_LAM], chol, theta_ref, theta_test)
    if p < 0.0:
        out[0] = math.nan
        out[1] = math.nan
        out[4] = 0.0
        return
    if p != p:
        out[0] = math.nan
        out[1] = math.nan
        out[4] = -1.0
        return
    c = ints[I_PCOUNT]
    # Kahan-compensated running sum of the last w values of p
    if c >= w:
        y = -pbuf[c % w] - acc[1]
        t = acc[0] + y
        acc[1] = (t - acc[0]) - y
        acc[0] = t
    pbuf[c % w] = p
    y = p - acc[1]
    t = acc[0] + y
    acc[1] = (t - acc[0]) - y
    acc[0] = t
    ints[I_PCOUNT] = c + 1
    count = c + 1 if c + 1 < w else w
    mean = acc[0] / count
    ratio = p / mean if mean > 0.0 else 1.0
    out[0] = p
    out[1] = ratio
    warm = ints[I_PCOUNT] >= ints[C_HISTORY]
    out[4] = 1.0 if warm else 0.0
    if not warm:
        return
    if rule == 0:
        if ratio > 0.0:
            s = acc[2] + math.log(ratio) - cfg[F_DRIFT]
        else:
            s = 0.0
        if s < 0.0:
            s = 0.0
        out[2] = s
        if s >= cfg[F_H]:
            out[3] = 1.0
            acc[2] = 0.0
        else:
            acc[2] = s
    else:
        if ratio >= cfg[F_C1]:
            ints[I_RUN] += 1
        else:
            ints[I_RUN] = 0
        out[2] = float(ints[I_RUN])
        if ints[I_RUN] >= ints[C_PERSIST]:
            out[3] = 1.0
            ints[I_RUN] = 0
