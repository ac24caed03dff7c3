"""Bench section ``gas``: the hard-sphere gas, collisions per second of wall time, beside a peer C code.

The scene ``hard-sphere-gas`` with 4,000 smooth elastic spheres (``tangential_restitution = -1``: no spin, as in
the peer) at volume fractions 0.05 and 0.10, no drag, no gravity, no turbulence: straight flights between
collisions, the textbook event-driven molecular dynamics problem. The engine's rate is collisions per second of wall
time, after a first stretch that compiles and relaxes the start lattice. The engine runs the gas on its free-flight
scheme (engine/flights.py, chosen by Params.collision_scheme = "auto"); in each repeat the general block scheme
("blocks") runs the first BLOCKS_SHARE of the same simulated time beside it, as the baseline.

The peer is Smallenburg's EDMD (https://github.com/FSmallenburg/EDMD, its ``Cell`` version: cell crossings as
events, an event calendar of linear lists and a small sorted tree; one thread). With ``--peer-edmd DIR`` (``DIR``:
that ``Cell`` folder of a checkout the user fetched; nothing of it is part of puffviz), the bench copies its three
source files into a temporary folder, sets the particle number, packing fraction, an FCC start and the run length
in the copy's settings (they are compile-time globals there), compiles it with the C compiler and the flags of its
own Makefile, runs it at the same N and volume fraction and times the process; the ratio of the two rates is
reported from the same bench run, the two interleaved repeat by repeat. A run of the peer to t = 1000 (in units of
the diameter and the thermal speed) makes 1.5 M collisions at 0.05 and 3.5 M at 0.10; the engine runs the same
simulated time (10 s here: 1 mm spheres at 0.1 m/s per velocity component).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ..scenes import load_scene
from .framework import BenchError, SectionResult, fmt_t, load_average, stats, table

N_GAS = 4000                     # 4 k^3 (an FCC lattice for the peer); --quick: 500 = 4 x 5^3
FRACTIONS = (0.05, 0.10)
PEER_TIME = 1000.0               # the peer's run length, in units of sigma / (kT/m)^(1/2)
TARGET_RATIO = 1.2               # the engine's rate against the peer's
BLOCKS_SHARE = 0.2               # the share of the run that the block scheme (the baseline) runs
PEER_SOURCES = ("mdCell.c", "mdCell.h", "mt19937ar.c")
PEER_FLAGS = ("-Ofast", "-funroll-loops", "-march=native")   # those of the peer's own Makefile


def gas_scene(n: int, phi: float):
    """The engine's gas: the shipped scene with n smooth spheres at volume fraction phi, statistics off."""
    return load_scene("hard-sphere-gas").with_changes(particles=n, volume_fraction=phi, tangential_restitution=-1.0,
                                                      sample_interval=1.0)


def reduced_time(scene) -> float:
    """One unit of the peer's time (diameter / thermal speed per component) in the scene's seconds."""
    return scene.species[0].diameter / scene.release.velocity_rms


def engine_rate(scene, warm_up: float, duration: float) -> dict:
    """Collisions per wall second over ``duration`` simulated seconds, after ``warm_up`` (compile, relax)."""
    sim = scene.build()
    sim.advance(warm_up)
    c0 = sim.counters["collisions"]
    t0 = time.perf_counter()
    sim.advance(warm_up + duration)
    wall = time.perf_counter() - t0
    c = sim.counters
    n_coll = c["collisions"] - c0
    return {"collisions": int(n_coll), "wall_s": wall, "rate": n_coll / wall, "counters": dict(c)}


