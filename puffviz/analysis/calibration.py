"""The flow calibration (``puffviz calibrate``): fit the decay-law constants to the Snyder & Lumley hollow-glass points.

What is fitted, and how
-----------------------
The decaying grid turbulence is ``V² / <u_i'²> = A_i (y/M - xi0)^n`` (engine/flow.py). Snyder & Lumley's own fits
could not be found, so the constants are fitted to the one data set we have: the hollow-glass (near-tracer)
mean-square lateral displacement (:mod:`puffviz.analysis.reference`). It is a calibration to one data set, not a
validation.

Where the result goes: :func:`calibrate` returns a record (the constants, the fit point by point, the checks and the
choices) and :func:`write_record` stores it as ``calibration.json`` in a folder. The constants that the engine uses
are the literal defaults of ``engine.Params``; the record that produced them ships as
``puffviz/data/calibration.json``, and a test keeps the two equal. Adopting a new fit means copying its record
there and its four constants into ``Params``: the engine is given the calibration as data, never reads a file.

Free parameters:
- A_lateral (``decay_lateral``): the level of the lateral variance;
- n (``decay_exponent``) in [1.0, 1.4];
- xi0 (``decay_origin``) in [-10, 15] (below the release at y/M = 20);
- y_ref/M in [20, 60], the time origin of the points, which was not recorded with them: t in the data counts from
  when the puff's mean height passes y_ref, and the displacement is counted from each particle's position at that
  moment (y_ref = 20 is the release itself).
Fixed: A_streamwise = A_lateral / STREAMWISE_VARIANCE_RATIO (see that constant for why; the hollow-glass lateral
dispersion cannot constrain it, and the command measures that). A plausibility bound (lateral u'/V between 1 % and
6 % over y/M 20..171, typical of grid turbulence) is a hard constraint on A_lateral for each (n, xi0).

Model and objective: the engine itself, on the hollow-glass scene without collisions, ``particles`` independent
particles for each of ``seeds`` seeds. The same seeds serve every trial (common random numbers: the engine's draws
are a pure function of seed, particle and eddy number), so the objective is a smooth function of the constants.
The objective is the RMS over the points of the relative misfit (model - data) / data.

Fit strategy. For hollow glass (tau_p = 1.7 ms, much shorter than every eddy time, and an eddy length far above the
crossing length) the lateral displacement scales as A_lateral^(-1/2) at fixed n and xi0 (same eddy times, since
T_I = 0.3 k/eps = 0.3 M (y/M - xi0) / (n V) does not depend on A), so <X²> scales as 1/A_lateral (measured: to
about 0.1 % for a factor 2 in A). The fit uses this:
1. profile: for each trial (n, xi0) the engine runs once per seed at the level A_RUN, storing the lateral positions
   and velocities every 2 ms (cubic Hermite interpolation in between is exact to ~1e-4 relative, measured); the best
   y_ref on a 0.5 M grid and the best A (the 1/A scaling, clipped to the plausibility bound) then cost no further
   engine runs. The objective is rugged (below), so a coarse grid over (n, xi0) comes first, then scipy's
   Nelder-Mead (within the bounds) from the best grid points;
2. verification: the engine runs at the result with exact snapshots at t_ref and t_ref + t_data (no interpolation,
   no scaling); a last small A correction is applied and checked by one more exact run. These are the reported
   numbers, on the fitting seeds and on as many fresh seeds (an out-of-sample check of the same constants).
The statistical error of the model's <X²> (var/N over the independent particles) is reported per point.

What the runs show (see the record's "fit" and "checks"): with the default stationary eddy start
(Params.eddy_start) the RMS misfit is 14 % over the nine points, worst at the first (25 ms, the model 30 % low),
then 20 % and 13 % high at 56 and 95 ms, within 5 % from 126 to 275 ms and 8-15 % low at the last two. The fit sits
at the lower bound n = 1.0: the data grow faster than linearly at late times, which a decaying u'² T_L (n > 1)
cannot follow. With the synchronised start the whole puff
changes eddies nearly in step (deterministic lifetimes, a small vertical spread), so the model's <X²>(t) has a kink
about every eddy lifetime and the misfit oscillates with y_ref between about 9 % and 27 %.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from .. import data
from ..files import write_text
from ..observe import Puffs, Writer, observe
from ..scenes import load_scene
from .reference import HOLLOW_GLASS_FILE, hollow_glass_dispersion
from .run import displacement_from

RECORD_FILE = "calibration.json"
SCENE = "hollow-glass"

# Streamwise over lateral variance, <v'²>/<u'²>. Grid turbulence is not quite isotropic: behind a plain biplane
# grid the streamwise intensity exceeds the lateral one by roughly 5-15 % (variance ratio about 1.1-1.3), which is
# why Comte-Bellot & Corrsin (1966) added a contraction to reach isotropy. S&L's own ratio could not be found. We take
# 1.2, the middle of that range. The hollow-glass lateral dispersion cannot constrain it: in the model the streamwise
# fluctuation only moves the particles up and down within a slowly varying decay law and changes the (already tiny)
# slip, and the eddy times do not depend on A at all; `calibrate` measures the effect of changing the ratio to 1.0
# and 1.5 and reports it next to the statistical error.
STREAMWISE_VARIANCE_RATIO = 1.2

BOUNDS = {"decay_exponent": (1.0, 1.4), "decay_origin": (-10.0, 15.0), "y_ref_over_m": (20.0, 60.0)}
INTENSITY_BOUNDS = (0.01, 0.06)   # lateral u'/V over y/M 20..171
INTENSITY_RANGE = (20.0, 171.0)
RELEASE_Y_OVER_M = 20.0
DIGITISATION_ERROR = 0.03          # relative, per point (the file says 2-3 % of full scale)


# ---------------------------------------------------------------------- bounds
def lateral_intensity(constants, y_over_m):
    """Lateral u'/V = (A_lateral (y/M - xi0)^n)^(-1/2) at ``y_over_m``."""
    s = np.asarray(y_over_m, float) - constants["decay_origin"]
    return 1.0 / np.sqrt(constants["decay_lateral"] * s ** constants["decay_exponent"])


