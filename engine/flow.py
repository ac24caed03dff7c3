"""The carrier flow: mean upward flow plus frozen decaying (or homogeneous) turbulence.

Decaying grid turbulence: V² / <u_i'²> = A_i (y/M - xi0)^n, lateral components equal.
k = (2 <u'²> + <v'²>) / 2 and, because the mean flow carries the decay past a point at speed V, eps = -V dk/dy,
which for a common exponent and origin gives eps = n V k / (M (y/M - xi0)).
The eddy interaction model uses T_I = C k/eps and L_I = (2k/3)^(1/2) T_I.

``flow`` below is the float array made by :func:`flow_tuple`:
(model, V, M, A_lateral, A_streamwise, xi0, n, C, var_lateral_h, var_streamwise_h, T_h);
model 0 = decaying, 1 = homogeneous.
"""

import math

import numpy as np

from .jit import kernel


ORIGIN_TOLERANCE = 1e-6  # y/M - xi0 below which the decaying turbulence counts as undefined (see turbulence_at)


def flow_tuple(params):
    """Pack the flow constants of ``params`` for the kernels."""
    return np.array([
        0.0 if params.turbulence_model == "decaying" else 1.0,
        float(params.mean_flow),
        float(params.grid_mesh),
        float(params.decay_lateral),
        float(params.decay_streamwise),
        float(params.decay_origin),
        float(params.decay_exponent),
        float(params.eddy_time_constant),
        float(params.homogeneous_variance_lateral),
        float(params.homogeneous_variance_streamwise),
        float(params.homogeneous_eddy_lifetime),
    ])


@kernel(_nrt=False)
def turbulence_at(flow, y):
    """(lateral variance m²/s², streamwise variance m²/s², k m²/s², eps m²/s³, T_I s) at height ``y`` (m), for the
    constants ``flow`` of :func:`flow_tuple` (see :func:`turbulence_from`)."""
    return turbulence_from(flow, 0, y)


@kernel(_nrt=False)
def turbulence_from(c, off, y):
    """:func:`turbulence_at` with the flow constants at c[off:off + 11] (the engine keeps them in its packed constants).

    For the decaying law, heights at or below the virtual origin have no defined turbulence: returns NaNs there
    (the caller reports it). "At" means within ORIGIN_TOLERANCE (in units of M): the eddy lifetime
    T_I = C M (y/M - xi0) / (n |V|) shrinks in proportion to the distance from the origin, so a particle falling
    towards it would need infinitely many ever shorter eddies to get there (a Zeno sequence: advance() never
    returned). With the tolerance it reaches the error after a finite number of eddies.
    """
    V = c[off + 1]
    M = c[off + 2]
    a_lat = c[off + 3]
    a_str = c[off + 4]
    xi0 = c[off + 5]
    n = c[off + 6]
    C = c[off + 7]
    if c[off] == 1.0:
        var_lat_h = c[off + 8]
        var_str_h = c[off + 9]
        t_h = c[off + 10]
        k = var_lat_h + 0.5 * var_str_h
        return var_lat_h, var_str_h, k, (C * k / t_h if t_h > 0 else math.inf), t_h
    s = y / M - xi0
    if not s > ORIGIN_TOLERANCE:
        return math.nan, math.nan, math.nan, math.nan, math.nan
    decay = s ** n
    var_lat = V * V / (a_lat * decay)
    var_str = V * V / (a_str * decay)
    k = var_lat + 0.5 * var_str
    eps = n * abs(V) * k / (M * s)
    return var_lat, var_str, k, eps, C * k / eps
