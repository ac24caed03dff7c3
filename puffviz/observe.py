"""Running a scene and watching it: one puff or two advanced together, and the one observation loop.

Every front end runs a scene the same way::

    puffs = Puffs(scene, compare=True)          # the Simulation(s): compare = without and with collisions, one seed
    observe(puffs, times, writers)              # at each time t: advance every puff to t, then give one
                                                # Observation (t, the simulations, their snapshots) to each writer
    # observe() closes the writers at the end: a movie encodes its last frame, an export writes its .pvd

The engine knows nothing of observation (it advances to the times it is given, and its statistics do not depend on
how often it is stopped), so the caller chooses the times: equal steps of simulated time for a movie or an export,
10 ms chunks for a progress bar, a frame budget for the app. The writers are:

- :class:`puffviz.render.movie.FrameWriter`: a 3-D picture per observation, into an mp4 or gif;
- :class:`puffviz.render.export.VtkWriter`: the particles as VTK PolyData, one file per observation;
- :class:`puffviz.analysis.run.Displacement`: <X²> counted from the positions at the first observation;
- :class:`puffviz.analysis.calibration.Trajectories`: lateral positions and velocities over time;
- the app's worker (:mod:`puffviz.app.worker`) observes one time per frame with its own frame builder.

The engine's own statistics (``Simulation.statistics()``, sampled on the fixed grid ``Params.sample_interval``) need
no writer: they are complete whatever the observation times.
"""

from __future__ import annotations

import collections
import multiprocessing
import time
from typing import Iterable

from .progress import advance_to, bar

LABEL_WITHOUT = "without collisions"
LABEL_WITH = "with collisions"

# what compare can put side by side: the scene without collisions, with collisions and independent eddies (the
# paper's), with collisions and coherent eddies (engine.Params.eddy_model)
COMPARE_SETS = ("no-collisions", "independent", "coherent")
DEFAULT_COMPARE = ("no-collisions", "independent")
_SET_CHANGES = {"no-collisions": dict(collisions=False), "independent": dict(collisions=True, eddy_model="independent"),
                "coherent": dict(collisions=True, eddy_model="coherent")}


def compare_pair(value) -> tuple | None:
    """The two sets of a compare value: False / None: no compare; True: the default pair (no-collisions,
    independent); "a,b" or (a, b): two different names of COMPARE_SETS, left then right. ValueError otherwise."""
    if value is None or value is False:
        return None
    if value is True:
        return DEFAULT_COMPARE
    items = [v.strip() for v in value.split(",")] if isinstance(value, str) else list(value) \
        if isinstance(value, (tuple, list)) else None
    if items is None or len(items) != 2 or not all(isinstance(v, str) and v in COMPARE_SETS for v in items) \
            or items[0] == items[1]:
        raise ValueError(f"compare = {value!r}: must be two different sets of {', '.join(COMPARE_SETS)} "
                         f"(e.g. 'no-collisions,coherent')")
    return tuple(items)


def compare_labels(pair) -> list:
    """The viewport labels of a compare pair ("with collisions" alone when no coherent set is beside it)."""
    return [LABEL_WITHOUT if name == "no-collisions" else
            (LABEL_WITH if "coherent" not in pair else f"{LABEL_WITH}, {name} eddies") for name in pair]


def puff_scenes(scene, collisions: bool | None = None, compare=False) -> tuple:
    """(scenes, labels): the two sets of ``compare`` side by side (True: without and with collisions; a pair of
    COMPARE_SETS, see :func:`compare_pair`), else the scene once with ``collisions`` (None: as the scene says).
    Same seed throughout, so compare shows the effect of what differs alone."""
    pair = compare_pair(compare)
    if pair is not None:
        if collisions is not None:
            raise ValueError("compare shows both without and with collisions; leave out collisions")
        return [scene.with_changes(**_SET_CHANGES[name]) for name in pair], compare_labels(pair)
    on = scene.params.collisions if collisions is None else bool(collisions)
    return [scene.with_changes(collisions=on)], [LABEL_WITH if on else LABEL_WITHOUT]