def lateral_coefficient_bounds(n, xi0):
    """The range of A_lateral for which lateral u'/V stays within INTENSITY_BOUNDS over y/M 20..171.

    u'/V decreases downstream, so the upper intensity bound binds at y/M = 20 and the lower one at 171.
    """
    lo_i, hi_i = INTENSITY_BOUNDS
    a_min = 1.0 / (hi_i ** 2 * (INTENSITY_RANGE[0] - xi0) ** n)
    a_max = 1.0 / (lo_i ** 2 * (INTENSITY_RANGE[1] - xi0) ** n)
    return a_min, a_max


def plausibility_problems(constants, y_ref_over_m=None):
    """A list of the plausibility bounds (BOUNDS, INTENSITY_BOUNDS) that ``constants`` (and y_ref) violate."""
    out = []
    n, xi0 = constants["decay_exponent"], constants["decay_origin"]
    lo, hi = BOUNDS["decay_exponent"]
    if not lo <= n <= hi:
        out.append(f"decay_exponent n = {n:g} outside [{lo}, {hi}]")
    if not xi0 < RELEASE_Y_OVER_M:
        out.append(f"decay_origin xi0 = {xi0:g} not below the release at y/M = {RELEASE_Y_OVER_M:g}")
    y = np.linspace(*INTENSITY_RANGE, 301)
    i = lateral_intensity(constants, y)
    if i.max() > INTENSITY_BOUNDS[1] * (1 + 1e-9) or i.min() < INTENSITY_BOUNDS[0] * (1 - 1e-9):
        out.append(f"lateral u'/V spans {i.min():.4f}..{i.max():.4f} over y/M 20..171, outside "
                   f"{INTENSITY_BOUNDS[0]}..{INTENSITY_BOUNDS[1]}")
    if y_ref_over_m is not None:
        lo, hi = BOUNDS["y_ref_over_m"]
        if not lo <= y_ref_over_m <= hi:
            out.append(f"y_ref/M = {y_ref_over_m:g} outside [{lo}, {hi}]")
    return out


def constants_for(decay_lateral, decay_exponent, decay_origin, ratio=STREAMWISE_VARIANCE_RATIO):
    return {"decay_lateral": float(decay_lateral), "decay_streamwise": float(decay_lateral) / ratio,
            "decay_origin": float(decay_origin), "decay_exponent": float(decay_exponent)}


# ---------------------------------------------------------------------- the engine runs
_RUNS = [0]   # engine simulations built by this module (reported)


def _scene(constants, particles, seed, sample_interval=None):
    _RUNS[0] += 1
    changes = dict(constants)
    if sample_interval is not None:
        changes["sample_interval"] = sample_interval
    return load_scene(SCENE).with_changes(collisions=False, particles=particles, seed=seed, **changes)


