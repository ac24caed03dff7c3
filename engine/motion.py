"""Particle motion between events: the exact solution of the paper's eq. 1 with the fluid velocity seen and the drag
factor f held fixed over the interval.

    du_p/dt = (u - u_p)/tau - g (1 - rho/rho_p) y_hat,     tau = rho_p d² / (18 mu f),   f = 1 + 0.15 Re_p^0.687

With a = u - g (1 - rho/rho_p) tau y_hat (the terminal velocity of the interval) and s = t - t0:

    u_p(t) = a + (u_p0 - a) e^(-s/tau)
    x(t)   = x0 + a s + (u_p0 - a) tau (1 - e^(-s/tau))

This is exact and unconditionally stable for any s/tau; (1 - e^(-s/tau)) is evaluated as -expm1(-s/tau) so that short
intervals keep full precision. (The paper's eq. 3 writes x0 + u_p(t) t instead, which agrees only to first order in
s/tau; the engine uses the exact integral everywhere, collision prediction included.)

With drag = "none" the motion is ballistic: x(t) = x0 + u_p0 s + acc s²/2, and ``a`` holds the acceleration.

Drag modes: 0 = Schiller-Naumann, 1 = Stokes (f = 1), 2 = none.
"""

import math

import numba as nb
import numpy as np

DRAG_MODE = {"schiller-naumann": 0, "stokes": 1, "none": 2}


@nb.njit(cache=True, inline="always")
def drag_factor(mode, reynolds):
    """f(Re_p): Schiller-Naumann 1 + 0.15 Re^0.687, or 1 for Stokes drag."""
    if mode == 0:
        return 1.0 + 0.15 * reynolds ** 0.687
    return 1.0


@nb.njit(cache=True, inline="always")
def point(x0, v0, a, tau, ballistic, s):
    """Position and velocity of one component after time ``s`` along the current trajectory."""
    if ballistic:
        return x0 + v0 * s + 0.5 * a * s * s, v0 + a * s
    em1 = -math.expm1(-s / tau)
    return x0 + a * s + (v0 - a) * tau * em1, a + (v0 - a) * (1.0 - em1)


@nb.njit(cache=True, _nrt=False)
def trajectory_point(t0, x0, v0, a, tau, i, t, ballistic, out_x, out_v):
    """Write particle ``i``'s position and velocity at time ``t`` into ``out_x``, ``out_v`` (length 3).

    Takes the State's arrays, not the State: evaluated for every particle at every sample, the call must stay cheap.
    """
    s = t - t0[i]
    if ballistic:
        for c in range(3):
            ac = a[i, c]
            vc = v0[i, c]
            out_x[c] = x0[i, c] + vc * s + 0.5 * ac * s * s
            out_v[c] = vc + ac * s
        return
    ti = tau[i]
    em1 = -math.expm1(-s / ti)   # one exponential serves the three components
    decay = 1.0 - em1
    for c in range(3):
        ac = a[i, c]
        b = v0[i, c] - ac
        out_x[c] = x0[i, c] + ac * s + b * ti * em1
        out_v[c] = ac + b * decay


@nb.njit(cache=True)
def position_velocity(state, i, t, ballistic, out_x, out_v):
    """Particle ``i``'s position and velocity at time ``t`` (see :func:`trajectory_point`)."""
    trajectory_point(state.t0, state.x0, state.v0, state.a, state.tau, i, t, ballistic, out_x, out_v)


@nb.njit(cache=True, _nrt=False)
def move_to(state, i, t, ballistic):
    """Re-base particle ``i``'s trajectory at time ``t`` (its local clock jumps to t)."""
    s = t - state.t0[i]
    if s == 0.0:
        return
    if ballistic:
        for c in range(3):
            a = state.a[i, c]
            v0 = state.v0[i, c]
            state.x0[i, c] += v0 * s + 0.5 * a * s * s
            state.v0[i, c] = v0 + a * s
    else:
        tau = state.tau[i]
        em1 = -math.expm1(-s / tau)
        decay = 1.0 - em1
        for c in range(3):
            a = state.a[i, c]
            b = state.v0[i, c] - a
            state.x0[i, c] += a * s + b * tau * em1
            state.v0[i, c] = a + b * decay
    state.t0[i] = t


@nb.njit(cache=True, _nrt=False)
def set_drag(state, i, drag_mode, nu):
    """Evaluate f from the current slip |u - u_p| and set tau and the terminal velocity a of the interval."""
    if drag_mode == 2:
        state.tau[i] = math.inf
        state.a[i, 0] = 0.0
        state.a[i, 1] = -state.settling_acceleration[i]
        state.a[i, 2] = 0.0
        return
    slip2 = 0.0
    for c in range(3):
        d = state.uf[i, c] - state.v0[i, c]
        slip2 += d * d
    reynolds = math.sqrt(slip2) * state.diameter[i] / nu
    tau = state.tau_stokes[i] / drag_factor(drag_mode, reynolds)
    state.tau[i] = tau
    state.a[i, 0] = state.uf[i, 0]
    state.a[i, 1] = state.uf[i, 1] - state.settling_acceleration[i] * tau
    state.a[i, 2] = state.uf[i, 2]


def stokes_time(density, diameter, dynamic_viscosity):
    """tau_St = rho_p d² / (18 mu), s."""
    return np.asarray(density) * np.asarray(diameter) ** 2 / (18.0 * dynamic_viscosity)


def terminal_velocity(params, diameter, density):
    """Terminal settling speed (m/s, positive downward relative to the fluid) under ``params.drag``.

    Solves v = g (1 - rho/rho_p) tau_St / f(v d / nu) by Newton iteration on g(v) = v f(v d/nu) - g' tau_St.
    """
    d = np.asarray(diameter, float)
    rho_p = np.asarray(density, float)
    g_eff = params.gravity * (1.0 - params.fluid_density / rho_p)
    tau_st = stokes_time(rho_p, d, params.dynamic_viscosity)
    v_stokes = g_eff * tau_st
    if params.drag != "schiller-naumann":
        return v_stokes if params.drag == "stokes" else np.full_like(d, np.inf)
    nu = params.fluid_kinematic_viscosity
    v = v_stokes.copy()
    for _ in range(60):
        re = np.maximum(v * d / nu, 0.0)
        f = 1.0 + 0.15 * re ** 0.687
        dfdv = np.where(re > 0, 0.15 * 0.687 * re ** (-0.313) * d / nu, 0.0)
        g = v * f - v_stokes
        step = g / (f + v * dfdv)
        v = v - step
        if np.all(np.abs(step) <= 1e-15 * np.maximum(np.abs(v), 1e-300)):
            break
    return v
