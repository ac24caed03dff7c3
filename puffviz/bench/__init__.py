"""``puffviz bench``: the speed and work-precision report, written to a folder.

    puffviz bench [--out DIR] [--quick] [--sections copper,drag-refresh]

writes ``report.md`` (every section in full, with its PNG plots: the measurement log), ``summary.md`` (one table of
the headline numbers, the source of the README's speed table) and ``results.json`` (the raw numbers).

    framework.py      Config, SectionResult, repeated timings (median and spread), tables, the report
    copper.py         copper without collisions: cold start and warm run, where the time goes
    drag_refresh.py   the error of holding the drag factor fixed against solve_ivp, and its cost
    movie.py          frames per second of ``puffviz movie``, and the share of time simulating
    compile.py        a first start's compilation, kernel by kernel (empty numba cache, then filled)
    gas.py            the hard-sphere gas: collisions per second, beside the C code EDMD (--peer-edmd DIR)
    collisions.py     copper with collisions: cold and warm, events per second
    collision_accuracy.py  the stepped collision detection against the exact engine: error against wall time
    neighbours.py     the engine's neighbour search against cKDTree and freud
    scaling.py        time per simulated second from 10^3 to 10^6 particles
    totals.py         what sets the collision total (volume fraction, turbulence, seed); the paper's totals tested
    sweep.py          the same sweep on 1 and 2 local Dask workers
    app.py            the app in Chromium (browser.py drives it): view rate, first start, pace, latency, plot lag
    soak.py           the app for 30 minutes in three tabs, and ten clean stops

A new measurement is a new module with one ``section_NAME(cfg) -> SectionResult`` and a line in :data:`SECTIONS`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from .app import section_app
from .collision_accuracy import section_collision_accuracy
from .collisions import section_collisions
from .copper import section_copper
from .drag_refresh import section_drag_refresh
from .compile import section_compile
from .gas import section_gas
from .framework import BenchError, Config, SectionResult, write_report
from .movie import section_movie
from .eddies import section_coherent, section_eddies
from .neighbours import section_neighbours
from .scaling import section_scaling
from .soak import section_soak
from .sweep import section_sweep
from .totals import section_paper_totals, section_totals

SECTIONS: dict[str, tuple[str, Callable[[Config], SectionResult]]] = {
    "copper": ("the copper scene without collisions: cold and warm wall time", section_copper),
    "drag-refresh": ("drag refresh interval: error against solve_ivp and cost", section_drag_refresh),
    "movie": ("puffviz movie: frames per second at 1280x720, share of time simulating", section_movie),
    "compile": ("a first start's compilation, kernel by kernel, with and without collisions", section_compile),
    "gas": ("hard-sphere gas at 0.05 and 0.10: collisions per second, beside EDMD with --peer-edmd DIR", section_gas),
    "collisions": ("the copper scene with collisions: cold and warm, events per second", section_collisions),
    "collision-accuracy": ("stepped collision detection against the exact engine: error against wall time",
                           section_collision_accuracy),
    "neighbours": ("neighbour search: the engine's cell grid against cKDTree and freud", section_neighbours),
    "scaling": ("time per simulated second from 10^3 to 10^6 particles", section_scaling),
    "totals": ("what sets the copper collision total: volume fraction, turbulence, seed", section_totals),
    "eddies": ("copper with collisions: independent against coherent eddies, wall time and events", section_eddies),
    "coherent": ("the four particles with independent and coherent eddies: totals, <X²>, <u_p²>, R11, Fig. 2",
                 section_coherent),
    "paper-totals": ("the paper's collision totals: stepped detection, release geometry, first eddies, counting",
                     section_paper_totals),
    "sweep": ("the same sweep on 1 and 2 local Dask workers: speed-up, overhead per run", section_sweep),
    "app": ("the app in Chromium: view updates per second, first frame, control latency, plot lag", section_app),
    "soak": ("the app for 30 minutes in three tabs: memory, errors, workers stopping, clean SIGTERM", section_soak),
}


def run_bench(out, quick: bool = False, sections=None, log=print, peer_edmd=None) -> dict:
    """Run the chosen sections (default: all) and write the report into the folder ``out``.

    Returns {section key: SectionResult}. BenchError for an unknown section, before anything runs.
    """
    out = Path(out)
    keys = list(SECTIONS) if sections is None else list(sections)
    unknown = [k for k in keys if k not in SECTIONS]
    if unknown or not keys:
        raise BenchError(f"unknown section(s) {unknown or keys}; known: {','.join(SECTIONS)}")
    out.mkdir(parents=True, exist_ok=True)
    cfg = Config(out=out, quick=quick, log=log, peer_edmd=None if peer_edmd is None else Path(peer_edmd))
    results = {}
    t0 = time.perf_counter()
    for k in keys:
        log(f"bench: {k} — {SECTIONS[k][0]}")
        ts = time.perf_counter()
        results[k] = SECTIONS[k][1](cfg)
        results[k].data["section_wall_s"] = time.perf_counter() - ts
    write_report(out, results, quick, time.perf_counter() - t0)
    log(f"bench: wrote {out / 'report.md'}, {out / 'summary.md'}, {out / 'results.json'} and "
        f"{', '.join(f for k in keys for f in results[k].figures)}")
    return results
