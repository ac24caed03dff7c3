"""puffviz engine: heavy particles in decaying grid turbulence with exact hard-sphere collisions.

numpy and numba only. Public contract::

    from engine import Params, Simulation
    sim = Simulation.from_arrays(params, positions, velocities, diameters, densities, seed=0)
    sim.advance(t_end); snap = sim.snapshot(); stats = sim.statistics(); log = sim.collision_log()

How it is built. Between events a particle's path is known in closed form (motion.py: exponential relaxation to the
fluid velocity it sees plus the settling velocity, with the drag factor held over a stretch), so the engine never
integrates in time: it jumps from event to event. A particle's own events are eddy changes and drag refreshes
(events.py, eddies.py, flow.py), found exactly along its path. The state is three flat tables (layout.py: a float
table and an int table with named columns, and one random key per particle; the constants packed in one float
array), so every kernel takes a handful of arrays, and random numbers are counter-based per particle (rng.py): a run
is the same however it is advanced and on however many threads.

The driver is chosen from Params, so a run loads and compiles only what its scene needs:

    independent.py   no collisions: each particle runs through its own events, fixed chunks on several threads
    collisions.py    exact collisions: blocks of time in which each particle's path is enclosed in a ball; pairs
                     of overlapping balls (neighbours.py, a cell grid) get a contact prediction (contact.py:
                     the closed-form quadratic root where the pair's relative motion is straight, a safe bracketed
                     root search where drag curves it); one event queue (calendar.py) orders contacts and own
                     events; a particle whose path leaves its ball is searched again at once
    flights.py       exact collisions where every path is straight between collisions in a periodic box (the
                     hard-sphere gas): cells with face-crossing events, one event per particle
    stepped.py       the paper's stepped detection: fixed steps, straight lines, a neighbour rule (an option)

The statistics (sampling.py, stats.py) are streaming sums over the particles at each sample time, taken inside the
drivers from the closed-form paths. Every kernel releases the GIL while it runs, and those that share work over
threads write only their own chunks (threads.py). Every kernel is compiled with the same numba options (jit.py), and
numba's cache lives in a folder named after the engine's sources (_cache.py); a first start with collisions compiles
its driver's event loop in a second process meanwhile, on the other core (ahead.py).
"""

import os as _os

# The engine runs no numba parallel regions (threads.py uses Python threads), but code that does and shares the
# process should not spin its idle OpenMP threads against the engine's: passive waiting, unless the user set it.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from ._cache import configure as _configure_cache  # noqa: E402

_configure_cache()  # before any kernel module is imported

from .motion import terminal_velocity  # noqa: E402
from .params import Params  # noqa: E402
from .simulation import Simulation, Snapshot, Statistics  # noqa: E402

__all__ = ["Params", "Simulation", "Snapshot", "Statistics", "terminal_velocity"]
