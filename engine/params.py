"""Every physical constant and switch of a run, in one frozen object.

All quantities are SI. y is vertical and upward (the mean-flow direction, distance from the grid); x and z are
lateral. Gravity acts along -y.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

DRAG_LAWS = ("schiller-naumann", "stokes", "none")
DRAG_REFRESH = ("error-bound", "eddies-and-collisions")
EDDY_STARTS = ("stationary", "synchronised")
CONTACT_SOLVERS = ("auto", "root-search")
COLLISION_DETECTION = ("exact", "stepped")
COLLISION_SCHEMES = ("auto", "blocks", "free-flight")
TURBULENCE_MODELS = ("decaying", "homogeneous")
EDDY_MODELS = ("independent", "coherent")


def parse_neighbour_rule(rule: str):
    """("k", k) | ("r", factor) | ("reach", 0) from a Params.collision_neighbours string; ValueError if malformed."""
    text = str(rule).strip()
    if text == "reach":
        return "reach", 0.0
    try:
        if text.startswith("k"):
            k = int(text[1:])
            if k >= 1:
                return "k", float(k)
        elif text.startswith("r"):
            factor = float(text[1:])
            if math.isfinite(factor) and factor >= 1.0:
                return "r", factor
    except ValueError:
        pass
    raise ValueError(f"Params.collision_neighbours = {rule!r}: must be 'reach' (all that can meet in a step), "
                     f"'k<N>' (the N nearest, N >= 1, e.g. 'k6') or 'r<x>' (within x sigma, x >= 1, e.g. 'r1.1')")


@dataclasses.dataclass(frozen=True)
class Params:
    """Physical constants and switches of a run (SI units).

    Fluid and gravity
        gravity: m/s², acts along -y.  fluid_density: kg/m³.  fluid_kinematic_viscosity: m²/s.
        mean_flow: m/s, upward mean air velocity V (U = W = 0).
    Drag (paper eq. 1)
        drag: "schiller-naumann" (f = 1 + 0.15 Re_p^0.687), "stokes" (f = 1) or "none" (ballistic: gravity only).
        drag_refresh: when the drag factor f, held fixed between refreshes by the exact solution, is re-evaluated from
            the slip: "error-bound" (default) at every eddy change and collision, and in between whenever f at the
            current slip has drifted by drag_tolerance from the f in use (a time found in closed form along the
            trajectory: the slip relaxes as w(t) = w_inf + (w0 - w_inf) e^(-t/tau)); "eddies-and-collisions" only at
            eddy changes and collisions (the paper's choice: a particle released at rest keeps f = 1 and settles at
            the Stokes speed, glass 29 % too fast).
        drag_tolerance: relative drift of f that triggers a refresh (error-bound). At convergence the f in use is
            within this of the exact one, so the terminal velocity is within drag_tolerance / (1 + Re f'/f) of the
            Schiller-Naumann one: 0.004 keeps it within 0.4 % for any particle.
        drag_refresh_interval: s. With a value, f is also re-evaluated at least this often. None: no fixed cadence.
    Turbulence (eddy interaction model)
        turbulence: eddy interaction model on/off (off: the particle sees the mean flow only).
        turbulence_model: "decaying" (frozen grid turbulence, V²/<u_i'²> = A_i (y/M - xi0)^n) or "homogeneous"
            (constant variances and a fixed eddy lifetime, for tests and demos).
        grid_mesh: m, M.  decay_lateral: A for the lateral components (u = w).  decay_streamwise: A for v.
        decay_origin: xi0 (in units of M).  decay_exponent: n.   Defaults: the project's calibration, the fit of
            these four constants to the Snyder & Lumley hollow-glass dispersion that ``puffviz calibrate`` made (its
            full record ships as puffviz/data/calibration.json; a test keeps the two equal). Other constants are
            given to Params like any other field.
        eddy_time_constant: C in T_I = C k/eps (paper: 0.3).   eddy_crossing: apply the crossing time limit.
        eddy_start: "stationary" (default): each particle's first eddy has a remaining life of U times its lifetime
            (U uniform in [0, 1) from the particle's random stream), the phase of an eddy process that has been
            running for ever (for fixed lifetimes the residual life of an equilibrium renewal process is uniform), so
            the particles do not change eddies in step; "synchronised": every particle starts a fresh eddy at t = 0
            (the eddy changes of particles that are not crossing-limited then stay in step for the whole run, and
            every average over the puff shows steps at the eddy lifetime).
        homogeneous_variance_lateral, homogeneous_variance_streamwise: m²/s².  homogeneous_eddy_lifetime: s.
        eddy_model: "independent" (default, the paper's: every particle draws its own eddies) or "coherent" (the
            fluid velocity a particle sees is that of the eddy occupying its position: the cells of a random
            space-filling partition moving with the mean flow, size L_I and lifetime T_I, one Gaussian velocity per
            cell, so particles in the same cell see the same velocity; engine/partition.py). Coherent eddies need
            eddy_crossing = True (leaving the cell is the crossing) and, with decaying turbulence, mean_flow > 0,
            no vertical_period and eddy_start = "stationary".
    Collisions (paper eqs. 4-6)
        collisions: exact hard-sphere collisions on/off.  restitution: e, normal.  tangential_restitution: beta
            (+1 perfectly rough, -1 smooth, 0 sticking).  rotation: carry angular velocities (needed unless beta = -1).
        inelastic_threshold: m/s. A collision whose normal approach speed is below this is made elastic, so that
            pairs pressed together with e < 1 cannot collide endlessly in finite time. Irrelevant for e = 1.
        contact_duration: s. A pair that its drag and gravity press together (relative normal acceleration A > 0
            towards each other at contact, taken at zero relative normal velocity) leaves a collision with a normal separation speed of at least A t_c / 2,
            so that it stays apart for about t_c before it touches again: a lasting contact becomes collisions at
            most every t_c instead of ever more frequent ones (hard spheres pressed together collide without end).
            Costs energy ~ m* (A t_c)² / 8 per such collision; never acts when nothing presses (A <= 0, e.g. no
            drag and equal accelerations). 0 = off (pure hard spheres).
        contact_solver: "auto" (contact times in closed form wherever a pair's relative motion is straight: the same
            acceleration without drag, or the same tau and terminal velocity with drag; the safe root search where it
            is curved) or "root-search" (the root search for every pair; the same contacts, for checks).
        collision_detection: "exact" (default: every contact on the exact trajectories, in time order) or "stepped"
            (the paper's method, an approximation: fixed steps of collision_step, neighbours from a cell list
            refreshed every step by the rule collision_neighbours, contact times on straight lines with the
            velocities at the step start; contacts a step misses show as overlaps, counted in
            Simulation.counters["missed_overlaps"]; engine/stepped.py).
        collision_scheme: how the exact detection finds its contacts; the same collisions either way, up to round-off.
            "auto" (default): "free-flight" where it applies, "blocks" elsewhere. "free-flight" (engine/flights.py):
            for straight flights between collisions (drag = "none", no turbulence, gravity = 0, contact_solver =
            "auto", a box periodic along every axis and at least 4 largest diameters wide): cells with crossing
            events, one event per particle. "blocks" (engine/collisions.py): the general scheme, for any scene
            (kept selectable for checks).
        collision_step: s, the step of the stepped detection.
        collision_neighbours: the stepped detection's neighbour rule: "reach" (i and j are neighbours when closer than
            sigma + (|u_i - w| + |u_j - w|) dt, w the puff's mean velocity: every pair that can meet on straight lines
            in the step), "k<N>" (each particle's N nearest, e.g. "k6"), "r<x>" (within x times the largest diameter,
            e.g. "r1.1").
        collision_block: s, the longest time window over which candidate pairs are found at once (the engine adapts
            the window to the work below this; a speed setting: results do not depend on it beyond round-off).
        record_collisions: keep a log (time, i, j) of every collision.
    Domain
        lateral_period: m, period W in x and z; None = unbounded.  vertical_period: m; None = unbounded.
    Observation (streaming statistics)
        sample_interval: s between statistics samples (on the fixed grid t = k * sample_interval).
        stations: y/M at which R11 starts (when the puff's mean height passes).  lag_window: s of R11 lags.
    """

    gravity: float = 9.81
    fluid_density: float = 1.205
    fluid_kinematic_viscosity: float = 14.93e-6
    mean_flow: float = 6.55
    turbulence: bool = True
    drag: str = "schiller-naumann"
    collisions: bool = True
    restitution: float = 1.0
    tangential_restitution: float = 1.0
    lateral_period: float | None = None
    vertical_period: float | None = None
    record_collisions: bool = False
    # --- drag
    drag_refresh: str = "error-bound"
    drag_tolerance: float = 0.004
    drag_refresh_interval: float | None = None
    # --- turbulence
    turbulence_model: str = "decaying"
    grid_mesh: float = 0.0254
    decay_lateral: float = 48.55262125738994
    decay_streamwise: float = 40.460517714491615
    decay_origin: float = 0.3017578125
    decay_exponent: float = 1.0
    eddy_time_constant: float = 0.3
    eddy_crossing: bool = True
    eddy_start: str = "stationary"
    homogeneous_variance_lateral: float = 0.01
    homogeneous_variance_streamwise: float = 0.01
    homogeneous_eddy_lifetime: float = 0.01
    eddy_model: str = "independent"
    # --- collisions
    rotation: bool = True
    inelastic_threshold: float = 1e-7
    contact_duration: float = 1e-5
    contact_solver: str = "auto"
    collision_detection: str = "exact"
    collision_scheme: str = "auto"
    collision_step: float = 1e-4
    collision_neighbours: str = "reach"
    collision_block: float = 4e-3
    # --- observation
    sample_interval: float = 1e-3
    stations: tuple = (41.0, 73.0, 171.0)
    lag_window: float = 0.2

    def __post_init__(self):
        # checked before conversion: float() of a bad entry would raise without naming the field, and a string
        # such as "14" would silently become the stations (1.0, 4.0)
        stations = self.stations
        items = None if isinstance(stations, (str, bytes)) or not hasattr(stations, "__iter__") else list(stations)
        if items is None or not all(isinstance(s, numbers.Real) and not isinstance(s, bool) for s in items):
            raise ValueError(f"Params.stations = {stations!r}: must be a tuple of finite y/M values (numbers)")
        object.__setattr__(self, "stations", tuple(float(s) for s in items))
        self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Raise ValueError naming the first field whose value is outside its allowed range."""

        def need(ok: bool, field: str, allowed: str):
            if not ok:
                raise ValueError(f"Params.{field} = {getattr(self, field)!r}: must be {allowed}")

        def finite(field, lo=None, hi=None, lo_open=False, allowed=None):
            v = getattr(self, field)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if ok and lo is not None:
                ok = v > lo if lo_open else v >= lo
            if ok and hi is not None:
                ok = v <= hi
            if allowed is None:
                rng = []
                if lo is not None:
                    rng.append(("> " if lo_open else ">= ") + repr(lo))
                if hi is not None:
                    rng.append("<= " + repr(hi))
                allowed = "a finite number" + (" " + " and ".join(rng) if rng else "")
            need(ok, field, allowed)

        finite("gravity", 0.0)
        finite("fluid_density", 0.0)
        finite("fluid_kinematic_viscosity", 0.0, lo_open=True)
        finite("mean_flow")
        need(self.drag in DRAG_LAWS, "drag", f"one of {DRAG_LAWS}")
        need(self.drag_refresh in DRAG_REFRESH, "drag_refresh", f"one of {DRAG_REFRESH}")
        need(self.eddy_start in EDDY_STARTS, "eddy_start", f"one of {EDDY_STARTS}")
        finite("drag_tolerance", 0.0, 0.5, lo_open=True)
        need(self.contact_solver in CONTACT_SOLVERS, "contact_solver", f"one of {CONTACT_SOLVERS}")
        need(self.collision_detection in COLLISION_DETECTION, "collision_detection", f"one of {COLLISION_DETECTION}")
        need(self.collision_scheme in COLLISION_SCHEMES, "collision_scheme", f"one of {COLLISION_SCHEMES}")
        finite("collision_step", 0.0, lo_open=True)
        need(isinstance(self.collision_neighbours, str), "collision_neighbours",
             "'reach', 'k<N>' (the N nearest) or 'r<x>' (within x sigma)")
        parse_neighbour_rule(self.collision_neighbours)
        need(self.turbulence_model in TURBULENCE_MODELS, "turbulence_model", f"one of {TURBULENCE_MODELS}")
        need(isinstance(self.eddy_model, str) and self.eddy_model in EDDY_MODELS, "eddy_model",
             f"one of {EDDY_MODELS}")
        for flag in ("turbulence", "collisions", "record_collisions", "eddy_crossing", "rotation"):
            need(isinstance(getattr(self, flag), bool), flag, "True or False")
        need(not (self.turbulence and self.drag == "none"), "turbulence",
             "False when drag = 'none' (a ballistic particle feels no fluid)")
        # frozen decaying turbulence decays in time only because the mean flow carries it past a point
        # (eps = -V dk/dy): with V = 0, eps = 0 and T_I = C k/eps is infinite (the kernels divided by zero)
        need(not (self.turbulence and self.turbulence_model == "decaying" and self.mean_flow == 0.0), "mean_flow",
             "non-zero when turbulence is on with turbulence_model = 'decaying' (eps = -V dk/dy); "
             "use turbulence_model = 'homogeneous' for turbulence without a mean flow")
        if self.eddy_model == "coherent" and self.turbulence:
            need(self.eddy_crossing, "eddy_crossing",
                 "True with eddy_model = 'coherent' (a particle that leaves its cell meets the next cell's eddy)")
            if self.turbulence_model == "decaying":
                # the generations are layers of the frozen decaying flow that the mean flow carries upwards
                need(self.mean_flow > 0.0, "mean_flow", "> 0 with eddy_model = 'coherent' and decaying turbulence "
                     "(the partition's generations are layers that the mean flow carries upwards)")
                need(self.vertical_period is None, "vertical_period",
                     "None with eddy_model = 'coherent' and decaying turbulence (the decaying flow is not periodic "
                     "in y)")
                need(self.eddy_start == "stationary", "eddy_start",
                     "'stationary' with eddy_model = 'coherent' and decaying turbulence (the generations' phase is "
                     "random; 'synchronised' is defined for homogeneous turbulence only)")
        finite("restitution", 0.0, 1.0)
        finite("tangential_restitution", -1.0, 1.0)
        for field in ("lateral_period", "vertical_period", "drag_refresh_interval"):
            if getattr(self, field) is not None:
                finite(field, 0.0, lo_open=True, allowed="None or a finite number > 0")
        finite("grid_mesh", 0.0, lo_open=True)
        finite("decay_lateral", 0.0, lo_open=True)
        finite("decay_streamwise", 0.0, lo_open=True)
        finite("decay_origin")
        finite("decay_exponent", 0.0, lo_open=True)
        finite("eddy_time_constant", 0.0, lo_open=True)
        finite("homogeneous_variance_lateral", 0.0)
        finite("homogeneous_variance_streamwise", 0.0)
        finite("homogeneous_eddy_lifetime", 0.0, lo_open=True)
        finite("inelastic_threshold", 0.0)
        finite("contact_duration", 0.0)
        finite("collision_block", 0.0, lo_open=True)
        finite("sample_interval", 0.0, lo_open=True)
        finite("lag_window", 0.0)
        need(all(math.isfinite(s) for s in self.stations), "stations", "a tuple of finite y/M values")
        need(list(self.stations) == sorted(self.stations), "stations", "in increasing order")

    # ------------------------------------------------------------------ derived
    @property
    def free_flight_obstacles(self) -> str:
        """What keeps the free-flight scheme (engine/flights.py) from this scene ('' where it applies, as far as
        the Params tell: the box must also hold 4 cells of the largest diameter a side)."""
        reasons = []
        if self.drag != "none":
            reasons.append(f"drag = {self.drag!r} (needs 'none')")
        if self.turbulence:
            reasons.append("turbulence = True")
        if self.gravity != 0.0:
            reasons.append(f"gravity = {self.gravity!r} (needs 0)")
        if self.lateral_period is None or self.vertical_period is None:
            reasons.append("an unbounded domain (needs lateral_period and vertical_period)")
        if self.contact_solver != "auto":
            reasons.append(f"contact_solver = {self.contact_solver!r} (needs 'auto')")
        return "; ".join(reasons)

    @property
    def dynamic_viscosity(self) -> float:
        """mu = rho nu, Pa s."""
        return self.fluid_density * self.fluid_kinematic_viscosity

    def replace(self, **changes) -> "Params":
        """A copy with some fields changed (validated)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"Params has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)
