"""The state of a run: plain arrays with one row per particle, plus the packed constants the kernels read.

Each particle carries its own clock t0: its trajectory (x0, v0 at t0, terminal velocity a, time constant tau) is valid
until its next event, and positions at any later time are evaluated from it (engine/motion.py). Positions are
unwrapped; periodic boundaries enter only through minimum images in the collision search.

The arrays and their columns are described in engine/layout.py.
"""

from typing import NamedTuple

import numpy as np

from .flow import flow_tuple
from .layout import (DIAMETER, MASS, NF, NI, NP, P_BALLISTIC, P_BETA, P_CLOSED_FORM, P_CONTACT_DURATION, P_CROSSING,
                     P_DRAG_MODE, P_DRAG_TOL, P_FLOW, P_INELASTIC, P_NU, P_ORIGIN_Y, P_PERIODS, P_RECORD, P_REFRESH,
                     P_RESTITUTION, P_ROTATION, P_STATIONARY, P_TURBULENCE, P_EDDY_MODEL, P_PART_KEY, P_PHASE,
                     P_ORIGIN_X, P_ORIGIN_Z, SETTLING, SPECIES, T_REFRESH, TAU_STOKES, V0,
                     X0, X_RELEASE)
from .motion import DRAG_MODE, stokes_time
from .rng import partition_key, partition_phase, particle_key


class State(NamedTuple):
    F: np.ndarray     # (N, NF) float64
    I: np.ndarray     # (N, NI) int64
    key: np.ndarray   # (N,) uint64, random-stream keys


def physics_from(params, origin_y: float = 0.0, seed: int = 0, origin_xz=(0.0, 0.0)) -> np.ndarray:
    """The constants P the kernels need, packed from Params (``seed``: the run's, for the coherent eddies' partition;
    origin_y and origin_xz: the absolute position of the engine's frame origin)."""
    P = np.zeros(NP)
    P[P_DRAG_MODE] = DRAG_MODE[params.drag]
    P[P_BALLISTIC] = params.drag == "none"
    P[P_NU] = params.fluid_kinematic_viscosity
    P[P_REFRESH] = params.drag_refresh_interval if params.drag_refresh_interval else np.inf
    P[P_TURBULENCE] = params.turbulence
    P[P_CROSSING] = params.eddy_crossing
    P[P_RESTITUTION] = params.restitution
    P[P_BETA] = params.tangential_restitution
    P[P_ROTATION] = params.rotation and params.tangential_restitution != -1.0
    P[P_INELASTIC] = params.inelastic_threshold
    P[P_CONTACT_DURATION] = params.contact_duration
    P[P_RECORD] = params.record_collisions
    P[P_CLOSED_FORM] = params.contact_solver == "auto"
    P[P_ORIGIN_Y] = origin_y
    P[P_PERIODS] = params.lateral_period or 0.0
    P[P_PERIODS + 1] = params.vertical_period or 0.0
    P[P_PERIODS + 2] = params.lateral_period or 0.0
    P[P_FLOW:P_FLOW + 11] = flow_tuple(params)
    P[P_DRAG_TOL] = params.drag_tolerance if params.drag_refresh == "error-bound" and params.drag == "schiller-naumann" \
        else 0.0
    P[P_STATIONARY] = params.eddy_start == "stationary"
    P[P_EDDY_MODEL] = params.eddy_model == "coherent"
    key = int(partition_key(np.uint64(seed)))
    P[P_PART_KEY] = float(key >> 32)
    P[P_PART_KEY + 1] = float(key & 0xFFFFFFFF)
    P[P_PHASE] = float(partition_phase(np.uint64(key))) if params.eddy_start == "stationary" else 0.0
    P[P_ORIGIN_X] = origin_xz[0]
    P[P_ORIGIN_Z] = origin_xz[1]
    # the eddy model is also P's type: read-only for coherent eddies, so that the kernels compiled for a scene hold
    # only its model (engine/partition.py: enter_next_cell)
    P.flags.writeable = params.eddy_model != "coherent"
    return P


def new_state(params, positions, velocities, diameters, densities, species, seed) -> State:
    n = len(diameters)
    mu = params.dynamic_viscosity
    keys = np.empty(n, np.uint64)
    for i in range(n):
        keys[i] = particle_key(np.uint64(seed), np.uint64(i))
    F = np.zeros((n, NF))
    F[:, X0:X0 + 3] = positions
    F[:, V0:V0 + 3] = velocities
    F[:, T_REFRESH] = np.inf
    F[:, DIAMETER] = diameters
    F[:, MASS] = densities * np.pi / 6.0 * diameters ** 3
    F[:, TAU_STOKES] = stokes_time(densities, diameters, mu)
    F[:, SETTLING] = params.gravity * (1.0 - params.fluid_density / densities)
    F[:, X_RELEASE:X_RELEASE + 3] = positions
    I = np.zeros((n, NI), np.int64)
    I[:, SPECIES] = species
    return State(F, I, keys)
