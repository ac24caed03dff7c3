"""Bad input gives a clear error that names what is wrong: never a crash deep in a kernel,
never a hang, never a silent wrong result.

Reference: the contract itself. Each case checks the exception type and that the message names the offending
argument or Params field (and, where there is one, the allowed range).
"""

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from engine import Params, Simulation

pytestmark = pytest.mark.usefixtures("single_numba_thread")

P = Params(collisions=False, turbulence=False, stations=(), lag_window=0.0)
X = np.zeros((2, 3)) + [0.0, 0.5, 0.0]
V = np.zeros((2, 3))
D = np.full(2, 50e-6)
R = np.full(2, 1000.0)


def make(positions=X, velocities=V, diameters=D, densities=R, params=P, **kw):
    return Simulation.from_arrays(params, positions, velocities, diameters, densities, **kw)


@pytest.mark.parametrize("kwargs, words", [
    (dict(positions=np.zeros((2, 2))), ["positions", "shape"]),
    (dict(positions=np.zeros(3)), ["positions", "shape"]),
    (dict(positions="abc"), ["positions", "numbers"]),
    (dict(positions=[[0, 0.5, 0], [0, 0.5]]), ["positions"]),
    (dict(velocities=np.zeros((3, 3))), ["velocities", "shape"]),
    (dict(diameters=np.full(3, 50e-6)), ["diameters", "shape"]),
    (dict(densities=np.full((2, 1), 1000.0)), ["densities", "shape"]),
    (dict(positions=np.array([[0, np.nan, 0], [0, 0.5, 0]])), ["positions", "NaN"]),
    (dict(velocities=np.array([[0, np.inf, 0], [0, 0, 0]])), ["velocities", "infinite"]),
    (dict(diameters=[np.nan, 50e-6]), ["diameters", "NaN"]),
    (dict(densities=[1000.0, np.nan]), ["densities", "NaN"]),
    (dict(diameters=[0.0, 50e-6]), ["diameters", "> 0"]),
    (dict(diameters=[50e-6, -50e-6]), ["diameters", "> 0", "particle 1"]),
    (dict(densities=[1000.0, 1.0]), ["densities", "fluid density", "particle 1"]),
    (dict(positions=np.zeros((0, 3)), velocities=np.zeros((0, 3)), diameters=[], densities=[]), ["empty"]),
    (dict(seed=-1), ["seed"]),
    (dict(seed=1.5), ["seed"]),
    (dict(seed="1"), ["seed"]),
    (dict(seed=True), ["seed"]),
    (dict(seed=None), ["seed"]),
    (dict(seed=2 ** 63), ["seed"]),
    (dict(species=[0, -1]), ["species"]),
    (dict(species=[0.0, 1.0]), ["species"]),
    (dict(species=[0]), ["species"]),
])
def test_from_arrays_rejects_bad_arrays(kwargs, words):
    with pytest.raises(ValueError) as err:
        make(**kwargs)
    for word in words:
        assert word in str(err.value), (word, str(err.value))


def test_overlapping_spheres_are_refused_with_the_pair_and_the_depth():
    """With collisions on, two spheres closer than their contact distance by more than round-off have no defined
    contact normal: refused, naming the pair and the depth. Touching (or overlapping by round-off) is accepted, across a
    periodic boundary too; without collisions overlaps do not matter and are accepted."""
    p = Params(collisions=True, turbulence=False, stations=(), lag_window=0.0, lateral_period=1e-3)
    same = np.array([[0.0, 0.5, 0.0], [2e-4, 0.5, 0.0], [2e-4, 0.5, 0.0]])
    with pytest.raises(ValueError) as err:
        Simulation.from_arrays(p, same, np.zeros((3, 3)), np.full(3, 50e-6), np.full(3, 1000.0))
    message = str(err.value)
    assert "particles 1 and 2" in message and "overlap by 5e-05 m" in message, message
    deep = np.array([[0.0, 0.5, 0.0], [40e-6, 0.5, 0.0]])
    with pytest.raises(ValueError, match=r"particles 0 and 1 overlap by 1e-05 m"):
        Simulation.from_arrays(p, deep, np.zeros((2, 3)), np.full(2, 50e-6), np.full(2, 1000.0))
    across = np.array([[10e-6, 0.5, 0.0], [1e-3 - 30e-6, 0.5, 0.0]])          # 40 um apart through the boundary
    with pytest.raises(ValueError, match="particles 0 and 1"):
        Simulation.from_arrays(p, across, np.zeros((2, 3)), np.full(2, 50e-6), np.full(2, 1000.0))
    touching = np.array([[0.0, 0.5, 0.0], [50e-6 * (1 - 1e-15), 0.5, 0.0], [1e-4, 0.5, 0.0]])
    Simulation.from_arrays(p, touching, np.zeros((3, 3)), np.full(3, 50e-6), np.full(3, 1000.0))
    Simulation.from_arrays(P, same, np.zeros((3, 3)), np.full(3, 50e-6), np.full(3, 1000.0))


