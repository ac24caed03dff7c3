"""Compiling ahead (engine/ahead.py): a child process compiles a kernel into numba's cache, for the signature of the
arguments the Collider calls its event loop with.

Compared against numba's own typing of a real call (the dispatcher's list of signatures after a run), against the
marker the child leaves, and against the fall-back path (a child that cannot compile leaves this process to compile,
and says so). That a cold start then loads the event loop instead of compiling it, and computes the same run, is
checked by the compile bench's test (tests/test_bench.py), which has the cold processes at hand.
"""

import numpy as np
import pytest

from engine import Params, Simulation, ahead
from engine.collisions import run_block
from engine.rng import splitmix64


def _small_puff(**changes):
    """60 copper spheres in a 2 mm cube at y/M = 20, rising with the mean flow, collisions on."""
    rng = np.random.default_rng(4)
    x = rng.uniform(0.0, 2e-3, (60, 3)) + [0.0, 20 * 0.0254, 0.0]
    v = np.zeros((60, 3)) + [0.0, 6.3, 0.0]
    return Simulation.from_arrays(Params(collisions=True, **changes), x, v, np.full(60, 46.5e-6),
                                  np.full(60, 8900.0))


def test_the_signature_compiled_ahead_is_the_one_the_event_loop_is_called_with():
    """The Collider types its arguments before any kernel runs, with empty sample arrays; the loop's real calls,
    blocks later and with grown arrays, must hit the same compiled signature (else the child's work is wasted, or
    worse, two signatures of one kernel are saved at once)."""
    for model in ("independent", "coherent"):
        sim = _small_puff(eddy_model=model)
        collider = sim._collider
        planned = ahead.signature_of(collider.event_loop_args(sim._state, sim._phys, sim._obs, sim._buffers, 0, 1,
                                                              0.0, sim.params.sample_interval))
        sim.advance(0.02)
        later = ahead.signature_of(collider.event_loop_args(sim._state, sim._phys, sim._obs, sim._buffers, 5, 9,
                                                            0.03, sim.params.sample_interval))
        assert later == planned
        assert planned in [tuple(s) for s in run_block.signatures]


def test_a_child_compiles_the_kernel_and_leaves_a_marker(tmp_path, monkeypatch):
    """A fresh cache folder: the child compiles a small kernel there and marks it; a second request in this process
    is the same job, and a later process (a new Ahead) finds the marker and starts nothing."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv(ahead.ENV_SWITCH, "1")
    args = (np.uint64(7),)
    job = ahead.compile_ahead("engine.rng", "splitmix64", args)
    assert job.state == "running"
    assert ahead.compile_ahead("engine.rng", "splitmix64", args) is job
    assert job.wait() == "done" and job.child_seconds > 0
    markers = list(tmp_path.glob("engine-*/ahead-*.done"))
    assert len(markers) == 1 and "engine.rng.splitmix64" in markers[0].read_text()
    # numba's cache index for the kernel was written by the child (into the engine's folder of that root)
    assert list(tmp_path.glob("engine-*/**/rng.splitmix64-*.nbi"))
    again = ahead.Ahead("engine.rng", "splitmix64", ahead.signature_of(args)).start()
    assert again.state == "cached" and again.wait() == "cached"
    assert splitmix64(np.uint64(7)) == splitmix64(np.uint64(7))


def test_a_child_that_cannot_compile_leaves_it_to_this_process(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    job = ahead.Ahead("engine.no_such_module", "kernel", ahead.signature_of((1.0,))).start()
    assert job.state == "running"
    assert job.wait() == "failed"
    assert not list(tmp_path.glob("engine-*/ahead-*.done"))


@pytest.mark.parametrize("value", ["0", "off", "false", "no"])
def test_the_switch_turns_it_off(monkeypatch, value):
    monkeypatch.setenv(ahead.ENV_SWITCH, value)
    assert not ahead.enabled()
    job = ahead.Ahead("engine.rng", "splitmix64", ahead.signature_of((np.uint64(1),))).start()
    assert job.state == "off" and job.wait() == "off"
