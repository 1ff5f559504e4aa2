"""Compiled inner loops of the model-residual change test (see ``residual.py``).

One packed float state vector and one int vector hold everything; nothing allocates per update.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from c3d_asv.detection._kernels import _all_finite, ridge_theta

__all__ = ["residual_layout", "residual_update", "residual_refit", "n_state_features", "n_input_features",
           "I_CFG_SIZE"]

# ints: configuration 0..11, counters 12..21, offsets from 24
C_N, C_M, C_Q, C_J, C_D, C_G, C_R, C_MINREF, C_MINVAR, C_MODE, C_SFEAT, C_DZ = range(12)
K_INPUTS, K_SINCE, K_REF, K_VAR, K_GAPP, K_GAPE, K_THETA, K_OBS, K_AGE, K_SETTLE = range(12, 22)
C_UFEAT = 22
K_PREV = 23  # 1 when eprev holds the previous innovation of this stream
K_HASLAST, K_STEPN, K_SINCEOUT, C_OUTLIM = 24, 25, 26, 27
I_OFF = 32
I_CFG_SIZE = 32
_FIELDS = ("sx", "su", "ubuf", "gz", "gx", "ge", "szz", "sxz", "chol", "theta", "xhat",
           "zw", "xw", "ew", "esum", "cus", "out", "elag", "eprev", "xlast", "stepsq", "bias",
           "sig", "sd", "lvt")
# cfg (the float settings): ridge lambda, observer gain, CUSUM drift, CUSUM h, forgetting,
# outlier sigma, outlier step (in RMS reference steps), then the n channel weights of the
# decision from F_W, and after them (offsets from F_W + n) 1 / length of the world-fixed push
# estimate's window in samples (0: off), the sample period (s), the number of fault signatures
# (0 or N_SIGNATURES = 3), the leverage gate (inf: off) and the signatures' weights
F_LAM, F_GAIN, F_DRIFT, F_H, F_FORGET, F_OUT_SIGMA, F_OUT_STEP, F_W = range(8)
G_PUSH, G_DT, G_MS, G_LEV, G_SIG_W = range(5)
# cus: the upper sums of the n state channels and the signatures, then the lower ones
# out: 0 statistic (max weighted CUSUM), 1 alarm, 2 status (1 warm, 0 not, -2 non-finite input,
#      -1 not positive definite), 3.. 3+n standardised innovations


def n_state_features(n: int, poly: bool) -> int:
    """Size of psi(x): [x, 1] or [x, 1, |x|x, x^2, x_i x_j (i<j)]."""
    return n + 1 + (2 * n + n * (n - 1) // 2 if poly else 0)


def n_input_features(m: int, poly: bool) -> int:
    """Size of phi(a) per step: [a] or per channel [a+, a+^2, a+^3, a-, a-^2]."""
    return 5 * m if poly else m


def residual_layout(n: int, m: int, q: int, lags: int, delay: int, gap: int, dz: int,
                    ms: int = 0) -> tuple[dict, int]:
    """Offsets and shapes of the packed state."""
    shapes = {
        "sx": (n,), "su": (m,), "ubuf": (delay + lags, q), "gz": (gap, dz), "gx": (gap, n),
        "ge": (gap, n), "szz": (dz, dz), "sxz": (n, dz), "chol": (dz, dz), "theta": (n, dz),
        "xhat": (n,), "zw": (dz,), "xw": (n,), "ew": (n,), "esum": (n,), "cus": (2 * (n + ms),),
        "out": (3 + n,), "elag": (n,), "eprev": (n,), "xlast": (n,), "stepsq": (n,),
        "bias": (n,), "sig": (max(ms, 1) * n,), "sd": (n,), "lvt": (dz,),
    }
    layout = {}
    off = 0
    for name in _FIELDS:
        shape = shapes[name]
        layout[name] = (off, shape)
        off += int(np.prod(shape))
    return layout, off


@numba.njit(cache=True, nogil=True)
def _state_features(x: np.ndarray, poly: bool, out: np.ndarray) -> None:
    n = x.shape[0]
    for i in range(n):
        out[i] = x[i]
    out[n] = 1.0
    if poly:
        c = n + 1
        for i in range(n):
            out[c] = abs(x[i]) * x[i]
            out[c + 1] = x[i] * x[i]
            c += 2
        for i in range(n):
            for j in range(i + 1, n):
                out[c] = x[i] * x[j]
                c += 1


@numba.njit(cache=True, nogil=True)
def _input_features(a: np.ndarray, su: np.ndarray, poly: bool, out: np.ndarray) -> None:
    m = a.shape[0]
    for i in range(m):
        v = a[i] / su[i]
        if poly:
            p = v if v > 0.0 else 0.0
            q = v if v < 0.0 else 0.0
            out[5 * i] = p
            out[5 * i + 1] = p * p
            out[5 * i + 2] = p * p * p
            out[5 * i + 3] = q
            out[5 * i + 4] = q * q
        else:
            out[i] = v


@numba.njit(cache=True, nogil=True)
def _add_pair(szz: np.ndarray, sxz: np.ndarray, z: np.ndarray, x: np.ndarray, beta: float) -> None:
    dz = z.shape[0]
    if beta < 1.0:
        for i in range(dz):
            for j in range(i + 1):
                szz[i, j] *= beta
        for i in range(x.shape[0]):
            for j in range(dz):
                sxz[i, j] *= beta
    for i in range(dz):
        zi = z[i]
        for j in range(i + 1):
            szz[i, j] += zi * z[j]
    for i in range(x.shape[0]):
        xi = x[i]
        for j in range(dz):
            sxz[i, j] += xi * z[j]


@numba.njit(cache=True, nogil=True)
def _add_innovation(e: np.ndarray, esum: np.ndarray, elag: np.ndarray, eprev: np.ndarray,
                    ints: np.ndarray) -> None:
    n = e.shape[0]
    for i in range(n):
        esum[i] += e[i] * e[i]
        if ints[K_PREV] == 1:
            elag[i] += e[i] * eprev[i]
        eprev[i] = e[i]
    ints[K_PREV] = 1
    ints[K_VAR] += 1


@numba.njit(cache=True, nogil=True)
def _restart(ints: np.ndarray, cus: np.ndarray) -> None:
    """A new, unconnected stream: delay line, gaps, observer and CUSUM restart."""
    ints[K_INPUTS] = 0
    ints[K_GAPP] = 0
    ints[K_GAPE] = 0
    ints[K_OBS] = 0
    ints[K_AGE] = 0
    ints[K_PREV] = 0
    for i in range(cus.shape[0]):
        cus[i] = 0.0


@numba.njit(cache=True, nogil=True)
def _add_step(stepsq: np.ndarray, step: np.ndarray, ints: np.ndarray) -> None:
    for i in range(step.shape[0]):
        stepsq[i] += step[i] * step[i]
    ints[K_STEPN] += 1


@numba.njit(cache=True, nogil=True)
def _restart_observer(xhat: np.ndarray, bias: np.ndarray, sig: np.ndarray, x: np.ndarray, sx: np.ndarray,
                      ints: np.ndarray) -> None:
    """Start the observer at the measurement ``x``: no push estimate, no filtered signature."""
    for i in range(xhat.shape[0]):
        xhat[i] = x[i] / sx[i]
        bias[i] = 0.0
    for i in range(sig.shape[0]):
        sig[i] = 0.0
    ints[K_AGE] = 0


@numba.njit(cache=True, nogil=True)
def _update_bias(bias: np.ndarray, e: np.ndarray, sx: np.ndarray, dpsi: float, gain: float) -> None:
    """World-fixed acceleration on (u, v): turn it into the next body frame, then correct.

    A constant force or current fixed in the world frame appears in the body frame rotated
    by minus the heading change ``dpsi`` (rad) of each step.
    """
    bu = bias[0] * sx[0]
    bv = bias[1] * sx[1]
    c = math.cos(dpsi)
    s = math.sin(dpsi)
    bias[0] = (c * bu + s * bv) / sx[0] + gain * e[0]
    bias[1] = (c * bv - s * bu) / sx[1] + gain * e[1]


@numba.njit(cache=True, nogil=True)
def residual_update(x_k: np.ndarray, a_k: np.ndarray, x_next: np.ndarray, phi_in: np.ndarray,
                    use_phi_in: bool, fs: np.ndarray, ints: np.ndarray, cfg: np.ndarray) -> None:
    """One update; ``ints[C_MODE]``: 0 online, 1 prime the reference, 2 prime the variance."""
    n = ints[C_N]
    m = ints[C_M]
    q = ints[C_Q]
    lags = ints[C_J]
    delay = ints[C_D]
    gap = ints[C_G]
    dz = ints[C_DZ]
    mode = ints[C_MODE]
    poly_s = ints[C_SFEAT] == 1
    o = I_OFF
    out = fs[ints[o + 16]:ints[o + 16] + 3 + n]
    if not (_all_finite(x_k) and _all_finite(a_k) and _all_finite(x_next) and (not use_phi_in or _all_finite(phi_in))):
        out[2] = -2.0
        return
    sx = fs[ints[o + 0]:ints[o + 0] + n]
    su = fs[ints[o + 1]:ints[o + 1] + m]
    nu_buf = delay + lags
    ubuf = fs[ints[o + 2]:ints[o + 2] + nu_buf * q].reshape((nu_buf, q))
    gz = fs[ints[o + 3]:ints[o + 3] + gap * dz].reshape((gap, dz))
    gx = fs[ints[o + 4]:ints[o + 4] + gap * n].reshape((gap, n))
    ge = fs[ints[o + 5]:ints[o + 5] + gap * n].reshape((gap, n))
    szz = fs[ints[o + 6]:ints[o + 6] + dz * dz].reshape((dz, dz))
    sxz = fs[ints[o + 7]:ints[o + 7] + n * dz].reshape((n, dz))
    chol = fs[ints[o + 8]:ints[o + 8] + dz * dz].reshape((dz, dz))
    theta = fs[ints[o + 9]:ints[o + 9] + n * dz].reshape((n, dz))
    xhat = fs[ints[o + 10]:ints[o + 10] + n]
    zw = fs[ints[o + 11]:ints[o + 11] + dz]
    xw = fs[ints[o + 12]:ints[o + 12] + n]
    ew = fs[ints[o + 13]:ints[o + 13] + n]
    esum = fs[ints[o + 14]:ints[o + 14] + n]
    elag = fs[ints[o + 17]:ints[o + 17] + n]
    eprev = fs[ints[o + 18]:ints[o + 18] + n]
    xlast = fs[ints[o + 19]:ints[o + 19] + n]
    stepsq = fs[ints[o + 20]:ints[o + 20] + n]
    bias = fs[ints[o + 21]:ints[o + 21] + n]
    gb = cfg[F_W + n + G_PUSH]  # 1 / window of the push estimate, samples (0: no estimate)
    ms = int(cfg[F_W + n + G_MS])  # fault signatures (0 or 3: port input, starboard input, inertia)
    # upper then lower sums of every channel, the state's and the signatures': a restart clears all
    cus = fs[ints[o + 15]:ints[o + 15] + 2 * (n + ms)]
    sig = fs[ints[o + 22]:ints[o + 22] + max(ms, 1) * n]
    sdv = fs[ints[o + 23]:ints[o + 23] + n]
    lvt = fs[ints[o + 24]:ints[o + 24] + dz]
    out[1] = 0.0
    if mode == 0:
        # an update that does not continue the previous one (skipped samples) starts a new
        # stream; the reference model is kept
        if ints[K_HASLAST] == 1:
            for i in range(n):
                if x_k[i] != xlast[i]:
                    _restart(ints, cus)
                    break
        for i in range(n):
            xlast[i] = x_next[i]
        ints[K_HASLAST] = 1
        ints[K_SINCEOUT] += 1

    # 1. input features into the delay line
    k = ints[K_INPUTS]
    slot = k % nu_buf
    if use_phi_in:
        for i in range(q):
            ubuf[slot, i] = phi_in[i]
    else:
        _input_features(a_k, su, ints[C_UFEAT] == 1, ubuf[slot])
    ints[K_INPUTS] = k + 1
    if k + 1 < nu_buf:
        out[2] = 0.0
        return
    ns = dz - lags * q
    # input part of the regressor: phi(a_{k-d-j}), j = 0..J-1
    for j in range(lags):
        s = (k - delay - j) % nu_buf
        for i in range(q):
            zw[ns + j * q + i] = ubuf[s, i]
    # 2. measured regression pair (psi(x_k), inputs) -> x_{k+1} - x_k (scaled)
    for i in range(n):
        xw[i] = x_k[i] / sx[i]
    _state_features(xw, poly_s, zw)
    for i in range(n):
        xw[i] = x_next[i] / sx[i] - x_k[i] / sx[i]
    beta = cfg[F_FORGET]
    if mode == 1:
        _add_pair(szz, sxz, zw, xw, beta)
        ints[K_REF] += 1
        _add_step(stepsq, xw, ints)
        out[2] = 0.0
        return
    if mode == 0:
        gp = ints[K_GAPP]
        gs = gp % gap
        if gp >= gap:
            _add_pair(szz, sxz, gz[gs], gx[gs], beta)
            ints[K_REF] += 1
        for i in range(dz):
            gz[gs, i] = zw[i]
        for i in range(n):
            gx[gs, i] = xw[i] - bias[i]  # the reference learns the hull, not the current
        ints[K_GAPP] = gp + 1
        # 3. refit the reference model every R updates
        ints[K_SINCE] += 1
        if ints[K_REF] >= ints[C_MINREF] and (ints[K_THETA] == 0 or ints[K_SINCE] >= ints[C_R]):
            if not ridge_theta(szz, sxz, cfg[F_LAM], chol, theta):
                out[2] = -1.0
                return
            ints[K_THETA] = 1
            ints[K_SINCE] = 0
    if ints[K_THETA] == 0:
        if mode == 0:
            _add_step(stepsq, xw, ints)
        out[2] = 0.0
        return
    # the leverage of this pair's regressor on the reference, h = z^T (Szz + lam I)^-1 z with
    # L L^T = Szz + lam I, in units of the reference samples' mean leverage dz / N
    gate = cfg[F_W + n + G_LEV]
    lev = 0.0
    if mode == 0 and gate < math.inf:
        acc = 0.0
        for i in range(dz):
            v = zw[i]
            for j in range(i):
                v -= chol[i, j] * lvt[j]
            v /= chol[i, i]
            lvt[i] = v
            acc += v * v
        lev = acc * float(ints[K_REF]) / float(dz)
    # 4. low-gain observer on the reference model
    if ints[K_OBS] == 0:
        _restart_observer(xhat, bias, sig, x_k, sx, ints)
        ints[K_OBS] = 1
    _state_features(xhat, poly_s, zw)  # input part of zw is unchanged
    g = cfg[F_GAIN]
    big = False
    half = q // 2  # in each lag's block of input features the port thruster's come first
    for i in range(n):
        # the prediction by parts: state features, then each thruster's inputs
        st = 0.0
        for j in range(ns):
            st += theta[i, j] * zw[j]
        s0 = 0.0
        s1 = 0.0
        for j in range(lags):
            c0 = ns + j * q
            for c in range(q):
                v = theta[i, c0 + c] * zw[c0 + c]
                if c < half:
                    s0 += v
                else:
                    s1 += v
        tot = st + s0 + s1
        if ms > 0:
            # the observer's response to a fault of a signature's direction: an innovation
            # follows e_k+1 = (1 - g) e_k + d_k (its model error d), and so does the signature
            sig[i] = (1.0 - g) * sig[i] + s0
            sig[n + i] = (1.0 - g) * sig[n + i] + s1
            sig[2 * n + i] = (1.0 - g) * sig[2 * n + i] + tot
        acc = xhat[i] + bias[i] + tot
        e = x_next[i] / sx[i] - acc
        ew[i] = e
        xhat[i] = acc + g * e
        if not abs(xhat[i]) < 1e6:
            big = True
    if gb > 0.0:
        # the mean of the evidence since the observer started, then over the last 1 / gb
        # samples; an innovation carries about 1 / g of the push the observer did not predict
        age = float(ints[K_AGE] + 1)
        w = 1.0 / age if age * gb < 1.0 else gb
        _update_bias(bias, ew, sx, x_next[2] * cfg[F_W + n + G_DT], g * w)
    if big:  # a diverging reference model: restart the observer (and the signatures, which
        # filtered the diverged prediction too) from the measurement, as at a stream's start
        _restart_observer(xhat, bias, sig, x_next, sx, ints)
    ints[K_AGE] += 1
    if mode == 2:
        if ints[K_AGE] > ints[K_SETTLE]:
            _add_innovation(ew, esum, elag, eprev, ints)
        out[2] = 0.0
        return
    # innovations reach the variance estimate after the gap
    ep = ints[K_GAPE]
    es = ep % gap
    if ep >= gap:
        _add_innovation(ge[es], esum, elag, eprev, ints)
    for i in range(n):
        ge[es, i] = ew[i]
    ints[K_GAPE] = ep + 1
    if ints[K_VAR] < ints[C_MINVAR] or ints[K_AGE] <= ints[K_SETTLE]:
        _add_step(stepsq, xw, ints)
        out[2] = 0.0
        for i in range(n):
            out[3 + i] = math.nan
        out[0] = 0.0
        return
    # 5. two-sided CUSUM per channel on standardised innovations; the scale is the
    #    long-run standard deviation sigma sqrt((1 + rho) / (1 - rho)) of an AR(1) with the
    #    measured lag-one correlation rho (clipped to [0, 0.9]), so that correlated
    #    innovations do not make the sums wander further than white ones
    count = float(ints[K_VAR])
    kappa = cfg[F_DRIFT]
    biggest = 0.0
    for i in range(n):
        var = esum[i] / count
        rho = elag[i] / esum[i] if esum[i] > 0.0 else 0.0
        rho = 0.0 if rho < 0.0 else (0.9 if rho > 0.9 else rho)
        sd = math.sqrt(var * (1.0 + rho) / (1.0 - rho))
        sdv[i] = sd
        r = ew[i] / sd if sd > 0.0 else 0.0
        out[3 + i] = r
        if abs(r) > biggest:
            biggest = abs(r)
    # an isolated measurement outlier: a huge innovation and a one-step jump of the state far
    # beyond the reference steps (a changed plant changes accelerations, not velocities);
    # no alarm, the stream restarts. Not twice within ints[C_OUTLIM] updates.
    if biggest > cfg[F_OUT_SIGMA] and ints[K_STEPN] >= 50 and ints[K_SINCEOUT] > ints[C_OUTLIM]:
        jump = False
        steps = float(ints[K_STEPN])
        for i in range(n):
            rms = math.sqrt(stepsq[i] / steps)
            if abs(xw[i]) > cfg[F_OUT_STEP] * (rms if rms > 1e-12 else 1e-12):
                jump = True
        if jump:
            _restart(ints, cus)
            ints[K_HASLAST] = 0
            ints[K_SINCEOUT] = 0
            out[0] = 0.0
            out[1] = 0.0
            out[2] = 0.0
            for i in range(n):
                out[3 + i] = math.nan
            return
    _add_step(stepsq, xw, ints)
    if lev > gate:
        # the reference model extrapolates here (a state or input it has hardly seen): this
        # sample is no evidence either way, the sums hold and the statistic stays
        out[2] = 1.0
        return
    stat = 0.0
    hh = n + ms  # channels: the state's, then the signatures'
    for i in range(hh):
        if i < n:
            r = out[3 + i]
            w = cfg[F_W + i]
        else:
            # the innovations projected on a fault signature, in units of their own spread
            j = i - n
            num = 0.0
            den = 0.0
            for c in range(n):
                sc = sig[j * n + c] / sdv[c] if sdv[c] > 0.0 else 0.0
                num += sc * out[3 + c]
                den += sc * sc
            r = num / math.sqrt(den) if den > 1e-24 else 0.0
            w = cfg[F_W + n + G_SIG_W + j]
        up = cus[i] + r - kappa
        dn = cus[hh + i] - r - kappa
        up = up if up > 0.0 else 0.0
        dn = dn if dn > 0.0 else 0.0
        cus[i] = up
        cus[hh + i] = dn
        if w * up > stat:
            stat = w * up
        if w * dn > stat:
            stat = w * dn
    out[0] = stat
    out[2] = 1.0
    if stat >= cfg[F_H]:
        out[1] = 1.0
        for i in range(2 * hh):
            cus[i] = 0.0


@numba.njit(cache=True, nogil=True)
def residual_refit(fs: np.ndarray, ints: np.ndarray, cfg: np.ndarray) -> bool:
    """Refit the reference model now; False if the Gram matrix is not positive definite."""
    n = ints[C_N]
    dz = ints[C_DZ]
    o = I_OFF
    szz = fs[ints[o + 6]:ints[o + 6] + dz * dz].reshape((dz, dz))
    sxz = fs[ints[o + 7]:ints[o + 7] + n * dz].reshape((n, dz))
    chol = fs[ints[o + 8]:ints[o + 8] + dz * dz].reshape((dz, dz))
    theta = fs[ints[o + 9]:ints[o + 9] + n * dz].reshape((n, dz))
    if not ridge_theta(szz, sxz, cfg[F_LAM], chol, theta):
        return False
    ints[K_THETA] = 1
    ints[K_SINCE] = 0
    return True
