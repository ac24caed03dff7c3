"""Bench section ``compile``: what a first start compiles, kernel by kernel, with and without collisions.

numba compiles each kernel the first time it is called with new argument types and keeps the machine code in its
on-disk cache (``NUMBA_CACHE_DIR``), so a user's first run pays for compilation and later runs load it. Here a fresh
process with an empty cache runs the copper scene once (cold), and a second fresh process with the cache it left
runs it again (warm start). numba's compile events give each kernel's own compile time (exclusive of the kernels it
calls, which compile inside it); the list shows where a cold start goes, and that a scene without collisions
compiles no collision kernel.
"""

from __future__ import annotations

import shutil
import tempfile

from .framework import SectionResult, fmt_t, run_script, stats, table

TARGET_COLD_S = {False: 10.0, True: 20.0}      # first run's compile time, without and with collisions
COLLISION_MODULES = ("engine.collisions", "engine.contact", "engine.calendar", "engine.stepped")

SCRIPT = r"""
import json, sys, time
t0 = time.perf_counter()
from numba.core import event
rec = event.RecordingListener()
event.register("numba:compile", rec)
from puffviz.scenes import load_scene
t1 = time.perf_counter()
cfg = json.loads(sys.argv[1])
scene = load_scene("copper").with_changes(**cfg["changes"])
sim = scene.build()
t2 = time.perf_counter()
sim.advance(cfg["t_end"])
sim.statistics(); sim.snapshot(); sim.counters
t3 = time.perf_counter()
stack, own, count = [], {}, {}
for ts, ev in rec.buffer:
    f = ev.data["dispatcher"].py_func
    name = f.__module__ + "." + f.__qualname__
    if ev.is_start:
        stack.append([name, ts, 0.0])
    else:
        nm, start, inner = stack.pop()
        own[nm] = own.get(nm, 0.0) + (ts - start) - inner
        count[nm] = count.get(nm, 0) + 1
        if stack:
            stack[-1][2] += ts - start
print("BENCH-JSON " + json.dumps({"import_s": t1 - t0, "build_s": t2 - t1, "advance_s": t3 - t2,
                                  "compile_s": sum(own.values()), "kernels": own, "compilations": count}))
"""


def _fresh(changes: dict, t_end: float, cache: str) -> dict:
    return run_script(SCRIPT, {"changes": changes, "t_end": t_end}, cache)


def section_compile(cfg) -> SectionResult:
    """Cold (empty cache) and warm (filled cache) first runs of copper, with and without collisions."""
    repeats = 1 if cfg.quick else 2
    changes_n = {"particles": 500} if cfg.quick else {"particles": 2000}
    t_end = 0.01
    md, data, summary = [], {}, []
    rows = []
    for coll in (False, True):
        changes = dict(changes_n, collisions=coll)
        label = "with collisions" if coll else "without collisions"
        cold, warm = [], []
        for r in range(repeats):
            d = tempfile.mkdtemp(prefix="puffviz-bench-compile-")
            try:
                cfg.log(f"  compile: copper {label}, fresh process, empty numba cache ({r + 1}/{repeats})")
                cold.append(_fresh(changes, t_end, d))
                warm.append(_fresh(changes, t_end, d))
            finally:
                shutil.rmtree(d, ignore_errors=True)
        cs = stats([c["compile_s"] for c in cold])
        ps = stats([c["process_s"] for c in cold])
        ws = stats([w["process_s"] for w in warm])
        wc = stats([w["compile_s"] for w in warm])
        kernels = cold[0]["kernels"]
        collision_kernels = sorted(k for k in kernels if k.startswith(COLLISION_MODULES))
        # an engine kernel compiled for two signatures in one run is compiled twice: e.g. a counter that starts at a
        # literal 0 is typed Literal[int](0) first, and every kernel it is passed to is compiled for that too
        repeated = {k: n for k, n in cold[0]["compilations"].items() if n > 1 and k.startswith("engine.")}
        target = TARGET_COLD_S[coll]
        verdict = "met" if cs["median"] <= target else "not met"
        rows.append([label, f"{fmt_t(cs)} (target ≤ {target:g}: {verdict})", fmt_t(ps), fmt_t(ws), fmt_t(wc),
                     f"{len(kernels)}", f"{len(collision_kernels)}"])
        top = sorted(kernels.items(), key=lambda kv: -kv[1])
        md.append(f"\n**Kernels compiled, {label}** (own compile time of the first cold run, seconds; "
                  f"{len(kernels)} kernels, {sum(kernels.values()):.1f} s in all)\n")
        md.append(table(["kernel", "own compile s"], [[k, f"{v:.2f}"] for k, v in top]))
        md.append("\nEngine kernels compiled more than once (for several signatures): "
                  + (", ".join(f"{k} ({n}x)" for k, n in sorted(repeated.items())) or "none") + ".\n")
        data[label] = {"cold": cold, "warm": warm, "compile": cs, "cold_process": ps, "warm_process": ws,
                       "collision_kernels": collision_kernels, "compiled_more_than_once": repeated,
                       "target_s": target}
        summary.append([f"copper {label}: compile on a first start, empty numba cache (s)",
                        f"{fmt_t(cs)}; a later start {fmt_t(ws)} s in all"])
    head = (f"Fresh processes running copper ({changes_n['particles']:,} particles, to t = {t_end} s: the kernels "
            f"of a full run, little simulation), {repeats} repeat(s), median (min..max). Compile time is the sum of "
            f"numba's compile events; a warm start is a second fresh process with the cache the first left.\n\n")
    head += table(["run", "compile s, empty cache", "whole process s, empty cache", "whole process s, cache filled",
                   "compile s, cache filled", "kernels compiled", "of them collision kernels"], rows)
    if cfg.quick:
        head += "\n\n**--quick: one repeat, a small puff.**"
    return SectionResult("compile", "Compilation on a first start, kernel by kernel", head + "\n" + "\n".join(md),
                         data=data, summary=summary)