def time_at_height(times, mean_height, y_over_m, grid_mesh):
    """The time (s) at which the puff's mean height (sampled at ``times``) reaches y/M = ``y_over_m`` (array)."""
    y = np.asarray(y_over_m, float) * grid_mesh
    if np.any(y > mean_height[-1]) or np.any(np.diff(mean_height) <= 0):
        raise RuntimeError("the puff's mean height did not rise monotonically past the requested station")
    return np.interp(y, mean_height, times)


class Trajectories(Writer):
    """Lateral positions and velocities of one seed's particles every ``dt`` s (cubic Hermite in between).

    positions, velocities: (K, N, 2) m, m/s (x and z; unwrapped); times (K,) s; mean_height (K,) m, the puff's mean
    height. The engine's own statistics are not needed here, so its sample interval is set beyond the run (only
    sample 0 is taken) and everything is read from snapshots (this class is the observation writer).
    """

    def __init__(self, constants, particles, seed, t_end, dt):
        k_count = int(math.ceil(t_end / dt - 1e-9)) + 2
        self.dt = dt
        self.times = np.arange(k_count) * dt
        self.positions = np.empty((k_count, particles, 2))
        self.velocities = np.empty((k_count, particles, 2))
        self.mean_height = np.empty(k_count)
        self._k = 0
        puffs = Puffs(_scene(constants, particles, seed, sample_interval=_NO_SAMPLES))
        self.grid_mesh = puffs.sims[0].params.grid_mesh
        observe(puffs, self.times, [self], progress=False)

    def write(self, observation) -> None:
        snap = observation.snapshots()[0]
        k = self._k
        self.positions[k] = snap.position[:, ::2]
        self.velocities[k] = snap.velocity[:, ::2]
        self.mean_height[k] = snap.position[:, 1].mean()
        self._k += 1

    def at(self, t):
        """Lateral positions (len(t), N, 2) at the times ``t`` (s), by cubic Hermite interpolation."""
        t = np.atleast_1d(np.asarray(t, float))
        k = np.clip(np.floor(t / self.dt + 1e-12).astype(int), 0, len(self.times) - 2)
        s = ((t - self.times[k]) / self.dt)[:, None, None]
        h00 = (1 + 2 * s) * (1 - s) ** 2
        h10 = s * (1 - s) ** 2
        h01 = s * s * (3 - 2 * s)
        h11 = s * s * (s - 1)
        return (h00 * self.positions[k] + h10 * self.dt * self.velocities[k]
                + h01 * self.positions[k + 1] + h11 * self.dt * self.velocities[k + 1])

    def dispersion(self, t_ref, t_data):
        """<(X(t_ref + t) - X(t_ref))²> (len(t_ref), len(t_data)) m², mean over particles and both components."""
        t_ref = np.atleast_1d(np.asarray(t_ref, float))
        out = np.empty((len(t_ref), len(t_data)))
        x_ref = self.at(t_ref)
        for j, tj in enumerate(t_data):
            d = self.at(t_ref + tj) - x_ref
            out[:, j] = np.mean(d * d, axis=(1, 2))
        return out


_NO_SAMPLES = 10.0   # s: an engine sample interval beyond every run here (statistics are read from snapshots)


def reference_time(constants, particles, seed, y_ref_over_m, dt=1e-3):
    """t_ref (s): when the puff's mean height reaches y_ref (from snapshots every ``dt``; linear in between)."""
    if y_ref_over_m <= RELEASE_Y_OVER_M:
        return 0.0
    puffs = Puffs(_scene(constants, particles, seed, sample_interval=_NO_SAMPLES))
    M = puffs.sims[0].params.grid_mesh
    times, heights = [], []

    def reached(observation):
        times.append(observation.time)
        heights.append(float(observation.snapshots()[0].position[:, 1].mean()))
        if times[-1] > 10.0 and heights[-1] < y_ref_over_m * M:
            raise RuntimeError(f"the puff did not reach y/M = {y_ref_over_m:g} within 10 s")
        return heights[-1] >= y_ref_over_m * M

    observe(puffs, (k * dt for k in range(1 << 62)), progress=False, stop=reached)
    return float(time_at_height(np.array(times), np.array(heights), y_ref_over_m, M))


