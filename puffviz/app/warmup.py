"""Getting the engine ready before the first visitor: numba's kernels compiled in the background from server start.

On a fresh machine numba compiles the engine's kernels on first use (tens of seconds with collisions); later starts
load them from numba's on-disk cache in a fraction of a second. :func:`start` (called when the server starts, by
``puffviz app`` and by ``apps/puff.py``) compiles them in child processes, so that the server's own thread keeps
serving pages meanwhile (a compile in the server process would hold the GIL for long stretches): first one for runs
without collisions, then one for runs with them. One after the other, because the second needs every kernel of the
first (it loads them from the cache the first has just written instead of compiling them again), and the first is
the shorter wait: side by side, the two compiled the shared kernels twice and took each other's core (on a fresh
2-core machine a page played after 26.8 s without collisions and 59.3 s with them; one after the other, 18.3 s and
54.5 s). The second, a first start with collisions, compiles the event loop in a process of its own meanwhile, on
the other core (engine/ahead.py): its count of kernels then stands still for a while. Each child reports every
kernel it compiles; :func:`status` gives the page what to show ("first start only": what is being waited for, how
many kernels are done, how long it has taken), and :func:`wait` lets a session's worker wait for the kernels its run
needs, after which building the run loads them from the cache.

A child that fails (or cannot start) is reported as failed and the session builds its run itself, compiling in
its own thread as before: slower, never wrong.
"""

from __future__ import annotations

import atexit
import json
import os
import subprocess
import sys
import threading
import time
import weakref

JOBS = ("free", "collisions")          # runs without collisions, runs with them
JOB_TITLES = {"free": "runs without collisions", "collisions": "runs with collisions"}

_LOCK = threading.Lock()
_STATE = {}                            # job -> dict(state, compiled, started, finished, error)
_PROCS = {}
_DONE = {job: threading.Event() for job in JOBS}
_STOPPING = threading.Event()          # no further child is started
_AT_EXIT = threading.Event()           # stop_children is registered with atexit
_WAKE = weakref.WeakSet()              # events set whenever a job finishes (the waiting workers' wake-ups)


def start(jobs=JOBS, env: dict | None = None) -> None:
    """Start compiling the kernels of ``jobs``, one child after the other in the order of JOBS (once per process;
    later calls do nothing). ``env``: extra environment variables of the children (e.g. another
    ``NUMBA_CACHE_DIR``)."""
    with _LOCK:
        new = [job for job in JOBS if job in jobs and job not in _STATE]
        for job in new:
            _STATE[job] = dict(state="starting", compiled=[], started=time.monotonic(), finished=None, error=None)
            _DONE[job].clear()
    if new:
        if not _AT_EXIT.is_set():
            _AT_EXIT.set()
            atexit.register(stop_children)      # the children end with this process, however it ends its work
        threading.Thread(target=_run_children, args=(new, dict(env or {})), name="puffviz-warmup",
                         daemon=True).start()


def _run_children(jobs, extra_env: dict) -> None:
    for job in jobs:
        if _STOPPING.is_set():
            _finish(job, "not compiled: the server is stopping")
            continue
        _run_child(job, extra_env)


def reset() -> None:
    """End the children and forget every job, so that :func:`start` starts afresh (for tests)."""
    stop_children()
    with _LOCK:
        started = list(_STATE)
    for job in started:
        _DONE[job].wait(10)
    with _LOCK:
        _STATE.clear()
    _STOPPING.clear()


def _run_child(job: str, extra_env: dict) -> None:
    env = {**os.environ, **extra_env}
    env.setdefault("PYTHONUNBUFFERED", "1")
    try:
        proc = subprocess.Popen([sys.executable, "-c", CHILD_SCRIPT, job], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)
    except OSError as err:
        _finish(job, f"could not start the compiling process: {err}")
        return
    with _LOCK:
        _PROCS[job] = proc
        _STATE[job]["state"] = "compiling"
        stopping = _STOPPING.is_set()
    if stopping:         # stop_children ran before this child was registered, so it did not end it: end it here
        proc.terminate()
    for line in proc.stdout:
        try:
            msg = json.loads(line)
        except ValueError:
            continue
        with _LOCK:
            if "kernel" in msg:
                _STATE[job]["compiled"].append(msg["kernel"])
            if "total" in msg:
                _STATE[job]["total"] = int(msg["total"])
        if msg.get("ready"):
            # every kernel of the job is compiled and written to the cache (numba writes each as it is compiled):
            # the runs need not wait for the child's interpreter to shut down (0.4 s), nor the next child
            _finish(job, None)
            with _LOCK:
                _PROCS[job] = proc       # what it does after that (see CHILD_SCRIPT) ends with the server too

            def reap():
                proc.communicate()
                with _LOCK:
                    if _PROCS.get(job) is proc:
                        _PROCS.pop(job)
            threading.Thread(target=reap, name="puffviz-warmup-reap", daemon=True).start()
            return
    err = proc.stderr.read()
    rc = proc.wait()
    last = err.strip().splitlines()[-1] if err.strip() else f"exit status {rc}"
    _finish(job, f"compiling failed ({last})")


