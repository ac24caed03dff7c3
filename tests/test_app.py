"""The app object (puffviz.app.PuffApp) without a browser: controls reaching the engine, play/pause/step/reset,
compare mode, plots against the engine's statistics, bad input and failing steps; and the served app file.

The app's worker thread runs as in a session; the tests take frames with ``wait_for_frame`` (what a served page
does each time the worker says a frame is ready). Small puffs (300-800 particles of the classroom scene) keep each test to a few seconds.
"""

import ast
import math
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pn = pytest.importorskip("panel")

from panel.util import parse_query  # noqa: E402

from puffviz.app import PuffApp, live_apps  # noqa: E402
from puffviz.app.puffapp import MAX_PARTICLES  # noqa: E402
from puffviz.app.serve import app_from_url, url_settings  # noqa: E402
from puffviz.bench.browser import ServedApp  # noqa: E402
from puffviz.scenes import load_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _warm(warm_engine):
    pass


@pytest.fixture
def make_app():
    apps = []

    def make(**kw):
        kw.setdefault("scene", "classroom-puff")
        kw.setdefault("particles", 400)
        app = PuffApp(**kw)
        apps.append(app)
        return app

    yield make
    for app in apps:
        app.close()
    for app in apps:
        app.worker.thread.join(10)


def new_run(app, old_run, timeout=60):
    return app.wait_for_frame(timeout, lambda f: f.run_id > old_run and f.error is None)


def test_parameters_reach_the_engine(make_app):
    """The Simulation's Params, particle count and seed equal the control values, before and after a change; the
    release equals the one the scene builds by itself with the same settings (same seed: identical arrays)."""
    app = make_app(particles=500, collisions=True, restitution=0.9, tangential_restitution=-1.0, seed=7)
    first = app.wait_for_frame(60)
    (sim,) = app.worker.puffs.sims
    assert sim.n_particles == 500 and sim.seed == 7
    assert sim.params.collisions is True
    assert sim.params.restitution == 0.9 and sim.params.tangential_restitution == -1.0
    expected = load_scene("classroom-puff").with_changes(particles=500, seed=7, restitution=0.9,
                                                         tangential_restitution=-1.0).build().snapshot()
    got = sim.snapshot()
    np.testing.assert_array_equal(got.position, expected.position)
    np.testing.assert_array_equal(got.velocity, expected.velocity)

    app.param.update(particles=650, seed=3, collisions=False, tangential_restitution=0.5)
    frame = new_run(app, first.run_id)
    (sim,) = app.worker.puffs.sims
    assert frame.n_particles == 650 and sim.n_particles == 650 and sim.seed == 3
    assert sim.params.collisions is False and sim.params.tangential_restitution == 0.5
    assert frame.labels == ["without collisions"]


def test_step_play_pause_and_reset(make_app):
    """Step advances by exactly one statistics sample interval; play moves time on; pause stops it; reset goes back
    to the release (t = 0, a new run, the plots start again with sample 0 only)."""
    app = make_app(particles=300)
    f0 = app.wait_for_frame(60)
    assert f0.time == 0.0 and not f0.running
    dt = load_scene("classroom-puff").params.sample_interval
    app.step()
    f1 = app.wait_for_frame(30, lambda f: f.time > 0)
    assert f1.time == pytest.approx(dt, rel=1e-12)
    app.step()
    app.step()
    f3 = app.wait_for_frame(30, lambda f: f.time > f1.time * 2.5)
    assert f3.time == pytest.approx(3 * dt, rel=1e-12)

    app.speed = 200.0
    app.play()
    f = app.wait_for_frame(30, lambda f: f.running and f.time > 0.010)
    assert app.playing and f.running
    app.pause()
    app.wait_for_frame(30, lambda f: not f.running)
    t_paused = app.worker.puffs.time
    time.sleep(0.5)
    assert app.worker.puffs.time == t_paused, "time moved on while paused"
    assert app.refresh() is None, "a paused run made new frames without a control change"

    run = app.frame.run_id
    app.reset()
    f = new_run(app, run)
    assert f.time == 0.0
    app.refresh()
    assert app._plots.n_rows == 1 and app._plots.ts.data["t"] == [0.0]


