"""Hard cases of the collision engine: simultaneous collisions, touching pairs, zero-gap
lattices, slow and nearly parallel approaches, e -> 0, tau_p far from the block length, Re_p ~ 100.

References: closed forms written in each test (straight lines, 1D restitution), the brute force of
tests/engine/brute_force.py where the answer is unique, and invariants checked with plain numpy after every run:
- no NaN or infinity anywhere in the snapshot;
- no overlap past the stated tolerance: min over all pairs (periodic images, O(N²)) of |x_j - x_i| / sigma_ij
  >= 1 - 1e-9 (OVERLAP_TOLERANCE);
- no endless collisions: the run finishes within a wall-clock limit, and the collisions per particle stay below
  a stated bound.

Every engine run here goes through ``run_isolated``: a fresh Python process with a timeout, so that a hang in a
kernel becomes a test failure that says how far the run got, instead of a test suite that never returns.
"""

import json
import math
import os
import subprocess
import threading
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import engine
from engine import Params

sys.path.insert(0, str(Path(__file__).resolve().parent))
from brute_force import BruteForce, min_pair_distance_ratio  # noqa: E402

OVERLAP_TOLERANCE = 1e-9
M = 0.0254
COMPILE_LIMIT = 600   # s: a cold compile of the collision kernels on a busy machine
DECAY = dict(decay_lateral=600.0, decay_streamwise=600.0, decay_origin=0.0, decay_exponent=1.2)
RHO_F, NU = 1.205, 14.93e-6
MU = RHO_F * NU

_CHILD = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    import numba
    numba.set_num_threads(1)
    from engine import Params, Simulation
    job = json.load(open(sys.argv[2]))
    arrays = np.load(sys.argv[3])
    params = Params(**job["params"])
    # the kernels first, on a copy of the first two particles far apart: compiled or loaded from numba's cache
    x2 = arrays["x"][:2].copy(); x2[1] = x2[0] + 50 * max(arrays["d"][:2])
    Simulation.from_arrays(params, x2, arrays["v"][:2], arrays["d"][:2], arrays["rho"][:2]).advance(1e-9)
    print("KERNELS-READY", flush=True)
    sim = Simulation.from_arrays(params, arrays["x"], arrays["v"], arrays["d"], arrays["rho"], seed=job["seed"])
    t0 = time.perf_counter()
    for t in job["steps"]:
        sim.advance(t)
        c = sim.counters
        print(json.dumps({"t": t, "wall": time.perf_counter() - t0, "counters": c}), flush=True)
    s = sim.snapshot()
    log = sim.collision_log()
    np.savez(sys.argv[4], position=s.position, velocity=s.velocity, omega=s.angular_velocity,
             count=s.collision_count, log_t=log["time"], log_i=log["i"], log_j=log["j"])
""")


@pytest.fixture(scope="module", autouse=True)
def compiled_engine():
    """Compile (or load) the collision kernels once in this process, so that the isolated runs below find them in
    numba's on-disk cache and their time limits measure the run, not a cold compile (minutes on a loaded machine)."""
    from engine import Simulation

    x = np.array([[0.0, 20 * M, 0.0], [3e-4, 20 * M, 0.0]])
    v = np.array([[0.1, 6.5, 0.0], [-0.1, 6.5, 0.0]])
    for params in (base(drag="schiller-naumann", turbulence=True, lateral_period=1e-3, **DECAY),
                   base(drag="none", turbulence=False, gravity=0.0, lateral_period=1e-3, vertical_period=1e-3)):
        Simulation.from_arrays(params, x, v, np.full(2, 1e-4), np.full(2, 1000.0)).advance(2e-3).snapshot()


class Run:
    """What an isolated engine run returned."""

    def __init__(self, data, progress, d, params):
        self.position = data["position"]
        self.velocity = data["velocity"]
        self.omega = data["omega"]
        self.collision_count = data["count"]
        self.log = np.zeros(len(data["log_t"]), dtype=[("time", "f8"), ("i", "i8"), ("j", "i8")])
        self.log["time"], self.log["i"], self.log["j"] = data["log_t"], data["log_i"], data["log_j"]
        self.progress = progress
        self.counters = progress[-1]["counters"] if progress else {}
        self.wall = progress[-1]["wall"] if progress else 0.0
        self.diameter = d
        self.params = params


