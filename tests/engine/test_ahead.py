"""Compiling ahead (engine/ahead.py): a child process compiles a kernel into numba's cache, for the signature of the
arguments the Collider calls its event loop with.

Compared against numba's own typing of a real call (the dispatcher's signatures after a run), against a pure-Python
splitmix64 (the kernel a child compiles here, loaded from its cache in a fresh process), and against the fall-back
path. That a cold start loads the event loop instead of compiling it, and computes the same run, is checked by the
compile bench's test (tests/test_bench.py), which has the cold processes at hand. The test process itself runs with
the compile ahead off (tests/conftest.py); these tests turn it on where they need it.
"""

import json
import subprocess
import sys

import numba
import numpy as np
import pytest

from engine import Params, Simulation, ahead
from engine._cache import engine_cache_dir
from engine.collisions import run_block

MASK = 2 ** 64 - 1


def _splitmix64(x):
    """The reference: splitmix64 (Steele, Lea & Flood 2014) in Python integers."""
    z = (x + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def _small_puff(**changes):
    """60 copper spheres in a 2 mm cube at y/M = 20, rising with the mean flow, collisions on."""
    rng = np.random.default_rng(4)
    x = rng.uniform(0.0, 2e-3, (60, 3)) + [0.0, 20 * 0.0254, 0.0]
    v = np.zeros((60, 3)) + [0.0, 6.3, 0.0]
    return Simulation.from_arrays(Params(collisions=True, **changes), x, v, np.full(60, 46.5e-6),
                                  np.full(60, 8900.0))


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """numba's cache folder of this process and of the processes it starts moved to an empty one; the compile ahead
    on, and this process's record of runs and children empty (as in a new process)."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    folder = engine_cache_dir()
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(folder))
    monkeypatch.setenv(ahead.ENV_SWITCH, "1")
    monkeypatch.setattr(ahead, "_STARTED", {})
    monkeypatch.setattr(ahead, "_RUNS", [0])
    return folder


def test_the_signature_compiled_ahead_is_the_one_the_event_loop_is_called_with():
    """The Collider types its arguments before any kernel runs, with empty sample arrays; the loop's real calls,
    blocks later and with grown arrays, must hit that same signature (else the child's work is wasted)."""
    for model in ("independent", "coherent"):
        sim = _small_puff(eddy_model=model)
        collider = sim._collider
        planned = ahead.signature_of(collider.event_loop_args(sim._state, sim._phys, sim._obs, sim._buffers, 0, 1,
                                                              0.0, sim.params.sample_interval))
        assert collider.ahead is None          # off in the test process
        sim.advance(0.02)
        assert sim.counters["blocks"] > 0
        later = ahead.signature_of(collider.event_loop_args(sim._state, sim._phys, sim._obs, sim._buffers, 5, 9,
                                                            0.03, sim.params.sample_interval))
        assert later == planned
        assert planned in [tuple(s) for s in run_block.signatures]


def test_a_child_compiles_the_kernel_into_the_cache_and_marks_it(fresh_cache):
    """The first run of a process starts the child; it compiles into the empty cache folder and leaves its marker; a
    fresh process then loads the kernel from that cache (a cache hit, no compile) and it computes splitmix64; a
    later Ahead finds the marker and starts nothing."""
    args = (np.uint64(7),)
    job = ahead.begin_run("engine.rng", "splitmix64", args)
    assert job is not None and job.state == "running"
    assert ahead.begin_run("engine.rng", "splitmix64", args) is job       # the same signature: the same job
    assert job.wait() == "done" and job.child_seconds > 0
    markers = list(fresh_cache.glob("ahead-*.done"))
    assert len(markers) == 1 and "engine.rng.splitmix64" in markers[0].read_text()
    script = ("import json, numpy as np\nfrom engine.rng import splitmix64\n"
              "v = [int(splitmix64(np.uint64(x))) for x in (0, 7, 2**63 + 5)]\n"
              "print(json.dumps([v, sum(splitmix64.stats.cache_hits.values()), "
              "sum(splitmix64.stats.cache_misses.values())]))")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=300)
    values, hits, misses = json.loads(out.stdout.strip().splitlines()[-1])
    assert values == [_splitmix64(x) for x in (0, 7, 2 ** 63 + 5)]
    assert hits == 1 and misses == 0
    again = ahead.Ahead("engine.rng", "splitmix64", ahead.signature_of(args)).start()
    assert again.state == "cached" and again.wait() == "cached"


def test_only_a_process_s_first_run_starts_a_child(fresh_cache):
    assert ahead.begin_run() is None                   # a first run without an event loop
    assert ahead.begin_run("engine.rng", "splitmix64", (np.uint64(1),)) is None
    assert not list(fresh_cache.glob("ahead-*"))


def test_a_run_of_another_signature_waits_for_a_running_child(fresh_cache):
    """A child still compiling another signature: a new run returns only once it has ended (here a stand-in child
    that sleeps and leaves no marker, so it ends as failed); a run of the child's own signature does not wait."""
    def stand_in(seconds, signature):
        a = ahead.Ahead("engine.rng", "splitmix64", signature)
        a._proc = subprocess.Popen([sys.executable, "-c", f"import time; time.sleep({seconds})"],
                                   stdin=subprocess.PIPE)
        a._marker = fresh_cache / "absent.done"
        a.state = "running"
        ahead._STARTED[("engine.rng", "splitmix64", signature)] = a
        return a

    slow = stand_in(30, ahead.signature_of((np.uint64(1),)))
    assert ahead.begin_run("engine.rng", "splitmix64", (np.uint64(1),)) is slow and slow.state == "running"
    slow._stop()
    short = stand_in(0.5, ahead.signature_of((1.0,)))
    assert ahead.begin_run() is None
    assert short.state == "failed" and short._proc.returncode is not None


def test_a_child_that_cannot_compile_leaves_it_to_this_process(fresh_cache):
    job = ahead.Ahead("engine.no_such_module", "kernel", ahead.signature_of((1.0,))).start()
    assert job.state == "running"
    assert job.wait() == "failed"
    assert not list(fresh_cache.glob("ahead-*.done"))


@pytest.mark.parametrize("value", ["0", "off", "false", "no"])
def test_the_switch_turns_it_off(fresh_cache, monkeypatch, value):
    monkeypatch.setenv(ahead.ENV_SWITCH, value)
    assert not ahead.enabled()
    job = ahead.Ahead("engine.rng", "splitmix64", ahead.signature_of((np.uint64(1),))).start()
    assert job.state == "off" and job.wait() == "off"


def test_a_coherent_run_compiles_each_engine_kernel_for_one_signature():
    """What makes a child safe (engine/ahead.py): within one run no kernel has two signatures, which numba's cache
    could confuse when two processes save them at once. The compile bench's test checks independent eddies; here
    coherent ones (read-only constants), in a fresh process, counting every engine dispatcher's signatures, whether
    compiled or loaded from the cache."""
    script = r"""
import importlib, json, pkgutil
import numba
import engine
from puffviz.scenes import load_scene
sim = load_scene("copper").with_changes(particles=300, collisions=True, eddy_model="coherent").build()
sim.advance(0.01)
many = {}
for info in pkgutil.iter_modules(engine.__path__):
    mod = importlib.import_module("engine." + info.name)
    for name, value in vars(mod).items():
        if isinstance(value, numba.core.registry.CPUDispatcher) and len(value.signatures) > 1:
            many[mod.__name__ + "." + name] = [str(s) for s in value.signatures]
print(json.dumps([sim.counters["blocks"], len(engine.collisions.run_block.signatures), many]))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    blocks, loops, many = json.loads(out.stdout.strip().splitlines()[-1])
    assert blocks > 0 and loops == 1
    assert many == {}, many