def exact_dispersion(constants, particles, seed, y_ref_over_m, t_data, t_ref=None):
    """<X²> counted from y_ref at the data times, from exact engine snapshots (no interpolation, no scaling).

    Returns (x2 (P,) m², per-particle variance of the squared displacement (P,) m⁴, t_ref s). The squared
    displacement of a particle is averaged over its two lateral components; its variance over particles gives the
    statistical error of <X²> for independent particles: var / N.
    """
    if t_ref is None:
        t_ref = reference_time(constants, particles, seed, y_ref_over_m)
    d = displacement_from(_scene(constants, particles, seed, sample_interval=_NO_SAMPLES), t_ref, t_data,
                          progress=False)
    return d.x2[1:], d.variance[1:], t_ref


# ---------------------------------------------------------------------- fit
def relative_misfit(model, data):
    return np.asarray(model) / np.asarray(data) - 1.0


def best_scale(model, data, c_lo=0.0, c_hi=np.inf):
    """The factor c minimising sum((c model/data - 1)²), clipped to [c_lo, c_hi]."""
    q = np.asarray(model) / np.asarray(data)
    return float(np.clip(np.sum(q) / np.sum(q * q), c_lo, c_hi))


class Profile:
    """The profiled objective over (n, xi0): engine runs at A_run, then the best y_ref and A cost no more runs."""

    def __init__(self, reference, particles, seeds, a_run, y_ref_step=0.5, dt=2e-3, log=print):
        self.t_data = np.asarray(reference.time)
        self.x2_data = np.asarray(reference.x2)
        self.particles = particles
        self.seeds = list(seeds)
        self.a_run = a_run
        self.y_grid = np.arange(BOUNDS["y_ref_over_m"][0], BOUNDS["y_ref_over_m"][1] + 1e-9, y_ref_step)
        self.dt = dt
        self.log = log
        self.history = []
        self.runs = 0

    def curves(self, n, xi0):
        """Per-seed <X²> (S, Y, P) m² on the y_ref grid at A = a_run, and t_ref on the grid (Y,)."""
        constants = constants_for(self.a_run, n, xi0)
        lo, hi = BOUNDS["y_ref_over_m"]
        per_seed, t_ref = [], None
        for seed in self.seeds:
            # the puff rises at V - v_t = 6.53 m/s; end safely after the last point from the farthest y_ref
            t_end = self.t_data[-1] + (hi - lo) * 0.0254 / 6.0 + 0.01
            traj = Trajectories(constants, self.particles, seed, t_end, self.dt)
            self.runs += 1
            if t_ref is None:
                t_ref = time_at_height(traj.times, traj.mean_height, self.y_grid, traj.grid_mesh)
            per_seed.append(traj.dispersion(t_ref, self.t_data))
        return np.array(per_seed), t_ref

    def evaluate(self, n, xi0):
        """Best (rms, A, y_ref, model (P,), per-seed model (S, P), t_ref) for (n, xi0)."""
        per_seed, t_ref = self.curves(n, xi0)
        mean = per_seed.mean(axis=0)                       # (Y, P)
        a_min, a_max = lateral_coefficient_bounds(n, xi0)
        best = None
        for iy in range(len(self.y_grid)):
            c = best_scale(mean[iy], self.x2_data, self.a_run / a_max, self.a_run / a_min)
            rms = float(np.sqrt(np.mean(relative_misfit(c * mean[iy], self.x2_data) ** 2)))
            if best is None or rms < best[0]:
                best = (rms, iy, c)
        rms, iy, c = best
        result = {"rms": rms, "decay_lateral": self.a_run / c, "y_ref_over_m": float(self.y_grid[iy]),
                  "t_ref": float(t_ref[iy]), "model": c * mean[iy], "per_seed": c * per_seed[:, iy],
                  "decay_exponent": float(n), "decay_origin": float(xi0),
                  "rms_by_y_ref": self._rms_by_y_ref(mean, n, xi0)}
        self.history.append({k: result[k] for k in ("rms", "decay_lateral", "decay_exponent", "decay_origin",
                                                    "y_ref_over_m")})
        return result

    def _rms_by_y_ref(self, mean, n, xi0):
        a_min, a_max = lateral_coefficient_bounds(n, xi0)
        out = []
        for iy in range(len(self.y_grid)):
            c = best_scale(mean[iy], self.x2_data, self.a_run / a_max, self.a_run / a_min)
            out.append(float(np.sqrt(np.mean(relative_misfit(c * mean[iy], self.x2_data) ** 2))))
        return np.array(out)

    def fit(self, start, max_evaluations=60, tol=1e-3):
        """Nelder-Mead over (n, xi0) within their bounds, from ``start`` = (n, xi0). Returns the best evaluation."""
        from scipy.optimize import minimize
        cache = {}
        t0 = time.perf_counter()

        def objective(p):
            key = (round(float(p[0]), 10), round(float(p[1]), 10))
            if key not in cache:
                cache[key] = self.evaluate(*key)
                r = cache[key]
                self.log(f"  trial {len(cache):3d}  n = {key[0]:.4f}  xi0 = {key[1]:7.3f}  ->  A = "
                         f"{r['decay_lateral']:8.2f}  y_ref/M = {r['y_ref_over_m']:5.2f}  rms misfit = "
                         f"{100 * r['rms']:6.2f} %   ({time.perf_counter() - t0:5.0f} s)", flush=True)
            return cache[key]["rms"]

        bounds = [BOUNDS["decay_exponent"], BOUNDS["decay_origin"]]
        x0 = np.array(start, float)
        simplex = np.array([x0, x0 + [0.08, 0.0], x0 + [0.0, 4.0]])
        for v in simplex:   # keep the initial simplex inside the box
            for i, (lo, hi) in enumerate(bounds):
                if v[i] > hi:
                    v[i] -= 2 * (v[i] - x0[i])
                v[i] = min(max(v[i], lo), hi)
        minimize(objective, x0, method="Nelder-Mead", bounds=bounds,
                 options={"initial_simplex": simplex, "maxfev": max_evaluations, "xatol": tol, "fatol": 1e-4})
        return min(cache.values(), key=lambda r: r["rms"])


