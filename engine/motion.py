"""Particle motion between events: the exact solution of the drag equation with the fluid velocity seen and the drag
factor held fixed over the interval (the paper's eq. 1 and 2).

    du_p/dt = (u - u_p)/tau - g (1 - rho/rho_p) y_hat,     tau = rho_p d² / (18 mu f),   f = 1 + 0.15 Re_p^0.687

With a = u - g (1 - rho/rho_p) tau y_hat (the terminal velocity of the interval) and s = t - t0:

    u_p(t) = a + (u_p0 - a) e^(-s/tau)
    x(t)   = x0 + a s + (u_p0 - a) tau (1 - e^(-s/tau))

This is exact and unconditionally stable for any s/tau. The paper's eq. 3 writes the position as x0 + u_p(t) t, which
agrees with it only to first order in s/tau; the engine uses the exact integral everywhere, collision prediction
included (the paper's stepped detection, an option, uses eq. 3 on purpose).

With drag = "none" the motion is ballistic: x(t) = x0 + u_p0 s + acc s²/2, and ``a`` holds the acceleration.

Both laws are linear in (a, u_p0), so every trajectory in the engine is evaluated by one formula,

    x = x0 + A a + B u_p0,    u_p = C a + D u_p0,

with the four weights of :func:`path_weights` (one exponential per particle, shared by the three components).
(1 - e^(-s/tau)) is evaluated as -expm1(-s/tau), so that short intervals keep full precision.

Drag modes: 0 = Schiller-Naumann, 1 = Stokes (f = 1), 2 = none.
"""

import math

import numpy as np

from .jit import kernel
from .layout import A, DIAMETER, SETTLING, T0, TAU, TAU_STOKES, UF, V0, X0

DRAG_MODE = {"schiller-naumann": 0, "stokes": 1, "none": 2}


@kernel()
def drag_factor(mode, reynolds):
    """f(Re_p): Schiller-Naumann 1 + 0.15 Re^0.687, or 1 for Stokes drag."""
    if mode == 0:
        return 1.0 + 0.15 * reynolds ** 0.687
    return 1.0


@kernel()
def path_weights(s, tau, ballistic):
    """The weights (A, B, C, D) of x = x0 + A a + B v0 and v = C a + D v0 after time ``s`` (s) on one trajectory.

    Relaxation with time constant ``tau`` (s): A = s - tau E, B = tau E, C = E, D = 1 - E with E = 1 - e^(-s/tau);
    ballistic (``a`` the acceleration): A = s²/2, B = s, C = s, D = 1.
    """
    if ballistic:
        return 0.5 * s * s, s, s, 1.0
    return weights_from_decay(s, tau, -math.expm1(-s / tau))


@kernel()
def weights_from_decay(s, tau, em1):
    """The relaxation weights of :func:`path_weights` from em1 = 1 - e^(-s/tau) computed elsewhere."""
    b = tau * em1
    return s - b, b, em1, 1.0 - em1


@kernel(_nrt=False)
def move_to(F, i, t, ballistic):
    """Re-base particle ``i``'s trajectory (a row of the state table F, engine/state.py) at time ``t``: its local
    clock jumps to t."""
    s = t - F[i, T0]
    if s == 0.0:
        return
    wa, wb, wc, wd = path_weights(s, F[i, TAU], ballistic)
    for c in range(3):
        a = F[i, A + c]
        v0 = F[i, V0 + c]
        F[i, X0 + c] += wa * a + wb * v0
        F[i, V0 + c] = wc * a + wd * v0
    F[i, T0] = t


@kernel(_nrt=False)
def set_drag(F, i, drag_mode, nu):
    """Evaluate f from the current slip |u - u_p| and set tau and the terminal velocity a of the interval (row i of
    the state table F: columns as in engine/state.py)."""
    if drag_mode == 2:
        F[i, TAU] = math.inf
        F[i, A] = 0.0
        F[i, A + 1] = -F[i, SETTLING]
        F[i, A + 2] = 0.0
        return
    slip2 = 0.0
    for c in range(3):
        d = F[i, UF + c] - F[i, V0 + c]
        slip2 += d * d
    reynolds = math.sqrt(slip2) * F[i, DIAMETER] / nu
    tau = F[i, TAU_STOKES] / drag_factor(drag_mode, reynolds)
    F[i, TAU] = tau
    F[i, A] = F[i, UF]
    F[i, A + 1] = F[i, UF + 1] - F[i, SETTLING] * tau
    F[i, A + 2] = F[i, UF + 2]


@kernel(_nrt=False)
def refresh_time(F, i, t, drag_mode, nu, tol, interval):
    """When particle i (re-based at t, its drag just set) must have its drag factor re-evaluated: the first time at
    which f at the particle's slip has drifted by ``tol`` (relative) from the f in use, or t + interval, whichever is
    earlier (inf: never). Only Schiller-Naumann drag drifts (tol = 0: no drift bound).

    Along the trajectory the slip relaxes as w(q) = w_inf + (w0 - w_inf) q with q = e^(-(t' - t)/tau) falling from 1
    (w_inf = u - a, the settling slip), so |w|² = A q² + B q + C is a quadratic in q and f(Re) is monotone in |w|:
    the drift reaches tol where |w| reaches the slip of f_used (1 + tol) or of f_used (1 - tol), the larger root q
    below 1 of each of two quadratics.
    """
    t_next = t + interval
    if drag_mode != 0 or not tol > 0.0:
        return t_next
    tau = F[i, TAU]
    f_used = F[i, TAU_STOKES] / tau
    a_ = 0.0
    b_ = 0.0
    c_ = 0.0
    for c in range(3):
        w_inf = F[i, UF + c] - F[i, A + c]
        dw = (F[i, UF + c] - F[i, V0 + c]) - w_inf
        a_ += dw * dw
        b_ += 2.0 * w_inf * dw
        c_ += w_inf * w_inf
    if not a_ > 0.0:
        return t_next
    q_best = 0.0
    scale = nu / F[i, DIAMETER]      # slip per unit of Re
    for side in range(2):
        f_edge = f_used * (1.0 + tol) if side == 0 else f_used * (1.0 - tol)
        if not f_edge > 1.0:
            continue     # f >= 1: no lower edge to cross
        w_edge = ((f_edge - 1.0) / 0.15) ** (1.0 / 0.687) * scale
        # A q² + B q + (C - w_edge²) = 0, roots in (0, 1)
        cc = c_ - w_edge * w_edge
        disc = b_ * b_ - 4.0 * a_ * cc
        if disc < 0.0:
            continue
        sq = math.sqrt(disc)
        # the two roots, without cancellation
        if b_ >= 0.0:
            r1 = (-b_ - sq) / (2.0 * a_)
            r2 = 2.0 * cc / (-b_ - sq) if (-b_ - sq) != 0.0 else r1
        else:
            r1 = 2.0 * cc / (-b_ + sq) if (-b_ + sq) != 0.0 else 0.0
            r2 = (-b_ + sq) / (2.0 * a_)
        for q in (r1, r2):
            if 0.0 < q < 1.0 and q > q_best:
                q_best = q
    if q_best > 0.0:
        t_next = min(t_next, t - tau * math.log(q_best))
    return t_next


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
