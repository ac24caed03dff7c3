"""Small shared fixtures: the fluid constants of the experiment (air) and an independent terminal-velocity solver.

Nothing here calls the engine: these are the reference values the tests compare the engine against.
"""

import math
import os
import sys
from pathlib import Path

# at least two numba threads, even on a one-core machine or with NUMBA_NUM_THREADS=1 (the threads then share a core),
# so that the tests comparing one thread with several always run; numba reads this when it is first imported, which
# is after this file (nothing above imports it)
if int(os.environ.get("NUMBA_NUM_THREADS") or os.cpu_count() or 1) < 2:
    os.environ["NUMBA_NUM_THREADS"] = "2"

# no compile ahead in the test process and the processes it starts (engine/ahead.py): a test session compiles kernels
# of every kind of run, some called directly, while a child would be saving the first run's; the tests of the
# compile ahead turn it on where they start the processes that use it
os.environ["PUFFVIZ_COMPILE_AHEAD"] = "0"

# tests/engine/ mirrors the engine package and has no __init__.py, and pytest puts tests/ at the front of sys.path
# for this conftest: a bare ``import engine`` would then find tests/engine as a namespace package before an
# editable install's finder is asked. Putting the repository root first makes ``import engine`` the real package
# whether pytest is started as ``python -m pytest`` (cwd on the path) or as ``pytest`` from anywhere.
_ROOT = str(Path(__file__).resolve().parents[1])
if sys.path[:1] != [_ROOT]:
    sys.path.insert(0, _ROOT)

import pytest
from scipy.optimize import brentq

AIR_DENSITY = 1.205            # kg/m³
AIR_KINEMATIC_VISCOSITY = 14.93e-6  # m²/s
GRAVITY = 9.81                 # m/s²

# The four Snyder & Lumley particles (the paper's Table): name -> (diameter m, density kg/m³)
SNYDER_LUMLEY_PARTICLES = {
    "hollow-glass": (46.5e-6, 260.0),
    "corn-pollen": (87.0e-6, 1000.0),
    "glass": (87.0e-6, 2500.0),
    "copper": (46.5e-6, 8900.0),
}


def reference_terminal_velocity(diameter, density, drag="schiller-naumann", rho=AIR_DENSITY,
                                nu=AIR_KINEMATIC_VISCOSITY, g=GRAVITY):
    """Terminal settling speed (m/s) from the force balance on a sphere, solved with brentq.

    Weight less buoyancy = drag:  (pi/6) d³ (rho_p - rho) g = 3 pi mu d v f(Re),  Re = v d / nu,
    f = 1 + 0.15 Re^0.687 (Schiller-Naumann) or 1 (Stokes). Written from the physics, not from engine code.
    """
    mu = rho * nu
    weight = math.pi / 6.0 * diameter ** 3 * (density - rho) * g

    def balance(v):
        re = v * diameter / nu
        f = 1.0 + 0.15 * re ** 0.687 if drag == "schiller-naumann" else 1.0
        return 3.0 * math.pi * mu * diameter * v * f - weight

    v_stokes = weight / (3.0 * math.pi * mu * diameter)
    return brentq(balance, 0.0, v_stokes * 1.0000001, xtol=1e-15, rtol=1e-15, maxiter=500)


@pytest.fixture(scope="session")
def air():
    """The fluid (air at the experiment's conditions): density rho, kinematic viscosity nu, dynamic viscosity
    mu = rho nu, g."""
    return {"rho": AIR_DENSITY, "nu": AIR_KINEMATIC_VISCOSITY, "mu": AIR_DENSITY * AIR_KINEMATIC_VISCOSITY,
            "g": GRAVITY}


@pytest.fixture(scope="session")
def terminal_speed():
    """The independent terminal-velocity solver above, as a fixture: terminal_speed(d, rho_p, drag=...)."""
    return reference_terminal_velocity


@pytest.fixture(scope="session")
def snyder_lumley_particles():
    """name -> (diameter m, density kg/m³) of the four scenes."""
    return dict(SNYDER_LUMLEY_PARTICLES)


@pytest.fixture(scope="module")
def single_numba_thread():
    """Run the engine's numba kernels on one thread for the duration of a test module (opt in with
    ``pytestmark = pytest.mark.usefixtures("single_numba_thread")``).

    Why: results do not depend on the thread count (the particles are split into a fixed number of chunks;
    tests/engine/test_reproducibility.py checks it), but on a small machine shared with other processes the many
    short parallel regions of the kernels (a few per sample) wait for a free core each time, and a test module
    became up to 10x slower with two threads than with one.
    """
    import numba

    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(previous)


@pytest.fixture(scope="session")
def warm_engine():
    """Compile (or load from numba's cache) the kernels of short runs with and without collisions once, in the test
    process, so that tests with a time limit on their first frame (the app's) do not time the compiler."""
    from puffviz.bench.app import warm_engine as warm

    warm()
