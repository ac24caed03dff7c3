"""The command line: ``puffviz run`` writes sane statistics that match an in-process run; bad flags exit 2.

The numbers the files hold are checked against things that are not the CLI: an identical run through the public
API (``Scene.build`` + one ``advance``, whereas the CLI advances in 10 ms chunks), the release height of the scene,
and the puff's rise at the mean flow minus the terminal settling speed, solved here from the force balance.
"""

import io
import json

import numpy as np
import pytest
from scipy.optimize import brentq

from puffviz.analysis.results import RESULT_FILES, load_results, read_csv
from puffviz.analysis.run import dispersion_from
from puffviz.cli import main
from puffviz.progress import advance_to, bar, format_duration
from puffviz.scenes import load_scene

PARTICLES = 300


def settling_speed(d, rho_p, rho=1.205, nu=14.93e-6, g=9.81):
    """Terminal speed (m/s) from weight - buoyancy = 3 pi mu d v (1 + 0.15 Re^0.687), solved with brentq."""
    weight = np.pi / 6 * d ** 3 * (rho_p - rho) * g
    return brentq(lambda v: 3 * np.pi * rho * nu * d * v * (1 + 0.15 * (v * d / nu) ** 0.687) - weight,
                  0.0, weight / (3 * np.pi * rho * nu * d), xtol=1e-14)


def run_captured(argv):
    """``main(argv)`` with stdout and stderr captured (for module-scoped fixtures): (exit code, stdout, stderr)."""
    capture = pytest.MonkeyPatch()
    stdout, stderr = io.StringIO(), io.StringIO()
    capture.setattr("sys.stdout", stdout)
    capture.setattr("sys.stderr", stderr)
    try:
        code = main(argv)
    finally:
        capture.undo()
    return code, stdout.getvalue(), stderr.getvalue()


@pytest.fixture(scope="module")
def copper_run(tmp_path_factory):
    """``puffviz run --scene copper --particles 300 --no-collisions --out DIR``: (exit code, DIR, stdout, stderr)."""
    out = tmp_path_factory.mktemp("run-copper")
    code, stdout, stderr = run_captured(["run", "--scene", "copper", "--particles", str(PARTICLES), "--no-collisions",
                                         "--out", str(out)])
    return code, out, stdout, stderr


@pytest.fixture(scope="module")
def reference_statistics():
    """The same run through the public API, advanced in one call."""
    scene = load_scene("copper").with_changes(particles=PARTICLES, collisions=False)
    sim = scene.build()
    sim.advance(scene.end_time())
    return scene, sim.statistics()


