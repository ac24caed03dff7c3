"""The engine's per-pair trajectory models: the closed-form contact time where relative motion is straight, against
the safe root search that every pair can use (Params.contact_solver = "root-search"), and against the brute-force
reference of tests/engine/brute_force.py.

Relative motion is straight when both particles have the same acceleration without drag (a gas without gravity, or
one density under gravity), or the same tau and terminal velocity with drag (one species in Stokes drag and no
turbulence). Then the contact time is a quadratic root, in t (ballistic) or in y = tau (1 - e^(-t/tau)) (drag).

Tolerance: the root search stops within a gap of 1e-14 sigma of contact and takes a last Newton step; for the
approaches here (no grazing) that puts its times within ~1e-14 relative of the exact root, so 1e-12 leaves room
for the round-off of positions and is far below any physical difference (a missed or extra collision, or another
pair, changes the log completely).
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from engine import Params, Simulation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from brute_force import BruteForce  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")

RTOL_SOLVERS = 1e-12
RTOL_REFERENCE = 1e-9   # the contract against the brute-force reference (test_collision_reference.py)


def random_spheres(rng, n, box, d):
    pos = []
    while len(pos) < n:
        c = rng.uniform(0, box, 3)
        if all(np.linalg.norm((c - q) - box * np.round((c - q) / box)) > d * 1.0001 for q in pos):
            pos.append(c)
    return np.array(pos)


def case_gas():
    """120 spheres at volume fraction 0.2 in a periodic cube, no fluid, no gravity: straight lines."""
    rng = np.random.default_rng(31)
    n, d = 120, 1e-4
    box = (n * math.pi / 6 * d ** 3 / 0.2) ** (1 / 3)
    x = random_spheres(rng, n, box, d)
    v = rng.normal(0, 0.1, (n, 3))
    params = dict(drag="none", turbulence=False, gravity=0.0, lateral_period=box, vertical_period=box)
    return params, x, v, np.full(n, d), np.full(n, 1000.0), 1.5e-3


def case_gas_under_gravity():
    """The same with gravity and one density: every particle has the same acceleration, so relative motion is still
    a straight line."""
    params, x, v, d, rho, t_end = case_gas()
    params = dict(params, gravity=9.81)
    return params, x, v, d, rho, t_end


def case_stokes_one_species():
    """One species in Stokes drag, gravity, no turbulence, a mean flow: every particle relaxes with the same tau
    towards the same terminal velocity, so Dx(t) = Dx + Dv tau (1 - e^(-t/tau)), a straight line in y."""
    rng = np.random.default_rng(32)
    n, d = 100, 87e-6
    box = (n * math.pi / 6 * d ** 3 / 0.15) ** (1 / 3)
    x = random_spheres(rng, n, box, d) + [0.0, 0.5, 0.0]
    v = rng.normal(0, 0.05, (n, 3)) + [0.0, 6.55, 0.0]
    params = dict(drag="stokes", turbulence=False, lateral_period=box, vertical_period=box)
    return params, x, v, np.full(n, d), np.full(n, 2500.0), 3e-3


def case_stokes_two_sizes():
    """Two sizes in Stokes drag: different tau, curved relative motion for the mixed pairs (the root search), straight
    for pairs of one size (closed form): both paths in one run."""
    params, x, v, d, rho, t_end = case_stokes_one_species()
    d = np.where(np.arange(len(d)) % 2 == 0, 87e-6, 60e-6)
    return params, x, v, d, rho, t_end


CASES = {"gas": case_gas, "gas-under-gravity": case_gas_under_gravity, "stokes-one-species": case_stokes_one_species,
         "stokes-two-sizes": case_stokes_two_sizes}


def run(case, solver):
    params, x, v, d, rho, t_end = CASES[case]()
    p = Params(collisions=True, record_collisions=True, stations=(), lag_window=0.0, sample_interval=1e-3,
               contact_solver=solver, **params)
    sim = Simulation.from_arrays(p, x, v, d, rho, seed=3).advance(t_end)
    return sim.collision_log(), sim.counters


def assert_same_log(a, b, rtol, what):
    assert len(a) == len(b), f"{what}: {len(a)} against {len(b)} collisions"
    assert np.array_equal(a["i"], b["i"]) and np.array_equal(a["j"], b["j"]), f"{what}: other pairs or order"
    err = np.max(np.abs(a["time"] - b["time"]) / np.maximum(np.abs(b["time"]), 1e-300)) if len(a) else 0.0
    assert err <= rtol, f"{what}: times differ by {err:.2e} relative"
    return err


@pytest.mark.parametrize("case", list(CASES))
def test_closed_form_equals_the_root_search(case):
    """The same run with contact times in closed form where straight (auto) and by the root search for every pair:
    the same collisions, in the same order, at the same times."""
    auto, c_auto = run(case, "auto")
    general, c_general = run(case, "root-search")
    assert len(auto) > 50, f"{case}: too few collisions ({len(auto)}) to compare"
    err = assert_same_log(auto, general, RTOL_SOLVERS, case)
    print(f"{case}: {len(auto)} collisions, largest time difference {err:.1e} relative; root iterations "
          f"{c_auto['root_iterations']} (auto) against {c_general['root_iterations']} (root search)")
    if case != "stokes-two-sizes":
        # every pair straight: the closed form answered every prediction, the root search never ran
        assert c_auto["root_iterations"] == 0 and c_general["root_iterations"] > 0
    else:
        assert 0 < c_auto["root_iterations"] < c_general["root_iterations"]


@pytest.mark.parametrize("case", ["gas-under-gravity", "stokes-one-species"])
def test_closed_form_against_the_brute_force_reference(case):
    """The closed-form path against the independent reference (its own root search on every pair)."""
    params, x, v, d, rho, t_end = CASES[case]()
    p = Params(collisions=True, record_collisions=True, stations=(), lag_window=0.0, sample_interval=1e-3, **params)
    got = Simulation.from_arrays(p, x, v, d, rho, seed=3).advance(t_end).collision_log()
    want = BruteForce(p, x, v, d, rho, seed=3).run(t_end).log_array()
    assert len(got) > 50
    assert_same_log(got, want, RTOL_REFERENCE, case)


def test_a_scene_without_collisions_loads_no_collision_code():
    """A run without collisions imports (and so compiles) none of the collision engine's modules."""
    import subprocess

    code = ("import sys, numpy as np\n"
            "from engine import Params, Simulation\n"
            "p = Params(collisions=False, stations=(), lag_window=0.0)\n"
            "x = np.array([[0.0, 0.6, 0.0], [1e-3, 0.6, 0.0]]); v = np.zeros((2, 3)); v[:, 1] = 6.5\n"
            "sim = Simulation.from_arrays(p, x, v, np.full(2, 5e-5), np.full(2, 2500.0)).advance(0.01)\n"
            "sim.snapshot(); sim.statistics()\n"
            "print(sorted(m for m in sys.modules if m.startswith('engine.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                         cwd=str(Path(__file__).resolve().parents[2]))
    assert out.returncode == 0, out.stderr
    loaded = out.stdout.strip()
    for module in ("engine.collisions", "engine.contact", "engine.neighbours", "engine.calendar"):
        assert f"'{module}'" not in loaded, f"{module} was loaded by a run without collisions: {loaded}"
