"""Starting and stopping the served app: the first start on a fresh machine (the page shows what it waits for, then
the puff), and a clean stop (SIGTERM) after several tabs restarted their runs at the same time.

A fresh machine is an empty numba cache: the compiling children of :mod:`puffviz.app.warmup` get one of their own
(the test process keeps its warm cache, so that the run is built quickly once the children are done). How fast the
first start is, is measured by the ``app`` bench section; here the limits are generous, for a busy machine.
"""

import re
import time

import pytest

pytest.importorskip("panel")
pytest.importorskip("playwright")

from puffviz.bench.browser import (PageProbe, ServedApp, chromium_executable, free_port, launch_chromium,  # noqa: E402
                                   press_play)

pytestmark = pytest.mark.skipif(chromium_executable() is None, reason="Chromium is not installed")

# what glibc, the interpreter or VTK print when memory is freed wrongly or a thread dies badly
BAD_EXIT = re.compile(r"corrupted|malloc|free\(\)|double free|Fatal Python error|Segmentation|Aborted|"
                      r"Traceback|std::", re.I)


@pytest.fixture
def browser():
    with launch_chromium() as b:
        yield b


def test_first_start_shows_progress_then_the_puff(browser, tmp_path, warm_engine):
    """With the kernels still compiling, the page shows the released puff (a picture at t = 0) and says what it waits
    for ("first start only", with a count of compiled kernels); once they are compiled the puff plays."""
    import panel as pn

    from puffviz.app import page, warmup

    warmup.reset()
    warmup.start(jobs=["free"], env={"NUMBA_CACHE_DIR": str(tmp_path / "empty-cache")})
    port = free_port()
    srv = pn.serve({"puff": page}, port=port, address="127.0.0.1", threaded=True, show=False,
                   websocket_origin=f"127.0.0.1:{port}")
    try:
        p = browser.new_page(viewport={"width": 1400, "height": 1000})
        errors = []
        p.on("pageerror", lambda exc: errors.append(str(exc)))
        for _ in range(100):
            try:
                p.goto(f"http://127.0.0.1:{port}/puff?scene=classroom-puff&particles=500&collisions=false"
                       "&play=true&speed=100")
                break
            except Exception:  # noqa: BLE001 - the server thread is still starting
                time.sleep(0.2)
        probe = PageProbe(p)
        first = probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
        assert warmup.status()["free"]["state"] == "compiling", "the compile finished before the page could see it"
        assert first["status"] == "preparing" and first["t"] == 0.0
        note = p.get_by_text(re.compile("First start only")).first
        note.wait_for(state="visible", timeout=30000)
        p.get_by_text(re.compile(r"runs without collisions: \d+ kernels compiled so far", re.I)).first.wait_for(
            state="visible", timeout=30000)
        assert p.locator(".puff-view3d img").first.get_attribute("src").startswith("blob:"), \
            "no picture of the released puff while compiling"
        p.screenshot(path=str(tmp_path / "compiling.png"))
        r = probe.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0.005, timeout=240)
        assert warmup.status()["free"]["state"] == "ready"
        assert r["run"] == first["run"], "the run was built twice"
        note.wait_for(state="hidden", timeout=30000)
        p.screenshot(path=str(tmp_path / "playing.png"))
        assert not errors, errors
        p.close()
    finally:
        srv.stop()
        warmup.reset()


def test_sigterm_stops_cleanly_after_concurrent_restarts(browser):
    """Three tabs of `puffviz app` restart their runs (Reset, Play) at the same time, over and over, then close; the
    sessions' workers and views are freed, and SIGTERM ends the server with status 0 and nothing on its output that
    tells of freed memory or a dying thread. (The 30-minute version is the ``soak`` bench section.)"""
    with ServedApp(timeout=120) as server:
        pages = []
        for n in (401, 402, 403):
            p = browser.new_page(viewport={"width": 1200, "height": 900})
            p.goto(server.url(f"scene=classroom-puff&particles={n}&play=true&speed=300"))
            probe = PageProbe(p)
            probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
            pages.append((p, probe))
        for _ in range(4):
            for p, _probe in pages:
                p.get_by_role("button", name="↺  Reset").click()
            time.sleep(0.4)
            for p, probe in pages:
                if probe.readout()["status"] != "running":
                    press_play(p)       # (a page reset while playing shows Pause already: nothing to press)
            time.sleep(0.8)
        for p, probe in pages:
            assert probe.readout()["seq"] > 3
            p.close()
        time.sleep(4.0)             # the server notices the closed tabs (about 2 s) and stops their workers
        rc = server.stop()
        log = server.log_text()
    assert rc == 0, f"exit status {rc}:\n{log[-3000:]}"
    bad = BAD_EXIT.findall(log)
    assert not bad, log[-3000:]
