"""The gas lesson (puffviz.app.gas) against its closed forms: the speeds relax to the Maxwell-Boltzmann distribution
of the temperature measured from the velocities, and the collision rate equals Enskog's with the Carnahan-Starling
contact value at the scene's volume fraction 0.1; and the app shows both while the gas scene runs.

The runs start from the gas scene's own release (2,000 spheres of 1 mm at φ = 0.1 in a periodic box), but with every
particle at the same speed in a random direction, so that the distribution is far from Maxwell-Boltzmann at t = 0
and only the collisions can bring it there (the tests check that the test would have noticed at t = 0).
"""

import math

import numpy as np
import pytest
from scipy import stats

from engine import Simulation
from puffviz.app.gas import (GasMeter, contact_value, enskog_rate, maxwell_speed_pdf, speed_histogram,
                             translational_temperature)
from puffviz.scenes import load_scene

pytestmark = pytest.mark.usefixtures("warm_engine")


def monoenergetic_gas(beta, seed=1):
    """The gas scene with tangential restitution ``beta``, every particle at one speed (0.1 * sqrt(3) m/s, the
    scene's rms speed) in a random direction, zero total momentum."""
    scene = load_scene("hard-sphere-gas").with_changes(tangential_restitution=beta)
    a = scene.initial_arrays()
    rng = np.random.default_rng(seed)
    n = len(a["positions"])
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    half = n // 2          # pairs of opposite directions: the total momentum is exactly zero
    u[half:2 * half] = -u[:half]
    v = 0.1 * math.sqrt(3.0) * u
    params = scene.physical_params()
    sim = Simulation.from_arrays(params, a["positions"], v, a["diameters"], a["densities"], seed=seed,
                                 species=a["species"])
    return scene, sim


def chi_square_against_maxwell(hist, n):
    """p-value of the app's histogram (density x width x n = counts) against the Maxwell-Boltzmann counts at the
    measured temperature; bins with fewer than 5 expected counts are merged into their neighbours."""
    edges, density = hist["edges"], hist["density"]
    counts = np.rint(density * np.diff(edges) * n).astype(int)
    a = math.sqrt(hist["kt_over_m"])
    cdf = stats.maxwell.cdf(edges, scale=a)
    cdf[-1] = 1.0                                    # the last bin takes the tail
    expected = np.diff(cdf) * n
    obs, exp = [], []
    o_acc = e_acc = 0.0
    for o, e in zip(counts, expected):
        o_acc += o
        e_acc += e
        if e_acc >= 5:
            obs.append(o_acc)
            exp.append(e_acc)
            o_acc = e_acc = 0.0
    obs[-1] += o_acc
    exp[-1] += e_acc
    obs, exp = np.array(obs), np.array(exp)
    exp *= obs.sum() / exp.sum()
    # one parameter (the temperature) was estimated from the same data
    return stats.chisquare(obs, exp, ddof=1).pvalue


def test_closed_forms():
    """The Maxwell-Boltzmann density is scipy's maxwell with scale sqrt(kT/m) and integrates to 1; g(σ) is
    Carnahan-Starling's (1 at φ = 0, 1.3032... at 0.1); Enskog's rate is 2 n σ² sqrt(π kT/m) g(σ)."""
    v = np.linspace(0, 1.0, 2001)
    np.testing.assert_allclose(maxwell_speed_pdf(v, 0.01), stats.maxwell.pdf(v, scale=0.1), rtol=1e-12)
    assert np.trapezoid(maxwell_speed_pdf(v, 0.01), v) == pytest.approx(1.0, abs=1e-6)
    assert contact_value(0.0) == 1.0 and contact_value(0.1) == pytest.approx(0.95 / 0.729, rel=1e-12)
    assert enskog_rate(1e8, 1e-3, 0.01) == pytest.approx(2 * 1e8 * 1e-6 * math.sqrt(math.pi * 0.01)
                                                         * contact_value(1e8 * math.pi * 1e-9 / 6), rel=1e-12)


