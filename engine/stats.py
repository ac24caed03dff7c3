"""Streaming statistics: sums over particles at each sample time, never whole trajectories.

The sums are taken in engine/kernels.py (sample_pass); this module names them and derives the statistics.

At each sample time t_k = k * sample_interval the engine adds, per species, the moments listed below. R11 at a station
starts at the first sample at which the puff's mean height has reached the station (t_s); the lateral velocities of
every particle at t_s are kept (one (N, 2) array per station) and each later sample inside the lag window adds
sum u_p(t_s + lag) u_p(t_s) over particles and both lateral components.
"""

import numpy as np

# moment columns
Q_N, Q_Y, Q_Y2, Q_X2, Q_UX, Q_UZ, Q_U2, Q_UY, Q_UY2, Q_DX, Q_DZ, Q_DY, Q_DY2 = range(13)
NQ = 13
NCHUNK = 64  # fixed partition of the particles, so sums do not depend on the number of threads


def derived(moments):
    """Named statistics from summed moments of shape (..., NQ) (mean over particles; lateral = both x and z)."""
    m = np.asarray(moments, float)
    n = np.maximum(m[..., Q_N], 1.0)
    mean_ux = m[..., Q_UX] / n
    mean_uz = m[..., Q_UZ] / n
    mean_uy = m[..., Q_UY] / n
    mean_dy = m[..., Q_DY] / n
    return {
        "count": m[..., Q_N],
        "mean_height": m[..., Q_Y] / n,
        "lateral_dispersion": m[..., Q_X2] / (2.0 * n),
        "lateral_velocity_variance": (m[..., Q_U2] / n - mean_ux ** 2 - mean_uz ** 2) / 2.0,
        "mean_vertical_velocity": mean_uy,
        "vertical_velocity_variance": m[..., Q_UY2] / n - mean_uy ** 2,
        "vertical_spread": m[..., Q_DY2] / n - mean_dy ** 2,
        "mean_lateral_drift": np.stack([m[..., Q_DX] / n, m[..., Q_DZ] / n], axis=-1),
    }