def run_isolated(tmp_path, params, x, v, d, rho, steps, timeout, seed=0):
    """Run the engine in a fresh process: Simulation.from_arrays(...), advance to each time in ``steps``.

    Fails the test (with the last time reached and the counters there) if it does not finish within ``timeout`` s
    of wall clock, counted from the moment its kernels are ready (a tiny run of the same Params first compiles them,
    or loads them from numba's cache, within COMPILE_LIMIT s).
    """
    fields = {k: getattr(params, k) for k in params.__dataclass_fields__}
    fields["stations"] = list(fields["stations"])
    job = tmp_path / "job.json"
    job.write_text(json.dumps(dict(params=fields, steps=[float(t) for t in steps], seed=seed)))
    arrays = tmp_path / "arrays.npz"
    np.savez(arrays, x=np.asarray(x, float), v=np.asarray(v, float), d=np.asarray(d, float),
             rho=np.asarray(rho, float))
    out = tmp_path / "out.npz"
    root = str(Path(engine.__file__).resolve().parents[1])
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    cmd = [sys.executable, "-c", _CHILD, root, str(job), str(arrays), str(out)]
    err_path = tmp_path / "stderr.txt"
    err_file = open(err_path, "w")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err_file, text=True, env=env, cwd=root)
    lines, ready = [], threading.Event()

    def read():
        for line in proc.stdout:
            if line.startswith("KERNELS-READY"):
                ready.set()
            lines.append(line)
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    # the time limit counts from the moment the kernels are ready: a cold compile on a busy machine is not a hang
    # (it gets COMPILE_LIMIT s of its own)
    if not ready.wait(COMPILE_LIMIT) and proc.poll() is None:
        proc.kill()
        pytest.fail(f"the engine's kernels were not ready within {COMPILE_LIMIT} s", pytrace=False)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        reader.join(5)
        done = [json.loads(s) for s in lines if s.startswith("{")]
        last = done[-1] if done else None
        pytest.fail(f"engine run did not finish within {timeout} s (endless collisions or a hang): "
                    + (f"last time reached {last['t']!r} s after {last['wall']:.1f} s, counters {last['counters']}; "
                       if last else f"advance({steps[0]!r}) never returned; ")
                    + f"asked for {list(steps)[:3]}...{steps[-1]!r}", pytrace=False)
    reader.join(10)
    err_file.close()
    err = err_path.read_text()
    if proc.returncode != 0:
        pytest.fail(f"engine run failed (exit {proc.returncode}): {err[-3000:]}", pytrace=False)
    progress = [json.loads(s) for s in lines if s.startswith("{")]
    return Run(np.load(out), progress, np.asarray(d, float), params)


def check_invariants(run, max_collisions_per_particle=None):
    """No NaN, no overlap past OVERLAP_TOLERANCE, bounded collisions per particle. Returns min |dx|/sigma."""
    for name in ("position", "velocity", "omega"):
        arr = getattr(run, name)
        assert np.all(np.isfinite(arr)), f"{name} has NaN/inf (first at row {int(np.argmax(~np.isfinite(arr).all(1)))})"
    closest = min_pair_distance_ratio(run.position, run.diameter, run.params.lateral_period,
                                      run.params.vertical_period)
    assert closest >= 1 - OVERLAP_TOLERANCE, (
        f"overlap: min |dx|/sigma = {closest!r} < 1 - {OVERLAP_TOLERANCE:g} (counters {run.counters})")
    if max_collisions_per_particle is not None:
        worst = int(run.collision_count.max())
        assert worst <= max_collisions_per_particle, (
            f"{worst} collisions for one particle (bound {max_collisions_per_particle}); counters {run.counters}")
    return closest


def base(**changes):
    p = dict(collisions=True, record_collisions=True, stations=(), lag_window=0.0, sample_interval=1e-3)
    p.update(changes)
    return Params(**p)


def ballistic(**changes):
    return base(drag="none", turbulence=False, gravity=0.0, **changes)


def lattice(nx, ny, nz, spacing, origin=(0.0, 0.0, 0.0)):
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    return g * spacing + np.asarray(origin, float)


def energy(run, rho):
    d = run.diameter
    m = rho * math.pi * d ** 3 / 6
    inertia = 0.4 * m * (d / 2) ** 2
    return 0.5 * np.sum(m * np.sum(run.velocity ** 2, 1)) + 0.5 * np.sum(inertia * np.sum(run.omega ** 2, 1))


