"""Bench section ``app``: the app's speed, measured in a real browser.

The app is served as a user serves it (``puffviz app`` in a fresh process) and driven by Debian's Chromium through
Playwright, headless (:mod:`.browser`). From what the page shows:

- view updates per second: new pictures per second of wall time while running (the default page: the copper scene,
  12,800 particles, collisions on);
- first frame: wall time from starting the server process (numba cache warm) to the first picture on the page;
- control latency: from the browser's input event (a click or key press) to the first readout that shows the
  change applied (camera azimuth, colour, pause, play), while running;
- plot lag: for each new readout time t, the wall time until the plot holds every statistics sample up to t.

Why streamed frames: each frame is one JPEG rendered on the server, whatever the particle count. Panel's vtk.js pane
(``pn.pane.VTK``, which orbits in the browser itself) re-sends the whole scene on every update and reached about
2.7 updates per second at 12,800 points on the project's machine, against the 10 per second aimed at here.
"""

from __future__ import annotations

import time

import numpy as np

from ..scenes import load_scene
from .browser import PageProbe, ServedApp, chromium_executable, click, launch_chromium
from .framework import SectionResult, table

TARGET_FPS = 10.0
TARGET_FIRST_FRAME_S = 15.0
TARGET_LATENCY_S = 0.5
TARGET_PLOT_LAG_S = 1.0


def warm_engine() -> None:
    """Compile (or load from numba's cache) every kernel a run uses (advance with and without collisions, snapshot,
    statistics), so that a server started afterwards finds the cache warm."""
    for collisions in (True, False):
        sim = load_scene("classroom-puff").with_changes(particles=200, collisions=collisions).build()
        sim.advance(0.003)
        sim.snapshot()
        sim.statistics()


