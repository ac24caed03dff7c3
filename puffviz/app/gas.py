"""The hard-sphere gas as a lesson on collisions alone: speeds against Maxwell-Boltzmann, the collision rate against
Enskog's, measured from the running simulation.

For a gas of N equal spheres (diameter σ, mass m) in a box of volume V, with number density n = N / V and volume
fraction φ = n π σ³ / 6:

- its translational temperature, measured from the velocities, kT/m = <|v - <v>|²> / 3 (the mean velocity taken
  out; with rough spheres, β = +1, collisions pass energy between translation and rotation, so the temperature that
  the speeds follow is this measured one, not the initial one);
- the Maxwell-Boltzmann distribution of speeds at that temperature, with a² = kT/m:
  f(v) = sqrt(2/π) v² / a³ exp(-v² / 2a²);
- Enskog's collision rate: binary collisions per particle per unit time
  (1/2) 4 n σ² sqrt(π kT/m) g(σ), with the Carnahan-Starling contact value g(σ) = (1 - φ/2) / (1 - φ)³.

:class:`GasMeter` keeps the history of one run (time, binary collisions, temperature) and gives, at each frame, the
histogram of speeds, the curve to draw over it and the two rates side by side (the measured one over a window of
simulated time, Enskog's at the mean temperature of that window).
"""

from __future__ import annotations

import math

import numpy as np

HISTOGRAM_BINS = 30
RATE_WINDOW = 0.2          # s of simulated time over which the collision rate is measured


def translational_temperature(velocity) -> float:
    """kT/m (m²/s²) of equal-mass particles from their velocities (N, 3): <|v - <v>|²> / 3."""
    v = np.asarray(velocity, float)
    return float(np.mean(np.sum((v - v.mean(axis=0)) ** 2, axis=1)) / 3.0)


def maxwell_speed_pdf(speed, kt_over_m: float):
    """Maxwell-Boltzmann probability density of speeds (s/m) at kT/m (m²/s²)."""
    a2 = float(kt_over_m)
    v = np.asarray(speed, float)
    return math.sqrt(2.0 / math.pi) * v ** 2 / a2 ** 1.5 * np.exp(-v ** 2 / (2.0 * a2))


def contact_value(phi: float) -> float:
    """Carnahan-Starling pair distribution at contact, g(σ) = (1 - φ/2) / (1 - φ)³."""
    return (1.0 - phi / 2.0) / (1.0 - phi) ** 3


def enskog_rate(number_density: float, diameter: float, kt_over_m: float) -> float:
    """Binary collisions per particle per second: (1/2) 4 n σ² sqrt(π kT/m) g(σ)."""
    phi = number_density * math.pi * diameter ** 3 / 6.0
    return 0.5 * 4.0 * number_density * diameter ** 2 * math.sqrt(math.pi * kt_over_m) * contact_value(phi)


def box_volume(params) -> float:
    """m³ of a fully periodic box (lateral_period² x vertical_period), or nan when a period is missing."""
    if params.lateral_period is None or params.vertical_period is None:
        return math.nan
    return float(params.lateral_period) ** 2 * float(params.vertical_period)


def speed_histogram(velocity, bins: int = HISTOGRAM_BINS, top: float | None = None) -> dict:
    """Histogram of |v - <v>| as a probability density: edges (bins + 1,), density (bins,), and the Maxwell-Boltzmann
    curve at the measured temperature on a fine grid (v, pdf), all in m/s and s/m."""
    v = np.asarray(velocity, float)
    speeds = np.linalg.norm(v - v.mean(axis=0), axis=1)
    kt = translational_temperature(v)
    if top is None:
        top = max(float(speeds.max()), 4.0 * math.sqrt(kt)) if len(speeds) else 1.0
    edges = np.linspace(0.0, top, bins + 1)
    density, _ = np.histogram(speeds, bins=edges, density=False)
    density = density / max(len(speeds), 1) / np.diff(edges)
    grid = np.linspace(0.0, top, 200)
    return dict(edges=edges, density=density, v=grid, pdf=maxwell_speed_pdf(grid, kt) if kt > 0 else 0 * grid,
                kt_over_m=kt, speeds=speeds)


class GasMeter:
    """The measured rates of one gas run, frame by frame (see the module docstring)."""

    def __init__(self, params, n_particles: int, diameter: float):
        self.n = int(n_particles)
        self.diameter = float(diameter)
        self.volume = box_volume(params)
        self.number_density = self.n / self.volume
        self.phi = self.number_density * math.pi * self.diameter ** 3 / 6.0
        self.history = []       # (t s, binary collisions, kT/m)
        self._top = None

    def observe(self, snapshot, binary_collisions: int) -> dict:
        """The lesson's readouts at this snapshot: histogram, curve, temperature and both rates."""
        t = float(snapshot.time)
        if self.history and t < self.history[-1][0]:
            self.history = []
        hist = speed_histogram(snapshot.velocity, top=self._top)
        if self._top is None:
            # a fixed axis for the run, wide enough for the hottest state (the start: rotation only takes energy)
            self._top = float(hist["edges"][-1])
        kt = hist["kt_over_m"]
        if not self.history or t > self.history[-1][0]:
            self.history.append((t, int(binary_collisions), kt))
        while len(self.history) > 2 and self.history[1][0] <= t - RATE_WINDOW:
            self.history.pop(0)
        measured, enskog, window = math.nan, enskog_rate(self.number_density, self.diameter, kt), 0.0
        if len(self.history) >= 2:
            (t0, c0, _), (t1, c1, _) = self.history[0], self.history[-1]
            window = t1 - t0
            if window > 0:
                measured = (c1 - c0) / (self.n * window)
                # Enskog's rate at the window's mean sqrt(T): the rate is proportional to sqrt(kT/m)
                root = np.mean([math.sqrt(h[2]) for h in self.history])
                enskog = enskog_rate(self.number_density, self.diameter, root ** 2)
        return dict(edges=hist["edges"], density=hist["density"], v=hist["v"], pdf=hist["pdf"], kt_over_m=kt,
                    measured_rate=measured, enskog_rate=enskog, window=window, phi=self.phi,
                    contact_value=contact_value(self.phi), number_density=self.number_density)
