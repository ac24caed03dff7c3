"""The eddy interaction model (Gosman & Ioannides type, as in the paper).

A particle meets a new eddy at the end of the previous one: the fluctuation u' it sees is drawn as independent
Gaussians with the local variances, and kept for the interaction time min(T_I, t_cross), with
T_I = C k/eps, L_I = (2k/3)^(1/2) T_I and t_cross = -tau ln(1 - L_I / (tau |u - u_p|)) when L_I < tau |u - u_p|
(otherwise no crossing limit). There is no memory between successive eddies. Eddy changes are events at exact times.
"""

import math

import numba as nb

from .flow import turbulence_at
from .motion import set_drag
from .rng import eddy_normals


@nb.njit(cache=True, _nrt=False)
def new_eddy(state, i, t, phys):
    """Give particle ``i`` (already re-based at time ``t``) a new eddy; set its drag and the eddy's end time.

    Returns False if the local turbulence is undefined (a particle at or below the decay law's virtual origin).
    """
    flow = phys.flow
    mean_flow = flow[1]
    if not phys.turbulence:
        state.uf[i, 0] = 0.0
        state.uf[i, 1] = mean_flow
        state.uf[i, 2] = 0.0
        set_drag(state, i, phys.drag_mode, phys.nu)
        state.t_eddy[i] = math.inf
        return True
    var_lat, var_str, k, eps, t_i = turbulence_at(flow, state.x0[i, 1] + phys.origin_y)
    if not (t_i > 0.0 and var_lat >= 0.0):
        return False
    z0, z1, z2 = eddy_normals(state.key[i], state.eddy_count[i])
    state.eddy_count[i] += 1
    s_lat = math.sqrt(var_lat)
    state.uf[i, 0] = s_lat * z0
    state.uf[i, 1] = mean_flow + math.sqrt(var_str) * z1
    state.uf[i, 2] = s_lat * z2
    set_drag(state, i, phys.drag_mode, phys.nu)
    lifetime = t_i
    if phys.crossing:
        length = math.sqrt(2.0 * k / 3.0) * t_i
        slip2 = 0.0
        for c in range(3):
            d = state.uf[i, c] - state.v0[i, c]
            slip2 += d * d
        reach = state.tau[i] * math.sqrt(slip2)
        if length < reach:
            lifetime = min(lifetime, -state.tau[i] * math.log1p(-length / reach))
    state.t_eddy[i] = t + lifetime
    return True
