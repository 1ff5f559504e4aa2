"""Fossen's 3-DOF vessel model, compiled.

.. math::

    \\dot\\eta = R(\\psi)\\nu, \\qquad
    M\\dot\\nu + C_{RB}(\\nu)\\nu + D(\\nu_r)\\nu_r = \\tau_{thr} + \\tau_{env}

(paper eqs. (1)-(2)), with

.. math::

    M = \\begin{bmatrix} m & 0 & -m y_g \\\\ 0 & m & m x_g \\\\ -m y_g & m x_g & I_z \\end{bmatrix},\\;
    C_{RB}(\\nu) = \\begin{bmatrix} 0 & 0 & -m(x_g r + v) \\\\ 0 & 0 & -m(y_g r - u) \\\\
    m(x_g r + v) & m(y_g r - u) & 0 \\end{bmatrix}

(Fossen 2011, eq. 7.12 with zero added mass, as in VRX), diagonal damping on the velocity
relative to the current, and two thrusters whose thrust follows a first-order lag
:math:`\\dot T = (T_{GLF}(a_{k-d}) - T)/t_{lag}` after a transport delay of d physics steps.

State layout (9 floats): ``x, y, psi, u, v, r, T_port, T_stbd, gust``. The packed parameter
vector is built by :func:`c3d_asv.vessel.changes.pack`. Everything here is a pure function of
its arguments except the in-place update of the state and the command ring buffer.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = ["derivative", "advance", "advance_packed", "advance_batch", "measure", "glf_thrust", "STATE_SIZE"]

STATE_SIZE = 9


@njit(cache=True, fastmath=False)
def glf_thrust(cmd: float, g: np.ndarray) -> float:
    """VRX GLF thrust for one command in [-1, 1], N (``g`` from ThrustCurve.as_array)."""
    if cmd > 1.0:
        cmd = 1.0
    elif cmd < -1.0:
        cmd = -1.0
    if cmd > 0.01:
        t = g[0] + (g[1] - g[0]) / (g[4] + math.exp(-g[2] * (cmd - g[5]))) ** (1.0 / g[3])
        return min(t, g[12])
    t = g[6] + (g[7] - g[6]) / (g[10] + math.exp(-g[8] * (cmd - g[11]))) ** (1.0 / g[9])
    return max(t, g[13])


@njit(cache=True, fastmath=False)
def derivative(s, tc_port, tc_stbd, wind_e, wind_n, env_x, env_y, cur_e, cur_n, p, out):
    """Time derivative of the first 8 state entries (the gust is advanced separately).

    Parameters
    ----------
    s : ndarray (>= 8,)
        State ``x, y, psi, u, v, r, T_port, T_stbd`` (m, m, rad, m/s, m/s, rad/s, N, N).
    tc_port, tc_stbd : float
        Thrust the motors are driving toward (delayed command through the thrust curve), N.
    wind_e, wind_n : float
        True wind velocity in the world frame, m/s.
    env_x, env_y : float
        Other world-frame environment force (wave drift), N.
    cur_e, cur_n : float
        Current velocity in the world frame, m/s.
    p : ndarray
        Packed parameters.
    out : ndarray (8,)
        Written with the derivative.
    """
    psi = s[2]
    u = s[3]
    v = s[4]
    r = s[5]
    c = math.cos(psi)
    sn = math.sin(psi)
    m = p[0]
    xg = p[2]
    yg = p[3]
    # velocity relative to the water
    ur = u - (c * cur_e + sn * cur_n)
    vr = v - (-sn * cur_e + c * cur_n)
    x_lin = p[4] + p[5] * abs(ur)
    fx = -x_lin * ur
    fy = -(p[6] + p[7] * abs(vr)) * vr
    fn = -(p[8] + p[9] * abs(r)) * r
    # trim: extra surge drag on the trimmed hull, at its centreline y = +-hull_y
    hy = p[21]
    dxp = -0.5 * p[18] * x_lin * ur
    dxs = -0.5 * p[19] * x_lin * ur
    fx += dxp + dxs
    fn += -hy * dxp + hy * dxs
    # thrusters: force T (cos d, sin d) * efficiency * cos(trim), at the propeller point
    tp = s[6]
    ts = s[7]
    fxp = tp * p[12]
    fyp = tp * p[13]
    fxs = ts * p[16]
    fys = ts * p[17]
    fx += fxp + fxs
    fy += fyp + fys
    fn += p[10] * fyp - p[11] * fxp + p[14] * fys - p[15] * fxs
    # wind (VRX: true wind in the body frame, quadratic)
    wx = c * wind_e + sn * wind_n
    wy = -sn * wind_e + c * wind_n
    fx += p[22] * wx * abs(wx)
    fy += p[23] * wy * abs(wy)
    fn += -2.0 * p[24] * wx * wy
    # other world-frame forces (wave drift)
    fx += c * env_x + sn * env_y
    fy += -sn * env_x + c * env_y
    # rigid-body Coriolis C_RB(nu) nu
    a13 = m * (xg * r + v)
    a23 = m * (yg * r - u)
    fx -= -a13 * r
    fy -= -a23 * r
    fn -= a13 * u + a23 * v
    # M nu' = f
    out[0] = c * u - sn * v
    out[1] = sn * u + c * v
    out[2] = r
    out[3] = p[25] * fx + p[26] * fy + p[27] * fn
    out[4] = p[28] * fx + p[29] * fy + p[30] * fn
    out[5] = p[31] * fx + p[32] * fy + p[33] * fn
    lag = p[20]
    if lag > 0.0:
        out[6] = (tc_port - tp) / lag
        out[7] = (tc_stbd - ts) / lag
    else:
        out[6] = 0.0
        out[7] = 0.0


@njit(cache=True, fastmath=False)
def advance(s, ring, ring_pos, delay_steps, cmd_port, cmd_stbd, n_sub, dt, p, g,
            wind_mean, wind_dir, gust_k, gust_tau, gust_noise, env_x, env_y, cur_e, cur_n):
    """Advance one vessel by ``n_sub`` RK4 physics steps of ``dt`` s, in place.

    The command is written into the ring buffer at every physics step and the one written
    ``delay_steps`` steps earlier is applied, so thrust starts exactly ``delay_steps * dt``
    after a command. With zero lag the thrust follows the curve instantly.
    The OU gust is advanced by VRX's Euler rule with ``gust_noise[i]`` ~ N(0, 1).

    Returns the new ring position.
    """
    k1 = np.empty(8)
    k2 = np.empty(8)
    k3 = np.empty(8)
    k4 = np.empty(8)
    tmp = np.empty(8)
    n_ring = ring.shape[0]
    ce = math.cos(wind_dir)
    cn = math.sin(wind_dir)
    for i in range(n_sub):
        ring[ring_pos, 0] = cmd_port
        ring[ring_pos, 1] = cmd_stbd
        read = (ring_pos - delay_steps) % n_ring
        ring_pos = (ring_pos + 1) % n_ring
        tcp = glf_thrust(ring[read, 0], g)
        tcs = glf_thrust(ring[read, 1], g)
        # gust (Ornstein-Uhlenbeck, VRX form)
        if gust_k > 0.0:
            s[8] += (1.0 / gust_tau) * (-s[8] + gust_k * math.sqrt(2.0 * gust_tau) / math.sqrt(dt)
                                         * gust_noise[i]) * dt
        speed = wind_mean + s[8]
        we = speed * ce
        wn = speed * cn
        if p[20] <= 0.0:
            s[6] = tcp
            s[7] = tcs
        derivative(s, tcp, tcs, we, wn, env_x, env_y, cur_e, cur_n, p, k1)
        for j in range(8):
            tmp[j] = s[j] + 0.5 * dt * k1[j]
        derivative(tmp, tcp, tcs, we, wn, env_x, env_y, cur_e, cur_n, p, k2)
        for j in range(8):
            tmp[j] = s[j] + 0.5 * dt * k2[j]
        derivative(tmp, tcp, tcs, we, wn, env_x, env_y, cur_e, cur_n, p, k3)
        for j in range(8):
            tmp[j] = s[j] + dt * k3[j]
        derivative(tmp, tcp, tcs, we, wn, env_x, env_y, cur_e, cur_n, p, k4)
        for j in range(8):
            s[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        if p[20] <= 0.0:
            s[6] = tcp
            s[7] = tcs
    return ring_pos


@njit(cache=True, fastmath=False)
def advance_packed(s, ring, ipar, cmd, p, g, env, gust_noise):
    """:func:`advance` with its scalars packed, for a cheap call from Python.

    ``ipar`` = (ring_pos, delay_steps, n_sub) as int64 (ring_pos updated in place);
    ``env`` = (dt, wind_mean, wind_dir, gust_k, gust_tau, env_x, env_y, cur_e, cur_n).
    """
    ipar[0] = advance(s, ring, ipar[0], ipar[1], cmd[0], cmd[1], ipar[2], env[0], p, g,
                      env[1], env[2], env[3], env[4], gust_noise, env[5], env[6], env[7], env[8])


@njit(cache=True, fastmath=False)
def measure(s, noise, std, out):
    """Noisy measurement of pose and velocity into ``out`` (6,); heading wrapped to (-pi, pi].

    ``std`` = (position, heading, velocity, yaw rate) standard deviations.
    """
    out[0] = s[0] + std[0] * noise[0]
    out[1] = s[1] + std[0] * noise[1]
    h = s[2] + std[1] * noise[2]
    out[2] = math.atan2(math.sin(h), math.cos(h))
    out[3] = s[3] + std[2] * noise[3]
    out[4] = s[4] + std[2] * noise[4]
    out[5] = s[5] + std[3] * noise[5]


@njit(cache=True, parallel=True)
def advance_batch(states, rings, ring_pos, delay_steps, cmds, n_sub, dt, params, g,
                  wind_mean, wind_dir, gust_k, gust_tau, gust_noise, env_x, env_y, cur_e, cur_n):
    """Advance many vessels at once (one row per vessel), each with its own parameters.

    ``states`` (N, 9), ``rings`` (N, L, 2), ``ring_pos`` (N,) int, ``cmds`` (N, 2),
    ``params`` (N, P), ``gust_noise`` (N, n_sub). Environment arguments are shared.
    ``ring_pos`` is updated in place.
    """
    n = states.shape[0]
    for k in prange(n):
        ring_pos[k] = advance(states[k], rings[k], ring_pos[k], delay_steps, cmds[k, 0], cmds[k, 1],
                              n_sub, dt, params[k], g, wind_mean, wind_dir, gust_k, gust_tau,
                              gust_noise[k], env_x, env_y, cur_e, cur_n)