def measure(page, probe: PageProbe, seconds: float = 10.0, log=print, latency_repeats: int = 3) -> dict:
    """Press play and measure the running page: view rate, plot lag, and control latencies while running."""
    out = {}
    click(page, "Play")
    probe.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0, timeout=60)
    time.sleep(1.5)
    t0 = probe.now()
    time.sleep(seconds)
    t1 = probe.now()
    out["view_updates_per_s"] = probe.view_rate(t0, t1)
    first, last = probe.wait_readout(lambda r: True, after=t0), probe.readout()
    out["simulated_ms_per_s"] = (last["t"] - first["t"]) * 1000.0 / max((last["at"] - first["at"]) / 1000.0, 1e-9)
    lags = probe.plot_lags(1.0, t0, t1)
    out["plot_lag_s"] = dict(median=float(np.median(lags)) if len(lags) else float("nan"),
                             max=float(np.max(lags)) if len(lags) else float("nan"), n=int(len(lags)))
    log(f"  app: {out['view_updates_per_s']:.1f} view updates/s, plot lag max {out['plot_lag_s']['max']:.3f} s")
    lat = {"azimuth (key press on the slider)": [], "colour by (click)": [], "pause (click)": [],
           "play (click)": []}
    handle = page.locator(".puff-w-azimuth .noUi-handle").first
    for k in range(latency_repeats):
        if probe.readout()["status"] != "running":      # the run reached its end: play starts it again
            click(page, "Play")
            probe.wait_readout(lambda r: r["status"] == "running", timeout=60, after=probe.last_input())
        current = probe.readout()["azimuth"]
        handle.focus()
        key = "ArrowRight" if current < 150 else "ArrowLeft"
        step = 5.0 if key == "ArrowRight" else -5.0
        page.keyboard.press(key)
        r = probe.wait_readout(lambda r, want=current + step: abs(r["azimuth"] - want) < 1e-6, timeout=10,
                               after=probe.last_input())
        lat["azimuth (key press on the slider)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.4)
        target = "speed" if probe.readout()["color_by"] != "speed" else "collisions"
        page.get_by_role("button", name=target, exact=True).click()
        r = probe.wait_readout(lambda r: r["color_by"] == target, timeout=10, after=probe.last_input())
        lat["colour by (click)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.4)
        click(page, "Pause")
        r = probe.wait_readout(lambda r: r["status"] == "paused", timeout=10, after=probe.last_input())
        lat["pause (click)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.4)
        click(page, "Play")
        r = probe.wait_readout(lambda r: r["status"] == "running", timeout=10, after=probe.last_input())
        lat["play (click)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.6)
    out["latency_s"] = {k: dict(median=float(np.median(v)), max=float(np.max(v)), n=len(v)) for k, v in lat.items()}
    if probe.readout()["status"] == "running":
        click(page, "Pause")
    return out


def measure_app(seconds: float = 10.0, log=print, query: str = "", latency_repeats: int = 3,
                env: dict | None = None) -> dict:
    """Serve the app, open it, time the first frame, then :func:`measure` it while running."""
    warm_engine()       # the first frame is timed with a warm numba cache
    result = {}
    with ServedApp(env=env) as server, launch_chromium() as browser:
        page = browser.new_page(viewport={"width": 1600, "height": 1100})
        page.goto(server.url(query))
        probe = PageProbe(page)
        r = probe.wait_readout(lambda r: r["seq"] >= 1, timeout=60)
        first = time.perf_counter() - server.started_at
        result["server_start_s"] = server.start_s
        result["first_frame_s"] = first
        result["particles"] = int(page.locator(".readout").first.get_attribute("data-particles"))
        result["scene"] = page.locator(".readout").first.get_attribute("data-scene")
        result["labels"] = r["labels"]
        log(f"  app: first frame {first:.1f} s after starting the server ({result['particles']:,} particles)")
        result.update(measure(page, probe, seconds=seconds, log=log, latency_repeats=latency_repeats))
        page.close()
    return result


def section_app(cfg):
    """``puffviz bench`` section: the app in Chromium — view updates per second at 12,800 copper particles with
    collisions, first frame after the server starts, control latency while running, plot lag."""
    if chromium_executable() is None:
        return SectionResult("app", "The app in a browser", "Chromium is not installed: not measured.",
                             data={"skipped": "no chromium"})
    # quick: a small puff, slowed down so that it does not reach the end of its run while being measured
    query = "particles=2000&speed=20" if cfg.quick else ""
    seconds = 4.0 if cfg.quick else 10.0
    repeats = 1 if cfg.quick else 3
    runs = []
    for k in range(repeats):
        cfg.log(f"  app: serving and measuring, repeat {k + 1}/{repeats}")
        runs.append(measure_app(seconds=seconds, log=cfg.log, query=query, latency_repeats=2 if cfg.quick else 3))

    def med(get):
        v = np.array([get(r) for r in runs], float)
        return float(np.median(v)), float(np.min(v)), float(np.max(v))

    def fmt(m, unit="", digits=2):
        return f"{m[0]:.{digits}f}{unit} ({m[1]:.{digits}f}..{m[2]:.{digits}f})"

    fps = med(lambda r: r["view_updates_per_s"])
    first = med(lambda r: r["first_frame_s"])
    lag = med(lambda r: r["plot_lag_s"]["max"])
    sim = med(lambda r: r["simulated_ms_per_s"])
    rows = [["view updates per second while running", fmt(fps, digits=1),
             f">= {TARGET_FPS:g}: {'met' if fps[0] >= TARGET_FPS else 'not met'}"],
            ["first frame after starting the server (s)", fmt(first, digits=1),
             f"<= {TARGET_FIRST_FRAME_S:g} s: {'met' if first[2] <= TARGET_FIRST_FRAME_S else 'not met'}"],
            ["plot lag behind the 3-D view, worst of a run (s)", fmt(lag, digits=3),
             f"<= {TARGET_PLOT_LAG_S:g} s: {'met' if lag[2] <= TARGET_PLOT_LAG_S else 'not met'}"],
            ["simulated ms per second of wall time", fmt(sim, digits=0), "set by what fits in a frame"]]
    worst = 0.0
    for name in runs[0]["latency_s"]:
        m = med(lambda r, n=name: r["latency_s"][n]["max"])
        worst = max(worst, m[2])
        rows.append([f"control latency, {name}, worst of a run (s)", fmt(m, digits=3),
                     f"<= {TARGET_LATENCY_S:g} s: {'met' if m[2] <= TARGET_LATENCY_S else 'not met'}"])
    r0 = runs[0]
    md = (f"`puffviz app` in a fresh process (numba cache warm), the default page ({r0['scene']}, "
          f"{r0['particles']:,} particles, {', '.join(r0['labels'])}), headless Debian Chromium through Playwright "
          f"on the same machine; {seconds:g} s of running per measurement, {repeats} measurement(s): median "
          "(min..max). Latency: from the browser's input event to the first readout showing the change applied "
          "(the readouts and the picture arrive in one message).\n\n"
          + table(["quantity", "value", "target"], rows))
    n = r0["particles"]
    page = r0["scene"] + ("" if n == 12800 else f", {n:,} particles")
    summary = [[f"app in Chromium ({page}, {', '.join(r0['labels'])}): view updates per second", fmt(fps, digits=1)],
               ["app: first frame after starting the server (s)", fmt(first, digits=1)],
               ["app: worst control latency while running (s)", f"{worst:.2f}"]]
    return SectionResult("app", "The app in a browser", md, data={"runs": runs}, summary=summary)


def screenshot_app(path, query: str = "compare=true&speed=1000", until_ms: float = 450.0,
                   viewport=(1600, 1200), timeout: float = 900.0) -> dict:
    """Serve the app, run the page given by ``query`` until the readout shows ``until_ms`` of simulated time, pause
    and save a screenshot of the whole page to ``path`` (how ``assets/app.png`` is made). Returns the last readout."""
    with ServedApp() as server, launch_chromium() as browser:
        page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
        page.goto(server.url(query))
        probe = PageProbe(page)
        probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
        click(page, "Play")
        probe.wait_readout(lambda r: r["t"] * 1000.0 >= until_ms, timeout=timeout)
        click(page, "Pause")
        last = probe.wait_readout(lambda r: r["status"] == "paused", timeout=30, after=probe.last_input())
        time.sleep(1.0)
        page.screenshot(path=str(path), full_page=True)
        page.close()
    return last
