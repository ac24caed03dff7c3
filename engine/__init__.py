"""puffviz engine: heavy particles in decaying grid turbulence with exact hard-sphere collisions.

numpy and numba only. Public contract::

    from engine import Params, Simulation
    sim = Simulation.from_arrays(params, positions, velocities, diameters, densities, seed=0)
    sim.advance(t_end); snap = sim.snapshot(); stats = sim.statistics(); log = sim.collision_log()
"""

from ._cache import configure as _configure_cache

_configure_cache()  # before any kernel module is imported

from .motion import terminal_velocity  # noqa: E402
from .params import Params  # noqa: E402
from .simulation import Simulation, Snapshot, Statistics  # noqa: E402

__all__ = ["Params", "Simulation", "Snapshot", "Statistics", "terminal_velocity"]