# ---------------------------------------------------------------------- the command
DEFAULT_PARTICLES = 3000
DEFAULT_SEEDS = 4
QUICK = {"particles": 1000, "seeds": 2}
GRID_EXPONENT = (1.0, 1.1, 1.2, 1.3)
GRID_ORIGIN = tuple(np.arange(-10.0, 15.01, 2.5))
A_RUN = 50.0   # the level at which the profile runs the engine; the fit rescales from it (1/A law, checked below)


def calibrate(particles=DEFAULT_PARTICLES, seeds=DEFAULT_SEEDS, quick=False, log=print, reference=None):
    """Fit the decay-law constants to the S&L hollow-glass points. Returns the calibration record (a dict).

    Stages (see the module docstring): a coarse grid over (n, xi0), Nelder-Mead from its two best points, then an
    exact verification at the result (fitting seeds and fresh seeds), checks of the 1/A scaling and of the
    streamwise ratio, and the y_ref dependence.
    """
    t_start = time.perf_counter()
    ref = reference if reference is not None else hollow_glass_dispersion()
    seed_list = list(range(1, seeds + 1))
    fresh_seeds = list(range(1001, 1001 + seeds))
    runs_before = _RUNS[0]
    profile = Profile(ref, particles, seed_list, a_run=A_RUN, log=log)

    def elapsed():
        return f"{time.perf_counter() - t_start:5.0f} s"

    log(f"calibrate: hollow glass, {particles} particles x {seeds} seeds per trial, no collisions; "
        f"{len(ref.time)} S&L points; free: A_lateral, n, xi0, y_ref/M; "
        f"A_streamwise = A_lateral / {STREAMWISE_VARIANCE_RATIO}", flush=True)

    # 1. coarse grid: the objective is rugged (see the module docstring), so a local search alone could stall
    grid_n = GRID_EXPONENT[::2] if quick else GRID_EXPONENT
    grid_xi0 = GRID_ORIGIN[::4] if quick else GRID_ORIGIN
    log(f"[1/4] coarse grid over n x xi0 ({len(grid_n)} x {len(grid_xi0)}), best A and y_ref for each "
        f"({elapsed()})", flush=True)
    grid = []
    for n in grid_n:
        for xi0 in grid_xi0:
            r = profile.evaluate(n, xi0)
            grid.append(r)
            log(f"  n = {n:.2f}  xi0 = {xi0:6.1f}  ->  A = {r['decay_lateral']:7.2f}  y_ref/M = "
                f"{r['y_ref_over_m']:5.1f}  rms misfit = {100 * r['rms']:5.2f} %   ({elapsed()})", flush=True)
    y_profile = np.min([r["rms_by_y_ref"] for r in grid], axis=0)

    # 2. Nelder-Mead from the best grid points
    starts = sorted(grid, key=lambda r: r["rms"])[: (1 if quick else 2)]
    log(f"[2/4] Nelder-Mead over (n, xi0) from {len(starts)} grid point(s) ({elapsed()})", flush=True)
    best = min(grid, key=lambda r: r["rms"])
    for r0 in starts:
        r = profile.fit((r0["decay_exponent"], r0["decay_origin"]), max_evaluations=8 if quick else 25)
        if r["rms"] < best["rms"]:
            best = r
    y_ref = _refine_y_ref(profile.y_grid, best["rms_by_y_ref"], best["y_ref_over_m"])
    constants = constants_for(best["decay_lateral"], best["decay_exponent"], best["decay_origin"])
    log(f"  best: A = {constants['decay_lateral']:.3f}  n = {constants['decay_exponent']:.4f}  xi0 = "
        f"{constants['decay_origin']:.3f}  y_ref/M = {y_ref:.2f}  (profile rms {100 * best['rms']:.2f} %)", flush=True)

    # 3. exact verification (no interpolation, no 1/A scaling), with the A level re-fitted exactly on the runs
    log(f"[3/4] exact verification runs at the result ({elapsed()})", flush=True)
    t_ref = reference_time(constants, particles, seed_list[0], y_ref)
    fit_runs = [exact_dispersion(constants, particles, s, y_ref, ref.time, t_ref) for s in seed_list]
    model = np.mean([x for x, _, _ in fit_runs], axis=0)
    # the last 0.1 %-level scaling correction, applied and then checked by one more exact run
    c = best_scale(model, ref.x2, *[constants["decay_lateral"] / b for b in
                                    lateral_coefficient_bounds(constants["decay_exponent"],
                                                               constants["decay_origin"])[::-1]])
    scaling_check = None
    if abs(c - 1.0) > 1e-3:
        constants = constants_for(constants["decay_lateral"] / c, constants["decay_exponent"],
                                  constants["decay_origin"])
        fit_runs_new = [exact_dispersion(constants, particles, s, y_ref, ref.time, t_ref) for s in seed_list]
        model_new = np.mean([x for x, _, _ in fit_runs_new], axis=0)
        scaling_check = float(np.max(np.abs(model_new / (c * model) - 1.0)))
        fit_runs, model = fit_runs_new, model_new
    fresh_runs = [exact_dispersion(constants, particles, s, y_ref, ref.time, t_ref) for s in fresh_seeds]
    fresh = np.mean([x for x, _, _ in fresh_runs], axis=0)
    n_total = particles * len(seed_list)
    stat = np.sqrt(np.mean([v for _, v, _ in fit_runs], axis=0) / n_total) / model   # relative s.e. per point
    seed_spread = (np.std([x for x, _, _ in fit_runs], axis=0, ddof=1) / np.sqrt(len(seed_list)) / model
                   if len(seed_list) > 1 else np.full(len(model), np.nan))
    misfit = relative_misfit(model, ref.x2)
    t_curve = np.arange(0.0, ref.time[-1] + 0.02, 2.5e-3)
    curve = np.mean([Trajectories(constants, particles, s, t_ref + t_curve[-1], profile.dt)
                     .dispersion(t_ref, t_curve)[0] for s in seed_list], axis=0)
    fresh_misfit = relative_misfit(fresh, ref.x2)

    # 4. what the data do not constrain: the streamwise ratio; and how much the fit depends on y_ref
    log(f"[4/4] sensitivity: streamwise ratio, y_ref ({elapsed()})", flush=True)
    ratio_effect = {}
    for ratio in (1.0, 1.5):
        alt = constants_for(constants["decay_lateral"], constants["decay_exponent"], constants["decay_origin"], ratio)
        x = np.mean([exact_dispersion(alt, particles, s, y_ref, ref.time, t_ref)[0] for s in seed_list], axis=0)
        ratio_effect[f"{ratio:g}"] = float(np.max(np.abs(x / model - 1.0)))
    problems = plausibility_problems(constants, y_ref)
    runtime = time.perf_counter() - t_start

    per_point = [{"t_s": float(t), "data_m2": float(d), "model_m2": float(m), "relative_error": float(e),
                  "statistical_error": float(s)}
                 for t, d, m, e, s in zip(ref.time, ref.x2, model, misfit, stat)]
    intensity = lateral_intensity(constants, np.array(INTENSITY_RANGE))
    record = {
        "constants": constants,
        "time_origin_y_over_m": float(y_ref),
        "time_origin_s": float(t_ref),
        "fit": {
            "rms_relative_misfit": _rms(misfit),
            "max_relative_misfit": float(np.max(np.abs(misfit))),
            "per_point": per_point,
            "statistical_error": float(np.max(stat)),
            "statistical_error_note": (
                f"relative standard error of the model's <X²> at each point (max over points), from the spread of "
                f"the squared displacement over the {n_total} independent particles (var/N); it scales as "
                f"1/sqrt(N)." + (f" Seed-to-seed estimate (max): {np.max(seed_spread):.4f}."
                                 if len(seed_list) > 1 else "")),
            "statistical_error_particles": n_total,
            "curve": {"t_s": [round(float(t), 6) for t in t_curve], "model_m2": [float(x) for x in curve],
                      "note": "the model's <X²> counted from y_ref on a fine time grid (fitting seeds)"},
            "fresh_seeds": {"seeds": fresh_seeds, "rms_relative_misfit": _rms(fresh_misfit),
                            "max_relative_misfit": float(np.max(np.abs(fresh_misfit))),
                            "relative_error": [float(e) for e in fresh_misfit]},
            "objective": "RMS over the points of (model - data) / data",
            "digitisation_error": "2-3 % of full scale (file header)",
            "rms_by_y_ref": {"y_ref_over_m": [float(y) for y in profile.y_grid],
                             "at_fitted_n_xi0": [float(v) for v in best["rms_by_y_ref"]],
                             "best_over_coarse_grid": [float(v) for v in y_profile]},
            "engine_runs": _RUNS[0] - runs_before,
        },
        "checks": {
            "plausibility_problems": problems,
            "lateral_intensity_at_y_over_m_20_and_171": [float(v) for v in intensity],
            "inverse_a_scaling_error": scaling_check,
            "at_bounds": _at_bounds(constants, y_ref),
            "streamwise_ratio_effect_on_x2": ratio_effect,
        },
        "choices": {
            "free_parameters": ["decay_lateral", "decay_exponent", "decay_origin", "time_origin_y_over_m"],
            "bounds": {"decay_exponent": list(BOUNDS["decay_exponent"]), "decay_origin": list(BOUNDS["decay_origin"]),
                       "time_origin_y_over_m": list(BOUNDS["y_ref_over_m"]),
                       "lateral_intensity": list(INTENSITY_BOUNDS), "intensity_range_y_over_m": list(INTENSITY_RANGE)},
            "streamwise_variance_ratio": STREAMWISE_VARIANCE_RATIO,
            "streamwise_note": ("A_streamwise = A_lateral / 1.2, i.e. <v'²> = 1.2 <u'²>, a typical grid-turbulence "
                                "anisotropy (streamwise intensity 5-15 % above lateral); the hollow-glass lateral "
                                "dispersion cannot constrain it (see checks.streamwise_ratio_effect_on_x2)."),
            "time_origin": ("t in the data counts from when the puff's mean height passes y_ref; the displacement is "
                            "counted from each particle's position at that moment"),
        },
        "data": f"puffviz/data/{data.REFERENCE}/{HOLLOW_GLASS_FILE}",
        "particles": int(particles),
        "seeds": seed_list,
        "quick": bool(quick),
        "runtime_s": round(runtime, 1),
        "command": f"puffviz calibrate --particles {particles} --seeds {seeds}" + (" --quick" if quick else ""),
        "note": "a calibration to one data set (hollow glass), not a validation",
    }
    return record


