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

from puffviz.bench.browser import PageProbe, chromium_executable, free_port, launch_chromium  # noqa: E402
from puffviz.bench.soak import stop_round  # noqa: E402

pytestmark = pytest.mark.skipif(chromium_executable() is None, reason="Chromium is not installed")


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
    tells of freed memory or a dying thread. One round of the ``soak`` bench section's ten, on a small puff."""
    r = stop_round(browser, query="scene=classroom-puff&particles=400&play=true&speed=300")
    assert min(r["pictures"]) > 3, r["pictures"]
    assert r["exit_status"] == 0, f"exit status {r['exit_status']}:\n{r['log_tail']}"
    assert not r["bad_output"], r["log_tail"]
    assert not r["page_errors"], r["page_errors"]
    # every worker stopped after its tab closed (the server logs it; 30 s is the wait's limit, not the target)
    assert all(w < 30 for w in r["stop_waits_s"]), r["stop_waits_s"]
