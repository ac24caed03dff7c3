"""The simulation: a thin Python wrapper that validates inputs, owns the state and calls the kernels.

Order of operations (written once; the kernels follow it):

1. At creation, every particle meets its first eddy at t = 0 (drag evaluated from its slip), and sample 0 is taken.
2. ``advance(t_end)`` walks the fixed sample grid t_k = k * sample_interval up to t_end. Between two samples:
   - without collisions, each particle independently processes its own events (eddy changes, drag refreshes) in
     time order, lazily: nothing happens to a particle between its events;
   - with collisions, the window is cut into blocks of at most ``collision_block``; in each block the candidate
     pairs are found once from a cell list, and collisions and own events are processed in exact time order from
     one event queue; after an event only the particles it touched are re-predicted.
3. At each t_k the statistics pass evaluates every trajectory at t_k and adds the moments; a station's R11 starts at
   the first sample at which the puff's mean height has reached it.
4. Then the state is carried to t_end (own events before t_end are processed); the next call continues from there.

The result does not depend on how often ``advance`` is called (only on the sample grid).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .ahead import begin_run
from .events import start_particles
from .independent import run_independent
from .layout import DIAMETER, EDDIES, STAMP, X0
from .params import Params
from .sampling import Observations, evaluate_all, sample_buffers
from .state import new_state, physics_from
from .stats import NQ, derived


class Snapshot(NamedTuple):
    """Read-only copies of the state at ``time``: SI units, shapes (N, 3) or (N,)."""
    time: float
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    collision_count: np.ndarray
    fluid_velocity_seen: np.ndarray
    diameter: np.ndarray
    species: np.ndarray


class Statistics(NamedTuple):
    """Streaming statistics up to the current time, per species (last axis S) unless said otherwise.

    time (K,) s; lateral_dispersion <X²> (K, S) m²; lateral_velocity_variance <u_p²> (K, S) m²/s²;
    mean_height (K, S) m; mean_vertical_velocity (K, S) m/s; vertical_velocity_variance (K, S);
    vertical_spread (K, S) m²; collisions (K,) total so far; station_y_over_m (n_st,);
    station_time (n_st,) s (NaN until reached); lag (L,) s; r11 (n_st, L, S), NaN where no data yet;
    species_count (S,).
    """
    time: np.ndarray
    lateral_dispersion: np.ndarray
    lateral_velocity_variance: np.ndarray
    mean_height: np.ndarray
    mean_vertical_velocity: np.ndarray
    vertical_velocity_variance: np.ndarray
    vertical_spread: np.ndarray
    collisions: np.ndarray
    station_y_over_m: np.ndarray
    station_time: np.ndarray
    lag: np.ndarray
    r11: np.ndarray
    species_count: np.ndarray


def _readonly(a):
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


class Simulation:
    """A puff of particles advanced through the model of the model. Build with :meth:`from_arrays`."""

    def __init__(self, params: Params, state, seed: int, n_species: int, origin=(0.0, 0.0, 0.0)):
        self.params = params
        self.seed = seed
        self._state = state
        # the state's positions are relative to this point (the release centroid): near the release they are then of
        # order 1 mm, with round-off ~1e-19 m instead of the ~1e-16 m of coordinates of order 1 m
        self._origin = np.array(origin, float)
        self._phys = physics_from(params, origin_y=self._origin[1], seed=seed,
                                  origin_xz=(self._origin[0], self._origin[2]))
        self._time = 0.0
        self._k_next = 0
        n = state.F.shape[0]
        n_st = len(params.stations)
        n_lag = int(math.floor(params.lag_window / params.sample_interval + 1e-9)) + 1
        self._obs = Observations(
            times=np.zeros(0), moments=np.zeros((0, n_species, NQ)), collisions=np.zeros(0, np.int64),
            station_y=np.array(params.stations, float) * params.grid_mesh,
            station_k=np.full(n_st, -1, np.int64),
            uref=np.zeros((n_st, n, 2)), r11=np.zeros((n_st, n_lag, n_species)),
        )
        self._buffers = sample_buffers(n, n_species, n_st)
        self._collider = None
        # before anything compiles: the event loop of a first start compiled in a child process meanwhile, and a run
        # that would compile other signatures waits for such a child (engine/ahead.py)
        if params.collisions and params.collision_detection != "stepped":
            self._collider = _exact_collider(self, params, state.F[:, DIAMETER])
            self._collider.begin(state, self._phys, self._obs, self._buffers, params.sample_interval)
        else:
            begin_run()
        if params.collisions:
            # after the compile ahead has started: the check compiles the cell grid's kernels (some 4 s cold)
            _check_overlaps(params, np.ascontiguousarray(state.F[:, X0:X0 + 3]), state.F[:, DIAMETER].copy())
        bad = start_particles(state.F, state.I, state.key, self._phys)
        if bad >= 0:
            raise ValueError(self._undefined_turbulence(bad))
        if params.collisions and params.collision_detection == "stepped":
            from .stepped import SteppedCollider
            self._collider = SteppedCollider(self)
        self.advance(0.0)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, params, positions, velocities, diameters, densities, seed=0, species=None):
        """A simulation from particle arrays (SI): positions, velocities (N, 3); diameters, densities (N,).

        ``species`` (N,) ints labels the particles for per-species statistics; by default one species per distinct
        (diameter, density) pair, in order of first appearance. Positions may lie anywhere (they are unwrapped);
        velocities are the particles' velocities at t = 0 (they start with no spin).
        """
        if not isinstance(params, Params):
            raise TypeError(f"params must be an engine.Params, got {type(params).__name__}")
        positions = _array("positions", positions, (None, 3))
        n = positions.shape[0]
        if n == 0:
            raise ValueError("positions: the particle set is empty (N = 0); give at least one particle")
        velocities = _array("velocities", velocities, (n, 3))
        diameters = _array("diameters", diameters, (n,))
        densities = _array("densities", densities, (n,))
        if np.any(diameters <= 0):
            raise ValueError(f"diameters: must be > 0 m (particle {int(np.argmax(diameters <= 0))} has "
                             f"{diameters[diameters <= 0][0]!r})")
        if np.any(densities < params.fluid_density):
            i = int(np.argmax(densities < params.fluid_density))
            raise ValueError(f"densities: must be >= the fluid density {params.fluid_density} kg/m³ "
                             f"(particle {i} has {densities[i]!r})")
        if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and 0 <= seed < 2 ** 63):
            raise ValueError(f"seed: must be an integer in [0, 2**63), got {seed!r}")
        if species is None:
            pairs = {}
            species = np.array([pairs.setdefault((d, r), len(pairs)) for d, r in zip(diameters, densities)])
        else:
            species = np.asarray(species)
            if species.shape != (n,) or not np.issubdtype(species.dtype, np.integer) or species.min() < 0:
                raise ValueError("species: must be (N,) non-negative integers")
        origin = positions.mean(axis=0)
        if params.collisions:
            _check_periods(params, diameters)
        state = new_state(params, positions - origin, velocities, diameters, densities, species, int(seed))
        return cls(params, state, int(seed), int(species.max()) + 1, origin)

    # ------------------------------------------------------------------ running
    @property
    def time(self) -> float:
        return self._time

    @property
    def n_particles(self) -> int:
        return self._state.F.shape[0]

    @property
    def counters(self) -> dict:
        """Events so far: "eddies" (eddies met, each particle's first at t = 0 included), "collisions" (binary) and
        "own_events" (eddy changes after t = 0 plus drag refreshes); with collisions on, also the collision engine's
        diagnostics (predictions, candidate pairs, blocks, reserve re-searches, undecided searches, pressed-pair
        separations, blocks ended early or built shorter; with the stepped detection: "steps", "candidate_pairs", "missed_overlaps", the overlaps found at a
        step start that the steps before had missed, and "deepest_overlap", the deepest of them / sigma)."""
        I = self._state.I
        out = {"eddies": int(I[:, EDDIES].sum()), "collisions": 0, "own_events": int(I[:, STAMP].sum())}
        if self._collider is not None:
            out.update(self._collider.counter_dict())
        return out

    def advance(self, t_end: float) -> "Simulation":
        """Advance to the absolute time ``t_end`` (s), sampling statistics on the way. Returns self."""
        t_end = float(t_end)
        if not math.isfinite(t_end):
            raise ValueError(f"advance: t_end must be finite, got {t_end!r}")
        if t_end < self._time:
            raise ValueError(f"advance: t_end = {t_end!r} s is before the current time {self._time!r} s")
        dt = self.params.sample_interval
        # samples k with k dt <= t_end up to round-off (3 * 0.1 > 0.3), each taken at min(k dt, t_end)
        k_last = int(math.floor(t_end / dt * (1.0 + 1e-12)))
        self._reserve(k_last + 1)
        if self._collider is None:
            k, bad = run_independent(self._state, self._phys, self._obs, self._buffers, self._k_next, k_last + 1,
                                     t_end, dt)
            if bad >= 0:
                raise RuntimeError(self._undefined_turbulence(bad))
        else:
            k, bad = self._collider.run(self._state, self._phys, self._obs, self._buffers, self._k_next, k_last + 1,
                                        self._time, t_end, dt)
            if bad >= 0:
                raise RuntimeError(self._undefined_turbulence(bad))
        self._k_next = k
        self._time = t_end
        return self

    def _reserve(self, n_samples):
        obs = self._obs
        if obs.times.shape[0] >= n_samples:
            return
        size = max(n_samples, int(1.5 * obs.times.shape[0]) + 16)
        grow = size - obs.times.shape[0]
        self._obs = obs._replace(
            times=np.concatenate([obs.times, np.zeros(grow)]),
            moments=np.concatenate([obs.moments, np.zeros((grow,) + obs.moments.shape[1:])]),
            collisions=np.concatenate([obs.collisions, np.zeros(grow, np.int64)]),
        )

    def _undefined_turbulence(self, i):
        y = self._state.F[i, X0 + 1] + self._origin[1]
        return (f"particle {i} is at y = {y:.6g} m (y/M = {y / self.params.grid_mesh:.4g}), at or below the decay "
                f"law's virtual origin y/M = {self.params.decay_origin:.4g}: the turbulence is undefined there. "
                f"Release the particles above it or use turbulence_model='homogeneous'.")

    # ------------------------------------------------------------------ observing
    def snapshot(self) -> Snapshot:
        """Read-only copies of the particles at the current time (positions unwrapped)."""
        F, I = self._state.F, self._state.I
        x, v, omega, count, uf, diameter, species = evaluate_all(F, I, self._phys, self._time)
        x += self._origin
        arrays = (x, v, omega, count, uf, diameter, species)
        for a in arrays:
            a.setflags(write=False)     # fresh arrays of this snapshot alone: read-only, not copied again
        return Snapshot(self._time, *arrays)

    def statistics(self) -> Statistics:
        """The streaming statistics so far (read-only copies)."""
        obs = self._obs
        k = self._k_next
        d = derived(obs.moments[:k])
        n_lag = obs.r11.shape[1]
        dt = self.params.sample_interval
        r11 = np.full(obs.r11.shape, np.nan)
        t_s = np.full(len(obs.station_k), np.nan)
        for st, ks in enumerate(obs.station_k):
            if ks >= 0:
                t_s[st] = ks * dt
                filled = min(n_lag, k - ks)
                with np.errstate(invalid="ignore", divide="ignore"):
                    r11[st, :filled] = obs.r11[st, :filled] / obs.r11[st, 0]
        return Statistics(
            time=_readonly(obs.times[:k]),
            lateral_dispersion=_readonly(d["lateral_dispersion"]),
            lateral_velocity_variance=_readonly(d["lateral_velocity_variance"]),
            mean_height=_readonly(d["mean_height"]),
            mean_vertical_velocity=_readonly(d["mean_vertical_velocity"]),
            vertical_velocity_variance=_readonly(d["vertical_velocity_variance"]),
            vertical_spread=_readonly(d["vertical_spread"]),
            collisions=_readonly(obs.collisions[:k]),
            station_y_over_m=_readonly(np.array(self.params.stations)),
            station_time=_readonly(t_s),
            lag=_readonly(np.arange(n_lag) * dt),
            r11=_readonly(r11),
            species_count=_readonly(obs.moments[0, :, 0] if k else np.zeros(obs.moments.shape[1])),
        )

    def collision_log(self) -> np.ndarray:
        """Structured array (time, i, j) of every collision so far (empty unless params.record_collisions)."""
        if self._collider is None:
            return np.zeros(0, dtype=[("time", "f8"), ("i", "i8"), ("j", "i8")])
        return self._collider.log()

    def required_end_time(self) -> float:
        """An estimate (s) of when the last station's R11 lag window will be full, from the mean rise speed so far."""
        st = self.statistics()
        y_last = max(self.params.stations) * self.params.grid_mesh
        if len(st.time) < 2:
            return math.nan
        rise = (st.mean_height[-1] @ st.species_count - st.mean_height[0] @ st.species_count) / st.species_count.sum()
        if rise <= 0:
            return math.nan
        speed = rise / st.time[-1]
        y0 = st.mean_height[0] @ st.species_count / st.species_count.sum()
        return (y_last - y0) / speed + self.params.lag_window


def _array(name, value, shape):
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be an array of numbers") from None
    want = tuple(a.shape[i] if s is None and a.ndim == len(shape) else s for i, s in enumerate(shape))
    if a.shape != want:
        raise ValueError(f"{name}: must have shape {tuple('N' if s is None else s for s in shape)}"
                         f"{' with N = ' + str(shape[0]) if shape[0] is not None else ''}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinite values (first at flat index "
                         f"{int(np.argmax(~np.isfinite(a.ravel())))})")
    return a


def _exact_collider(sim, params, diameters):
    """The driver of the exact collisions: free flights (engine/flights.py) where Params.collision_scheme allows it
    and the scene has only straight flights in a periodic box of at least 4 cells a side, blocks otherwise."""
    obstacles = params.free_flight_obstacles
    if not obstacles:
        from .flights import MIN_CELLS, cell_grid
        cells = cell_grid(params, diameters)
        if cells.min() < MIN_CELLS:
            obstacles = (f"a periodic box {params.lateral_period:g} x {params.vertical_period:g} m, which holds "
                         f"{cells.min()} cells of the largest diameter ({float(diameters.max()):g} m) along an axis "
                         f"(needs {MIN_CELLS})")
    if params.collision_scheme == "free-flight" and obstacles:
        # checked here, not in Params: a scene may set its periodic box only when it builds the run
        raise ValueError(f"Params.collision_scheme = 'free-flight' needs straight flights in a periodic box, and this "
                         f"run has {obstacles}; use 'auto' (free flights where they apply) or 'blocks'")
    if params.collision_scheme != "blocks" and not obstacles:
        from .flights import FlightCollider
        return FlightCollider(sim, cells)
    from .collisions import Collider
    return Collider(sim)


def _check_overlaps(params, positions, diameters):
    """Refuse two spheres that overlap by more than round-off: their contact normal (and the collision that ended
    their approach) is undefined. Touching pairs, or pairs overlapping within round-off, are accepted: a release
    lattice with zero gaps is such a case. Round-off here: 1e-12 of the contact distance plus 8 ulps of the
    coordinates (positions relative to the release centroid, as the engine holds them)."""
    from .neighbours import pairs_within

    periods = np.array([params.lateral_period or 0.0, params.vertical_period or 0.0, params.lateral_period or 0.0])
    # read-only where the run's P is (engine/state.py: physics_from), as the periods the collision kernels slice from
    # P are: build_grid is then compiled for one type of periods, not two (coherent eddies with collisions)
    periods.flags.writeable = params.eddy_model != "coherent"
    pi, pj = pairs_within(positions, 0.5 * diameters, periods)
    if len(pi) == 0:
        return
    d = positions[pj] - positions[pi]
    for c in range(3):
        if periods[c] > 0:
            d[:, c] -= periods[c] * np.round(d[:, c] / periods[c])
    dist = np.sqrt(np.sum(d * d, axis=1))
    sigma = 0.5 * (diameters[pi] + diameters[pj])
    tol = 1e-12 * sigma + 8 * np.finfo(float).eps * (np.abs(positions[pi]).sum(1) + np.abs(positions[pj]).sum(1))
    deep = sigma - dist > tol
    if np.any(deep):
        k = int(np.argmax((sigma - dist) * deep))
        i, j = sorted((int(pi[k]), int(pj[k])))
        raise ValueError(f"positions: particles {i} and {j} overlap by {sigma[k] - dist[k]:.3g} m "
                         f"({(sigma[k] - dist[k]) / sigma[k]:.3g} of their contact distance {sigma[k]:.3g} m; "
                         f"{int(deep.sum())} overlapping pair(s) in all): spheres may touch but not overlap")


def _check_periods(params, diameters):
    dmax = float(diameters.max())
    for field in ("lateral_period", "vertical_period"):
        p = getattr(params, field)
        if p is not None and p < 4.0 * dmax:
            raise ValueError(f"Params.{field} = {p!r} m: must be at least 4 particle diameters "
                             f"({4 * dmax:.3g} m) for collisions across the periodic boundary to be unambiguous")
