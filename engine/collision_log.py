"""The collision log that every exact driver keeps when Params.record_collisions is on: (time, i, j) with i < j, in
the order the collisions were processed, in three arrays that double their room as they fill."""

import numpy as np

from .jit import kernel
from .neighbours import extended


@kernel()
def record_collision(log_t, log_i, log_j, n, t, a, b):
    """Append the collision of a and b at time t to the log's n entries. Returns the log arrays (new ones where they
    had to grow) and the new length."""
    if n == log_t.shape[0]:
        size = 2 * n + 1024
        lt = np.empty(size)
        for q in range(n):
            lt[q] = log_t[q]
        log_t = lt
        log_i = extended(log_i, n, size)
        log_j = extended(log_j, n, size)
    log_t[n] = t
    log_i[n] = min(a, b)
    log_j[n] = max(a, b)
    return log_t, log_i, log_j, n + 1


def log_array(log_t, log_i, log_j, n) -> np.ndarray:
    """The first n entries of a log as one structured array (time, i, j): Simulation.collision_log."""
    out = np.zeros(n, dtype=[("time", "f8"), ("i", "i8"), ("j", "i8")])
    out["time"] = log_t[:n]
    out["i"] = log_i[:n]
    out["j"] = log_j[:n]
    return out


def new_log():
    """An empty log: (times, first particles, second particles, length)."""
    return np.zeros(1024), np.zeros(1024, np.int64), np.zeros(1024, np.int64), 0