def test_worker_says_when_each_frame_is_ready(make_app):
    """A served page takes frames when the worker says one is ready (instead of polling): every call of
    ``on_frame`` finds a new frame to take, none is taken twice, and playing for a while makes many of them. Compared
    against what the worker itself numbers (each frame's seq), not against the page."""
    app = make_app(particles=300, speed=200.0)
    app.wait_for_frame(60)
    taken = []
    app.worker.on_frame = lambda: taken.append(app.worker.take())
    app.play()
    end = time.monotonic() + 60
    while len(taken) < 8 and time.monotonic() < end:
        time.sleep(0.05)
    app.pause()
    app.worker.on_frame = None
    assert len(taken) >= 8, f"only {len(taken)} frames announced in 60 s of playing"
    assert all(f is not None for f in taken), "on_frame was called with no frame to take"
    seqs = [f.seq for f in taken]
    assert seqs == sorted(set(seqs)), f"frames taken twice or out of order: {seqs}"
    assert any(f.running and f.time > 0 for f in taken)


def test_waiting_for_the_compile_draws_the_release_once(make_app, monkeypatch):
    """While the kernels compile (a fresh machine; here the compile is a stand-in that stays pending until the test
    ends it), the page gets one picture of the released puff and then only new progress lines: the picture is not
    drawn again for each (on a 2-core machine the redraws took time from the compile). Compared against the frames
    the page takes: one with a picture, the rest without, each with the progress line of its time. Once the compile
    is done the run is built and plays."""
    from puffviz.app import warmup

    state = {"pending": True, "n": 0}
    monkeypatch.setattr(warmup, "pending", lambda jobs: list(jobs) if state["pending"] else [])

    def describe(jobs):
        state["n"] += 1
        return f"First start only: {state['n']} kernels compiled so far"

    monkeypatch.setattr(warmup, "describe", describe)
    app = make_app(particles=300)
    app.play()
    frames = []
    end = time.monotonic() + 60
    while len(frames) < 6 and time.monotonic() < end:
        f = app.refresh()
        if f is not None:
            frames.append(f)
        time.sleep(0.02)
    assert len(frames) >= 6, f"{len(frames)} frames in 60 s of waiting"
    assert all(f.progress is not None and f.progress.startswith("First start only") for f in frames)
    assert sum(f.jpeg is not None for f in frames) == 1 and frames[0].jpeg is not None, \
        [f.jpeg is not None for f in frames]
    assert len({f.progress for f in frames}) == len(frames), "a frame without a new progress line"
    assert all(f.time == 0.0 and not f.running for f in frames)
    state["pending"] = False
    r = app.wait_for_frame(60, lambda f: f.progress is None and f.running and f.time > 0)
    assert r.jpeg is not None


def test_plots_equal_the_engine_statistics(make_app):
    """The plotted <X²>, <u_p²> (cm², cm²/s²) and R11 equal the engine's statistics at the same times: the plot data
    are the engine's numbers converted to plot units (so compared to 1e-12 relative), and R11 of a station appears
    only once the puff has passed it."""
    app = make_app(particles=300, speed=200.0)
    app.wait_for_frame(60)
    app.play()
    frame = app.wait_for_frame(120, lambda f: f.time > 0.095)   # past y/M = 41 (about 80 ms)
    app.pause()
    frame = app.wait_for_frame(30, lambda f: not f.running)
    app.refresh()
    (stats,) = app.worker.puffs.statistics()
    ts = app._plots.ts.data
    k = len(ts["t"])
    assert k == len(stats.time)
    np.testing.assert_allclose(ts["t"], stats.time * 1e3, rtol=1e-12)
    np.testing.assert_allclose(ts["x2_0_0"], stats.lateral_dispersion[:, 0] * 1e4, rtol=1e-12)
    np.testing.assert_allclose(ts["up2_0_0"], stats.lateral_velocity_variance[:, 0] * 1e4, rtol=1e-12)
    r11 = app._plots.r11.data
    np.testing.assert_allclose(r11["lag"], stats.lag * 1e3, rtol=1e-12)
    first = np.asarray(r11["r11_0_0"], float)
    np.testing.assert_allclose(first, stats.r11[0, :, 0], rtol=1e-12, equal_nan=True)
    assert first[0] == 1.0 and np.isfinite(first).sum() >= 5, "R11 at y/M = 41 missing after the puff passed it"
    assert np.all(np.isnan(np.asarray(r11["r11_0_2"], float))), "R11 at y/M = 171 drawn before the puff got there"
    # the readout's y/M is the mean height of the particles shown
    snap = [sim.snapshot() for sim in app.worker.puffs.sims][0]
    assert frame.y_over_m[0] == pytest.approx(snap.position[:, 1].mean() / 0.0254, rel=1e-9)


