"""Bench section ``compile``: what a first start compiles, kernel by kernel, with and without collisions.

numba compiles each kernel the first time it is called with new argument types and keeps the machine code in its
on-disk cache (``NUMBA_CACHE_DIR``), so a user's first run pays for compilation and later runs load it. Here a fresh
process with an empty cache runs the copper scene once (cold), and a second fresh process with the cache it left
runs it again (a later start): what compiling adds to a first start is the difference of the two processes' wall
times. With collisions a first start compiles the event loop in a second process meanwhile (engine/ahead.py), so
the same cold start is also run in one process (PUFFVIZ_COMPILE_AHEAD=0), alternating which comes first: its wall
time is the baseline, and numba's compile events there give each kernel's own compile time (exclusive of the kernels
it calls, which compile inside it) with every kernel in one process. The list shows where a cold start goes, and
that a scene without collisions compiles no collision kernel. Every run prints a hash of its statistics, final
snapshot and collision log: compiled ahead or not, cold or warm, the run is the same.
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
import hashlib
import numpy as np
from engine import ahead
digest = hashlib.sha256()
for a in list(sim.statistics()) + list(sim.snapshot()[1:]) + [sim.collision_log()]:
    digest.update(np.ascontiguousarray(a).tobytes())
print("BENCH-JSON " + json.dumps({"import_s": t1 - t0, "build_s": t2 - t1, "advance_s": t3 - t2,
                                  "compile_s": sum(own.values()), "kernels": own, "compilations": count,
                                  "result_sha": digest.hexdigest()[:16], "ahead": ahead.jobs(),
                                  "collisions": sim.counters["collisions"], "logged": len(sim.collision_log())}))
"""


AHEAD = {"default": {"PUFFVIZ_COMPILE_AHEAD": "1"}, "one process": {"PUFFVIZ_COMPILE_AHEAD": "0"}}


def _fresh(changes: dict, t_end: float, cache: str, env: dict | None = None) -> dict:
    return run_script(SCRIPT, {"changes": changes, "t_end": t_end}, cache, env)


def _cold(changes: dict, t_end: float, env: dict, warm_too: bool) -> tuple:
    """A cold start in a fresh process with an empty cache, and (``warm_too``) a later start with the cache it
    left."""
    d = tempfile.mkdtemp(prefix="puffviz-bench-compile-")
    try:
        cold = _fresh(changes, t_end, d, env)
        warm = _fresh(changes, t_end, d, env) if warm_too else None
    finally:
        shutil.rmtree(d, ignore_errors=True)
    return cold, warm