def test_run_writes_every_file(copper_run):
    code, out, stdout, stderr = copper_run
    assert code == 0, stderr
    for name in RESULT_FILES + ("dispersion.png", "r11.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    # the summary on screen: wall time, samples, station passages, final <X²> in cm², collisions
    for text in ("wall time", "samples", "stations y/M 41 / 73 / 171", "<X²> =", "cm²", "collisions"):
        assert text in stdout, (text, stdout)
    assert "Traceback" not in stderr


def test_saved_dispersion_is_sane(copper_run):
    _, out, _, _ = copper_run
    csv = read_csv(out / "dispersion.csv")
    t, x2, up2 = csv["time_s"], csv["X2_m2_copper"], csv["up2_m2_s2_copper"]
    height = csv["mean_height_y_over_m_copper"]
    assert t[0] == 0.0 and np.allclose(np.diff(t), 1e-3)
    assert x2[0] == 0.0 and up2[0] == 0.0           # released at rest laterally, from the release point
    assert np.all(x2 >= 0) and np.all(up2 >= 0)
    assert x2[-1] > x2[len(x2) // 2] > x2[10] > 0   # the puff spreads
    assert height[0] == pytest.approx(20.0, abs=1e-9)  # released at y/M = 20 (the scene's release)
    # the puff rises at the mean flow minus the settling speed (turbulence adds no mean vertical velocity)
    v_t = settling_speed(46.5e-6, 8900.0)  # about 48.4 cm/s
    expected = 20.0 + (6.55 - v_t) * t[-1] / 0.0254
    assert height[-1] == pytest.approx(expected, rel=0.01)


def test_saved_files_match_an_in_process_run(copper_run, reference_statistics):
    _, out, _, _ = copper_run
    scene, st = reference_statistics
    csv = read_csv(out / "dispersion.csv")
    np.testing.assert_array_equal(csv["time_s"], st.time)
    np.testing.assert_allclose(csv["X2_m2_copper"], st.lateral_dispersion[:, 0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(csv["up2_m2_s2_copper"], st.lateral_velocity_variance[:, 0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(csv["mean_height_y_over_m_copper"], st.mean_height[:, 0] / 0.0254, rtol=1e-12)

    r11 = read_csv(out / "r11.csv")
    np.testing.assert_allclose(r11["lag_s"], st.lag)
    for i, y in enumerate((41, 73, 171)):
        np.testing.assert_allclose(r11[f"R11_y{y}_copper"], st.r11[i, :, 0], rtol=1e-12, equal_nan=True)

    loaded = load_results(out)
    for field in st._fields:
        np.testing.assert_allclose(getattr(loaded.statistics, field), getattr(st, field), rtol=1e-12,
                                   equal_nan=True, err_msg=field)

    summary = json.loads((out / "summary.json").read_text())
    assert summary["scene"] == "copper" and summary["seed"] == scene.seed == 0
    assert summary["particles"] == PARTICLES and summary["species"] == ["copper"]
    assert summary["samples"] == len(st.time)
    assert summary["collisions_enabled"] is False and summary["collisions_total"] == 0
    assert summary["wall_time_s"] > 0
    np.testing.assert_allclose(summary["station_time_s"], st.station_time)
    assert summary["stations_y_over_m"] == [41.0, 73.0, 171.0]


def test_dispersion_from_release_matches_the_streaming_statistics(reference_statistics):
    """Counted from t0 = 0 (the release), the snapshot-based <X²> is the engine's streaming <X²> at the same times."""
    scene, st = reference_statistics
    taus = np.array([0.0, 0.05, 0.2, 0.4])
    x2 = dispersion_from(scene, 0.0, taus, stream=io.StringIO())
    k = np.rint(taus / 1e-3).astype(int)
    np.testing.assert_allclose(x2, st.lateral_dispersion[k, 0], rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("argv, flag", [
    (["run", "--scene", "no-such-scene"], "--scene"),
    (["run", "--scene", "copper", "--particles", "0"], "--particles"),
    (["run", "--scene", "copper", "--particles", "-5"], "--particles"),
    (["run", "--scene", "copper", "--particles", "many"], "--particles"),
    (["run", "--scene", "copper", "--seed", "-1"], "--seed"),
    (["run", "--particles", "10"], "--scene"),
    (["figures", "--out", "OUT", "--particles", "0"], "--particles"),
    (["figures"], "--out"),
])
def test_bad_flags_exit_2_naming_the_flag(argv, flag, tmp_path, capsys):
    argv = [str(tmp_path) if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err


def test_unwritable_out_dir_exits_2(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    assert main(["run", "--scene", "copper", "--particles", "10", "--no-collisions",
                 "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_default_collisions_follow_the_scene(tmp_path, capsys):
    """Without the flag, collisions are as the scene file says (on)."""
    assert load_scene("copper").params.collisions is True
    assert main(["run", "--scene", "copper", "--particles", "20", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["collisions_enabled"] is True


def test_help_exits_0(capsys):
    assert main(["run", "--help"]) == 0
    assert "--collisions" in capsys.readouterr().out


# ---------------------------------------------------------------------- progress bar
class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_is_quiet_off_a_terminal():
    """A log file or a pipe gets nothing from the bar (the command's summary says how long it took)."""
    stream = io.StringIO()
    with bar(total=2.0, label="copper", stream=stream) as b:
        for t in (0.5, 1.0, 2.0):
            advance_to(b, t)
    assert stream.getvalue() == ""


def test_progress_on_a_terminal_shows_bar_and_estimate():
    """On a terminal: the label, the share done, the progress in the total's unit and the time left."""
    stream = _Terminal()
    with bar(total=4.0, label="x", unit="s", stream=stream) as b:
        advance_to(b, 1.0)
        b.refresh()
        line = stream.getvalue().split("\r")[-1]
        assert line.startswith("x:") and "25%" in line and "1/4 s" in line and "<" in line
    assert stream.getvalue().endswith("\n")     # the last state stays on the terminal, ended by a newline


def test_progress_refuses_an_empty_total():
    with pytest.raises(ValueError, match="total"):
        bar(total=0.0)


def test_format_duration():
    assert format_duration(0.4213) == "0.42 s"
    assert format_duration(75) == "1 min 15 s"
    assert format_duration(float("nan")) == "?"


# ---------------------------------------------------------------------- figures
FIGURE_PARTICLES = 120


@pytest.fixture(scope="module")
def figures_run(tmp_path_factory):
    """``puffviz figures --particles 120 --out DIR`` (with collisions): (exit code, DIR, stdout, stderr)."""
    out = tmp_path_factory.mktemp("figures")
    code, stdout, stderr = run_captured(["figures", "--particles", str(FIGURE_PARTICLES), "--out", str(out)])
    return code, out, stdout, stderr


def test_figures_writes_figs_1_to_4_and_the_collision_totals(figures_run):
    code, out, stdout, stderr = figures_run
    assert code == 0, stderr
    for name in ("fig1.png", "fig1-log.png", "fig2.png", "fig2-log.png", "fig3.png", "fig4.png",
                 "collisions.txt", "collisions.json", "r11-theory-copper.csv", "summary.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert "[8/8] copper with collisions" in stderr  # progress, run by run
    report = json.loads((out / "collisions.json").read_text())
    assert report["paper"]["total_binary_collisions"] == {"corn-pollen": 49769, "copper": 42307}
    assert set(report["scenes"]) == {"hollow-glass", "corn-pollen", "glass", "copper"}
    for name, entry in report["scenes"].items():
        on = load_results(out / "runs" / f"{name}-collisions")
        off = load_results(out / "runs" / name)
        # the totals are the runs' own, the runs differ only in collisions (same seed and particles)
        assert entry["total_binary_collisions"] == on.summary["collisions_total"] == int(on.statistics.collisions[-1])
        assert entry["total_binary_collisions"] > 0
        assert on.collisions_enabled and not off.collisions_enabled and off.summary["collisions_total"] == 0
        assert on.summary["seed"] == off.summary["seed"] and on.summary["particles"] == FIGURE_PARTICLES
        assert entry["comparable_with_paper"] is False  # 120 particles, not the paper's 12,800
        assert entry["cpu_time_s"] > 0 and entry["wall_time_s"] > 0
        # the same release (same lattice, same start), and the same sample grid
        np.testing.assert_array_equal(on.statistics.mean_height[0], off.statistics.mean_height[0])
        np.testing.assert_array_equal(on.statistics.time, off.statistics.time)
    text = (out / "collisions.txt").read_text()
    assert "49,769" in text and "42,307" in text and "not comparable" in text
    # the summary table (what the README copies) holds the same totals, and the with / without ratios of <X²>
    summary = (out / "summary.md").read_text()
    for name, entry in report["scenes"].items():
        assert f"| {name.replace('-', ' ')} | {entry['total_binary_collisions']:,} |" in summary
    assert "What collisions do" in summary
    # its <X²> ratio for copper, recomputed here from the stored runs: each puff's passage of y/M 171 from its mean
    # height, <X²> interpolated there
    ratios = []
    for folder in ("copper", "copper-collisions"):
        st = load_results(out / "runs" / folder).statistics
        t171 = np.interp(171 * 0.0254, st.mean_height[:, 0], st.time)
        ratios.append(np.interp(t171, st.time, st.lateral_dispersion[:, 0]))
    row = [line for line in summary.splitlines() if line.startswith("| copper |")][-1]
    assert row.split("|")[2].strip() == f"{ratios[1] / ratios[0]:.2f}"


def test_figures_collision_total_matches_a_direct_run(figures_run):
    """The copper total is what the public API gives for the same scene with collisions."""
    _, out, _, _ = figures_run
    scene = load_scene("copper").with_changes(particles=FIGURE_PARTICLES, collisions=True)
    sim = scene.build()
    sim.advance(scene.end_time())
    report = json.loads((out / "collisions.json").read_text())
    assert report["scenes"]["copper"]["total_binary_collisions"] == int(sim.statistics().collisions[-1])


def test_figures_no_collisions_only_is_fig_1(tmp_path, capsys):
    assert main(["figures", "--no-collisions-only", "--particles", "60", "--out", str(tmp_path)]) == 0
    for name in ("fig1.png", "fig1-log.png", "r11-corn-pollen.png", "r11-copper.png"):
        assert (tmp_path / name).is_file(), name
    for name in ("fig2.png", "fig3.png", "fig4.png", "collisions.json"):
        assert not (tmp_path / name).exists(), name
    assert not (tmp_path / "runs" / "copper-collisions").exists()
    assert load_results(tmp_path / "runs" / "copper").collisions_enabled is False


def test_the_app_command_starts_compiling_before_it_builds_its_parser(monkeypatch, capsys):
    """`puffviz app` hands the engine's kernels to its compiling child first: building the parser imports the modules
    of every command's help (seconds), and the compile is the first start's longest wait. Compared against the order
    of the two calls, recorded; a bad port then stops the command with status 2 before anything is served."""
    import puffviz.cli as cli
    from puffviz.app import warmup

    order = []
    build = cli.build_parser
    monkeypatch.setattr(warmup, "start", lambda *a, **k: order.append("compile"))
    monkeypatch.setattr(cli, "build_parser", lambda: (order.append("parser"), build())[1])
    assert main(["app", "--port", "notaport"]) == 2
    assert order[:2] == ["compile", "parser"]
    assert "--port" in capsys.readouterr().err
    order.clear()
    assert main(["run", "--help"]) == 0 and order == ["parser"]     # other commands compile nothing ahead


def test_the_app_s_compile_module_imports_neither_numba_nor_the_app():
    """What `puffviz app` imports before its compiling child starts: the standard library only, in a fresh
    interpreter (numba alone takes a second and a half to import, Panel and VTK several)."""
    import subprocess
    import sys

    heavy = ("numba", "engine", "panel", "bokeh", "vtk", "pyvista", "matplotlib", "scipy", "numpy")
    script = ("import sys; import puffviz.cli.app, puffviz.app.warmup; "
              f"print([m for m in {heavy!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout
