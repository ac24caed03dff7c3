"""Running a scene for its statistics: what ``puffviz run``, ``puffviz figures`` and the calibration share.

:func:`run_scene` runs a scene from its release to ``Scene.end_time()`` (the puff past its last station and that
station's R11 lag window full) behind a progress bar, and returns its :class:`~puffviz.analysis.results.RunResults`
with the wall and CPU time. :class:`Displacement` is the writer (see :mod:`puffviz.observe`) that counts <X²> from
each particle's lateral position at a later instant instead of the release: how the Snyder & Lumley points count.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..observe import Puffs, Writer, observe
from .results import RunResults, from_simulation

CHUNK = 0.010   # s of simulated time between progress-bar updates


def chunk_times(end: float, chunk: float = CHUNK) -> list:
    """chunk, 2 chunk, ... up to and including ``end`` (s)."""
    n = max(1, math.ceil(end / chunk - 1e-9))
    return [min(end, i * chunk) for i in range(1, n + 1)]


def run_scene(scene, label: str | None = None, stream=None, progress: bool = True) -> RunResults:
    """Build ``scene`` and run it to ``scene.end_time()``; RunResults whose wall and CPU times include the build
    (and numba's compilation when its cache is cold)."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    puffs = Puffs(scene)
    observe(puffs, chunk_times(scene.end_time()), label=label or scene.name, stream=stream, progress=progress)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return from_simulation(puffs.sims[0], scene, wall_time=wall, cpu_time_s=cpu)


class Displacement(Writer):
    """<X²>(t) counted from each particle's lateral position at a reference observation.

    The reference is the first observation, or with ``start_y_over_m`` the first at which the particles' mean height
    has reached that y/M (before it nothing is recorded). ``puff``: which puff of the observation (compare mode has
    two); ``species`` (an index) restricts it to one species.

    After the run: ``time`` (K,) s, ``x2`` (K,) m², the mean over particles and both lateral components of the
    squared displacement (0 at the reference), and ``variance`` (K,) m⁴, the variance over particles of each
    particle's own squared displacement (mean of its two components): var / N is the statistical error of ``x2`` for
    independent particles.
    """

    def __init__(self, species: int | None = None, puff: int = 0, start_y_over_m: float | None = None):
        self.species, self.puff, self.start_y_over_m = species, puff, start_y_over_m
        self.reference = None
        self.times, self._x2, self._var = [], [], []

    def write(self, observation) -> None:
        snap = observation.snapshots()[self.puff]
        position = np.asarray(snap.position)
        if self.species is not None:
            position = position[np.asarray(snap.species) == self.species]
        if len(position) == 0:
            return
        if self.reference is None:
            grid_mesh = observation.sims[self.puff].params.grid_mesh
            if self.start_y_over_m is not None and position[:, 1].mean() / grid_mesh < self.start_y_over_m:
                return
            self.reference = position[:, ::2].copy()
        d = position[:, ::2] - self.reference
        q = np.mean(d * d, axis=1)
        self.times.append(observation.time)
        self._x2.append(q.mean())
        self._var.append(q.var())

    @property
    def time(self) -> np.ndarray:
        return np.array(self.times)

    @property
    def x2(self) -> np.ndarray:
        return np.array(self._x2)

    @property
    def variance(self) -> np.ndarray:
        return np.array(self._var)


def dispersion_from(scene, t0: float, taus, label: str | None = None, stream=None, progress: bool = True):
    """<X²> (m²) at ``t0 + taus`` (taus >= 0 increasing, s) counted from each particle's position at ``t0`` (s).

    ``scene`` is run from its release (the same seed gives the same trajectories as any other run of it).
    """
    return displacement_from(scene, t0, taus, label=label, stream=stream, progress=progress).x2[1:]


def displacement_from(scene, t0: float, taus, species: int | None = None, label: str | None = None, stream=None,
                      progress: bool = True) -> Displacement:
    """The :class:`Displacement` of ``scene`` observed at ``t0`` (its reference) and then at ``t0 + taus``."""
    writer = Displacement(species)
    times = [float(t0)] + [float(t0) + float(tau) for tau in np.asarray(taus, float)]
    observe(Puffs(scene), times, [writer], label=label or f"{scene.name} from t = {t0 * 1e3:.0f} ms",
            stream=stream, progress=progress)
    return writer