def momentum(run, rho):
    m = rho * math.pi * run.diameter ** 3 / 6
    return np.sum(m[:, None] * run.velocity, axis=0)


def assert_log_matches_reference(run, bf, rtol=1e-9):
    got, want = run.log, bf.log_array()
    n = min(len(got), len(want))
    same = (got["i"][:n] == want["i"][:n]) & (got["j"][:n] == want["j"][:n])
    k = int(np.argmin(same)) if not np.all(same) else n
    rel = np.abs(got["time"][:k] - want["time"][:k]) / np.maximum(want["time"][:k], 1e-300)
    rel[(got["time"][:k] == 0) & (want["time"][:k] == 0)] = 0
    w = int(np.argmax(rel)) if k else 0
    msg = (f"engine {len(got)} collisions, reference {len(want)}, identical pairs in order for the first {k}; "
           f"max relative time difference {rel.max() if k else 0:.3e}"
           + (f" at index {w} (pair ({want['i'][w]}, {want['j'][w]}), reference {want['time'][w]!r} s, engine "
              f"{got['time'][w]!r} s), {int(np.sum(rel > rtol))} outside {rtol:g}" if k else ""))
    print("\n  " + msg)
    assert len(got) == len(want) and k == n, "different collisions: " + msg
    assert k == 0 or rel.max() <= rtol, "collision times differ: " + msg


# ------------------------------------------------------------------ simultaneous collisions
def test_three_spheres_in_line_collide_at_the_same_instant(tmp_path):
    """Equal spheres L - M - R on the x axis, gaps 0.5 sigma, L and R moving inwards at u, M at rest: both contacts at
    t = 0.5 sigma / u. For equal masses and e = 1 the sequence of binary collisions at that instant, in either order,
    is 3 collisions and ends with L at -u, M at rest, R at +u (hand-computed: exchange, exchange, exchange)."""
    d = 1e-4
    u = 0.1
    x = np.array([[0.0, 0.0, 0.0], [-1.5 * d, 0.0, 0.0], [1.5 * d, 0.0, 0.0]])
    v = np.array([[0.0, 0.0, 0.0], [u, 0.0, 0.0], [-u, 0.0, 0.0]])
    t_c = 0.5 * d / u
    run = run_isolated(tmp_path, ballistic(), x, v, np.full(3, d), np.full(3, 1000.0), [3 * t_c], timeout=60)
    check_invariants(run, max_collisions_per_particle=3)
    assert len(run.log) == 3, f"expected 3 collisions at t = {t_c} s, got {run.log.tolist()}"
    assert np.all(np.abs(run.log["time"] - t_c) <= 1e-9 * t_c), f"collision times {run.log['time']} vs {t_c}"
    np.testing.assert_allclose(run.velocity, [[0, 0, 0], [-u, 0, 0], [u, 0, 0]], atol=1e-9 * u)


@pytest.mark.parametrize("beta", [1.0, -1.0])
def test_three_spheres_in_a_triangle_collide_at_the_same_instant(tmp_path, beta):
    """Three equal spheres at the corners of an equilateral triangle moving to its centre at the same speed: all three
    pairs touch at the same instant (closed form: when the side has shrunk to sigma). The outcome of simultaneous
    contacts depends on the order of the binary collisions; what is required: the run ends, at most a handful of
    collisions, all at that instant, momentum zero, energy conserved, no overlap, and every pair receding after."""
    d = 1e-4
    u = 0.1
    side = 1.6 * d
    ang = np.array([90.0, 210.0, 330.0]) * math.pi / 180
    radius = side / math.sqrt(3)
    x = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(3)], 1)
    v = -u * x / radius
    t_c = (radius - d / math.sqrt(3)) / u
    rho = np.full(3, 1000.0)
    run = run_isolated(tmp_path, ballistic(tangential_restitution=beta), x, v, np.full(3, d), rho, [5 * t_c],
                       timeout=60)
    check_invariants(run, max_collisions_per_particle=10)
    assert 3 <= len(run.log) <= 10, f"log {run.log.tolist()}"
    assert np.all(np.abs(run.log["time"] - t_c) <= 1e-9 * t_c), f"collision times {run.log['time']} vs {t_c}"
    m = 1000.0 * math.pi * d ** 3 / 6
    assert np.max(np.abs(momentum(run, rho))) <= 1e-12 * 3 * m * u
    e0 = 0.5 * 3 * m * u * u
    assert abs(energy(run, rho) - e0) <= 1e-12 * e0
    for i in range(3):
        for j in range(i + 1, 3):
            dx = run.position[j] - run.position[i]
            assert dx @ (run.velocity[j] - run.velocity[i]) > 0, f"pair ({i}, {j}) still approaching at the end"