def check_peer_folder(folder) -> Path:
    """The peer's ``Cell`` folder, or BenchError naming what is missing."""
    d = Path(folder)
    if not d.is_dir():
        raise BenchError(f"--peer-edmd {folder}: not a folder (give the Cell folder of an EDMD checkout)")
    missing = [f for f in PEER_SOURCES if not (d / f).is_file()]
    if missing:
        raise BenchError(f"--peer-edmd {folder}: {', '.join(missing)} not found there (give the Cell folder of an "
                         f"EDMD checkout, https://github.com/FSmallenburg/EDMD)")
    if shutil.which(os.environ.get("CC", "cc")) is None:
        raise BenchError("--peer-edmd: no C compiler (cc, or $CC) to build the peer")
    return d


def set_peer_setting(src: str, ctype: str, name: str, value: str) -> str:
    pattern = rf"^({ctype}\s+{name}\s*=\s*)[^;]*;"
    out, n = re.subn(pattern, rf"\g<1>{value};", src, count=1, flags=re.M)
    if n != 1:
        raise BenchError(f"--peer-edmd: the setting '{ctype} {name} = ...;' was not found in mdCell.c")
    return out


def build_peer(folder: Path, work: Path, n: int, phi: float, t_end: float) -> Path:
    """Compile a copy of the peer set for n spheres at packing fraction phi, run to t_end; the executable's path."""
    work.mkdir(parents=True, exist_ok=True)
    for f in PEER_SOURCES:
        shutil.copy(folder / f, work / f)
    src = (work / "mdCell.c").read_text()
    for ctype, name, value in (("double", "maxtime", repr(float(t_end))), ("int", "initialconfig", "1"),
                               ("double", "packfrac", repr(float(phi))), ("int", "N", str(int(n))),
                               ("double", "writeinterval", repr(float(t_end) / 10)),
                               ("int", "makesnapshots", "0")):
        src = set_peer_setting(src, ctype, name, value)
    (work / "mdCell.c").write_text(src)
    cc = os.environ.get("CC", "cc")
    proc = subprocess.run([cc, *PEER_FLAGS, "mdCell.c", "-o", "md", "-lm"], cwd=work, capture_output=True, text=True,
                          timeout=300)
    if proc.returncode != 0:
        raise BenchError(f"--peer-edmd: compiling the peer failed:\n{proc.stderr[-2000:]}")
    return work / "md"


