"""puffviz engine: heavy particles in decaying grid turbulence with exact hard-sphere collisions.

numpy and numba only. Public contract::

    from engine import Params, Simulation
    sim = Simulation.from_arrays(params, positions, velocities, diameters, densities, seed=0)
    sim.advance(t_end); snap = sim.snapshot(); stats = sim.statistics(); log = sim.collision_log()
"""

from .motion import terminal_velocity
from .params import Params
from .simulation import Simulation, Snapshot, Statistics

__all__ = ["Params", "Simulation", "Snapshot", "Statistics", "terminal_velocity"]