def _at_bounds(constants, y_ref, tol=0.02):
    """Names of the fitted parameters that ended within ``tol`` (relative to the range) of a bound."""
    values = {"decay_exponent": constants["decay_exponent"], "decay_origin": constants["decay_origin"],
              "y_ref_over_m": y_ref}
    out = []
    for name, v in values.items():
        lo, hi = BOUNDS[name]
        if min(v - lo, hi - v) <= tol * (hi - lo):
            out.append(name)
    a_min, a_max = lateral_coefficient_bounds(constants["decay_exponent"], constants["decay_origin"])
    if min(constants["decay_lateral"] / a_min - 1.0, 1.0 - constants["decay_lateral"] / a_max) <= tol:
        out.append("decay_lateral (lateral intensity bound)")
    return out


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _refine_y_ref(grid, rms, y_best):
    """Parabolic refinement of the grid minimum of rms(y_ref) (kept on the grid at the bounds)."""
    i = int(np.argmin(np.abs(grid - y_best)))
    if i == 0 or i == len(grid) - 1:
        return float(grid[i])
    a, b, c = rms[i - 1], rms[i], rms[i + 1]
    denom = a - 2 * b + c
    if denom <= 0:
        return float(grid[i])
    shift = 0.5 * (a - c) / denom
    return float(grid[i] + np.clip(shift, -0.5, 0.5) * (grid[1] - grid[0]))


