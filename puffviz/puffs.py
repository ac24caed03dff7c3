"""One scene run as one puff, or as two (without and with collisions, same seed), advanced together.

The stepping shared by the movie (:mod:`puffviz.movie`) and the app (:mod:`puffviz.app`)::

    puffs = Puffs(scene, compare=True)      # or collisions=True/False/None (None: as the scene file says)
    puffs.advance(0.010)                     # every simulation to the same absolute time (s)
    view.update(puffs.snapshots())           # one snapshot per puff, in the order of puffs.labels

The caller decides when to observe (DESIGN.md style rule 7): nothing here knows of frames or plots.
"""

from __future__ import annotations

import time

LABEL_WITHOUT = "without collisions"
LABEL_WITH = "with collisions"


def puff_scenes(scene, collisions: bool | None = None, compare: bool = False) -> tuple:
    """(scenes, labels): the scene without and with collisions (``compare``), else once with ``collisions``
    (None: as the scene says). Same seed throughout, so compare shows the effect of collisions alone."""
    if compare:
        if collisions is not None:
            raise ValueError("compare shows both without and with collisions; leave out collisions")
        return [scene.with_changes(collisions=False), scene.with_changes(collisions=True)], [LABEL_WITHOUT, LABEL_WITH]
    on = scene.params.collisions if collisions is None else bool(collisions)
    return [scene.with_changes(collisions=on)], [LABEL_WITH if on else LABEL_WITHOUT]


def event_counts(sim) -> dict:
    """Events the engine has processed so far: {"collisions": binary collisions, "own_events": eddy changes and
    drag refreshes, or None where the engine does not count them (runs without collisions)}."""
    collider = getattr(sim, "_collider", None)
    if collider is None:
        return {"collisions": 0, "own_events": None}
    counters = collider.counter_dict()
    return {"collisions": counters["collisions"], "own_events": counters["own_events"]}


class Puffs:
    """The simulations of :func:`puff_scenes`, built at once and advanced together.

    ``scenes``, ``labels`` and ``sims`` are in viewport order (compare: without collisions first). ``advance_s``
    accumulates the wall time (s) spent in the engine's ``advance``.
    """

    def __init__(self, scene, collisions: bool | None = None, compare: bool = False):
        self.scene = scene
        self.compare = bool(compare)
        self.scenes, self.labels = puff_scenes(scene, collisions, compare)
        t0 = time.perf_counter()
        self.sims = [s.build() for s in self.scenes]
        self.build_s = time.perf_counter() - t0
        self.advance_s = 0.0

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

    def snapshots(self) -> list:
        return [sim.snapshot() for sim in self.sims]

    def statistics(self) -> list:
        return [sim.statistics() for sim in self.sims]

    def events(self) -> list:
        """:func:`event_counts` of each simulation."""
        return [event_counts(sim) for sim in self.sims]
