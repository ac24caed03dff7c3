"""Evaluate every trajectory at one time (for snapshots)."""

import numba as nb
import numpy as np

from .motion import position_velocity


@nb.njit(parallel=True, cache=True)
def evaluate_all(state, phys, t):
    """Positions and velocities (N, 3) of all particles at time ``t``."""
    n = state.t0.shape[0]
    x = np.empty((n, 3))
    v = np.empty((n, 3))
    for i in nb.prange(n):
        position_velocity(state, i, t, phys.ballistic, x[i], v[i])
    return x, v


@nb.njit(cache=True)
def evaluate_all_serial(state, phys, t):
    """As :func:`evaluate_all`, on one thread (inside the serial event loop, a parallel launch costs more than it saves)."""
    n = state.t0.shape[0]
    x = np.empty((n, 3))
    v = np.empty((n, 3))
    for i in range(n):
        position_velocity(state, i, t, phys.ballistic, x[i], v[i])
    return x, v
