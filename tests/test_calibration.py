"""The flow calibration (``puffviz calibrate``, its record puffviz/data/calibration.json) and the data it fits.

What is checked against what:
- the shipped constants against plausibility bounds (n in [1.0, 1.4], lateral u'/V between 1 % and 6 % over y/M
  20..171, typical of grid turbulence), evaluated here from the decay law itself (V²/<u'²> = A (y/M - xi0)^n), not
  through the calibration code;
- the engine's defaults (``engine.Params()``) against the shipped record: the engine is given the calibration as
  its literal defaults, and they must be the record's numbers exactly;
- a fresh engine run with those defaults against the Snyder & Lumley hollow-glass points, the displacement counted
  here from the particles' positions when the puff passes y_ref, with a tolerance derived below;
- the reference loader against the file's first and last points, read off the file by eye.
"""

import json
import math
import os

import numpy as np
import pytest

from engine import Params
from puffviz import data
from puffviz.analysis import calibration as calibrate
from puffviz.analysis.reference import HOLLOW_GLASS_FILE, hollow_glass_dispersion
from puffviz.cli import main
from puffviz.scenes import load_scene

M = 0.0254      # m, grid mesh
V = 6.55        # m/s, mean flow


@pytest.fixture(scope="module")
def shipped():
    return json.loads(data.resource(data.CALIBRATION).read_text(encoding="utf-8"))


# ---------------------------------------------------------------------- (a) plausibility of the shipped calibration
def test_shipped_calibration_is_plausible(shipped):
    c = shipped["constants"]
    assert set(c) == {"decay_lateral", "decay_streamwise", "decay_origin", "decay_exponent"}
    assert all(math.isfinite(v) and v == float(v) for v in c.values())
    n, xi0, a_lat, a_str = c["decay_exponent"], c["decay_origin"], c["decay_lateral"], c["decay_streamwise"]
    assert 1.0 <= n <= 1.4
    assert xi0 < 20.0                                   # below the release: the turbulence is defined there
    assert a_lat > 0 and a_str > 0
    y = np.linspace(20.0, 171.0, 1511)
    intensity = (a_lat * (y - xi0) ** n) ** -0.5        # lateral u'/V from V²/<u'²> = A (y/M - xi0)^n
    assert intensity.max() <= 0.06 + 1e-12 and intensity.min() >= 0.01 - 1e-12, (intensity.min(), intensity.max())
    assert 20.0 <= shipped["time_origin_y_over_m"] <= 60.0
    # t_ref is when the puff passes y_ref: it rises at V minus the hollow glass settling speed (about 1.65 cm/s)
    expected_t_ref = (shipped["time_origin_y_over_m"] - 20.0) * M / (V - 0.0165)
    assert shipped["time_origin_s"] == pytest.approx(expected_t_ref, abs=1e-3)
    assert shipped["checks"]["plausibility_problems"] == []
    assert "not a validation" in shipped["note"]
    assert shipped["data"].endswith(HOLLOW_GLASS_FILE)


def test_engine_defaults_are_the_shipped_calibration(shipped):
    """engine.Params' decay-law defaults are the record's constants, to the last bit (the engine reads no file:
    adopting a new calibration means replacing both, and this test keeps them together)."""
    p = Params()
    for name, value in shipped["constants"].items():
        assert getattr(p, name) == value, name
    assert calibrate.shipped_record() == shipped