def test_from_arrays_needs_params():
    with pytest.raises(TypeError, match="Params"):
        Simulation.from_arrays({"gravity": 9.81}, X, V, D, R)


def test_good_edge_cases_are_accepted():
    """Not errors: a neutrally buoyant particle (rho_p = rho), one particle, numpy integer seeds, list inputs."""
    make(densities=[1000.0, P.fluid_density]).advance(0.01)
    Simulation.from_arrays(P, [[0, 0.5, 0]], [[0, 0, 0]], [50e-6], [1000.0], seed=np.int64(3)).advance(0.01)
    make(seed=2 ** 63 - 1)


@pytest.mark.parametrize("field, value, words", [
    ("fluid_kinematic_viscosity", -1e-5, ["> 0"]),
    ("fluid_kinematic_viscosity", 0.0, ["> 0"]),
    ("fluid_kinematic_viscosity", "1e-5", ["finite number"]),
    ("drag", "newton", ["schiller-naumann", "stokes", "none"]),
    ("restitution", 1.5, ["<= 1"]),
    ("restitution", -0.1, [">= 0"]),
    ("tangential_restitution", -1.5, [">= -1"]),
    ("gravity", math.nan, ["finite"]),
    ("mean_flow", math.nan, ["finite"]),
    ("fluid_density", math.inf, ["finite"]),
    ("turbulence_model", "les", ["decaying", "homogeneous"]),
    ("turbulence", 1, ["True or False"]),
    ("collisions", "no", ["True or False"]),
    ("drag_refresh_interval", 0.0, ["None", "> 0"]),
    ("drag_refresh_interval", math.nan, ["None", "> 0"]),
    ("lateral_period", -1.0, ["None", "> 0"]),
    ("sample_interval", -1e-3, ["> 0"]),
    ("sample_interval", 0.0, ["> 0"]),
    ("stations", (73.0, 41.0), ["increasing"]),
    ("stations", (math.nan,), ["finite"]),
    ("stations", "14", ["y/M"]),            # used to become the stations (1.0, 4.0) silently
    ("stations", ("x",), ["y/M"]),          # used to fail in float() without naming the field
    ("stations", None, ["y/M"]),
    ("stations", (True,), ["y/M"]),
    ("homogeneous_eddy_lifetime", 0.0, ["> 0"]),
    ("homogeneous_variance_lateral", -1.0, [">= 0"]),
    ("eddy_time_constant", -0.3, ["> 0"]),
    ("decay_exponent", math.nan, ["finite"]),
    ("grid_mesh", 0.0, ["> 0"]),
    ("lag_window", -0.1, [">= 0"]),
    ("drag_refresh", "always", ["error-bound", "eddies-and-collisions"]),
    ("drag_refresh", None, ["error-bound"]),
    ("drag_tolerance", 0.0, ["> 0"]),
    ("drag_tolerance", 0.9, ["<= 0.5"]),
    ("drag_tolerance", "0.01", ["finite number"]),
    ("eddy_start", "random", ["stationary", "synchronised"]),
    ("contact_solver", "newton", ["auto", "root-search"]),
    ("collision_detection", "tree", ["exact", "stepped"]),
    ("collision_detection", None, ["exact", "stepped"]),
    ("collision_step", 0.0, ["> 0"]),
    ("collision_step", -1e-4, ["> 0"]),
    ("collision_step", math.inf, ["finite"]),
    ("collision_step", "1e-4", ["finite number"]),
    ("collision_neighbours", "k0", ["'k<N>'", "N >= 1"]),
    ("collision_neighbours", "k2.5", ["'k<N>'"]),
    ("collision_neighbours", "r0.5", ["'r<x>'", "x >= 1"]),
    ("collision_neighbours", "rnan", ["'r<x>'"]),
    ("collision_neighbours", "nearest", ["'reach'", "'k<N>'", "'r<x>'"]),
    ("collision_neighbours", 6, ["'reach'", "'k<N>'"]),
])
def test_params_reject_bad_values(field, value, words):
    """Params(field=bad) raises ValueError whose message names Params.<field> and the allowed values."""
    with pytest.raises(ValueError) as err:
        Params(**{field: value})
    message = str(err.value)
    assert f"Params.{field}" in message, message
    for word in words:
        assert word in message, (word, message)


