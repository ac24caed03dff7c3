"""The bench's framework: what every section of ``puffviz bench`` is given and returns, and the report they make.

A section is a function ``section(cfg: Config) -> SectionResult`` in its own module of this package, registered in
:data:`puffviz.bench.SECTIONS`. It returns markdown (tables, notes), figure files it wrote under ``cfg.out``, raw
numbers (for ``results.json``) and the rows it contributes to the speed summary. :func:`write_report` puts them
together as ``report.md`` (every section in full: the measurement log), ``summary.md`` (one table, the rows the
sections chose: the source of the README's speed table) and ``results.json``.

Timings on a shared machine are noisy: every timed quantity is repeated and reported as the median with its spread
(min..max), and every comparison is a ratio against a baseline measured in the same run (paired repeat by repeat,
variants interleaved so that a slow spell hits all of them alike). The machine's load average is recorded with the
report.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..files import write_text

SNYDER_LUMLEY = ("hollow-glass", "corn-pollen", "glass", "copper")


class BenchError(ValueError):
    """A bench request that cannot run (an unknown section); the message names it."""


@dataclasses.dataclass
class Config:
    """What a bench run may spend: ``quick`` shrinks every section (for the test suite)."""
    out: Path
    quick: bool = False
    log: Callable[[str], None] = print
    peer_edmd: Path | None = None                   # the Cell folder of an EDMD checkout (section gas)


@dataclasses.dataclass
class SectionResult:
    key: str
    title: str
    markdown: str                                   # the section's body (tables, notes), without its title
    figures: list = dataclasses.field(default_factory=list)   # file names under cfg.out
    data: dict = dataclasses.field(default_factory=dict)      # raw numbers for results.json
    summary: list = dataclasses.field(default_factory=list)   # [quantity, value] rows for summary.md


def stats(values) -> dict:
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "n": int(v.size),
            "values": [float(x) for x in v]}


def median_interval(values, confidence: float = 0.95) -> tuple:
    """A distribution-free confidence interval for the median of ``values`` (independent draws): the order statistics
    x_(k) and x_(n+1-k) with the largest k for which a Binomial(n, 1/2) count falls below k with probability at most
    (1 - confidence)/2, so the interval holds the median with at least that probability whatever the distribution.
    (nan, nan) where n is too small for any such k (n < 6 at 95 %)."""
    from scipy.stats import binom

    v = np.sort(np.asarray(values, float))
    n = v.size
    # the smallest k with P(count <= k) >= (1 - confidence)/2, so P(count <= k - 1) is below it
    k = int(binom.ppf((1.0 - confidence) / 2.0, n, 0.5)) if n else 0
    if k < 1:
        return math.nan, math.nan
    return float(v[k - 1]), float(v[n - k])


def fmt_t(s: dict, unit: float = 1.0, digits: int = 3) -> str:
    """'median (min..max)' of a _stats dict, in seconds / unit."""
    f = lambda x: f"{x / unit:.{digits}g}"
    if s["n"] == 1:
        return f(s["median"])
    return f"{f(s['median'])} ({f(s['min'])}..{f(s['max'])})"


def table(header, rows) -> str:
    """A markdown table; a '|' inside a cell (as in |Δx|) is escaped so that it does not split the cell."""
    cell = lambda c: str(c).replace("|", "\\|")
    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(map(cell, row)) + " |" for row in rows]
    return "\n".join(lines)


def git_commit() -> str:
    """The checkout's commit (and whether engine/ has uncommitted changes), or "unknown" outside a checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=10)
        if out.returncode != 0:
            return "unknown (not a git checkout)"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "engine"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + (" (engine/ has uncommitted changes)" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> dict:
    import numba
    import scipy
    return {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(),
        "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
        "scipy": scipy.__version__, "commit": git_commit(),
    }


def load_average() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


COLD_SCRIPT = r"""
import json, sys, time
t0 = time.perf_counter()
from puffviz.scenes import load_scene
import numba
t1 = time.perf_counter()
cfg = json.loads(sys.argv[1])
scene = load_scene(cfg["scene"]).with_changes(**cfg["changes"])
t2 = time.perf_counter()
sim = scene.build()
t3 = time.perf_counter()
sim.advance(scene.end_time())
t4 = time.perf_counter()
print("BENCH-JSON " + json.dumps({"import_s": t1 - t0, "scene_s": t2 - t1, "build_s": t3 - t2,
                                  "advance_s": t4 - t3, "eddies": sim.counters["eddies"],
                                  "samples": len(sim.statistics().time), "threads": numba.get_num_threads(),
                                  "threading_layer": numba.threading_layer()}))
"""


def run_script(script: str, payload: dict, cache_dir: str | None, extra_env: dict | None = None) -> dict:
    """Run ``script`` (Python source that prints one "BENCH-JSON {...}" line) in a fresh process with ``payload``
    as its JSON argument; ``cache_dir`` set = NUMBA_CACHE_DIR there (empty = cold). Its dict, plus process_s."""
    env = dict(os.environ)
    env.update(extra_env or {})
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", script, json.dumps(payload)], env=env, capture_output=True,
                          text=True, timeout=1800)
    total = time.perf_counter() - t0
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH-JSON ")]
    if proc.returncode != 0 or not line:
        raise BenchError(f"bench subprocess failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    result = json.loads(line[-1][len("BENCH-JSON "):])
    result["process_s"] = total
    return result


def subprocess_run(scene: str, changes: dict, cache_dir: str | None, extra_env: dict | None = None) -> dict:
    """One run of the scene in a fresh Python process; ``cache_dir`` set = NUMBA_CACHE_DIR there (empty = cold)."""
    return run_script(COLD_SCRIPT, {"scene": scene, "changes": changes}, cache_dir, extra_env)



def timed_run(scene, t_end=None):
    """(Simulation, build s, advance s) of one in-process run of ``scene`` to ``t_end`` (default: its end time)."""
    t0 = time.perf_counter()
    sim = scene.build()
    t1 = time.perf_counter()
    sim.advance(scene.end_time() if t_end is None else t_end)
    return sim, t1 - t0, time.perf_counter() - t1


def write_report(out: Path, results: dict, quick: bool, total_s: float) -> None:
    """``report.md``, ``summary.md`` and ``results.json`` of the sections in ``results`` ({key: SectionResult})."""
    info = machine()
    where = (f"{info['date']}, commit {info['commit']}; {info['platform']}, {info['cpu_count']} CPU(s), "
             f"{info['numba_threads']} numba thread(s); Python {info['python']}, numpy {info['numpy']}, "
             f"numba {info['numba']}, scipy {info['scipy']}.")
    lines = [f"# puffviz bench{' (--quick)' if quick else ''}", "", f"{where} Bench wall time {total_s:.0f} s.", ""]
    for r in results.values():
        lines += [f"## {r.title}", "", r.markdown, ""]
        lines += [f"![{f}]({f})" for f in r.figures] + [""]
    write_text(out / "report.md", "\n".join(lines))
    rows = [row for r in results.values() for row in r.summary]
    summary = [f"`puffviz bench`{' --quick (sizes too small to mean anything)' if quick else ''}: {where} "
               "The copper scene, 12,800 particles, unless a row says otherwise.", "",
               "| measurement | value |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]
    write_text(out / "summary.md", "\n".join(summary) + "\n")
    payload = {"machine": info, "quick": quick, "sections": {k: r.data for k, r in results.items()}}
    write_text(out / "results.json", json.dumps(payload, indent=1, default=_json_default))


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