# ------------------------------------------------------------------ touching at t = 0
@pytest.mark.parametrize("kind", ["exact-touch", "overlap-1e-12"])
def test_touching_at_start_and_approaching_collides_at_once(tmp_path, kind):
    """Two spheres at centre distance sigma (exactly, in floating point) or sigma (1 - 1e-12), approaching at 2u:
    one collision at t = 0, velocities exchanged, then they separate."""
    d = 1e-4
    u = 0.05
    gap = 0.0 if kind == "exact-touch" else -1e-12 * d
    x = np.array([[0.0, 0.0, 0.0], [d + gap, 0.0, 0.0]])
    assert (kind != "exact-touch") or np.linalg.norm(x[1] - x[0]) == d
    v = np.array([[u, 0.0, 0.0], [-u, 0.0, 0.0]])
    run = run_isolated(tmp_path, ballistic(), x, v, np.full(2, d), np.full(2, 1000.0), [1e-3], timeout=60)
    check_invariants(run, max_collisions_per_particle=1)
    assert len(run.log) == 1 and run.log["time"][0] == 0.0, f"log {run.log.tolist()}"
    np.testing.assert_allclose(run.velocity, [[-u, 0, 0], [u, 0, 0]], atol=1e-12)


@pytest.mark.parametrize("kind", ["receding", "at-rest", "sliding"])
def test_touching_at_start_not_approaching_does_not_collide(tmp_path, kind):
    """Two touching spheres that recede (+-u along the line of centres), rest relative to each other, or slide past
    each other (relative velocity perpendicular to the line of centres): no collision, velocities unchanged."""
    d = 1e-4
    u = 0.05
    x = np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]])
    v = {"receding": [[-u, 0, 0], [u, 0, 0]], "at-rest": [[u, u, 0], [u, u, 0]],
         "sliding": [[0, u, 0], [0, -u, 0]]}[kind]
    v = np.array(v, float)
    run = run_isolated(tmp_path, ballistic(), x, v, np.full(2, d), np.full(2, 1000.0), [1e-4, 1e-3], timeout=60)
    check_invariants(run, max_collisions_per_particle=0)
    assert len(run.log) == 0
    np.testing.assert_array_equal(run.velocity, v)


def test_receding_touching_lattice(tmp_path):
    """A 4x4x4 lattice with zero gaps (spacing = d: every neighbour pair touching) expanding from its centre,
    v = 50 (x - x_c) 1/s: every touching pair recedes, so there is no collision at all."""
    d = 1e-4
    x = lattice(4, 4, 4, d)
    v = 50.0 * (x - x.mean(axis=0))
    run = run_isolated(tmp_path, ballistic(), x, v, np.full(len(x), d), np.full(len(x), 1000.0), [1e-4, 2e-3],
                       timeout=60)
    check_invariants(run, max_collisions_per_particle=0)
    assert len(run.log) == 0, f"{len(run.log)} collisions, the first {run.log[:3].tolist()}"


