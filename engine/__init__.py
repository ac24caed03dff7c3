"""puffviz engine: heavy particles in decaying grid turbulence with exact hard-sphere collisions.

numpy and numba only. Public contract::

    from engine import Params, Simulation
    sim = Simulation.from_arrays(params, positions, velocities, diameters, densities, seed=0)
    sim.advance(t_end); snap = sim.snapshot(); stats = sim.statistics(); log = sim.collision_log()
"""

import os as _os

# The statistics pass is one short parallel region per sample. With OpenMP's default active waiting, idle threads
# spin between regions and, on a machine with other work, a 0.5 s run took 16-24 s on 2 threads; passive waiting
# brings it back to 0.5 s (measured, see puffviz bench). Set before numba starts its OpenMP threads; an explicit
# setting by the user wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from ._cache import configure as _configure_cache  # noqa: E402

_configure_cache()  # before any kernel module is imported

from .motion import terminal_velocity  # noqa: E402
from .params import Params  # noqa: E402
from .simulation import Simulation, Snapshot, Statistics  # noqa: E402

__all__ = ["Params", "Simulation", "Snapshot", "Statistics", "terminal_velocity"]