def test_reported_fit_is_consistent_with_its_points(shipped):
    """The summary numbers are those of the per-point table, and the data are the file's points."""
    fit = shipped["fit"]
    ref = hollow_glass_dispersion()
    pts = fit["per_point"]
    assert [p["t_s"] for p in pts] == pytest.approx(ref.time, rel=1e-12)
    assert [p["data_m2"] for p in pts] == pytest.approx(ref.x2, rel=1e-12)
    e = np.array([p["model_m2"] / p["data_m2"] - 1.0 for p in pts])
    assert e == pytest.approx([p["relative_error"] for p in pts], abs=1e-12)
    assert fit["rms_relative_misfit"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-9)
    assert fit["max_relative_misfit"] == pytest.approx(np.abs(e).max(), rel=1e-9)
    # a power-law fit of the flow reaches 10-25 % point by point; the calibration must stay at the low end of that
    # on RMS (14 % with the stationary eddy start, which has no staircase for the fit to use), and its statistical
    # error must be well below its misfit
    assert fit["rms_relative_misfit"] < 0.15
    assert fit["statistical_error"] < 0.25 * fit["rms_relative_misfit"]


# ---------------------------------------------------------------------- (b) the shipped constants reproduce the data
def _dispersion_from_y_ref(scene, y_ref_over_m, t_data):
    """<X²> at t_ref + t_data counted from the positions at t_ref, t_ref from the puff's mean height (1 ms steps).

    Written here from the definition (mean over particles and both lateral components of the squared displacement),
    on exact engine snapshots. Returns (x2 (P,), per-particle variance of the squared displacement (P,)).
    """
    sim = scene.build()
    times, heights = [0.0], [sim.snapshot().position[:, 1].mean()]
    while heights[-1] < y_ref_over_m * M:
        times.append(times[-1] + 1e-3)
        sim.advance(times[-1])
        heights.append(sim.snapshot().position[:, 1].mean())
    t_ref = float(np.interp(y_ref_over_m * M, heights, times))
    sim = scene.build()
    sim.advance(t_ref)
    x_ref = sim.snapshot().position[:, [0, 2]]
    x2, var = [], []
    for t in t_data:
        sim.advance(t_ref + t)
        q = np.mean((sim.snapshot().position[:, [0, 2]] - x_ref) ** 2, axis=1)
        x2.append(q.mean())
        var.append(q.var())
    return np.array(x2), np.array(var)


def _scene(**changes):
    """Hollow glass without collisions, the engine's default (shipped) flow constants unless ``changes`` say else.

    The engine's streaming statistics are not used here, so their sample interval is set beyond the run.
    """
    return load_scene("hollow-glass").with_changes(collisions=False, particles=TEST_PARTICLES, sample_interval=10.0,
                                                   **changes)


TEST_PARTICLES = 4000
TEST_SEEDS = (7, 8)          # not the calibration's seeds: an independent sample
DIGITISATION = 0.03          # relative, per point


def _tolerances(shipped, n_test):
    """Per-point tolerance: |calibration misfit| + 3 sigma_stat + 3 % digitisation error.

    sigma_stat combines the statistical error of this run's <X²> (the calibration's per-point relative error at
    its particle count, scaled by 1/sqrt(N)) with that of the calibration's own model curve (its misfits were
    measured with it). The digitisation error of the points (2-3 % of full scale per the file; 3 % of the value is
    taken here, which is the tighter reading for all but the first points) is not in the calibration's misfit
    scatter on its own, so it is added as a flat margin.
    """
    fit = shipped["fit"]
    n_cal = fit["statistical_error_particles"]
    sigma_cal = np.array([p["statistical_error"] for p in fit["per_point"]])
    sigma = sigma_cal * np.sqrt(1.0 + n_cal / n_test)
    misfit = np.abs([p["relative_error"] for p in fit["per_point"]])
    return misfit + 3.0 * sigma + DIGITISATION, sigma


