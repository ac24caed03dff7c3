"""Compiling ahead: a first start compiles the collision engine's event loop in a second process, on the other core.

numba compiles under one lock per process, so a first start with collisions compiles its ~75 kernels one after the
other on one core, while a second core waits. The block's event loop (collisions.run_block, with the kernels it
calls: contact resolution, own events, the queue, the samples taken inside a block) is close to half of that work,
and nothing else needs it compiled first: its argument types are known as soon as the Collider's arrays exist. So
the Collider of a first start hands the loop's signature to a child process, which compiles it into numba's on-disk
cache while this process compiles the rest (the block builds, the start, the statistics). Before its first block's
events the Collider waits for the child, and numba then loads the loop from the cache instead of compiling it.

Why it is safe
    - The child compiles the signature of the very arguments the loop is called with (Collider.event_loop_args builds
      both), and kernels that both processes need are compiled by whichever comes first: numba looks in its cache
      for every kernel it is about to compile, and the other process loads it from there or compiles the same one.
    - Two processes saving the same kernel write the same cache entry (numba writes its files through a temporary
      file and an atomic rename). What numba's cache cannot take is two processes adding two different signatures
      of one kernel at once (its index is read, extended and written back); every engine kernel is compiled for one
      signature per run (tests/engine/test_ahead.py checks it on a cold start), and this process waits for the child
      before the loop itself, so that cannot happen here.
    - Nothing depends on the child: if it fails, or is not done for another reason, this process compiles the loop
      as before. The machine code, and so every result, is the same either way.

A finished child leaves a marker in the engine's cache folder (_cache.py) named after the signature, numba's and
Python's versions, so later processes start no child; without a marker (a first start, or a new kind of scene: a
coherent-eddy run's loop has its own signature) a process starts one at most once per signature.
Off with PUFFVIZ_COMPILE_AHEAD=0 (the bench's compile section measures both ways), and where numba compiles nothing
(NUMBA_DISABLE_JIT).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
from numba import typeof

from ._cache import engine_cache_dir

ENV_SWITCH = "PUFFVIZ_COMPILE_AHEAD"


def enabled() -> bool:
    """Whether first starts compile ahead: not with PUFFVIZ_COMPILE_AHEAD=0, nor where numba compiles nothing."""
    return os.environ.get(ENV_SWITCH, "1").strip().lower() not in ("0", "false", "no", "off") \
        and not numba.config.DISABLE_JIT


def signature_of(args) -> tuple:
    """The numba argument types a kernel is compiled for when called with ``args`` (the dispatcher's own typing)."""
    return tuple(typeof(a) for a in args)


def _marker(name: str, signature: tuple) -> Path:
    digest = hashlib.sha1(f"{name} {signature} {numba.__version__} {sys.version}".encode()).hexdigest()[:20]
    return engine_cache_dir() / f"ahead-{digest}.done"


class Ahead:
    """One kernel compiled ahead in a child process (see the module's docstring): :meth:`start`, then :meth:`wait`
    before the first call. ``state`` is "cached" (a marker says it is in numba's cache: nothing to do), "running",
    "done", "failed" (this process compiles it itself), or "off"."""

    def __init__(self, module: str, name: str, signature: tuple):
        self.module = module
        self.name = name
        self.signature = signature
        self.state = "off"
        self.child_seconds = None       # the child's wall time, once done
        self._proc = None
        self._started = None

    def start(self) -> "Ahead":
        if not enabled():
            return self
        marker = _marker(f"{self.module}.{self.name}", self.signature)
        if marker.exists():
            self.state = "cached"
            return self
        try:
            fd, job = tempfile.mkstemp(prefix="puffviz-ahead-", suffix=".pkl")
            with os.fdopen(fd, "wb") as f:
                pickle.dump((self.module, self.name, self.signature, str(marker)), f)
            root = str(Path(__file__).resolve().parents[1])
            env = dict(os.environ, PYTHONPATH=os.pathsep.join(
                p for p in (root, os.environ.get("PYTHONPATH")) if p))
            self._proc = subprocess.Popen([sys.executable, "-m", "engine.ahead", job], env=env,
                                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL)
        except (OSError, pickle.PicklingError, ValueError):
            self.state = "failed"
            return self
        self._started = time.perf_counter()
        self.state = "running"
        return self

    def wait(self) -> str:
        """Block until the child has finished (it is then in the cache, or this process compiles it). The state."""
        if self.state == "running":
            try:
                code = self._proc.wait()
            except BaseException:
                self._proc.kill()
                self._proc.wait()
                self.state = "failed"
                raise
            self.child_seconds = time.perf_counter() - self._started
            self.state = "done" if code == 0 else "failed"
        return self.state


_STARTED: dict = {}


def compile_ahead(module: str, name: str, args) -> Ahead:
    """Start compiling kernel ``module.name`` for the types of ``args`` in a child process, unless this process
    started it already or a marker says it is cached; the :class:`Ahead` to :meth:`~Ahead.wait` on."""
    signature = signature_of(args)
    key = (module, name, signature)
    if key not in _STARTED:
        _STARTED[key] = Ahead(module, name, signature).start()
    return _STARTED[key]


def jobs() -> list:
    """What this process compiled ahead so far: one dict per kernel and signature (kernel, state, child_seconds)."""
    return [dict(kernel=f"{a.module}.{a.name}", state=a.state, child_seconds=a.child_seconds)
            for a in _STARTED.values()]


def _child(job: str) -> int:
    import importlib

    with open(job, "rb") as f:
        module, name, signature, marker = pickle.load(f)
    os.unlink(job)
    importlib.import_module("engine")           # the engine's cache folder (_cache.configure)
    kernel = getattr(importlib.import_module(module), name)
    kernel.compile(signature)
    Path(marker).parent.mkdir(parents=True, exist_ok=True)
    Path(marker).write_text(f"{module}.{name} {signature}\n")
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1]))