def run_peer(exe: Path) -> dict:
    """One run of the peer: its collision count (its last report) and the process's wall time."""
    t0 = time.perf_counter()
    proc = subprocess.run([str(exe)], cwd=exe.parent, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    counts = re.findall(r"Collisions:\s*(\d+)", proc.stdout)
    if proc.returncode != 0 or not counts:
        raise BenchError(f"--peer-edmd: the peer's run failed (exit {proc.returncode}): {proc.stdout[-500:]}")
    n_coll = int(counts[-1])
    return {"collisions": n_coll, "wall_s": wall, "rate": n_coll / wall}


def section_gas(cfg) -> SectionResult:
    """The hard-sphere gas at 0.05 and 0.10: the engine's collisions per second, and the peer's beside it."""
    n = 500 if cfg.quick else N_GAS
    repeats = 1 if cfg.quick else 3
    peer_dir = check_peer_folder(cfg.peer_edmd) if cfg.peer_edmd else None
    load_before = load_average()
    rows, data = [], {"particles": n, "fractions": {}}
    work = Path(tempfile.mkdtemp(prefix="puffviz-bench-edmd-"))
    try:
        for phi in FRACTIONS:
            scene = gas_scene(n, phi)
            unit = reduced_time(scene)
            units = 20.0 if cfg.quick else PEER_TIME       # the same simulated time for both
            duration, warm_up = units * unit, 20 * unit
            exe = build_peer(peer_dir, work / f"phi{phi:g}", n, phi, units) if peer_dir else None
            eng, blocks, peer = [], [], []
            for r in range(repeats):
                e = engine_rate(scene, warm_up, duration)
                eng.append(e)
                cfg.log(f"  gas: phi {phi:g}, repeat {r + 1}/{repeats}: engine {e['collisions']:,} collisions in "
                        f"{e['wall_s']:.2f} s ({e['rate'] / 1e6:.3f} M/s, "
                        f"{e['counters']['cell_crossings'] / max(e['collisions'], 1):.1f} cell crossings a collision)")
                b = engine_rate(scene.with_changes(collision_scheme="blocks"), warm_up, duration * BLOCKS_SHARE)
                blocks.append(b)
                cfg.log(f"  gas: phi {phi:g}, repeat {r + 1}/{repeats}: engine with the block scheme "
                        f"{b['collisions']:,} collisions in {b['wall_s']:.2f} s ({b['rate'] / 1e6:.3f} M/s)")
                if exe is not None:
                    p = run_peer(exe)
                    peer.append(p)
                    cfg.log(f"  gas: phi {phi:g}, repeat {r + 1}/{repeats}: peer {p['collisions']:,} collisions in "
                            f"{p['wall_s']:.2f} s ({p['rate'] / 1e6:.3f} M/s)")
            er = stats([e["rate"] for e in eng])
            br = stats([b["rate"] for b in blocks])
            gain = stats(np.array([e["rate"] for e in eng]) / np.array([b["rate"] for b in blocks]))
            entry = {"engine_rate": er, "engine_runs": eng, "simulated_s": duration, "blocks_rate": br,
                     "blocks_runs": blocks, "free_flight_over_blocks": gain}
            row = [f"{phi:g}", f"{eng[0]['collisions']:,}", fmt_t(er, 1e6), fmt_t(br, 1e6), fmt_t(gain)]
            if peer:
                pr = stats([p["rate"] for p in peer])
                ratio = stats(np.array([e["rate"] for e in eng]) / np.array([p["rate"] for p in peer]))
                entry.update(peer_rate=pr, peer_runs=peer, ratio=ratio)
                met = "met" if ratio["median"] >= TARGET_RATIO else "not met"
                row += [f"{peer[0]['collisions']:,}", fmt_t(pr, 1e6), f"{fmt_t(ratio)} ({met})"]
            rows.append(row)
            data["fractions"][f"{phi:g}"] = entry
    finally:
        shutil.rmtree(work, ignore_errors=True)
    header = ["volume fraction", "engine collisions", "engine M collisions/s", "block scheme M collisions/s",
              "free flights / blocks"]
    if peer_dir:
        header += ["peer collisions", "peer M collisions/s", f"ratio engine/peer (target ≥ {TARGET_RATIO})"]
    import numba
    md = [f"{n:,} smooth elastic spheres in a periodic cube, straight flights, {numba.get_num_threads()} numba "
          f"thread(s) for the engine (the peer has one). The engine runs the gas on its free-flight scheme "
          f"(`collision_scheme = \"auto\"`: cells with crossing events); the general block scheme "
          f"(`collision_scheme = \"blocks\"`) runs the first {BLOCKS_SHARE:.0%} of the same time in each repeat, "
          f"as the baseline. Median (min..max) of {repeats} interleaved repeat(s). "
          f"Load average before: {load_before}, after: {load_average()}.", "", table(header, rows)]
    if peer_dir is None:
        md.append("\nNo peer run: pass `--peer-edmd DIR` (the `Cell` folder of a checkout of "
                  "https://github.com/FSmallenburg/EDMD, which needs a C compiler) to run EDMD at the same N and "
                  "volume fraction in this bench. The peer figures in the README's speed table come from such a run.")
    summary = []
    for phi, entry in data["fractions"].items():
        value = f"{fmt_t(entry['engine_rate'], 1e6)} M/s"
        if "ratio" in entry:
            value += f", ×{entry['ratio']['median']:.2f} EDMD's {entry['peer_rate']['median'] / 1e6:.3f} M/s"
        summary.append([f"hard-sphere gas, {n:,} spheres, φ = {phi}: collisions per second", value])
    return SectionResult("gas", "Hard-sphere gas: collisions per second", "\n".join(md), data=data, summary=summary)