def test_params_reject_inconsistent_switches():
    with pytest.raises(ValueError, match="Params.turbulence"):
        Params(turbulence=True, drag="none")
    # decaying turbulence needs a mean flow: eps = -V dk/dy (V = 0 used to divide by zero inside the kernels)
    with pytest.raises(ValueError, match="Params.mean_flow"):
        Params(mean_flow=0.0)
    Params(mean_flow=0.0, turbulence=False)
    Params(mean_flow=0.0, turbulence_model="homogeneous")


def test_params_reject_unknown_fields():
    with pytest.raises(TypeError, match="viscosity"):
        Params(viscosity=1e-5)
    with pytest.raises(ValueError, match="viscosity"):
        Params().replace(viscosity=1e-5)
    with pytest.raises(ValueError, match="Params.restitution"):
        Params().replace(restitution=2.0)


def test_params_are_frozen():
    with pytest.raises(AttributeError):
        Params().gravity = 1.0


@pytest.mark.parametrize("t_end", [0.05, -1.0, math.nan, math.inf])
def test_advance_rejects_backwards_or_non_finite_times(t_end):
    sim = make().advance(0.1)
    with pytest.raises(ValueError, match="advance"):
        sim.advance(t_end)
    sim.advance(0.1)  # the same time again is allowed (nothing happens)
    assert sim.time == 0.1


@pytest.mark.parametrize("y_over_m", [-3.0, 0.0, 1.9])
def test_release_at_or_below_the_virtual_origin(y_over_m):
    """Decaying turbulence is undefined at or below y/M = xi0 (here 2): a clear error at creation naming the
    particle and the origin."""
    params = Params(collisions=False, decay_origin=2.0, stations=(), lag_window=0.0)
    x = np.array([[0.0, 0.5, 0.0], [0.0, y_over_m * params.grid_mesh, 0.0]])
    with pytest.raises(ValueError) as err:
        make(positions=x, params=params)
    assert "particle 1" in str(err.value) and "virtual origin" in str(err.value), str(err.value)


def test_particle_falling_to_the_virtual_origin_stops_with_an_error():
    """A copper sphere released 1 mm above the origin with a weak mean flow (0.1 m/s < v_t) falls towards it.

    Before the fix in engine/flow.py the eddy lifetime T_I ∝ (y/M - xi0) made this a Zeno sequence and advance()
    never returned, so this runs in a subprocess with a time limit: it must end, with the virtual-origin error.
    """
    code = textwrap.dedent("""
        import numpy as np
        from engine import Params, Simulation
        p = Params(collisions=False, decay_origin=0.0, mean_flow=0.1, stations=(), lag_window=0.0)
        sim = Simulation.from_arrays(p, [[0, 1e-3, 0]], [[0, 0, 0]], [46.5e-6], [8900.0])
        try:
            sim.advance(0.2)
        except RuntimeError as err:
            print("ERROR:", err)
        else:
            print("NO ERROR", sim.snapshot().position)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ERROR:" in out.stdout and "virtual origin" in out.stdout, out.stdout
