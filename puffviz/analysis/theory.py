"""Closed-form R11 of the model without collisions: the eddy-interaction process, locally stationary at a station.

The process (one lateral component; the other is independent and identical)
---------------------------------------------------------------------------
Without collisions a particle's lateral velocity u obeys, between eddy changes (paper eq. 1, lateral part),

    du/dt = (u_f - u) / tau,

where the fluid fluctuation seen, u_f, is piecewise constant: each eddy draws an independent u_f ~ N(0, sigma²)
and holds it for the interaction time T = min(T_I, t_cross) (engine/eddies.py). Locally, at a station, the model
is replaced by a stationary one with constant sigma², T and tau:

- T_I = 0.3 k/eps and L_I = (2k/3)^(1/2) T_I at the station (engine/flow.py ``turbulence_at``);
- the slip |u - u_p| is taken as the terminal settling speed v_t (heavy particles: v_t is several times the fluid
  fluctuation), so tau = tau_St / f(Re_p = v_t d / nu), f = 1 + 0.15 Re^0.687 (or 1 for Stokes drag), and
  t_cross = -tau ln(1 - L_I / (tau v_t)) when L_I < tau v_t (otherwise no crossing limit);
- T = min(T_I, t_cross).

Derivation
----------
Let r = e^(-T/tau). Over one eddy u goes from u_0 to u_0 r + u_f (1 - r), so in the stationary state the velocity
at an eddy's start has the variance V_b solving V_b = r² V_b + (1 - r)² sigma²:

    V_b = sigma² (1 - r) / (1 + r) = sigma² tanh(T / (2 tau)).

u_0 depends on earlier eddies only, so it is independent of the current u_f. The observation time t_s falls at a
uniformly random phase phi in [0, T) of the current eddy (a renewal process with a fixed lifetime, seen at a time
that does not depend on it). With q = e^(-phi/tau):

    u(t_s) = u_0 q + u_f (1 - q),
    <u(t_s)² | phi>    = q² V_b + (1 - q)² sigma²,
    <u_f u(t_s) | phi> = (1 - q) sigma².

Let R = T - phi be the remaining lifetime of the current eddy and m = min(dt, R). For a lag dt the velocity is
u(t_s + m) = u(t_s) e^(-m/tau) + u_f (1 - e^(-m/tau)); after the eddy ends (dt > R) every later u_f is independent
of u(t_s), so the memory of u(t_s + R) only decays, by e^(-(dt - m)/tau). Hence

    C(dt | phi) = <u²|phi> e^(-dt/tau) + <u_f u|phi> (1 - e^(-m/tau)) e^(-(dt - m)/tau),
    C(dt) = E_phi[C(dt | phi)],        R11(dt) = C(dt) / C(0)   (sigma² cancels).

E_phi exactly, in closed form (units: x = T/tau; phi* = max(0, T - dt) is where R = dt; L = min(dt, T);
delta = max(0, dt - T); every exponential below decays, so nothing overflows for tau -> 0):

    C(0) / sigma² = tanh(x/2) (1 - e^(-2x)) / (2x) + k2(x) / x,     k2(x) = x - 2 (1 - e^(-x)) + (1 - e^(-2x))/2
    C(dt) = C(0) e^(-dt/tau) + sigma² B(dt),
    B(dt) = (tau/T) [ (1 - e^(-dt/tau)) h(phi*/tau)
                      + e^(-delta/tau) ( k1(L/tau) - e^(-phi*/tau) (1 - e^(-L/tau))² / 2 ) ],
    h(y) = y - 1 + e^(-y),   k1(y) = 1 - (1 + y) e^(-y).

(The first bracket is the part of the phase range in which the eddy outlives the lag, phi < phi*; the second the
part in which it ends first.) h, k1 and k2 cancel catastrophically for small arguments and are evaluated there
from their Taylor series (20 terms below 0.1: truncation < 1e-30 relative); elsewhere directly. The result agrees
with adaptive quadrature of E_phi to 1e-15 (measured for T/tau from 1e-4 to 1e3; tests/test_theory.py asks 1e-12).
Limits:

- tau -> 0 (tracer): u = u_f, and R11(dt) = P(R > dt) = 1 - dt/T for dt < T, 0 after: a triangle;
- tau >> T: many eddies per response time; R11 -> e^(-dt/tau), with a deviation of order T/tau near dt ~ T
  (R11 starts with zero slope: u is differentiable): measured max |R11 - e^(-dt/tau)| = 0.29-0.33 T/tau for
  T/tau = 0.3 down to 0.001.

Synchronised eddies (Params.eddy_start = "synchronised"; how to compare)
-------------------------------------------------------------------------
By default (eddy_start = "stationary") each particle's first eddy has a uniform fraction of its life left, as in an
equilibrium renewal process, so the phases are uniform from the start and the engine's R11 is the phase average
r11_model. With the synchronised start every particle meets its first eddy at t = 0. With a fixed lifetime (homogeneous turbulence, no
crossing limit, as in hollow glass, which never meets the crossing limit) all particles then change eddies at the
same instants t = j T, so at a station every particle has the same phase phi = t_s mod T: the engine measures
C(dt | phi) / C(0 | phi) for that one phi, not the phase average. :func:`r11_at_phase` gives that conditional form
(optionally with V_b after a finite number of eddies from a zero start); the phase average r11_model is what the
engine gives when the station's R11 sums are pooled over start times whose phases cover [0, T) uniformly,
weighting each station by its <u_p²>(t_s) (= C(0 | phi)). tests/test_theory.py checks both against the engine. With
the crossing limit (copper, corn pollen, glass) each particle's lifetimes depend on its own random slip, the phases
spread within a few eddies, and the engine's R11 approaches the phase average directly.

What the local approximation leaves out (so where the engine may differ): the decay of sigma² and the growth of T
over the lag window in decaying turbulence (the eddy-start variance V_b is larger than the local stationary value
because earlier eddies were stronger, and later eddies are longer), the spread of T and of tau from eddy to eddy
(the slip includes the fluctuations, not only v_t), and the phase statistics of the real, non-renewal lifetimes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

_SERIES_BELOW = 0.1
_SERIES_TERMS = 20


def _series(y, coefficient):
    """sum_{n=2}^{_SERIES_TERMS+1} coefficient(n) y^n, for small y (array)."""
    total = np.zeros_like(y)
    power = y * y
    for n in range(2, _SERIES_TERMS + 2):
        total = total + coefficient(n) * power
        power = power * y
    return total


def _h(y):
    """y - 1 + e^(-y) (>= 0), accurate for all y >= 0."""
    y = np.asarray(y, float)
    small = y < _SERIES_BELOW
    ys = np.where(small, y, 0.0)
    direct = y + np.expm1(-np.where(small, 1.0, y))
    return np.where(small, _series(ys, lambda n: (-1.0) ** n / math.factorial(n)), direct)


def _k1(y):
    """1 - (1 + y) e^(-y) (>= 0), accurate for all y >= 0."""
    y = np.asarray(y, float)
    small = y < _SERIES_BELOW
    ys = np.where(small, y, 0.0)
    yd = np.where(small, 1.0, y)
    direct = -np.expm1(-yd) - yd * np.exp(-yd)
    return np.where(small, _series(ys, lambda n: (-1.0) ** n * (n - 1) / math.factorial(n)), direct)


def _k2(x):
    """x - 2 (1 - e^(-x)) + (1 - e^(-2x)) / 2 (>= 0), accurate for all x >= 0 (series starts at x³/3)."""
    x = np.asarray(x, float)
    small = x < _SERIES_BELOW
    xs = np.where(small, x, 0.0)
    xd = np.where(small, 1.0, x)
    direct = xd + 2.0 * np.expm1(-xd) - 0.5 * np.expm1(-2.0 * xd)
    return np.where(small, _series(xs, lambda n: (-1.0) ** n * (2.0 - 2.0 ** (n - 1)) / math.factorial(n)), direct)


def _check_times(T, tau):
    T = float(T)
    tau = float(tau)
    if not (math.isfinite(T) and T > 0):
        raise ValueError(f"T (eddy lifetime) must be a finite number > 0 s, got {T!r}")
    if not (math.isfinite(tau) and tau >= 0):
        raise ValueError(f"tau (particle response time) must be a finite number >= 0 s, got {tau!r}")
    return T, tau


def _lags(lag):
    lag = np.asarray(lag, float)
    if np.any(~np.isfinite(lag)) or np.any(lag < 0):
        raise ValueError("lag must hold finite values >= 0 s")
    return lag


def stationary_variance(T, tau):
    """C(0) / sigma²: the stationary <u²> of the particle over the fluid variance (phase-averaged)."""
    T, tau = _check_times(T, tau)
    if tau == 0.0:
        return 1.0
    x = T / tau
    return float(math.tanh(0.5 * x) * (-math.expm1(-2.0 * x)) / (2.0 * x) + _k2(x) / x)


def r11_model(lag, T, tau):
    """R11(lag) of the stationary eddy process (phase-averaged), exact closed form; see the module docstring.

    lag: s, scalar or array (>= 0). T: s, eddy lifetime (> 0). tau: s, particle response time (>= 0; 0 gives the
    tracer's triangle 1 - lag/T). Returns an array of the shape of ``lag``.
    """
    T, tau = _check_times(T, tau)
    lag = _lags(lag)
    if tau == 0.0:
        return np.clip(1.0 - lag / T, 0.0, None)
    x = T / tau
    c0 = stationary_variance(T, tau)
    phi_star = np.maximum(0.0, T - lag)
    length = np.minimum(lag, T)
    delta = np.maximum(0.0, lag - T)
    decay = np.exp(-lag / tau)
    b = ((-np.expm1(-lag / tau)) * _h(phi_star / tau)
         + np.exp(-delta / tau) * (_k1(length / tau)
                                   - np.exp(-phi_star / tau) * np.expm1(-length / tau) ** 2 / 2.0)) / x
    return (c0 * decay + b) / c0


def r11_at_phase(lag, T, tau, phase, eddies_before=None):
    """R11(lag) = C(lag | phi) / C(0 | phi) when every particle is at the same phase phi of its current eddy.

    This is what the engine measures when all eddies are synchronised (fixed lifetime, first eddy at t = 0 for
    everyone). phase: s in [0, T]. eddies_before: None for the stationary eddy-start variance V_b; an integer n for
    the variance after n complete eddies from zero lateral velocity, V_b (1 - r^(2n)) (the engine's start).
    """
    T, tau = _check_times(T, tau)
    lag = _lags(lag)
    phase = float(phase)
    if not 0.0 <= phase <= T:
        raise ValueError(f"phase must lie in [0, T] = [0, {T!r}] s, got {phase!r}")
    if tau == 0.0:
        return np.where(lag < T - phase, 1.0, 0.0)
    r = math.exp(-T / tau)
    v_b = math.tanh(0.5 * T / tau)
    if eddies_before is not None:
        v_b *= 1.0 - r ** (2 * int(eddies_before))
    q = math.exp(-phase / tau)
    u2 = q * q * v_b + (1.0 - q) ** 2
    cross = 1.0 - q
    if u2 == 0.0:
        raise ValueError("the particle velocity is exactly zero at this phase (no eddy has acted yet)")
    m = np.minimum(lag, T - phase)
    c = u2 * np.exp(-lag / tau) + cross * (np.exp(-(lag - m) / tau) - np.exp(-lag / tau))
    return c / u2


# ---------------------------------------------------------------------- at a station of a scene
@dataclasses.dataclass(frozen=True)
class StationR11:
    """The local stationary model at a station and its R11.

    y_over_m: station; species: name. sigma2: lateral fluid variance (m²/s²). T_I, L_I: eddy lifetime (s) and
    length (m); slip: m/s, the terminal settling speed used as |u - u_p|; reynolds, drag_factor: at that slip;
    tau: s, tau_St / f; t_cross: s (inf when L_I >= tau slip: no crossing limit); T = min(T_I, t_cross).
    lag (s) and r11: the closed-form R11 on the lag grid.
    """
    y_over_m: float
    species: str
    sigma2: float
    T_I: float
    L_I: float
    slip: float
    reynolds: float
    drag_factor: float
    tau: float
    t_cross: float
    T: float
    lag: np.ndarray
    r11: np.ndarray

    @property
    def limited_by_crossing(self) -> bool:
        return self.t_cross < self.T_I


def station_model(scene, y_over_m, species=0, lag=None) -> StationR11:
    """T, tau and the closed-form R11 at the station y/M of ``scene`` for one species (index or name).

    Uses the scene's Params (flow constants, drag law, crossing switch, eddy time constant) and the species'
    diameter and density. ``lag`` (s) defaults to the scene's lag grid, 0 to lag_window every sample_interval.
    """
    from engine import terminal_velocity
    from engine.flow import flow_tuple, turbulence_at
    from engine.motion import stokes_time

    params = scene.params
    if not params.turbulence:
        raise ValueError(f"scene {scene.name!r} has no turbulence: there is no eddy process to correlate")
    if params.drag == "none":
        raise ValueError(f"scene {scene.name!r} has drag = 'none': the particles do not respond to the fluid")
    if isinstance(species, str):
        names = [s.name for s in scene.species]
        if species not in names:
            raise ValueError(f"scene {scene.name!r} has no species {species!r}; it has {names}")
        species = names.index(species)
    sp = scene.species[int(species)]
    y_over_m = float(y_over_m)
    var_lat, _var_str, k, eps, t_i = turbulence_at(flow_tuple(params), y_over_m * params.grid_mesh)
    if not (t_i > 0 and math.isfinite(t_i)):
        raise ValueError(f"the turbulence is undefined at y/M = {y_over_m:g} (decay origin "
                         f"{params.decay_origin:g})")
    length = math.sqrt(2.0 * k / 3.0) * t_i
    slip = float(terminal_velocity(params, np.array([sp.diameter]), np.array([sp.density]))[0])
    nu = params.fluid_kinematic_viscosity
    reynolds = slip * sp.diameter / nu
    f = 1.0 + 0.15 * reynolds ** 0.687 if params.drag == "schiller-naumann" else 1.0
    tau = float(stokes_time(sp.density, sp.diameter, params.dynamic_viscosity)) / f
    t_cross = math.inf
    if params.eddy_crossing and length < tau * slip:
        t_cross = -tau * math.log1p(-length / (tau * slip))
    T = min(t_i, t_cross)
    if lag is None:
        n = int(math.floor(params.lag_window / params.sample_interval + 1e-9)) + 1
        lag = np.arange(n) * params.sample_interval
    lag = _lags(lag)
    return StationR11(y_over_m=y_over_m, species=sp.name, sigma2=float(var_lat), T_I=float(t_i), L_I=float(length),
                      slip=slip, reynolds=float(reynolds), drag_factor=float(f), tau=tau, t_cross=float(t_cross),
                      T=float(T), lag=lag, r11=r11_model(lag, T, tau))


def r11_at_station(scene, y_over_m, species=0, lag=None):
    """(lag s, R11) of the closed-form model at y/M for one species of ``scene``; see :func:`station_model`."""
    model = station_model(scene, y_over_m, species=species, lag=lag)
    return model.lag, model.r11