def test_zero_gap_lattice_ballistic_random_velocities(tmp_path):
    """A 4x4x4 lattice with zero gaps and random velocities (0.1 m/s), ballistic, fully periodic: many pairs touch
    and approach at t = 0 and collide at once, in some order. Required: finishes, no overlap, momentum and energy
    conserved (e = 1, beta = +1), collisions per particle bounded (100 over 2 ms; the gas has ~10 per particle)."""
    d = 1e-4
    x = lattice(4, 4, 4, d)
    rng = np.random.default_rng(21)
    v = rng.normal(0, 0.1, x.shape)
    rho = np.full(len(x), 1000.0)
    box = 4 * d * 1.5
    run = run_isolated(tmp_path, ballistic(lateral_period=box, vertical_period=box), x, v, np.full(len(x), d), rho,
                       [1e-6, 1e-4, 1e-3, 2e-3], timeout=60)
    print(f"\n[zero-gap ballistic lattice] {len(run.log)} collisions, {int(np.sum(run.log['time'] == 0))} at t = 0, "
          f"wall {run.wall:.2f} s, counters {run.counters}")
    check_invariants(run, max_collisions_per_particle=100)
    assert np.sum(run.log["time"] == 0.0) > 0, "touching approaching pairs must collide at t = 0"
    m = 1000.0 * math.pi * d ** 3 / 6
    p0 = np.sum(m * v, axis=0)
    e0 = 0.5 * m * np.sum(v * v)
    assert np.max(np.abs(momentum(run, rho) - p0)) <= 1e-12 * m * np.sum(np.linalg.norm(v, axis=1))
    assert abs(energy(run, rho) - e0) <= 1e-12 * e0


@pytest.mark.parametrize("flow", ["decaying", "homogeneous"])
def test_zero_gap_lattice_in_turbulence(tmp_path, flow):
    """The puff's hard start: a 4x4x4 lattice of corn pollen (87 um, 1000 kg/m³) with ZERO gaps at y/M = 20, all
    released at the mean flow minus the settling speed (no relative velocity), Schiller-Naumann drag, turbulence on
    (each sphere its own eddy: neighbours are pushed into each other from t = 0), e = 1, lateral period 3x the
    lattice. Required over 5 ms: finishes within 60 s, no overlap past 1e-9 sigma, at most 1000 collisions per
    particle, no NaN."""
    d = 87e-6
    x = lattice(4, 4, 4, d, (0, 20 * M, 0))
    n = len(x)
    v = np.zeros((n, 3)) + [0, 6.55 - 0.51, 0]
    changes = dict(drag="schiller-naumann", turbulence=True, lateral_period=12 * d, **DECAY)
    if flow == "homogeneous":
        changes.update(turbulence_model="homogeneous", homogeneous_variance_lateral=0.01,
                       homogeneous_variance_streamwise=0.01, homogeneous_eddy_lifetime=1e-3)
    run = run_isolated(tmp_path, base(**changes), x, v, np.full(n, d), np.full(n, 1000.0),
                       [1e-8, 1e-6, 1e-4, 1e-3, 5e-3], timeout=60)
    print(f"\n[zero-gap lattice, {flow}] {len(run.log)} collisions, wall {run.wall:.2f} s, counters {run.counters}")
    check_invariants(run, max_collisions_per_particle=1000)


def test_pair_pressed_together_from_rest(tmp_path):
    """The smallest form of the zero-gap case: two touching corn-pollen-sized spheres, one above the other, with the
    same velocity, Stokes drag, turbulence off; the upper one is denser (2000 vs 1000 kg/m³), so it relaxes to the
    fluid more slowly and the pair is pressed together from t = 0. Required over 1 ms: finishes within 60 s, no
    overlap past 1e-9 sigma, at most 1000 collisions."""
    d = 87e-6
    x = np.array([[0.0, 0.5, 0.0], [0.0, 0.5 + d, 0.0]])
    v = np.array([[0.0, 6.0, 0.0], [0.0, 6.0, 0.0]])
    params = base(drag="stokes", turbulence=False)
    run = run_isolated(tmp_path, params, x, v, np.full(2, d), np.array([1000.0, 2000.0]),
                       [1e-10, 1e-8, 1e-6, 1e-4, 1e-3], timeout=60)
    print(f"\n[pressed pair] {len(run.log)} collisions, wall {run.wall:.2f} s, counters {run.counters}")
    check_invariants(run, max_collisions_per_particle=1000)


