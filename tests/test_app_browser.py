"""The app in a real browser: Debian's Chromium driven by Playwright (headless), the real app file served in this
process (so that the tests can also look at each session's app object and worker thread).

What is checked, against what:
- the page loads, play makes the 3-D picture and the plots change (new JPEGs in the image, more rows in the plot's
  data source, a later simulated time in the readout);
- switching the scene and toggling collisions in the page reach the session's simulations (their Params);
- three tabs have three independent simulations; closing one stops its worker;
- the URL sets the first run (a bad parameter is named in a message on the page) and then follows the controls.
Screenshots go to the test's tmp folder (and are kept there to look at).
"""

import time

import pytest

pytest.importorskip("panel")
pytest.importorskip("playwright")

from pathlib import Path  # noqa: E402

from puffviz.app import live_apps  # noqa: E402
from puffviz.bench.browser import PageProbe, chromium_executable, free_port, launch_chromium  # noqa: E402

APP_FILE = Path(__file__).resolve().parents[1] / "apps" / "puff.py"

pytestmark = pytest.mark.skipif(chromium_executable() is None, reason="Chromium is not installed "
                                "(.ci/run installs Debian's chromium)")

SMALL = "scene=classroom-puff&particles=600&speed=20"   # 42 s for the whole puff: Pause comes well before its end


@pytest.fixture(scope="module")
def server(warm_engine):
    import panel as pn

    from puffviz.app.serve import SESSION_CHECK_MS, SESSION_LIFETIME_MS

    port = free_port()
    srv = pn.serve({"puff": str(APP_FILE)}, port=port, address="127.0.0.1", threaded=True, show=False,
                   websocket_origin=f"127.0.0.1:{port}", check_unused_sessions_milliseconds=SESSION_CHECK_MS,
                   unused_session_lifetime_milliseconds=SESSION_LIFETIME_MS)
    deadline = time.monotonic() + 30
    import urllib.request
    while True:
        try:
            # a session that never connects (Bokeh discards it later): a particle count no test looks for
            urllib.request.urlopen(f"http://127.0.0.1:{port}/puff?scene=classroom-puff&particles=299",
                                   timeout=10).read()
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    yield f"http://127.0.0.1:{port}/puff"
    srv.stop()


@pytest.fixture(scope="module")
def browser():
    with launch_chromium() as b:
        yield b


def open_page(browser, url, errors=None):
    page = browser.new_page(viewport={"width": 1500, "height": 1150})
    if errors is not None:
        page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url)
    probe = PageProbe(page)
    probe.wait_readout(lambda r: r["seq"] >= 1, timeout=60)
    return page, probe


def sessions_with(particles):
    return [a for a in live_apps() if a.particles == particles]


def wait_for(condition, timeout=20.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} not reached within {timeout} s")


def test_play_changes_the_view_and_the_plots(server, browser, tmp_path):
    errors = []
    page, probe = open_page(browser, f"{server}?{SMALL}", errors)
    page.screenshot(path=str(tmp_path / "before-play.png"))
    before = page.locator(".puff-view3d img").first.get_attribute("src")
    rows_before = probe.data()["plot"][-1][1] if probe.data()["plot"] else -1
    page.get_by_role("button", name="Play").click()
    r = probe.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0.03, timeout=60)
    time.sleep(1.0)
    page.screenshot(path=str(tmp_path / "running.png"))
    d = probe.data()
    assert len(d["img"]) >= 5, "the 3-D picture did not change while running"
    assert page.locator(".puff-view3d img").first.get_attribute("src") != before
    assert d["plot"][-1][1] > max(rows_before, 25.0), "the plots did not take new samples"
    assert r["collisions"][0] > 0, "no collisions in the classroom puff (collisions are on)"
    page.get_by_role("button", name="Pause").click()
    paused = probe.wait_readout(lambda r: r["status"] == "paused", timeout=10, after=probe.last_input())
    time.sleep(0.6)
    assert probe.readout()["t"] == paused["t"], "time moved on while paused"
    # dragging on the picture orbits the camera (0.4° per pixel), the wheel zooms in; the readout shows the camera
    # the next frame was drawn with
    box = page.locator(".puff-view3d img").first.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 50, y, steps=5)
    page.mouse.up()
    r = probe.wait_readout(lambda r: abs(r["azimuth"] - 15.0) < 1e-6, timeout=10, after=probe.last_input())
    assert r["t"] == paused["t"], "orbiting changed the run"
    page.mouse.wheel(0, -200)
    (app,) = [a for a in live_apps() if a.particles == 600]
    wait_for(lambda: app.zoom > 1.2 and app.frame.view.zoom == app.zoom, 10, "the wheel to zoom in")
    # the page's screenshot shows the picture and three plots with axes (canvas elements) and no script errors
    assert page.locator(".bk-Canvas, canvas").count() >= 3
    assert not errors, errors
    page.close()