def test_compare_mode_runs_both_with_the_same_seed(make_app):
    """Compare: two simulations of the same scene and seed, collisions off and on; same release; both on the plots;
    only the one with collisions collides; the collisions switch is disabled while comparing."""
    app = make_app(particles=500, compare=True, seed=5, speed=500.0)
    f = app.wait_for_frame(60)
    assert f.labels == ["without collisions", "with collisions"]
    a, b = app.worker.puffs.sims
    assert (a.params.collisions, b.params.collisions) == (False, True)
    assert a.seed == b.seed == 5 and a.n_particles == b.n_particles == 500
    np.testing.assert_array_equal(a.snapshot().position, b.snapshot().position)
    assert app._collisions_widget.disabled
    app.play()
    f = app.wait_for_frame(120, lambda f: f.time > 0.02 and f.collisions[1] > 0)
    app.pause()
    assert f.collisions[0] == 0
    app.wait_for_frame(30, lambda f: not f.running)
    app.refresh()
    data = app._plots.ts.data
    assert {"x2_0_0", "x2_1_0", "up2_0_0", "up2_1_0"} <= set(data)
    s0, s1 = app.worker.puffs.statistics()
    np.testing.assert_allclose(data["x2_0_0"], s0.lateral_dispersion[:, 0] * 1e4, rtol=1e-12)
    np.testing.assert_allclose(data["x2_1_0"], s1.lateral_dispersion[:, 0] * 1e4, rtol=1e-12)
    app.compare = False
    f = new_run(app, f.run_id)
    assert f.labels == ["with collisions"] and not app._collisions_widget.disabled


def test_view_controls_apply_without_a_new_run(make_app):
    """Camera and colour change the picture at once and keep the run (same run, same time)."""
    app = make_app(particles=300)
    f0 = app.wait_for_frame(60)
    app.param.update(azimuth=-60.0, elevation=30.0, zoom=2.0, color_by="speed")
    f = app.wait_for_frame(30, lambda f: f.view.azimuth == -60.0 and f.view.color_by == "speed")
    assert f.run_id == f0.run_id and f.time == f0.time
    assert (f.view.elevation, f.view.zoom) == (30.0, 2.0)
    assert f.jpeg != f0.jpeg
    view = app.worker.view
    assert (view.azimuth, view.elevation, view.zoom, view.color_by) == (-60.0, 30.0, 2.0, "speed")


def test_scene_switch_takes_the_scenes_own_settings(make_app):
    """Choosing a scene sets its particle count, collisions and seed from the scene file, and runs it."""
    app = make_app(particles=300)
    f0 = app.wait_for_frame(60)
    app.scene = "hard-sphere-gas"
    gas = load_scene("hard-sphere-gas")
    f = new_run(app, f0.run_id)
    assert f.scene_name == "hard-sphere-gas"
    assert app.particles == gas.release.count == f.n_particles
    assert app.collisions == gas.params.collisions
    (sim,) = app.worker.puffs.sims
    assert sim.params.drag == "none" and sim.n_particles == gas.release.count