def section_compile(cfg) -> SectionResult:
    """Cold (empty cache) and warm (filled cache) first runs of copper, with and without collisions; with collisions
    also the cold start in one process (no compile ahead), alternated with the default."""
    repeats = 1 if cfg.quick else 3
    changes_n = {"particles": 500} if cfg.quick else {"particles": 2000}
    t_end = 0.01
    md, data, summary = [], {}, []
    rows = []
    for coll in (False, True):
        changes = dict(changes_n, collisions=coll, record_collisions=coll)     # the log in the result's hash
        label = "with collisions" if coll else "without collisions"
        cold, warm, single = [], [], []
        for r in range(repeats):
            order = ("default", "one process") if r % 2 == 0 else ("one process", "default")
            for mode in (order if coll else ("default",)):
                cfg.log(f"  compile: copper {label}, fresh process, empty numba cache ({r + 1}/{repeats})"
                        + (f", {'compiled ahead' if mode == 'default' else 'in one process'}" if coll else ""))
                c, w = _cold(changes, t_end, AHEAD[mode], warm_too=mode == "default")
                if mode == "default":
                    cold.append(c)
                    warm.append(w)
                else:
                    single.append(c)
        # what compiling adds to a first start: the cold process less the later one (paired by repeat)
        added = stats([c["process_s"] - w["process_s"] for c, w in zip(cold, warm)])
        # the same measure in one process: its cold start less the later start of its repeat (the same cache
        # contents, so the same later start)
        one_added = stats([s["process_s"] - w["process_s"] for s, w in zip(single, warm)]) if single else None
        ps = stats([c["process_s"] for c in cold])
        ws = stats([w["process_s"] for w in warm])
        wc = stats([w["compile_s"] for w in warm])
        # the kernel table: every kernel compiled in one process (with collisions the default run's event loop and
        # the kernels it calls compile in its child, where this process's compile events do not see them)
        whole = single if coll else cold
        cs = stats([c["compile_s"] for c in whole])
        kernels = whole[0]["kernels"]
        collision_kernels = sorted(k for k in kernels if k.startswith(COLLISION_MODULES))
        # an engine kernel compiled for two signatures in one run is compiled twice: e.g. a counter that starts at a
        # literal 0 is typed Literal[int](0) first, and every kernel it is passed to is compiled for that too. It
        # must not happen: a compile ahead is safe only with one signature per kernel (engine/ahead.py)
        repeated = {k: n for k, n in whole[0]["compilations"].items() if n > 1 and k.startswith("engine.")}
        target = TARGET_COLD_S[coll]
        verdict = "met" if added["median"] <= target else "not met"
        one = stats([c["process_s"] for c in single]) if single else None
        rows.append([label, f"{fmt_t(added)} (target ≤ {target:g}: {verdict})"
                     + (f"; in one process {fmt_t(one_added)}" if one_added else ""), fmt_t(ps),
                     fmt_t(one) if one else "–", fmt_t(cs), fmt_t(ws), fmt_t(wc), f"{len(kernels)}",
                     f"{len(collision_kernels)}"])
        top = sorted(kernels.items(), key=lambda kv: -kv[1])
        md.append(f"\n**Kernels compiled, {label}** (own compile time in a cold run in one process, seconds; "
                  f"{len(kernels)} kernels, {sum(kernels.values()):.1f} s in all)\n")
        md.append(table(["kernel", "own compile s"], [[k, f"{v:.2f}"] for k, v in top]))
        md.append("\nEngine kernels compiled more than once (for several signatures): "
                  + (", ".join(f"{k} ({n}x)" for k, n in sorted(repeated.items())) or "none") + ".\n")
        shas = sorted({r["result_sha"] for r in cold + warm + single})
        if coll:
            ahead_s = [j["child_seconds"] for c in cold for j in c["ahead"] if j["child_seconds"] is not None]
            md.append(f"\nCompiled ahead: the event loop's child compiled for "
                      f"{fmt_t(stats(ahead_s)) if ahead_s else '–'} s (by its own clock); the cold process itself compiled {fmt_t(stats([c['compile_s'] for c in cold]))} s "
                      f"(numba's events), {len(cold[0]['kernels'])} kernels. One process against compiled ahead, "
                      f"whole cold process: {one['median'] / ps['median']:.2f}x.\n")
        md.append(f"\nResult hashes of every run ({label}): {', '.join(shas)}"
                  f"{' (all the same)' if len(shas) == 1 else ' (THEY DIFFER)'}.\n")
        data[label] = {"cold": cold, "warm": warm, "one_process": single, "compile": cs, "added": added,
                       "one_process_added": one_added,
                       "cold_process": ps, "one_process_cold": one, "warm_process": ws,
                       "collision_kernels": collision_kernels, "compiled_more_than_once": repeated,
                       "result_shas": shas, "target_s": target}
        summary.append([f"copper {label}: compile on a first start, empty numba cache (s)",
                        f"{fmt_t(added)} (first start less a later one)"
                        + (f"; in one process {fmt_t(one_added)}" if one_added else "")
                        + f"; a later start {fmt_t(ws)} s in all"])
    head = (f"Fresh processes running copper ({changes_n['particles']:,} particles, to t = {t_end} s: the kernels "
            f"of a full run, little simulation), {repeats} repeat(s), median (min..max). Compile on a first start: "
            f"the cold process's wall time less the later start's (the target's measure). Compile events: the sum "
            f"of numba's compile events in one process (with collisions: the run without the compile ahead).\n\n")
    head += table(["run", "compile on a first start, s", "whole process s, empty cache",
                   "the same in one process (no compile ahead)", "compile events s, one process",
                   "whole process s, cache filled", "compile s, cache filled", "kernels compiled",
                   "of them collision kernels"], rows)
    if cfg.quick:
        head += "\n\n**--quick: one repeat, a small puff.**"
    return SectionResult("compile", "Compilation on a first start, kernel by kernel", head + "\n" + "\n".join(md),
                         data=data, summary=summary)
