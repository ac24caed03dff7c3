"""A particle's own events: eddy changes and drag-factor refreshes, at exact times along its trajectory.

Each particle carries the times of its next eddy change (T_EDDY) and of its next drag refresh (T_REFRESH); its
next own event is the earlier of the two. Between its events nothing happens to a particle: it is evaluated lazily.
"""

import math

import numpy as np

from .eddies import new_eddy
from .jit import kernel
from .layout import (P_BALLISTIC, P_DRAG_MODE, P_DRAG_TOL, P_EDDY_MODEL, P_NU, P_REFRESH, P_TURBULENCE, STAMP, T0,
                     T_EDDY, T_REFRESH)
from .motion import move_to, refresh_time, set_drag
from .partition import find_cell_exit


@kernel(_nrt=False)
def own_event(F, I, key, i, t, P):
    """Particle ``i``'s next own event at time ``t``: an eddy change, or a drag-factor refresh.

    Returns False if the turbulence at the particle's height is undefined (see engine/flow.py)."""
    move_to(F, i, t, P[P_BALLISTIC] != 0.0)
    if F[i, T_EDDY] <= F[i, T_REFRESH]:
        ok = new_eddy(F, I, key, i, t, P, np.bool_(False))
    else:
        set_drag(F, i, int(P[P_DRAG_MODE]), P[P_NU])
        ok = True
    F[i, T_REFRESH] = next_refresh(F, i, t, P)
    I[i, STAMP] += 1
    return ok


@kernel(_nrt=False)
def next_refresh(F, i, t, P):
    """The time of particle i's next drag refresh after its path was set at t (its drag set; see
    engine.motion.refresh_time). Every change of a path comes through here (an eddy change, a refresh, a collision in
    engine/collisions.py and engine/stepped.py), so with coherent eddies it also finds the path's exit from its cell
    and sets F[i, T_EDDY] to it (engine/partition.py), where the exit comes before that refresh: the refresh changes
    the path, and the exit is found again then."""
    t_refresh = refresh_time(F, i, t, int(P[P_DRAG_MODE]), P[P_NU], P[P_DRAG_TOL], P[P_REFRESH])
    if P[P_EDDY_MODEL] != 0.0 and P[P_TURBULENCE] != 0.0:
        find_cell_exit(F, i, t, P, t_refresh)
    return t_refresh


@kernel(_nrt=False)
def own_events_before(F, I, key, i, t, P):
    """Process particle ``i``'s own events strictly before ``t``. False if the turbulence became undefined."""
    while True:
        tn = min(F[i, T_EDDY], F[i, T_REFRESH])
        if not tn < t:
            return True
        if not own_event(F, I, key, i, tn, P):
            return False


@kernel(_nrt=False)
def start_particles(F, I, key, P):
    """First eddy (or mean-flow drag) for every particle at its clock T0. Returns the first bad index or -1."""
    for i in range(F.shape[0]):
        F[i, T_REFRESH] = math.inf      # the first eddy is drawn now (new_eddy takes an eddy change before a refresh)
        if not new_eddy(F, I, key, i, F[i, T0], P, np.bool_(True)):
            return i
        F[i, T_REFRESH] = next_refresh(F, i, F[i, T0], P)
    return -1