class Observation:
    """What a writer gets: the puffs at ``time`` (s). ``snapshots()`` are taken once, on first use, and shared."""

    def __init__(self, puffs: "Puffs", time_s: float):
        self.puffs = puffs
        self.time = time_s
        self._snapshots = None

    @property
    def sims(self) -> list:
        return self.puffs.sims

    def snapshots(self) -> list:
        """One ``engine.Snapshot`` per puff, in the order of ``puffs.labels``."""
        if self._snapshots is None:
            t0 = time.perf_counter()
            self._snapshots = [sim.snapshot() for sim in self.puffs.sims]
            self.puffs.snapshot_s += time.perf_counter() - t0
        return self._snapshots


class Writer:
    """What :func:`observe` calls: ``write(observation)`` at each time, then ``close()`` once at the end, or
    ``abort()`` instead when the loop failed (free what is held, finish nothing)."""

    def write(self, observation: Observation) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def abort(self) -> None:
        pass


class Puffs:
    """The simulations of :func:`puff_scenes`, built at once and advanced together.

    ``scenes``, ``labels`` and ``sims`` are in viewport order (compare: without collisions first). Wall time (s)
    is kept per part: ``build_s`` (building, which includes numba's compilation when its cache is cold),
    ``advance_s`` (the engine's ``advance``) and ``snapshot_s``.
    """

    def __init__(self, scene, collisions: bool | None = None, compare=False):
        self.scene = scene
        self.pair = compare_pair(compare)
        self.compare = self.pair is not None
        self.scenes, self.labels = puff_scenes(scene, collisions, compare)
        t0 = time.perf_counter()
        self.sims = [s.build() for s in self.scenes]
        self.build_s = time.perf_counter() - t0
        self.advance_s = 0.0
        self.snapshot_s = 0.0

    @property
    def time(self) -> float:
        return self.sims[0].time

    def advance(self, t_end: float) -> "Puffs":
        """Every simulation to the absolute time ``t_end`` (s)."""
        t0 = time.perf_counter()
        for sim in self.sims:
            sim.advance(float(t_end))
        self.advance_s += time.perf_counter() - t0
        return self

    def observe(self, t: float, writers: Iterable[Writer] = ()) -> Observation:
        """Advance to ``t`` (s; no-op at the current time) and give the Observation to each writer in turn."""
        if t != self.time:
            self.advance(t)
        observation = Observation(self, float(t))
        for w in writers:
            w.write(observation)
        return observation

    def statistics(self) -> list:
        return [sim.statistics() for sim in self.sims]

    def events(self) -> list:
        """Events each simulation has processed so far: {"collisions": binary collisions, "own_events": eddy
        changes and drag refreshes} (from ``Simulation.counters``)."""
        return [{"collisions": sim.counters["collisions"], "own_events": sim.counters["own_events"]}
                for sim in self.sims]


PictureSnapshot = collections.namedtuple("PictureSnapshot", "time position velocity collision_count species")
PictureSnapshot.__doc__ = """What a picture needs of an ``engine.Snapshot`` (the same names, units and shapes)."""


def _simulate_ahead(scene, collisions, compare, times, conn) -> None:
    """The child of :class:`AheadPuffs`: build the puffs, then for each time advance and send their snapshots."""
    try:
        puffs = Puffs(scene, collisions=collisions, compare=compare)
        conn.send(("labels", puffs.labels))
        for t in times:
            puffs.advance(float(t))
            t0 = time.perf_counter()
            snaps = [sim.snapshot() for sim in puffs.sims]
            puffs.snapshot_s += time.perf_counter() - t0
            conn.send(("snapshots", float(t), [PictureSnapshot(s.time, s.position, s.velocity, s.collision_count,
                                                               s.species) for s in snaps]))
        conn.send(("done", puffs.build_s, puffs.advance_s, puffs.snapshot_s))
    except BaseException as err:  # noqa: BLE001 - the parent reports it
        conn.send(("error", f"{type(err).__name__}: {err}"))
    finally:
        conn.close()


