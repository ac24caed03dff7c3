"""Small shared fixtures: the fluid constants of the experiment (air) and an independent terminal-velocity solver.

Nothing here calls the engine: these are the reference values the tests compare the engine against.
"""

import contextlib
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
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

# seconds the quick bench (tests/test_bench.py) may take, started at collection, before its tests give up on it: on
# this project's 2-core machine it took about 6.5 minutes alone and up to 15 beside the rest of the suite
QUICK_BENCH_LIMIT_S = 2400.0
BROWSER_SECTIONS = ("app", "soak")     # the quick bench's sections that serve the app to Chromium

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


class QuickBench:
    """``puffviz bench --quick`` in a process of its own, started as soon as the session has collected a test that
    reads its report (tests/test_bench.py), so that its cold starts, browser sections and compile work run beside
    the rest of the suite on the machine's second core instead of after it (a third of the suite's time when it ran
    in the test process).

    Its sections that serve the app to Chromium run first, while the suite runs the engine's tests: the suite's own
    browser tests come later, and two apps served and measured at once on two cores answered clicks seconds late.
    It gets a numba cache folder of its own: numba's cache index is read, extended and written back without a lock,
    so two processes that compile and save kernels of other signatures into one folder at the same time could leave
    an entry pointing at the wrong code (engine/ahead.py). Its output goes to a log whose end is shown if it fails.
    """

    def __init__(self):
        self.folder = Path(tempfile.mkdtemp(prefix="puffviz-quick-bench-"))
        self.out = self.folder / "report"
        self.log = self.folder / "bench.log"
        env = {**os.environ, "NUMBA_CACHE_DIR": str(self.folder / "numba-cache")}
        from puffviz.bench import SECTIONS
        sections = [*BROWSER_SECTIONS, *(k for k in SECTIONS if k not in BROWSER_SECTIONS)]
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen([sys.executable, "-m", "puffviz", "bench", "--quick", "--out", str(self.out),
                                          "--sections", ",".join(sections)],
                                         stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                         cwd=_ROOT, start_new_session=True)
        self.started = time.monotonic()

    def report(self) -> Path:
        """The report folder once the bench has ended with status 0; a test failure with the log's end otherwise."""
        try:
            rc = self.proc.wait(timeout=max(1.0, QUICK_BENCH_LIMIT_S - (time.monotonic() - self.started)))
        except subprocess.TimeoutExpired:
            self.stop()
            pytest.fail(f"puffviz bench --quick ran past {QUICK_BENCH_LIMIT_S:.0f} s:\n{self.log_tail()}")
        if rc != 0:
            pytest.fail(f"puffviz bench --quick ended with status {rc}:\n{self.log_tail()}")
        return self.out

    def log_tail(self, chars: int = 4000) -> str:
        return self.log.read_text(errors="replace")[-chars:]

    def stop(self):
        """End the bench and everything it started (its own process group), and remove its folder."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        shutil.rmtree(self.folder, ignore_errors=True)


_QUICK_BENCH = pytest.StashKey[QuickBench]()


def pytest_collection_finish(session):
    if any("quick_bench_report" in getattr(item, "fixturenames", ()) for item in session.items):
        session.config.stash[_QUICK_BENCH] = QuickBench()


def pytest_unconfigure(config):
    bench = config.stash.get(_QUICK_BENCH, None)
    if bench is not None:
        bench.stop()


@pytest.fixture(scope="session")
def quick_bench_report(request):
    """The folder of ``puffviz bench --quick``'s report (started at collection, see :class:`QuickBench`)."""
    bench = request.config.stash.get(_QUICK_BENCH, None)
    if bench is None:
        bench = request.config.stash[_QUICK_BENCH] = QuickBench()
    return bench.report()