def fit_table(record) -> str:
    """The fit quality as a text table: t, data, model, relative error, statistical error."""
    fit = record["fit"]
    lines = [f"{'t (ms)':>8} {'data (cm²)':>11} {'model (cm²)':>12} {'rel. error':>11} {'stat. err':>10}"]
    for p in fit["per_point"]:
        lines.append(f"{1e3 * p['t_s']:8.1f} {1e4 * p['data_m2']:11.4f} {1e4 * p['model_m2']:12.4f} "
                     f"{100 * p['relative_error']:10.2f}% {100 * p['statistical_error']:9.2f}%")
    c = record["constants"]
    lines.append(f"RMS relative misfit {100 * fit['rms_relative_misfit']:.2f} %, "
                 f"max {100 * fit['max_relative_misfit']:.2f} %"
                 f" (fresh seeds: {100 * fit['fresh_seeds']['rms_relative_misfit']:.2f} % / "
                 f"{100 * fit['fresh_seeds']['max_relative_misfit']:.2f} %); statistical error <= "
                 f"{100 * fit['statistical_error']:.2f} % at {fit['statistical_error_particles']} particles")
    lines.append(f"A_lateral = {c['decay_lateral']:.4g}, A_streamwise = {c['decay_streamwise']:.4g}, "
                 f"n = {c['decay_exponent']:.4f}, xi0 = {c['decay_origin']:.3f}, y_ref/M = "
                 f"{record['time_origin_y_over_m']:.2f} (t_ref = {1e3 * record['time_origin_s']:.2f} ms)")
    return "\n".join(lines)