def test_scene_switch_and_collision_toggle_reach_the_engine(server, browser, tmp_path):
    page, probe = open_page(browser, f"{server}?scene=classroom-puff&particles=700&speed=100")
    (app,) = wait_for_sessions(700)
    first = probe.readout()
    page.locator(".puff-w-collisions input").first.click()
    r = probe.wait_readout(lambda r: r["run"] > first["run"], timeout=60)
    assert r["labels"] == ["without collisions"]
    assert [s.params.collisions for s in app.worker.puffs.sims] == [False]

    page.locator(".puff-w-compare input").first.click()
    r = probe.wait_readout(lambda r: r["labels"] == ["without collisions", "with collisions"], timeout=60)
    assert [s.params.collisions for s in app.worker.puffs.sims] == [False, True]
    page.get_by_role("button", name="Play").click()
    probe.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0.02, timeout=60)
    page.get_by_role("button", name="Pause").click()
    probe.wait_readout(lambda r: r["status"] == "paused", timeout=10, after=probe.last_input())
    page.screenshot(path=str(tmp_path / "compare.png"))

    from puffviz.scenes import load_scene
    page.locator(".puff-w-scene select").first.select_option(label=load_scene("hard-sphere-gas").title)
    wait_for(lambda: app.worker.scene is not None and app.worker.scene.name == "hard-sphere-gas"
             and app.frame is not None and app.frame.scene_name == "hard-sphere-gas", 60, "the gas scene")
    rec = page.locator(".puff-view3d img").first
    wait_for(lambda: rec.get_attribute("data-scene") == "hard-sphere-gas", 20, "the gas scene on the page")
    assert app.worker.puffs.sims[0].params.drag == "none"
    assert int(rec.get_attribute("data-particles")) == app.particles == 2000
    page.screenshot(path=str(tmp_path / "gas.png"))
    page.close()


def wait_for_sessions(particles, n=1, timeout=20):
    wait_for(lambda: len(sessions_with(particles)) == n, timeout, f"{n} session(s) with {particles} particles")
    return sessions_with(particles)


def test_three_tabs_are_independent_and_closing_one_stops_its_work(server, browser, tmp_path):
    pages = []
    for n in (301, 302, 303):
        pages.append(open_page(browser, f"{server}?scene=classroom-puff&particles={n}&speed=20"))
    apps = [wait_for_sessions(n)[0] for n in (301, 302, 303)]
    assert len({id(a.worker) for a in apps}) == 3
    assert [a.worker.puffs.sims[0].n_particles for a in apps] == [301, 302, 303]
    (p1, probe1), (p2, probe2), (p3, probe3) = pages
    p1.get_by_role("button", name="Play").click()
    probe1.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0.02, timeout=60)
    time.sleep(0.5)
    for probe in (probe2, probe3):
        r = probe.readout()
        assert r["t"] == 0.0 and r["status"] == "paused", "another tab's run moved"
    assert apps[1].worker.puffs.time == 0.0 and apps[2].worker.puffs.time == 0.0
    p2.get_by_role("button", name="Step").click()
    probe2.wait_readout(lambda r: r["t"] > 0, timeout=20)
    assert probe3.readout()["t"] == 0.0

    worker = apps[0].worker
    p1.close()
    wait_for(lambda: not worker.alive, 60, "the closed tab's worker to stop")   # at once; 60 s: a starved event loop
    assert apps[1].worker.alive and apps[2].worker.alive
    p3.get_by_role("button", name="Play").click()
    probe3.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0.005, timeout=60)
    p3.get_by_role("button", name="Pause").click()
    p3.screenshot(path=str(tmp_path / "third-tab.png"))
    p2.close()
    p3.close()


def test_url_sets_the_run_and_follows_the_controls(server, browser):
    """The URL's settings reach the session's run, a refused one is named on the page, and afterwards the address
    bar follows the controls (pn.state.location.sync): a changed seed appears in the URL."""
    page, probe = open_page(browser, f"{server}?scene=classroom-puff&particles=lots&compare=true&seed=5")
    message = page.get_by_text("URL parameter particles='lots'")
    message.wait_for(state="visible", timeout=20000)
    assert page.locator(".puff-alert").count() == 1
    # (the page says "preparing" while the server's background compile children load the kernels)
    r = probe.wait_readout(lambda r: r["status"] == "paused", timeout=60)
    assert r["labels"] == ["without collisions", "with collisions"]
    (app,) = [a for a in live_apps() if a.seed == 5 and a.compare]
    assert app.particles == 1000            # the classroom scene's own count: 'lots' was refused
    box = page.locator(".puff-w-seed input").first
    box.fill("7")
    box.press("Enter")
    wait_for(lambda: app.seed == 7, what="the seed typed on the page to reach the app")
    address = lambda: page.evaluate("window.location.href")
    wait_for(lambda: "seed=7" in address(), what="the URL to follow the seed")
    assert "particles=1000" in address() and "compare=true" in address() and "lots" not in address()
    page.close()