# ------------------------------------------------------------------ slow and nearly parallel approaches
@pytest.mark.parametrize("gap,closing", [(1e-7, 1e-6), (1e-6, 1e-8)], ids=["gap1e-7-closing1e-6", "gap1e-6-closing1e-8"])
def test_nearly_parallel_slow_approach(tmp_path, gap, closing):
    """Two spheres moving side by side at 0.01 m/s along x, centres sigma (1 + gap) apart along y; the lower one
    creeps up at ``closing`` m/s and drifts along x at 300 x closing (the relative velocity is nearly perpendicular to
    the line of centres). Contact time from the closed form (quadratic of the straight lines; positions stay below
    1e-3 m so that double precision resolves the approach); exactly one collision; time to 1e-9 relative; none
    afterwards (they recede)."""
    d = 1e-4
    x = np.array([[0.0, 0.0, 0.0], [0.0, d * (1 + gap), 0.0]])
    v = np.array([[0.01, 0.0, 0.0], [0.01 + 300 * closing, -closing, 0.0]])
    dx, dv = x[1] - x[0], v[1] - v[0]
    a, b, c = dv @ dv, dx @ dv, dx @ dx - d * d
    assert b * b - a * c > 0, "the configuration must touch"
    t_c = c / (-b + math.sqrt(b * b - a * c))
    t_end = 3 * t_c
    run = run_isolated(tmp_path, ballistic(), x, v, np.full(2, d), np.full(2, 1000.0),
                       np.linspace(0, t_end, 11)[1:], timeout=60)
    check_invariants(run, max_collisions_per_particle=1)
    assert len(run.log) == 1, f"log {run.log.tolist()}"
    got = float(run.log["time"][0])
    assert abs(got - t_c) <= 1e-9 * t_c, (
        f"contact time: engine {got!r} s, closed form {t_c!r} s (relative {abs(got - t_c) / t_c:.3e}; normal approach "
        f"speed at contact {(-(dx + dv * t_c) @ dv) / d:.3e} m/s)")


# ------------------------------------------------------------------ e -> 0
@pytest.mark.parametrize("e", [0.01, 0.0])
def test_nearly_perfectly_inelastic_dense_puff(tmp_path, e):
    """A dense puff with e -> 0: hollow glass (46.5 um, 260 kg/m³) on a 5x5x5 lattice with 5 % gaps at y/M = 20,
    random initial velocities 0.05 m/s, decaying turbulence, Schiller-Naumann drag, lateral period. With e ~ 0 a pair
    stops its normal relative motion at each contact and the drag and eddies press it together again: the classic
    trap for endless collisions. Required over 3 ms: finishes within 60 s, no overlap past 1e-9 sigma, at most
    1000 collisions per particle."""
    d = 46.5e-6
    spacing = d * 1.05
    x = lattice(5, 5, 5, spacing, (0, 20 * M, 0))
    n = len(x)
    rng = np.random.default_rng(31)
    v = rng.normal(0, 0.05, (n, 3)) + [0, 6.5, 0]
    params = base(drag="schiller-naumann", turbulence=True, restitution=e, lateral_period=5 * spacing, **DECAY)
    run = run_isolated(tmp_path, params, x, v, np.full(n, d), np.full(n, 260.0),
                       [1e-6, 1e-5, 1e-4, 1e-3, 3e-3], timeout=60)
    print(f"\n[e = {e} dense puff] {len(run.log)} collisions, wall {run.wall:.2f} s, counters {run.counters}")
    check_invariants(run, max_collisions_per_particle=1000)


@pytest.mark.parametrize("e", [0.01, 0.0])
def test_inelastic_collapse_of_a_converging_cluster(tmp_path, e):
    """Ballistic (no fluid, no gravity) cluster of 64 spheres on a lattice with 5 % gaps, all moving to the centre
    at 0.1 m/s plus 0.02 m/s noise, e = 0.01 or 0: the textbook inelastic collapse. Required over 2 ms: finishes,
    no overlap past 1e-9 sigma, at most 1000 collisions per particle, momentum conserved, energy not increased."""
    d = 1e-4
    x = lattice(4, 4, 4, 1.05 * d)
    rng = np.random.default_rng(41)
    c = x - x.mean(axis=0)
    v = -0.1 * c / np.linalg.norm(c, axis=1)[:, None] + rng.normal(0, 0.02, x.shape)
    rho = np.full(len(x), 1000.0)
    run = run_isolated(tmp_path, ballistic(restitution=e), x, v, np.full(len(x), d), rho,
                       [1e-5, 1e-4, 1e-3, 2e-3], timeout=60)
    print(f"\n[inelastic collapse e = {e}] {len(run.log)} collisions, wall {run.wall:.2f} s, counters {run.counters}")
    check_invariants(run, max_collisions_per_particle=1000)
    m = 1000.0 * math.pi * d ** 3 / 6
    p0 = np.sum(m * v, axis=0)
    assert np.max(np.abs(momentum(run, rho) - p0)) <= 1e-12 * m * np.sum(np.linalg.norm(v, axis=1))
    assert energy(run, rho) <= 0.5 * m * np.sum(v * v) * (1 + 1e-12)