def test_hollow_glass_with_shipped_constants_matches_snyder_lumley(shipped):
    """A hollow-glass run with the engine's default (shipped) constants meets the S&L points within tolerance.

    Tolerance at each point: the calibration's own misfit there + 3 x the statistical error (this run's, at
    TEST_PARTICLES x 2 seeds, and the calibration's) + 3 % digitisation; on the RMS over the points: the
    calibration's RMS misfit + 3 % + 3 x the statistical error. A deliberately wrong level (A_lateral x 1.5) must
    fail the same criterion, so the tolerance is not vacuous.
    """
    ref = hollow_glass_dispersion()
    y_ref = shipped["time_origin_y_over_m"]
    runs = [_dispersion_from_y_ref(_scene(seed=s), y_ref, ref.time) for s in TEST_SEEDS]
    n_test = TEST_PARTICLES * len(TEST_SEEDS)
    model = np.mean([x for x, _ in runs], axis=0)
    sigma_here = np.sqrt(np.mean([v for _, v in runs], axis=0) / n_test) / model
    tol, sigma = _tolerances(shipped, n_test)
    # the measured statistical error of this run agrees with the calibration's 1/sqrt(N) scaling
    sigma_cal = np.array([p["statistical_error"] for p in shipped["fit"]["per_point"]])
    expected = sigma_cal * np.sqrt(shipped["fit"]["statistical_error_particles"] / n_test)
    assert sigma_here == pytest.approx(expected, rel=0.25)
    err = model / ref.x2 - 1.0
    table = "\n".join(f"t = {1e3 * t:6.1f} ms  data {1e4 * d:.4f} cm²  model {1e4 * m:.4f} cm²  "
                      f"error {100 * e:+6.2f} %  tolerance {100 * tl:5.2f} %"
                      for t, d, m, e, tl in zip(ref.time, ref.x2, model, err, tol))
    assert np.all(np.abs(err) <= tol), table
    rms = float(np.sqrt(np.mean(err ** 2)))
    rms_tol = shipped["fit"]["rms_relative_misfit"] + DIGITISATION + 3.0 * float(np.sqrt(np.mean(sigma ** 2)))
    assert rms <= rms_tol, (rms, rms_tol, table)
    # not vacuous: <X²> scales as 1/A_lateral for these near-tracers, so 1.5 x A misses by about a third
    wrong = shipped["constants"]["decay_lateral"] * 1.5
    x_wrong, _ = _dispersion_from_y_ref(_scene(seed=TEST_SEEDS[0], decay_lateral=wrong), y_ref, ref.time)
    assert not np.all(np.abs(x_wrong / ref.x2 - 1.0) <= tol)


# ---------------------------------------------------------------------- (c) the reference loader
def test_reference_loader_units_and_provenance():
    ref = hollow_glass_dispersion()
    assert ref.source == HOLLOW_GLASS_FILE
    assert ref.time.shape == ref.x2.shape == (9,)
    # the file's first point is 25.429975 ms, 0.131579 cm²; its last 412.407862 ms, 4.517544 cm²
    assert ref.time[0] == pytest.approx(25.429975e-3, rel=1e-12)
    assert ref.x2[0] == pytest.approx(0.131579e-4, rel=1e-12)
    assert ref.time[-1] == pytest.approx(412.407862e-3, rel=1e-12)
    assert ref.x2[-1] == pytest.approx(4.517544e-4, rel=1e-12)
    assert np.all(np.diff(ref.time) > 0)
    for phrase in ("Snyder & Lumley (1971)", "hollow glass", "digitized", "2-3 % of full scale",
                   "Time origin: not recorded", "t_ms", "x2_cm2"):
        assert phrase in ref.header, phrase
    with pytest.raises(ValueError):
        ref.time[0] = 1.0


def test_reference_loader_rejects_a_broken_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("# header\nt_ms,x2_cm2\n1.0,abc\n")
    with pytest.raises(ValueError, match="row 1"):
        hollow_glass_dispersion(bad)
    bad.write_text("# header\ntime,value\n1.0,2.0\n")
    with pytest.raises(ValueError, match="t_ms"):
        hollow_glass_dispersion(bad)


