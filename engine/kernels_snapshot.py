"""Evaluate every trajectory at one time (for snapshots)."""

import numba as nb
import numpy as np

import math


@nb.njit(cache=True, inline="always")
def _point_into(t0, x0, v0, a, tau, i, t, ballistic, x, v):
    """Row i of x, v: the trajectory of engine/motion.py at t (written out for the per-particle loops)."""
    s = t - t0[i]
    if ballistic:
        for c in range(3):
            x[i, c] = x0[i, c] + v0[i, c] * s + 0.5 * a[i, c] * s * s
            v[i, c] = v0[i, c] + a[i, c] * s
    else:
        ti = tau[i]
        em1 = -math.expm1(-s / ti)
        for c in range(3):
            b = v0[i, c] - a[i, c]
            x[i, c] = x0[i, c] + a[i, c] * s + b * ti * em1
            v[i, c] = a[i, c] + b * (1.0 - em1)


@nb.njit(parallel=True, cache=True)
def evaluate_all(state, phys, t):
    """Positions and velocities (N, 3) of all particles at time ``t``."""
    n = state.t0.shape[0]
    x = np.empty((n, 3))
    v = np.empty((n, 3))
    t0, x0, v0, a, tau, ballistic = state.t0, state.x0, state.v0, state.a, state.tau, phys.ballistic
    for i in nb.prange(n):
        _point_into(t0, x0, v0, a, tau, i, t, ballistic, x, v)
    return x, v


@nb.njit(cache=True)
def evaluate_all_serial(state, phys, t):
    """As :func:`evaluate_all`, on one thread (inside the serial event loop, a parallel launch costs more than it saves)."""
    n = state.t0.shape[0]
    x = np.empty((n, 3))
    v = np.empty((n, 3))
    t0, x0, v0, a, tau, ballistic = state.t0, state.x0, state.v0, state.a, state.tau, phys.ballistic
    for i in range(n):
        _point_into(t0, x0, v0, a, tau, i, t, ballistic, x, v)
    return x, v
