"""A particle's own events: eddy changes and drag-factor refreshes, at exact times along its trajectory.

Each particle carries the times of its next eddy change (``t_eddy``) and of its next drag refresh (``t_refresh``); its
next own event is the earlier of the two. Between its events nothing happens to a particle: it is evaluated lazily.
"""

import numba as nb

from .eddies import new_eddy
from .motion import move_to, set_drag


@nb.njit(cache=True, _nrt=False)
def own_event(state, i, t, phys):
    """Particle ``i``'s next own event at time ``t``: an eddy change, or a drag-factor refresh.

    Returns False if the turbulence at the particle's height is undefined (see engine/flow.py)."""
    move_to(state, i, t, phys.ballistic)
    if state.t_eddy[i] <= state.t_refresh[i]:
        ok = new_eddy(state, i, t, phys)
    else:
        set_drag(state, i, phys.drag_mode, phys.nu)
        ok = True
    state.t_refresh[i] = t + phys.refresh
    state.stamp[i] += 1
    return ok


@nb.njit(cache=True, _nrt=False)
def own_events_before(state, i, t, phys):
    """Process particle ``i``'s own events strictly before ``t``. False if the turbulence became undefined."""
    while True:
        tn = min(state.t_eddy[i], state.t_refresh[i])
        if not tn < t:
            return True
        if not own_event(state, i, tn, phys):
            return False


@nb.njit(cache=True, _nrt=False)
def start_particles(state, phys):
    """First eddy (or mean-flow drag) for every particle at its clock t0. Returns the first bad index or -1."""
    for i in range(state.t0.shape[0]):
        state.t_refresh[i] = state.t0[i] + phys.refresh
        if not new_eddy(state, i, state.t0[i], phys):
            return i
    return -1