# ---------------------------------------------------------------------- building blocks of the fit
def test_lateral_coefficient_bounds_hit_the_intensity_limits():
    for n, xi0 in [(1.0, -10.0), (1.2, 0.0), (1.4, 15.0)]:
        a_min, a_max = calibrate.lateral_coefficient_bounds(n, xi0)
        assert (a_min * (20.0 - xi0) ** n) ** -0.5 == pytest.approx(0.06)
        assert (a_max * (171.0 - xi0) ** n) ** -0.5 == pytest.approx(0.01)


def test_best_scale_minimises_the_relative_misfit():
    rng = np.random.default_rng(3)
    model, data = rng.uniform(1, 2, 9), rng.uniform(1, 2, 9)
    c = calibrate.best_scale(model, data)
    cost = lambda k: np.sum((k * model / data - 1.0) ** 2)  # noqa: E731
    grid = np.linspace(0.2, 3.0, 20001)
    assert c == pytest.approx(grid[np.argmin([cost(k) for k in grid])], abs=2e-4)
    assert calibrate.best_scale(model, data, c_hi=0.5 * c) == 0.5 * c


def test_interpolated_trajectories_match_exact_snapshots():
    """The profile stage's cubic Hermite positions (2 ms snapshots) against exact snapshots at odd times."""
    constants = calibrate.constants_for(50.0, 1.0, 0.0)
    traj = calibrate.Trajectories(constants, 500, 3, 0.2, 2e-3)
    sim = load_scene("hollow-glass").with_changes(collisions=False, particles=500, seed=3, **constants).build()
    x0 = sim.snapshot().position[:, [0, 2]]
    for t in (0.0113, 0.0571, 0.1339, 0.1907):
        sim.advance(t)
        exact = sim.snapshot().position[:, [0, 2]]
        scale = np.sqrt(np.mean((exact - x0) ** 2))
        assert np.sqrt(np.mean((traj.at(t)[0] - exact) ** 2)) < 2e-3 * scale


def test_calibrate_command_quick_run_writes_a_calibration(tmp_path, capsys):
    """``puffviz calibrate --quick`` end to end on a tiny puff, writing its record to a temporary folder; the shipped
    record is left as it was."""
    before = data.resource(data.CALIBRATION).read_bytes()
    out = tmp_path / "cal"
    assert main(["calibrate", "--quick", "--particles", "300", "--seeds", "1", "--out", str(out)]) == 0
    assert data.resource(data.CALIBRATION).read_bytes() == before
    rec = json.loads((out / calibrate.RECORD_FILE).read_text())
    assert set(rec["constants"]) == {"decay_lateral", "decay_streamwise", "decay_origin", "decay_exponent"}
    assert rec["particles"] == 300 and rec["quick"] is True
    assert rec["constants"]["decay_streamwise"] == pytest.approx(
        rec["constants"]["decay_lateral"] / calibrate.STREAMWISE_VARIANCE_RATIO)
    assert calibrate.plausibility_problems(rec["constants"], rec["time_origin_y_over_m"]) == []
    printed = capsys.readouterr().out
    assert "rel. error" in printed and "RMS relative misfit" in printed
    assert main(["calibrate", "--particles", "0"]) == 2
    assert "--particles" in capsys.readouterr().err


def test_calibrate_refuses_an_unwritable_folder_before_the_fit(tmp_path, capsys, monkeypatch):
    """--out that cannot be written (below a file, and in a folder without write permission) exits 2 naming --out,
    and the fit never starts (it would raise here)."""
    def no_fit(**kwargs):
        raise AssertionError("the fit started before --out was checked")
    monkeypatch.setattr(calibrate, "calibrate", no_fit)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        outs = [blocker / "cal", blocker]
        if not os.access(locked, os.W_OK):       # root may write anywhere: then only the file cases apply
            outs.append(locked)
        for out in outs:
            assert main(["calibrate", "--quick", "--out", str(out)]) == 2
            err = capsys.readouterr().err
            assert "--out" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    finally:
        locked.chmod(0o700)