@pytest.mark.parametrize("beta", [-1.0, 1.0], ids=["smooth", "rough"])
def test_speeds_relax_to_maxwell_boltzmann(beta):
    """From one speed for all, the collisions alone bring the speeds to Maxwell-Boltzmann at the translational
    temperature measured from the velocities: the app's histogram rejects it at t = 0 (p < 1e-10) and passes a
    chi-square test after about 12 collisions per particle (p > 1e-3; a correct histogram fails one run in a
    thousand, the wrong one is rejected by many orders of magnitude). Smooth spheres keep their energy
    translational; rough ones (β = +1) share it with rotation, so their measured temperature falls towards half."""
    scene, sim = monoenergetic_gas(beta)
    n = sim.n_particles
    kt0 = translational_temperature(sim.snapshot().velocity)
    p0 = chi_square_against_maxwell(speed_histogram(sim.snapshot().velocity), n)
    assert p0 < 1e-10
    sim.advance(0.2)
    snap = sim.snapshot()
    hist = speed_histogram(snap.velocity)
    assert hist["kt_over_m"] == pytest.approx(translational_temperature(snap.velocity), rel=1e-12)
    p = chi_square_against_maxwell(hist, n)
    assert p > 1e-3, f"p = {p:.3g}"
    ks = stats.kstest(hist["speeds"], stats.maxwell(scale=math.sqrt(hist["kt_over_m"])).cdf).pvalue
    assert ks > 1e-3, f"KS p = {ks:.3g}"
    kt = hist["kt_over_m"]
    if beta == -1.0:
        assert kt == pytest.approx(kt0, rel=1e-9), "smooth elastic spheres changed the translational energy"
    else:
        # the energy is shared, not lost: translational + rotational (I = m d² / 10 for solid spheres) is the
        # initial translational energy, and at equipartition (3 + 3 degrees of freedom) each has half of it, up to
        # the fluctuation of one share among 2,000 particles (about 2 %)
        d = scene.species[0].diameter
        rot = np.mean(np.sum(np.asarray(snap.angular_velocity) ** 2, axis=1)) * d ** 2 / 10.0 / 3.0
        assert kt + rot == pytest.approx(kt0, rel=1e-9)
        assert kt == pytest.approx(0.5 * kt0, rel=0.06)
    # the curve the app draws is the density of that temperature, and the histogram is a density
    np.testing.assert_allclose(hist["pdf"], stats.maxwell.pdf(hist["v"], scale=math.sqrt(kt)), rtol=1e-12)
    assert np.sum(hist["density"] * np.diff(hist["edges"])) == pytest.approx(1.0, rel=1e-12)


def test_collision_rate_matches_enskog_at_a_tenth():
    """Smooth elastic spheres at φ = 0.1 (the temperature stays put): binary collisions per particle per second over
    0.3 s, counted by the app's meter, within 3 % of Enskog's (1/2) 4 n σ² sqrt(π kT/m) g(σ). About 37,000
    collisions are counted: their Poisson error is 0.5 %, and Enskog's theory is within about 1 % of hard-sphere
    simulations at this density."""
    scene = load_scene("hard-sphere-gas").with_changes(tangential_restitution=-1.0)
    sim = scene.build()
    meter = GasMeter(sim.params, sim.n_particles, scene.species[0].diameter)
    assert meter.phi == pytest.approx(0.1, rel=1e-9)
    sim.advance(0.05)                                     # a few collisions per particle: the start is forgotten

    def binary(s):
        return int(np.asarray(s.collision_count, np.int64).sum() // 2)

    meter.observe(sim.snapshot(), binary(sim.snapshot()))
    sim.advance(0.35)
    out = meter.observe(sim.snapshot(), binary(sim.snapshot()))
    assert out["window"] == pytest.approx(0.3, rel=1e-9)
    counted = out["measured_rate"] * sim.n_particles * out["window"]
    assert counted > 20_000
    assert sim.counters["collisions"] == binary(sim.snapshot())
    assert out["measured_rate"] == pytest.approx(out["enskog_rate"], rel=0.03), \
        f"measured {out['measured_rate']:.3f}, Enskog {out['enskog_rate']:.3f} per particle per s"


def test_the_app_shows_the_lesson():
    """The gas scene in the app: each frame carries the histogram and both rates, the page's plots hold them, the
    readout names Enskog, and the puffs' plots (<X²>, R11) are not shown for a gas."""
    from puffviz.app import PuffApp

    app = PuffApp(scene="hard-sphere-gas", speed=500.0)
    try:
        app.wait_for_frame(60)
        app.play()
        f = app.wait_for_frame(120, lambda f: f.time > 0.25 and f.gas is not None)
        app.pause()
        f = app.wait_for_frame(30, lambda f: not f.running)
        app.refresh()
        (g,) = f.gas
        assert math.isfinite(g["measured_rate"]) and g["measured_rate"] == pytest.approx(g["enskog_rate"], rel=0.15)
        plots = app._plots
        assert [fig.title.text.split(" ")[0] for fig in plots.figures] == ["Speeds", "Collisions"]
        np.testing.assert_allclose(plots.hist[0].data["top"], np.asarray(g["density"]) / 100.0, rtol=1e-12)
        assert len(plots.rate.data["t"]) >= 1
        assert "Enskog" in app.readout.object and "measured" in app.readout.object
    finally:
        app.close()
