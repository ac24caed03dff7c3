"""Simulation.counters against independent tallies of the same run: the collision log (one row per collision), the
per-particle collision counts of the snapshot (two per collision) and the eddy draws (at least one per particle, the
first at t = 0; none without turbulence). Counts are exact: no tolerance."""

import numpy as np

from engine import Params, Simulation


def _run(turbulence):
    rng = np.random.default_rng(3)
    n, d = 200, 1e-4
    box = 3e-3
    g = np.stack(np.meshgrid(*(np.arange(6),) * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    x = (g + 0.5) * box / 6 + [0.0, 0.5, 0.0]
    v = rng.normal(0, 0.3, (n, 3)) + [0.0, 6.55, 0.0]
    params = Params(collisions=True, record_collisions=True, turbulence=turbulence, turbulence_model="homogeneous",
                    homogeneous_variance_lateral=0.04, homogeneous_variance_streamwise=0.04,
                    homogeneous_eddy_lifetime=2e-4, lateral_period=box, vertical_period=box, stations=(),
                    lag_window=0.0)
    sim = Simulation.from_arrays(params, x, v, np.full(n, d), np.full(n, 1000.0))
    return sim.advance(2e-3)


def test_counters_match_the_log_and_the_snapshot():
    for turbulence in (True, False):
        sim = _run(turbulence)
        c = sim.counters
        assert c["collisions"] > 0
        assert c["collisions"] == len(sim.collision_log())
        assert 2 * c["collisions"] == int(sim.snapshot().collision_count.sum())
        if turbulence:
            assert c["eddies"] > sim.n_particles
        else:
            assert c["eddies"] == 0


def test_snapshot_is_the_state_at_its_time_and_stays_so():
    """Simulation.snapshot against the state table read column by column (engine/layout.py) and the trajectory
    formula of engine/motion.py written out in numpy: the same numbers (positions to round-off, the rest exactly),
    read-only, and unchanged when the run goes on."""
    from engine.layout import A, COLLISIONS, DIAMETER, OMEGA, SPECIES, T0, TAU, UF, V0, X0

    sim = _run(True)
    F, I = sim._state.F, sim._state.I
    snap = sim.snapshot()
    s = (snap.time - F[:, T0])[:, None]
    tau = F[:, TAU][:, None]
    e = -np.expm1(-s / tau)
    a, v0 = F[:, A:A + 3], F[:, V0:V0 + 3]
    np.testing.assert_allclose(snap.position - sim._origin, F[:, X0:X0 + 3] + (s - tau * e) * a + tau * e * v0,
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(snap.velocity, e * a + (1 - e) * v0, rtol=1e-14, atol=1e-15)
    for name, column in (("angular_velocity", F[:, OMEGA:OMEGA + 3]), ("collision_count", I[:, COLLISIONS]),
                         ("fluid_velocity_seen", F[:, UF:UF + 3]), ("diameter", F[:, DIAMETER]),
                         ("species", I[:, SPECIES])):
        value = getattr(snap, name)
        assert value.dtype == column.dtype and np.array_equal(value, column), name
    assert snap.collision_count.sum() > 0
    kept = {name: np.array(getattr(snap, name)) for name in snap._fields[1:]}
    for name in kept:
        assert not getattr(snap, name).flags.writeable, name
    sim.advance(4e-3)
    for name, value in kept.items():
        assert np.array_equal(getattr(snap, name), value), f"{name} changed with the run"
    assert not np.array_equal(sim.snapshot().position, snap.position)