def write_record(record, folder) -> Path:
    """Store ``record`` as ``calibration.json`` in ``folder`` (atomically); returns the file."""
    return write_text(Path(folder) / RECORD_FILE, json.dumps(record, indent=1, ensure_ascii=False) + "\n")


def shipped_record() -> dict:
    """The record of the calibration that gave ``engine.Params`` its decay-law defaults."""
    return json.loads(data.resource(data.CALIBRATION).read_text(encoding="utf-8"))


def plot_fit(record, path, reference=None):
    """A PNG of the S&L points against the calibrated model, with the per-point errors."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ref = reference if reference is not None else hollow_glass_dispersion()
    fit = record["fit"]
    t = np.array([p["t_s"] for p in fit["per_point"]])
    m = np.array([p["model_m2"] for p in fit["per_point"]])
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4.5))
    a.plot(1e3 * ref.time, 1e4 * ref.x2, "ko", label="Snyder & Lumley (digitized)")
    curve = fit.get("curve")
    if curve:
        a.plot(1e3 * np.array(curve["t_s"]), 1e4 * np.array(curve["model_m2"]), "r-", lw=1, label="model (calibrated)")
    a.plot(1e3 * t, 1e4 * m, "r^", label="model at the data times")
    a.set_xlabel("t since y_ref (ms)")
    a.set_ylabel("<X²> (cm²)")
    a.legend()
    b.bar(1e3 * t, 100 * np.array([p["relative_error"] for p in fit["per_point"]]), width=12)
    b.axhline(0, color="k", lw=0.5)
    b.set_xlabel("t (ms)")
    b.set_ylabel("relative error (%)")
    y = fit["rms_by_y_ref"]
    c.plot(y["y_ref_over_m"], 100 * np.array(y["at_fitted_n_xi0"]), label="at the fitted n, xi0 (A refitted)")
    c.plot(y["y_ref_over_m"], 100 * np.array(y["best_over_coarse_grid"]), label="best over the coarse (n, xi0) grid")
    c.axvline(record["time_origin_y_over_m"], color="k", ls=":")
    c.set_xlabel("y_ref / M")
    c.set_ylabel("RMS relative misfit (%)")
    c.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