def test_impossible_values_are_refused(make_app):
    """The controls' bounds keep impossible values out (the widgets carry the same bounds), and URL parameters that
    are wrong are named in a message on the page while the defaults are used."""
    app = make_app(particles=300)
    for name, value in (("particles", 0), ("particles", MAX_PARTICLES + 1), ("restitution", 1.5),
                        ("tangential_restitution", -2.0), ("seed", -1), ("speed", 0.0)):
        with pytest.raises(ValueError):
            setattr(app, name, value)
    w = app._widgets
    assert (w["particles"].start, w["particles"].end) == (1, MAX_PARTICLES)
    assert (w["restitution"].start, w["restitution"].end) == app.param.restitution.bounds
    assert (w["tangential_restitution"].start, w["tangential_restitution"].end) == (-1.0, 1.0)
    # the URL as Panel parses it (pn.state.location.query_params), checked by the parameters' own bounds
    query = parse_query("?particles=lots&scene=nowhere&e=2&compare=maybe&seed=12&beta=-0.5&play=false&zoom=3")
    given, problems = url_settings(query)
    assert given == {"seed": 12, "tangential_restitution": -0.5, "playing": False}   # zoom is not a URL parameter
    assert len(problems) == 4
    bad = app_from_url(query)
    try:
        assert bad.alert.visible
        text = bad.alert.object
        for name in ("particles='lots'", "scene='nowhere'", "e=2", "compare='maybe'"):
            assert name in text
        assert "at most 1.0" in text and "the default is used" in text.lower()
        assert bad.seed == 12 and bad.scene == "copper" and bad.particles == 12800
        assert bad.tangential_restitution == -0.5 and bad.restitution == 1.0
    finally:
        bad.close()


def test_failing_step_shows_an_error_and_the_worker_survives(make_app, monkeypatch):
    """An exception in a step reaches the page as a message (and pauses); the worker keeps serving: a reset after
    the failure cause is gone runs again."""
    from puffviz import observe

    app = make_app(particles=300)
    f0 = app.wait_for_frame(60)

    def broken(self, t_end):
        raise RuntimeError("kernel refused the step")

    monkeypatch.setattr(observe.Puffs, "advance", broken)
    app.play()
    f = app.wait_for_frame(30, lambda f: f.error is not None)
    assert "kernel refused the step" in f.error and "simulation step failed" in f.error
    assert app.alert.visible and "kernel refused the step" in app.alert.object
    assert not app.playing and app.worker.alive
    monkeypatch.undo()
    app.reset()
    f = new_run(app, f0.run_id)
    assert not app.alert.visible
    app.step()
    assert app.wait_for_frame(30, lambda f: f.time > 0).error is None


def test_close_stops_the_worker(make_app):
    app = make_app(particles=300)
    app.wait_for_frame(60)
    assert app in live_apps()
    app.play()
    app.close()
    app.worker.thread.join(10)
    assert not app.worker.alive and app not in live_apps()


def test_app_file_is_thin_wiring():
    """apps/puff.py imports panel and puffviz.app only (the logic lives in the package)."""
    tree = ast.parse((ROOT / "apps" / "puff.py").read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add(node.module)
    assert names == {"panel", "puffviz.app"}


@pytest.mark.parametrize("how", ["panel serve apps/puff.py", "puffviz app"])
def test_served_app_answers(how):
    """`panel serve apps/puff.py` and `puffviz app` (separate processes, as a user starts them) answer /puff with
    the same page."""
    app_file = ROOT / "apps" / "puff.py" if how.startswith("panel") else None
    with ServedApp(app_file=app_file, timeout=120) as server:
        with urllib.request.urlopen(server.url("scene=classroom-puff"), timeout=60) as r:
            body = r.read().decode()
            assert r.status == 200
        assert "bokeh" in body.lower() and "puffviz" in body
        assert server.proc.poll() is None
    assert math.isfinite(server.start_s)