class AheadPuffs:
    """:class:`Puffs` simulated ahead in a child process, for observers that know their times beforehand (a movie).

    The child advances the puffs to each of ``times`` in turn and sends their snapshots through a pipe while the
    parent draws the previous ones, so the simulation and the drawing run on two cores at once (a simulation in a
    thread of the same process would hold the GIL while it advances). Observations give ``snapshots()`` only
    (:class:`PictureSnapshot`: no simulation objects cross the process boundary). ``build_s``, ``advance_s`` and
    ``snapshot_s`` are the child's, known once the last time was observed; :meth:`close` ends the child.
    """

    def __init__(self, scene, times, collisions: bool | None = None, compare=False):
        self.scene = scene
        self.pair = compare_pair(compare)
        self.compare = self.pair is not None
        compare = self.pair or False
        self.times = [float(t) for t in times]
        self.scenes, self.labels = puff_scenes(scene, collisions, compare)
        self.build_s = self.advance_s = self.snapshot_s = 0.0
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_simulate_ahead, args=(scene, collisions, compare, self.times, child),
                                 name="puffviz-simulate-ahead", daemon=True)
        self._proc.start()
        child.close()
        self._next = 0
        self.time = 0.0

    def _receive(self):
        try:
            msg = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"the simulating process ended unexpectedly (exit status {self._proc.exitcode})") \
                from None
        if msg[0] == "error":
            raise RuntimeError(f"the simulation failed: {msg[1]}")
        return msg

    def observe(self, t: float, writers: Iterable[Writer] = ()) -> Observation:
        if self._next >= len(self.times) or abs(float(t) - self.times[self._next]) > 1e-12 * max(1.0, abs(t)):
            raise ValueError(f"AheadPuffs: observed at t = {t!r}, but the next time it simulated is "
                             f"{self.times[self._next] if self._next < len(self.times) else 'none'}")
        msg = self._receive()
        if msg[0] == "labels":
            msg = self._receive()
        _, t_sim, snaps = msg
        self._next += 1
        self.time = t_sim
        observation = Observation(self, t_sim)
        observation._snapshots = snaps
        for w in writers:
            w.write(observation)
        if self._next == len(self.times):
            _, self.build_s, self.advance_s, self.snapshot_s = self._receive()
        return observation

    @property
    def sims(self) -> list:
        raise AttributeError("AheadPuffs simulates in another process: use the observations' snapshots()")

    def close(self) -> None:
        self._conn.close()
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5)


def observe(puffs: Puffs, times, writers: Iterable[Writer] = (), *, label: str | None = None,
            count: bool = False, stream=None, progress: bool = True, stop=None) -> Puffs:
    """Observe ``puffs`` at each of ``times`` (s, increasing) with every writer, then close the writers.

    A progress bar (label ``label``, on ``stream``) counts simulated seconds, or observations if ``count``; it needs
    a sized ``times`` (a generator of times runs without one). ``stop(observation)`` true ends the loop early.
    When the loop fails the writers are aborted instead of closed, and the error goes on to the caller.
    """
    writers = list(writers)
    sized = hasattr(times, "__len__") and len(times) > 0
    total = (len(times) if count else float(times[-1])) if sized else 0.0
    show = progress and sized and total > 0
    try:
        with bar(total if show else 1.0, label=label or puffs.scene.name, unit="" if count else "s",
                 stream=stream, enabled=show) as b:
            for k, t in enumerate(times):
                observation = puffs.observe(t, writers)
                advance_to(b, k + 1 if count else float(t))
                if stop is not None and stop(observation):
                    break
    except BaseException:
        for w in writers:
            try:
                w.abort()
            except Exception:   # the loop's error matters, not a writer's complaint about it
                pass
        raise
    for w in writers:
        w.close()
    return puffs
