"""The state of a run: a struct of plain arrays (one row per particle), plus the packed constants the kernels read.

Each particle carries its own clock t0: its trajectory (x0, v0 at t0, terminal velocity a, time constant tau) is valid
until its next event, and positions at any later time are evaluated from it (engine/motion.py). Positions are
unwrapped; periodic boundaries enter only through minimum images in the collision search.
"""

from typing import NamedTuple

import numpy as np

from .flow import flow_tuple
from .motion import DRAG_MODE, stokes_time
from .rng import particle_key


class State(NamedTuple):
    t0: np.ndarray                      # (N,) s, local clock: time at which x0, v0 hold
    x0: np.ndarray                      # (N, 3) m, unwrapped position at t0
    v0: np.ndarray                      # (N, 3) m/s, velocity at t0
    a: np.ndarray                       # (N, 3) m/s, terminal velocity of the interval (ballistic: acceleration)
    tau: np.ndarray                     # (N,) s, tau_St / f, with f fixed over the interval
    uf: np.ndarray                      # (N, 3) m/s, fluid velocity seen (mean flow + eddy fluctuation)
    omega: np.ndarray                   # (N, 3) rad/s, angular velocity
    t_eddy: np.ndarray                  # (N,) s, end of the current eddy interaction (inf: none)
    t_refresh: np.ndarray               # (N,) s, next drag-factor refresh (inf: none)
    eddy_count: np.ndarray              # (N,) int64, eddies drawn so far (the random-stream counter)
    key: np.ndarray                     # (N,) uint64, random-stream key
    stamp: np.ndarray                   # (N,) int64, trajectory version: bumps at every event that changes it
    collision_count: np.ndarray         # (N,) int64
    diameter: np.ndarray                # (N,) m
    mass: np.ndarray                    # (N,) kg
    tau_stokes: np.ndarray              # (N,) s, rho_p d² / (18 mu)
    settling_acceleration: np.ndarray   # (N,) m/s², g (1 - rho/rho_p)
    species: np.ndarray                 # (N,) int64, index into the run's species list
    x_release: np.ndarray               # (N, 3) m, release position (origin of the displacement statistics)


class Physics(NamedTuple):
    """The scalar constants the kernels need, packed from Params."""
    drag_mode: int
    ballistic: bool
    nu: float
    refresh: float          # s, drag refresh interval (inf: only at eddy changes and collisions)
    turbulence: bool
    crossing: bool
    flow: np.ndarray
    restitution: float
    tangential_restitution: float
    rotation: bool
    inelastic_threshold: float
    contact_duration: float
    lateral_period: float   # 0: unbounded
    vertical_period: float  # 0: unbounded
    periods: np.ndarray     # (3,) the periods of x, y, z (0: unbounded)
    record: bool
    closed_form: bool       # contact times in closed form where relative motion is straight
    origin_y: float         # m, height of the engine's frame origin (positions are stored relative to the release)


def physics_from(params, origin_y: float = 0.0) -> Physics:
    return Physics(
        drag_mode=DRAG_MODE[params.drag],
        ballistic=params.drag == "none",
        nu=float(params.fluid_kinematic_viscosity),
        refresh=float(params.drag_refresh_interval) if params.drag_refresh_interval else np.inf,
        turbulence=bool(params.turbulence),
        crossing=bool(params.eddy_crossing),
        flow=flow_tuple(params),
        restitution=float(params.restitution),
        tangential_restitution=float(params.tangential_restitution),
        rotation=bool(params.rotation) and params.tangential_restitution != -1.0,
        inelastic_threshold=float(params.inelastic_threshold),
        contact_duration=float(params.contact_duration),
        lateral_period=float(params.lateral_period or 0.0),
        vertical_period=float(params.vertical_period or 0.0),
        periods=np.array([params.lateral_period or 0.0, params.vertical_period or 0.0, params.lateral_period or 0.0],
                         float),
        record=bool(params.record_collisions),
        closed_form=params.contact_solver == "auto",
        origin_y=float(origin_y),
    )


def new_state(params, positions, velocities, diameters, densities, species, seed) -> State:
    n = len(diameters)
    mu = params.dynamic_viscosity
    keys = np.empty(n, np.uint64)
    for i in range(n):
        keys[i] = particle_key(np.uint64(seed), np.uint64(i))
    mass = densities * np.pi / 6.0 * diameters ** 3
    return State(
        t0=np.zeros(n),
        x0=positions.copy(),
        v0=velocities.copy(),
        a=np.zeros((n, 3)),
        tau=np.zeros(n),
        uf=np.zeros((n, 3)),
        omega=np.zeros((n, 3)),
        t_eddy=np.zeros(n),
        t_refresh=np.full(n, np.inf),
        eddy_count=np.zeros(n, np.int64),
        key=keys,
        stamp=np.zeros(n, np.int64),
        collision_count=np.zeros(n, np.int64),
        diameter=diameters.copy(),
        mass=mass,
        tau_stokes=stokes_time(densities, diameters, mu),
        settling_acceleration=params.gravity * (1.0 - params.fluid_density / densities),
        species=species.astype(np.int64),
        x_release=positions.copy(),
    )