def _finish(job: str, error: str | None) -> None:
    with _LOCK:
        s = _STATE[job]
        s["state"] = "ready" if error is None else "failed"
        s["error"] = error
        s["finished"] = time.monotonic()
        _PROCS.pop(job, None)
        wake = list(_WAKE)
    _DONE[job].set()
    for event in wake:
        event.set()


def wake_on_finish(event: threading.Event) -> None:
    """Set ``event`` whenever a job finishes (a worker waiting for kernels sleeps on its own wake-up event)."""
    with _LOCK:
        _WAKE.add(event)


def job_for(collisions: bool) -> str:
    return "collisions" if collisions else "free"


def status() -> dict:
    """{job: dict(state "idle"|"starting"|"compiling"|"ready"|"failed", compiled (count), total, seconds, error)}."""
    now = time.monotonic()
    with _LOCK:
        out = {}
        for job in JOBS:
            s = _STATE.get(job)
            if s is None:
                out[job] = dict(state="idle", compiled=0, total=None, seconds=0.0, error=None)
                continue
            end = s["finished"] if s["finished"] is not None else now
            out[job] = dict(state=s["state"], compiled=len(set(s["compiled"])), total=s.get("total"),
                            seconds=end - s["started"], error=s["error"])
        return out


def pending(jobs) -> list:
    """The jobs among ``jobs`` that were started and are still compiling."""
    st = status()
    return [j for j in jobs if st[j]["state"] in ("starting", "compiling")]


def wait(jobs, timeout: float | None = None, stop: threading.Event | None = None) -> bool:
    """Wait until every started job in ``jobs`` has finished (ready or failed); False on timeout or ``stop``."""
    end = None if timeout is None else time.monotonic() + timeout
    for job in jobs:
        if status()[job]["state"] == "idle":
            continue
        while not _DONE[job].wait(0.1):
            if (stop is not None and stop.is_set()) or (end is not None and time.monotonic() > end):
                return False
    return True


def describe(jobs) -> str | None:
    """One line for the page while ``jobs`` compile (None when nothing is being waited for)."""
    st = status()
    parts = []
    for job in jobs:
        s = st[job]
        if s["state"] not in ("starting", "compiling"):
            continue
        if s["state"] == "starting" and s["compiled"] == 0:
            parts.append(f"{JOB_TITLES[job]}: next")
        else:
            parts.append(f"{JOB_TITLES[job]}: {s['compiled']} kernels compiled so far, {s['seconds']:.0f} s")
    if not parts:
        return None
    return ("**First start only:** numba is compiling the engine's kernels (later starts load them from its cache); "
            "the puff plays as soon as they are ready. " + "; ".join(parts).capitalize() + ".")


def stop_children() -> None:
    """End the compiling children and start no more (the server is stopping)."""
    _STOPPING.set()
    with _LOCK:
        procs = list(_PROCS.values())
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()


# What a child runs (with ``python -c``, so that it imports the engine and the scenes only, not the app): one small
# run of its kind, which compiles (or loads) every kernel that kind of run needs, and a JSON line per event.
CHILD_SCRIPT = r"""
import importlib, json, os, pkgutil, sys
os.nice(5)      # the server's own start (its first pages and pictures) goes first; idle cores are used all the same
from numba.core import event
import numba

def say(**msg):
    sys.stdout.write(json.dumps(msg) + "\n")
    sys.stdout.flush()

class Report(event.Listener):
    def on_start(self, ev):
        pass
    def on_end(self, ev):
        d = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
        func = getattr(d, "py_func", None)
        if func is not None and func.__module__.startswith("engine."):
            say(kernel=func.__module__ + "." + func.__qualname__)

event.register("numba:compile", Report())
import engine
names = set()
for info in pkgutil.iter_modules(engine.__path__):
    mod = importlib.import_module("engine." + info.name)
    for value in vars(mod).values():
        if isinstance(value, numba.core.registry.CPUDispatcher):
            names.add(value.py_func.__module__ + "." + value.py_func.__qualname__)
say(total=len(names))
from puffviz.scenes import load_scene
job = sys.argv[1]
sim = load_scene("classroom-puff").with_changes(particles=200, collisions=job == "collisions").build()
sim.advance(0.003)
sim.snapshot()
sim.statistics()
sim.counters
say(ready=True)
if job == "collisions":
    # the last job, once its runs' kernels are ready: the culling of hidden points that large puffs' pictures use
    from puffviz.render.occlusion import warm
    warm()
"""
