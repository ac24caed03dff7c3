"""Getting the engine ready before the first visitor: numba's kernels compiled in the background from server start.

On a fresh machine numba compiles the engine's kernels on first use (tens of seconds with collisions); later starts
load them from numba's on-disk cache in a fraction of a second. :func:`start` (called when the server starts, by
``puffviz app`` and by ``apps/puff.py``) compiles them in child processes, so that the server's own thread keeps
serving pages meanwhile (a compile in the server process would hold the GIL for long stretches): one for runs without
collisions (the free job), one for runs with them.

The collisions job needs every kernel of the free one, and loads them from the cache the free job has just written
instead of compiling them again; side by side, the two compiled those shared kernels twice and took each other's core
(on a fresh 2-core machine a page played after 26.8 s without collisions and 59.3 s with them; one after the other,
18.3 s and 54.5 s). So its child starts with the free one, but only to take the first step of its run, which sets the
event loop compiling in a process of its own (engine/ahead.py: close to half of the collision kernels), and then
waits at its first compile until the free job has finished (:data:`GATE`), at the lowest priority (nice 19), which the
event loop's process inherits: it compiles on what the free job, the server and the browser leave of the two cores.
That is safe because every engine kernel that the two compile is compiled for one signature (numba's cache can
confuse two signatures of one kernel saved at once, not one; a test compiles both runs cold in one process and counts
the signatures). On a fresh 2-core machine, served and opened in Chromium, the default page (collisions on) played
after 24.2-29.9 s (median 25.2) against 29.1-32.0 s (median 29.2) with the event loop's compile begun after the free
job; a page without collisions after 11.3-12.0 s against 11.0-12.1 s (three and two alternated pairs). At nice 10 the
event loop took enough from the free job to cost that page 2 s.

Each child reports every kernel it compiles; :func:`status` gives the page what to show ("first start only": what is
being waited for, how many kernels are done, how long it has taken), and :func:`wait` lets a session's worker wait
for the kernels its run needs, after which building the run loads them from the cache.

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
GATE = "--after-free"                  # the collisions child's flag: wait at the first compile for a line on stdin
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
    gate = None
    if "free" in jobs and "collisions" in jobs:
        # both: the collisions child starts at once, but only to set its event loop compiling in a process of its own
        # (engine/ahead.py); it waits at its first compile until the free job has finished (see GATE)
        gate = threading.Event()
        threading.Thread(target=_run_child, args=("collisions", extra_env, gate), name="puffviz-warmup-collisions",
                         daemon=True).start()
    for job in jobs:
        if gate is not None and job == "collisions":
            continue
        if _STOPPING.is_set():
            _finish(job, "not compiled: the server is stopping")
            continue
        _run_child(job, extra_env)
        if job == "free" and gate is not None:
            gate.set()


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


def _run_child(job: str, extra_env: dict, gate: threading.Event | None = None) -> None:
    """Run the child of ``job`` to its end, recording what it reports. ``gate``: the child waits at its first compile
    until the event is set (the free job has finished; see GATE)."""
    env = {**os.environ, **extra_env}
    env.setdefault("PYTHONUNBUFFERED", "1")
    try:
        proc = subprocess.Popen([sys.executable, "-c", CHILD_SCRIPT, job] + ([GATE] if gate else []),
                                stdin=subprocess.PIPE if gate else subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)
    except OSError as err:
        _finish(job, f"could not start the compiling process: {err}")
        return
    with _LOCK:
        _PROCS[job] = proc
        if gate is None:
            _STATE[job]["state"] = "compiling"
    if gate is not None:
        def open_gate():
            while not gate.wait(0.5):
                if _STOPPING.is_set() or proc.poll() is not None:
                    return
            with _LOCK:
                if _STATE[job]["state"] == "starting":
                    _STATE[job]["state"] = "compiling"
            try:
                proc.stdin.write("go\n")
                proc.stdin.flush()  # not closed: the reaper's communicate() does that
            except OSError:         # the child has ended (it failed, or the server is stopping): its output says
                pass
        threading.Thread(target=open_gate, name="puffviz-warmup-gate", daemon=True).start()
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
            if "ahead" in msg:
                _STATE[job]["ahead"] = msg["ahead"]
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
    """{job: dict(state "idle"|"starting"|"compiling"|"ready"|"failed", compiled (count), total, seconds, error,
    ahead)}; ahead: the states of the event loop's compile in a child of the job's child (engine/ahead.py), as the
    gated collisions job reported them at its gate (None before that, or without a gate)."""
    now = time.monotonic()
    with _LOCK:
        out = {}
        for job in JOBS:
            s = _STATE.get(job)
            if s is None:
                out[job] = dict(state="idle", compiled=0, total=None, seconds=0.0, error=None, ahead=None)
                continue
            end = s["finished"] if s["finished"] is not None else now
            out[job] = dict(state=s["state"], compiled=len(set(s["compiled"])), total=s.get("total"),
                            seconds=end - s["started"], error=s["error"], ahead=s.get("ahead"))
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
        if s["state"] == "starting" and s["ahead"] and "running" in s["ahead"]:
            parts.append(f"{JOB_TITLES[job]}: the event loop compiling, the rest next, {s['seconds']:.0f} s")
        elif s["state"] == "starting":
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


def warmup_scene(job: str):
    """The small run a job's child compiles for: every kernel that runs of its kind need (the same types; the
    kernels do not depend on the number of particles)."""
    from puffviz.scenes import load_scene

    return load_scene("classroom-puff").with_changes(particles=200, collisions=job == "collisions")


# What a child runs (with ``python -c``, so that it imports the engine, the scenes and this module only, not the app):
# one small run of its kind, which compiles (or loads) every kernel that kind of run needs, and a JSON line per event.
CHILD_SCRIPT = r"""
import importlib, json, os, pkgutil, sys
from puffviz.app.warmup import GATE, warmup_scene
gated = [GATE in sys.argv[2:]]
# the server's own start (its first pages and pictures) goes first, and the free job before the event loop compiled
# beside it (a child of the gated collisions job, which inherits its priority); idle cores are used all the same
os.nice(19 if gated[0] else 5)
from numba.core import event
import numba

def say(**msg):
    sys.stdout.write(json.dumps(msg) + "\n")
    sys.stdout.flush()

from engine import ahead

class Report(event.Listener):
    def on_start(self, ev):
        if gated[0] and (ahead.jobs() or not ahead.enabled()):
            # the first compile once the run has set its event loop compiling in a child (the Simulation's first
            # step; before it, only the few random-key kernels that the free job compiles too, for the same
            # signatures): the rest waits for the server's word that the free job has finished
            gated[0] = False
            say(ahead=[j["state"] for j in ahead.jobs()])
            sys.stdin.readline()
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
job = sys.argv[1]
sim = warmup_scene(job).build()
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
