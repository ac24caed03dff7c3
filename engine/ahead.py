"""Compiling ahead: a first start compiles the collision engine's event loop in a second process, on the other core.

numba compiles under one lock per process, so a first start with collisions compiles its ~75 kernels one after the
other on one core, while a second core waits. The block's event loop (collisions.run_block, with the kernels it
calls: contact resolution, own events, the queue, the samples taken inside a block) is close to half of that work,
and nothing else needs it compiled first: its argument types are known as soon as the Collider's arrays exist. So
the first Simulation of a process, if it has collisions and its loop is not yet compiled, hands the loop's
signature to a child process, which compiles it into numba's on-disk cache while this process compiles the rest
(the block builds, the start, the statistics). Before its first block's events the Collider waits for the child,
and numba then loads the loop from the cache instead of compiling it.

Why it is safe
    - The child compiles the signature of the very arguments the loop is called with (Collider.event_loop_args builds
      both), and numba looks in its cache for every kernel it is about to compile: a kernel that both processes need
      is compiled by whichever comes first, and the other loads it from there or compiles the same one. Two
      processes saving the same kernel for the same signature write the same cache entry (numba writes its files
      through a temporary file and an atomic rename).
    - What numba's cache cannot take is two processes adding two different signatures of one kernel at once: its
      index is read, extended and written back without a lock, so the two may end up sharing one entry, and one
      signature would then load the other's code. So while a child compiles, this process compiles only for the same
      run: a child is started only for the first Simulation of a process (no other kernels are being compiled for
      another scene then), and every later Simulation, in any thread, first waits for the running children whose
      signature is not its own (:func:`begin_run`); a run without collisions, or another eddy model (a
      coherent-eddy run's constants are read-only, so its kernels have other signatures), waits. Within one run each
      engine kernel has one signature (the compile bench's test checks it for independent eddies,
      tests/engine/test_ahead.py for coherent ones). Processes that share a cache folder and compile different
      scenes at once (two servers, the workers of a sweep) have that limitation of numba's cache with or without
      this module.
    - The child is a helper only: if it fails, takes longer than WAIT_LIMIT_S, or cannot start, this process
      compiles the loop itself, as it did before; the machine code, and so every result, is the same either way. A
      child stops when its parent does (it watches its stdin, a pipe from the parent), so none is left behind.

A finished child leaves a marker in numba's cache folder (the engine's, _cache.py), named after the signature and
numba's and Python's versions, so later processes start no child. Off with PUFFVIZ_COMPILE_AHEAD=0 (the bench's
compile section measures both ways), where numba compiles nothing (NUMBA_DISABLE_JIT), with fewer than two usable
cores, in a frozen application, and where the cache folder cannot be written.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path

import numba
from numba import typeof

ENV_SWITCH = "PUFFVIZ_COMPILE_AHEAD"
WAIT_LIMIT_S = 600.0       # a child still compiling after this long is stopped, and this process compiles itself


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def enabled() -> bool:
    """Whether first starts compile ahead (see the module's docstring for when they do not)."""
    if os.environ.get(ENV_SWITCH, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    if numba.config.DISABLE_JIT or getattr(sys, "frozen", False) or not sys.executable:
        return False
    return _usable_cores() >= 2


def signature_of(args) -> tuple:
    """The numba argument types a kernel is compiled for when called with ``args`` (the dispatcher's own typing)."""
    return tuple(typeof(a) for a in args)


def cache_folder() -> Path:
    """numba's cache folder in this process (set from the engine's, _cache.py)."""
    return Path(numba.config.CACHE_DIR)


def _marker(name: str, signature: tuple) -> Path:
    digest = hashlib.sha1(f"{name} {signature} {numba.__version__} {sys.version}".encode()).hexdigest()[:20]
    return cache_folder() / f"ahead-{digest}.done"


class Ahead:
    """One kernel compiled ahead in a child process (see the module's docstring): :meth:`start`, then :meth:`wait`
    before the first call. ``state`` is "cached" (a marker says it is in numba's cache: nothing to do), "running",
    "done", "failed" (this process compiles it itself), or "off"; ``child_seconds``: the child's own compile time."""

    def __init__(self, module: str, name: str, signature: tuple):
        self.module = module
        self.name = name
        self.signature = signature
        self.state = "off"
        self.child_seconds = None
        self._proc = None
        self._marker = None

    def start(self) -> "Ahead":
        if not enabled():
            return self
        self._marker = _marker(f"{self.module}.{self.name}", self.signature)
        if self._marker.exists():
            self.state = "cached"
            return self
        try:
            folder = cache_folder()
            folder.mkdir(parents=True, exist_ok=True)
            if not os.access(folder, os.W_OK):
                return self
            # the engine as this process imported it (the same source paths: numba's cache entries are per source
            # file), ahead of anything in the working directory (-P)
            root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
            env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
            self._proc = subprocess.Popen([sys.executable, "-P", "-c", CHILD], env=env, cwd=root,
                                          stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL)
            pickle.dump((self.module, self.name, self.signature, str(folder), str(self._marker)), self._proc.stdin)
            self._proc.stdin.flush()     # kept open: the child stops when it closes (this process ends)
        except Exception:       # a helper only: anything that keeps it from starting leaves the compile to us
            if self._proc is not None:
                self._stop()
            self.state = "failed"
            return self
        self.state = "running"
        return self

    def wait(self) -> str:
        """Block until the child has finished (it is then in the cache, or this process compiles it). The state."""
        if self.state == "running":
            try:
                code = self._proc.wait(WAIT_LIMIT_S)
            except subprocess.TimeoutExpired:
                self._stop()
                return self.state
            except BaseException:               # an interrupt: stop the child too
                self._stop()
                raise
            self._proc.stdin.close()
            self.state = "done" if code == 0 and self._marker.exists() else "failed"
            if self.state == "done":
                try:
                    self.child_seconds = float(self._marker.read_text().split()[-1])
                except (OSError, ValueError, IndexError):
                    pass
        return self.state

    def _stop(self):
        self._proc.kill()
        self._proc.wait()
        self._proc.stdin.close()
        self.state = "failed"


_LOCK = threading.Lock()
_STARTED: dict = {}
_RUNS = [0]        # Simulations begun in this process


def begin_run(module: str | None = None, name: str | None = None, args=None) -> Ahead | None:
    """Called by every Simulation before it compiles anything. First waits for every running child whose kernel
    signature is not that of ``args`` (None: this run has no event loop), so that this process never compiles one
    kernel for another signature while a child may be saving it. Then, for the first Simulation of the process only,
    starts compiling ``module.name`` for the types of ``args`` in a child, unless a marker says it is cached. Returns
    the :class:`Ahead` to :meth:`~Ahead.wait` on, or None."""
    signature = signature_of(args) if args is not None else None
    while True:
        with _LOCK:
            others = [a for a in _STARTED.values() if a.state == "running" and a.signature != signature]
            if not others:
                first = _RUNS[0] == 0
                _RUNS[0] += 1
                if signature is None or not enabled():
                    return None
                key = (module, name, signature)
                if key in _STARTED:
                    return _STARTED[key]
                if not first:
                    return None
                _STARTED[key] = Ahead(module, name, signature).start()
                return _STARTED[key]
        for a in others:
            a.wait()


def jobs() -> list:
    """What this process compiled ahead so far: one dict per kernel and signature (kernel, state, child_seconds)."""
    with _LOCK:
        started = list(_STARTED.values())
    return [dict(kernel=f"{a.module}.{a.name}", state=a.state, child_seconds=a.child_seconds) for a in started]


CHILD = "import sys; from engine.ahead import child_main; sys.exit(child_main())"


def child_main() -> int:
    """The child: read the job (a pickle) from stdin, compile, leave the marker with the compile's seconds."""
    import importlib

    module, name, signature, folder, marker = pickle.load(sys.stdin.buffer)

    def watch_parent():
        # the raw descriptor, not sys.stdin (a thread blocked in its buffered reader would hold that reader's lock
        # at the interpreter's shutdown): b"" once the parent's end of the pipe closes, that is, the parent has ended
        while os.read(0, 4096):
            pass
        os._exit(1)
    threading.Thread(target=watch_parent, daemon=True).start()
    t0 = time.perf_counter()
    importlib.import_module("engine")           # numba's cache folder set from the environment (_cache.py)
    if os.path.abspath(numba.config.CACHE_DIR) != os.path.abspath(folder):
        return 2            # not the parent's (its environment changed since): compiling here would not help it
    kernel = getattr(importlib.import_module(module), name)
    kernel.compile(signature)
    Path(marker).write_text(f"{module}.{name} {signature}\n{time.perf_counter() - t0:.3f}\n")
    return 0
