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
