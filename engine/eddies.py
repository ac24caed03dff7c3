"""The eddy interaction model (Gosman & Ioannides type, as in the paper).

A particle meets a new eddy at the end of the previous one: the fluctuation u' it sees is drawn as independent
Gaussians with the local variances, and kept for the interaction time min(T_I, t_cross), with
T_I = C k/eps, L_I = (2k/3)^(1/2) T_I and t_cross = -tau ln(1 - L_I / (tau |u - u_p|)) when L_I < tau |u - u_p|
(otherwise no crossing limit). There is no memory between successive eddies. Eddy changes are events at exact times.

With Params.eddy_model = "coherent" the eddy is instead the cell of a random partition that holds the particle
(engine/partition.py); its end is the particle's exit from the cell, found with every change of its path
(engine/events.py: next_refresh).
"""

import math


from .flow import turbulence_from
from .jit import kernel
from .layout import (EDDIES, P_CROSSING, P_DRAG_MODE, P_EDDY_MODEL, P_FLOW, P_NU, P_ORIGIN_Y, P_STATIONARY,
                     P_TURBULENCE, T_EDDY, TAU, UF, V0, X0)
from .motion import set_drag
from .partition import enter_next_cell
from .rng import eddy_normals, eddy_phase


@kernel(_nrt=False)
def new_eddy(F, I, key, i, t, P, first):
    """Give particle ``i`` (already re-based at time ``t``) a new eddy; set its drag and the eddy's end time.
    ``first``: the particle's first eddy, whose remaining life is a uniform fraction of its lifetime with a
    stationary start (Params.eddy_start).

    Returns False if the local turbulence is undefined (a particle at or below the decay law's virtual origin).
    """
    mean_flow = P[P_FLOW + 1]
    drag_mode = int(P[P_DRAG_MODE])
    if P[P_TURBULENCE] == 0.0:
        F[i, UF] = 0.0
        F[i, UF + 1] = mean_flow
        F[i, UF + 2] = 0.0
        set_drag(F, i, drag_mode, P[P_NU])
        F[i, T_EDDY] = math.inf
        return True
    if P[P_EDDY_MODEL] != 0.0:
        # the cell beyond the boundary crossed now; its end is found with the drag set (next_refresh); compiled
        # only for a coherent-eddy scene's P (engine/partition.py: enter_next_cell)
        if not enter_next_cell(F, I, i, t, P, first):
            return False
        I[i, EDDIES] += 1
        set_drag(F, i, drag_mode, P[P_NU])
        F[i, T_EDDY] = math.inf
        return True
    var_lat, var_str, k, eps, t_i = turbulence_from(P, P_FLOW, F[i, X0 + 1] + P[P_ORIGIN_Y])
    if not (t_i > 0.0 and var_lat >= 0.0):
        return False
    z0, z1, z2 = eddy_normals(key[i], I[i, EDDIES])
    I[i, EDDIES] += 1
    s_lat = math.sqrt(var_lat)
    F[i, UF] = s_lat * z0
    F[i, UF + 1] = mean_flow + math.sqrt(var_str) * z1
    F[i, UF + 2] = s_lat * z2
    set_drag(F, i, drag_mode, P[P_NU])
    lifetime = t_i
    if P[P_CROSSING] != 0.0:
        length = math.sqrt(2.0 * k / 3.0) * t_i
        slip2 = 0.0
        for c in range(3):
            d = F[i, UF + c] - F[i, V0 + c]
            slip2 += d * d
        tau = F[i, TAU]
        reach = tau * math.sqrt(slip2)
        if length < reach:
            lifetime = min(lifetime, -tau * math.log1p(-length / reach))
    if first and P[P_STATIONARY] != 0.0:
        lifetime *= eddy_phase(key[i])
    F[i, T_EDDY] = t + lifetime
    return True