# ------------------------------------------------------------------ tau_p against the block, Re_p ~ 100
def puff_case(d, rho_p, gap, noise, t_end, seed, **changes):
    """A 4x4x4 lattice at y/M = 20 in decaying turbulence (T_I shortened with eddy_time_constant 0.003 so that eddies
    change within the run), Schiller-Naumann drag, lateral period 2x the lattice."""
    spacing = d * (1 + gap)
    x = lattice(4, 4, 4, spacing, (0, 20 * M, 0))
    n = len(x)
    rng = np.random.default_rng(seed)
    v = rng.normal(0, noise, (n, 3)) + [0, 6.55, 0]
    p = dict(drag="schiller-naumann", turbulence=True, eddy_time_constant=0.003, lateral_period=8 * spacing, **DECAY)
    p.update(changes)
    return base(**p), x, v, np.full(n, d), np.full(n, rho_p), t_end


TAU_CASES = {
    # name: (d, rho_p, gap, noise m/s, t_end s, Params changes)
    "hollow-glass-tau-1.7ms-block-5ms": (46.5e-6, 260.0, 0.1, 0.05, 6e-3,
                                         dict(collision_block=5e-3, sample_interval=5e-3)),
    # (the tiny spheres follow their eddies and collide often: a shorter run, one-diameter gaps, so that the
    # comparison stays within a few collisions per particle; the whole run is then one 2 ms block, 65 tau)
    "tau-30us-block-5ms": (10e-6, 100.0, 1.0, 0.05, 2e-3, dict(collision_block=5e-3, sample_interval=5e-3)),
    "copper-tau-60ms-block-0.1ms": (46.5e-6, 8900.0, 0.05, 0.02, 2e-3, dict(collision_block=1e-4)),
}


@pytest.mark.parametrize("name", list(TAU_CASES))
def test_tau_far_from_the_block_length(tmp_path, name):
    """tau_p far smaller than the collision block (hollow glass, tau = 1.7 ms, block 5 ms; a 10 um, 100 kg/m³ sphere,
    tau = 31 us, block 5 ms) and far larger (copper, tau ~ 60 ms, block 0.1 ms): the engine's log equals the brute
    force's (same pairs and order, times to 1e-9), no overlap, no NaN."""
    d, rho_p, gap, noise, t_end, changes = TAU_CASES[name]
    params, x, v, dd, rho, t_end = puff_case(d, rho_p, gap, noise, t_end, seed=51, **changes)
    tau = rho_p * d * d / (18 * MU)
    run = run_isolated(tmp_path, params, x, v, dd, rho, [t_end], timeout=60)
    bf = BruteForce(params, x, v, dd, rho).run(t_end)
    print(f"\n[{name}] tau_St = {tau:.3g} s, block {params.collision_block:g} s: {len(run.log)} collisions, "
          f"counters {run.counters}")
    check_invariants(run)
    assert len(bf.log) >= 5, f"the case must have collisions to compare (reference: {len(bf.log)})"
    assert_log_matches_reference(run, bf)


def test_large_particle_reynolds_numbers(tmp_path):
    """Re_p up to O(100): 200 um glass spheres (2500 kg/m³) thrown with slips of several m/s (random 4 m/s per
    component) into decaying turbulence, Schiller-Naumann drag (f ~ 3), lattice with 20 % gaps: the engine's log
    equals the brute force's, no overlap, no NaN; the initial Re_p reaches at least 100."""
    d = 200e-6
    params, x, v, dd, rho, t_end = puff_case(d, 2500.0, 0.2, 4.0, 2e-4, seed=61)
    re = np.linalg.norm(v - [0, 6.55, 0], axis=1) * d / NU
    assert re.max() >= 100, f"max Re_p {re.max():.1f}"
    run = run_isolated(tmp_path, params, x, v, dd, rho, [t_end], timeout=60)
    bf = BruteForce(params, x, v, dd, rho).run(t_end)
    print(f"\n[Re_p up to {re.max():.0f}] {len(run.log)} collisions, counters {run.counters}")
    check_invariants(run)
    assert len(bf.log) >= 5
    assert_log_matches_reference(run, bf)
