"""Bench section ``app``: the app's speed, measured in a real browser, against the targets of a class and a talk.

The app is served as a user serves it (``puffviz app`` in a fresh process) and driven by Debian's Chromium through
Playwright, headless (:mod:`.browser`), on the same machine. From what the page shows:

- first start on a fresh machine (an empty numba cache), from starting the server process: the first picture (the
  released puff, shown while the kernels compile) and the puff playing (``play=true`` in the URL), with collisions
  off and on;
- first frame with a warm cache, from starting the server process;
- view updates per second (new pictures in the page per second of wall time) at 12,800 copper particles with
  collisions (the default page, at full speed), at 100,000 without collisions, and in slow motion;
- the simulation's pace: wall time from Play to the end of the whole copper puff in the page, against the batch
  engine's wall time for the same run (same scene, measured in the same bench run in a fresh process);
- first picture after typing 100,000 particles (from the key press to the picture of the new run);
- control latency: from the browser's input event (a click or key press) to the first readout that shows the
  change applied (camera azimuth, colour, pause, play), while running;
- plot lag: for each new readout time t, the wall time until the plot holds every statistics sample up to t;
- the server's CPU time while one tab shows a paused run: what each open tab of a class costs when idle.

Why streamed frames: each frame is one JPEG rendered on the server, whatever the particle count. Panel's vtk.js pane
(``pn.pane.VTK``, which orbits in the browser itself) re-sends the whole scene on every update and reached about
2.7 updates per second at 12,800 points on the project's machine.
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from ..scenes import load_scene
from .browser import (PageProbe, ServedApp, chromium_executable, click, cpu_seconds, launch_chromium, pause,
                      press_play)
from .framework import SectionResult, load_average, subprocess_run, table

TARGET_FPS = 30.0                  # view updates per second at 12,800 particles with collisions
TARGET_FPS_LARGE = 15.0            # at 100,000 particles
TARGET_FIRST_LARGE_S = 3.0         # first picture after choosing 100,000 particles
TARGET_FIRST_FRAME_S = 15.0        # warm cache, from server start
TARGET_COLD_FREE_S = 15.0          # fresh machine: playing, collisions off
TARGET_COLD_COLLISIONS_S = 30.0    # fresh machine: playing, collisions on
TARGET_WATCH_S = 10.0              # the whole copper puff, in the page
TARGET_PACE = 0.5                  # the app's simulated rate over the batch engine's
TARGET_LATENCY_S = 0.5
TARGET_PLOT_LAG_S = 1.0
LARGE = 100_000
IDLE_S = 10.0                      # s of a paused tab over which the server's CPU time is measured


def warm_engine() -> None:
    """Compile (or load from numba's cache) every kernel a run uses (advance with and without collisions, snapshot,
    statistics), so that a server started afterwards finds the cache warm."""
    for collisions in (True, False):
        sim = load_scene("classroom-puff").with_changes(particles=200, collisions=collisions).build()
        sim.advance(0.003)
        sim.snapshot()
        sim.statistics()


def measure(page, probe: PageProbe, seconds: float = 4.0, log=print, latency_repeats: int = 3) -> dict:
    """Plot lag and control latencies on a running page (open it slow enough not to reach the end meanwhile)."""
    out = {}
    if probe.readout()["status"] != "running":
        press_play(page)
    probe.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0, timeout=60)
    time.sleep(1.0)
    t0 = probe.now()
    time.sleep(seconds)
    t1 = probe.now()
    lags = probe.plot_lags(1.0, t0, t1)
    out["plot_lag_s"] = dict(median=float(np.median(lags)) if len(lags) else float("nan"),
                             max=float(np.max(lags)) if len(lags) else float("nan"), n=int(len(lags)))
    lat = {"azimuth (key press on the slider)": [], "colour by (click)": [], "pause (click)": [],
           "play (click)": []}
    handle = page.locator(".puff-w-azimuth .noUi-handle").first
    for k in range(latency_repeats):
        if probe.readout()["status"] != "running":      # the run reached its end: play starts it again
            press_play(page)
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
        if probe.readout()["status"] != "running":      # ended meanwhile (a busy machine): no Pause to press
            press_play(page)
            probe.wait_readout(lambda r: r["status"] == "running", timeout=60, after=probe.last_input())
        click(page, "Pause")
        r = probe.wait_readout(lambda r: r["status"] == "paused", timeout=10, after=probe.last_input())
        lat["pause (click)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.4)
        click(page, "Play")
        r = probe.wait_readout(lambda r: r["status"] == "running", timeout=10, after=probe.last_input())
        lat["play (click)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.6)
    out["latency_s"] = {k: dict(median=float(np.median(v)), max=float(np.max(v)), n=len(v)) for k, v in lat.items()}
    log(f"  app: plot lag max {out['plot_lag_s']['max']:.3f} s")
    pause(page, probe)
    return out


def first_start(query: str, cache_dir: str | None, log=print, timeout: float = 300.0) -> dict:
    """Serve the app in a fresh process (``cache_dir``: its NUMBA_CACHE_DIR; an empty folder is a fresh machine),
    open ``query`` as soon as the server answers, and time from starting the process: the first picture, and the
    puff playing (the readout running at t > 0)."""
    env = {"NUMBA_CACHE_DIR": cache_dir} if cache_dir else None
    with ServedApp(env=env, timeout=timeout) as server, launch_chromium() as browser:
        page = browser.new_page(viewport={"width": 1600, "height": 1100})
        page.goto(server.url(query))
        probe = PageProbe(page)
        r = probe.wait_readout(lambda r: r["seq"] >= 1, timeout=timeout)
        picture = time.perf_counter() - server.started_at
        preparing = r["status"] == "preparing"
        probe.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0, timeout=timeout)
        playing = time.perf_counter() - server.started_at
        page.close()
    log(f"  app: first start ({query or 'default page'}, {'empty' if cache_dir else 'warm'} cache): picture "
        f"{picture:.1f} s, playing {playing:.1f} s")
    return dict(server_start_s=server.start_s, picture_s=picture, playing_s=playing, showed_progress=preparing)


def view_rate(page, probe: PageProbe, seconds: float, settle: float = 1.0) -> dict:
    """Pictures per second of running, and simulated ms per wall second, over ``seconds`` of running: a run that
    reaches its end is started again (Play), and only the time it runs counts."""
    pictures, running_s, simulated = 0, 0.0, 0.0
    while running_s < seconds:
        if probe.readout()["status"] != "running":
            press_play(page)
        start = probe.wait_readout(lambda r: r["status"] == "running" and r["t"] > 0, timeout=120,
                                   after=probe.last_input())
        time.sleep(min(settle, 0.25 * seconds))
        t0 = probe.now()
        r0 = probe.readout()
        if r0["status"] != "running":
            continue
        end = time.monotonic() + seconds - running_s
        while time.monotonic() < end and probe.readout()["status"] == "running":
            time.sleep(0.1)
        d = probe.data()
        stopped = [rec[0] for rec in d["ro"] if rec[0] > t0 and rec[4] != "running"]
        t1 = min([probe.now()] + stopped)
        last = [rec for rec in d["ro"] if t0 <= rec[0] <= t1][-1]
        pictures += int(np.sum((np.array(d["img"]) >= t0) & (np.array(d["img"]) <= t1)))
        running_s += (t1 - t0) / 1000.0
        simulated += last[3] - r0["t"]
        del start
    return dict(view_updates_per_s=pictures / running_s, simulated_ms_per_s=simulated * 1000.0 / running_s,
                running_s=running_s)


def watch_whole(page, probe: PageProbe, timeout: float = 300.0) -> float:
    """Wall seconds from pressing Play at the release to the page showing the end of the run."""
    pause(page, probe)
    run = probe.readout()["run"]
    click(page, "↺  Reset")
    probe.wait_readout(lambda r: r["run"] > run, timeout=60, after=probe.last_input())
    time.sleep(0.5)
    if probe.readout()["status"] == "running" or probe.readout()["t"] > 0:
        raise RuntimeError(f"the page did not go back to the release: {probe.readout()}")
    click(page, "Play")
    start = probe.last_input()
    r = probe.wait_readout(lambda r: r["status"] == "finished", timeout=timeout, after=start)
    return (r["at"] - start) / 1000.0


def first_large_picture(page, probe: PageProbe, particles: int = LARGE) -> float:
    """Type ``particles`` into the particle count and press Enter: seconds to the first picture of that run."""
    run = probe.readout()["run"]
    box = page.locator(".puff-w-particles input").first
    box.fill(str(particles))
    box.press("Enter")
    t0 = probe.last_input()
    r = probe.wait_readout(lambda r: r["run"] > run, timeout=120, after=t0)
    img = [t for t in probe.data()["img"] if t >= t0]
    at = min([r["at"]] + [t for t in img if t >= r["at"] - 1e-6])
    n = int(page.locator(".puff-view3d img").first.get_attribute("data-particles"))
    if n != particles:
        raise RuntimeError(f"the page shows {n} particles, not {particles}")
    return (at - t0) / 1000.0


def measure_running(seconds: float, log=print, quick: bool = False) -> dict:
    """One served app, one browser: the default page's rate and pace, slow motion, the large puff, latencies."""
    out = {}
    n_default = 2000 if quick else 12800
    default = f"particles={n_default}" if quick else ""
    with ServedApp() as server, launch_chromium() as browser:
        out["server_start_s"] = server.start_s
        page = browser.new_page(viewport={"width": 1600, "height": 1100})
        page.goto(server.url(default))
        probe = PageProbe(page)
        probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
        out["first_frame_s"] = time.perf_counter() - server.started_at
        out["full"] = view_rate(page, probe, seconds)
        log(f"  app: default page {out['full']['view_updates_per_s']:.1f} view updates/s, "
            f"{out['full']['simulated_ms_per_s']:.0f} simulated ms/s")
        out["watch_whole_s"] = watch_whole(page, probe)
        log(f"  app: the whole puff in {out['watch_whole_s']:.1f} s")
        page.close()
        # plot lag and latencies while running (slowly enough not to reach the end meanwhile: 42 s for the puff)
        page = browser.new_page(viewport={"width": 1600, "height": 1100})
        page.goto(server.url((default + "&" if default else "") + "speed=20"))
        probe = PageProbe(page)
        probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
        out.update(measure(page, probe, seconds=min(seconds, 4.0), log=log, latency_repeats=2 if quick else 3))
        page.close()
        # slow motion: 20 simulated ms per second
        page = browser.new_page(viewport={"width": 1600, "height": 1100})
        page.goto(server.url((default + "&" if default else "") + "speed=20"))
        probe = PageProbe(page)
        probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
        out["slow"] = view_rate(page, probe, seconds)
        log(f"  app: slow motion {out['slow']['view_updates_per_s']:.1f} view updates/s, "
            f"{out['slow']['simulated_ms_per_s']:.1f} simulated ms/s")
        page.close()
        # the large puff: chosen on a page without collisions, then played
        large = 20_000 if quick else LARGE
        page = browser.new_page(viewport={"width": 1600, "height": 1100})
        page.goto(server.url(f"particles={n_default}&collisions=false"))
        probe = PageProbe(page)
        probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
        time.sleep(1.0)
        out["first_large_s"] = first_large_picture(page, probe, large)
        out["large"] = view_rate(page, probe, min(seconds, 4.0), settle=0.5)
        out["large_particles"] = large
        log(f"  app: {large:,} particles: first picture {out['first_large_s']:.2f} s, "
            f"{out['large']['view_updates_per_s']:.1f} view updates/s")
        page.close()
        out["paused_tab_cpu"] = paused_tab_cpu(server, browser, f"particles={n_default}&collisions=false")
        log(f"  app: one paused tab costs the server {out['paused_tab_cpu']:.1%} of a core")
    return out


def paused_tab_cpu(server: ServedApp, browser, query: str, seconds: float = IDLE_S) -> float:
    """The server's CPU time per wall second while one tab shows a paused run (and the other tabs have closed):
    what each open tab of a class costs the server while nobody presses anything."""
    page = browser.new_page(viewport={"width": 1600, "height": 1100})
    page.goto(server.url(query))
    probe = PageProbe(page)
    probe.wait_readout(lambda r: r["seq"] >= 1 and r["status"] == "paused", timeout=120)
    time.sleep(3.0)           # the sessions of closed tabs are discarded and their workers stop (within 3 s)
    c0, w0 = cpu_seconds(server.proc.pid), time.perf_counter()
    time.sleep(seconds)
    share = (cpu_seconds(server.proc.pid) - c0) / (time.perf_counter() - w0)
    page.close()
    return share


def section_app(cfg):
    """``puffviz bench`` section: the app in Chromium against its targets (see the module docstring)."""
    if chromium_executable() is None:
        return SectionResult("app", "The app in a browser", "Chromium is not installed: not measured.",
                             data={"skipped": "no chromium"})
    quick = cfg.quick
    seconds = 3.0 if quick else 6.0
    repeats = 1 if quick else 3
    warm_engine()
    runs = []
    for k in range(repeats):
        cfg.log(f"  app: serving and measuring, repeat {k + 1}/{repeats}")
        runs.append(measure_running(seconds, log=cfg.log, quick=quick))
    # the batch engine on the same scene, in a fresh process (warm cache), between the app's repeats' load
    n_default = 2000 if quick else 12800
    batch = [subprocess_run("copper", {"particles": n_default, "collisions": True}, None)["advance_s"]
             for _ in range(1 if quick else 3)]
    cold = {}
    if not quick:
        for name, query in (("collisions off", "collisions=false&play=true"), ("collisions on", "play=true")):
            with tempfile.TemporaryDirectory(prefix="puffviz-bench-cold-") as d:
                cold[name] = first_start(query, os.path.join(d, "numba"), log=cfg.log)

    def med(get, rs=runs):
        v = np.array([get(r) for r in rs], float)
        return float(np.median(v)), float(np.min(v)), float(np.max(v))

    def fmt(m, digits=2):
        return f"{m[0]:.{digits}f} ({m[1]:.{digits}f}..{m[2]:.{digits}f})" if m[1] != m[2] else f"{m[0]:.{digits}f}"

    def verdict(ok):
        return "met" if ok else "not met"

    fps = med(lambda r: r["full"]["view_updates_per_s"])
    slow = med(lambda r: r["slow"]["view_updates_per_s"])
    slow_sim = med(lambda r: r["slow"]["simulated_ms_per_s"])
    large = med(lambda r: r["large"]["view_updates_per_s"])
    first_large = med(lambda r: r["first_large_s"])
    first = med(lambda r: r["first_frame_s"])
    watch = med(lambda r: r["watch_whole_s"])
    lag = med(lambda r: r["plot_lag_s"]["max"])
    idle = med(lambda r: 100.0 * r["paused_tab_cpu"])
    b = (float(np.median(batch)), float(np.min(batch)), float(np.max(batch)))
    pace = watch[0] and b[0] / watch[0]
    n_large = runs[0]["large_particles"]
    rows = [[f"view updates per second, copper {n_default:,} particles with collisions, full speed", fmt(fps, 1),
             f">= {TARGET_FPS:g}: {verdict(fps[0] >= TARGET_FPS)}"],
            [f"view updates per second, {n_large:,} particles without collisions", fmt(large, 1),
             f">= {TARGET_FPS_LARGE:g}: {verdict(large[0] >= TARGET_FPS_LARGE)}"],
            [f"first picture after typing {n_large:,} particles (s)", fmt(first_large),
             f"<= {TARGET_FIRST_LARGE_S:g} s: {verdict(first_large[2] <= TARGET_FIRST_LARGE_S)}"],
            ["the whole copper puff in the page, Play to the end (s)", fmt(watch, 1),
             f"<= {TARGET_WATCH_S:g} s: {verdict(watch[0] <= TARGET_WATCH_S)}"],
            ["the batch engine, the same run in a fresh process (s)", fmt(b), "the baseline"],
            ["the app's pace over the batch engine's (batch s / app s)", f"{pace:.2f}",
             f">= {TARGET_PACE:g}: {verdict(pace >= TARGET_PACE)}"],
            ["view updates per second in slow motion (20 simulated ms per s)", fmt(slow, 1),
             f"as at full speed ({fps[0]:.1f}): {verdict(slow[0] >= 0.9 * fps[0])}"],
            ["simulated ms per second in slow motion", fmt(slow_sim, 1), "20"],
            ["first frame after starting the server, warm cache (s)", fmt(first, 1),
             f"<= {TARGET_FIRST_FRAME_S:g} s: {verdict(first[2] <= TARGET_FIRST_FRAME_S)}"],
            ["plot lag behind the 3-D view, worst of a run (s)", fmt(lag, 3),
             f"<= {TARGET_PLOT_LAG_S:g} s: {verdict(lag[2] <= TARGET_PLOT_LAG_S)}"],
            ["the server's CPU while one tab shows a paused run (% of a core)", fmt(idle, 1),
             "no target: a class multiplies it by its tabs"]]
    for name, target in (("collisions off", TARGET_COLD_FREE_S), ("collisions on", TARGET_COLD_COLLISIONS_S)):
        if name in cold:
            c = cold[name]
            rows.append([f"fresh machine, {name}: first picture / playing, from starting the server (s)",
                         f"{c['picture_s']:.1f} / {c['playing_s']:.1f}"
                         + (" (progress shown)" if c["showed_progress"] else ""),
                         f"playing <= {target:g} s: {verdict(c['playing_s'] <= target)}"])
    worst = 0.0
    for name in runs[0]["latency_s"]:
        m = med(lambda r, n=name: r["latency_s"][n]["max"])
        worst = max(worst, m[2])
        rows.append([f"control latency, {name}, worst of a run (s)", fmt(m, 3),
                     f"<= {TARGET_LATENCY_S:g} s: {verdict(m[2] <= TARGET_LATENCY_S)}"])
    md = (f"`puffviz app` in a fresh process, headless Debian Chromium through Playwright on the same machine; "
          f"{seconds:g} s of running per rate, {repeats} measurement(s) of each: median (min..max). The batch "
          "engine's time is the whole run of the same scene in a fresh process (warm numba cache). Load average at "
          f"the end: {load_average()}.\n\n" + table(["quantity", "value", "target"], rows))
    summary = [[f"app in Chromium (copper, {n_default:,}, with collisions): view updates per second", fmt(fps, 1)],
               [f"app: view updates per second at {n_large:,} particles", fmt(large, 1)],
               ["app: the whole copper puff, Play to the end (s); batch engine (s)", f"{watch[0]:.1f}; {b[0]:.1f}"],
               ["app: first frame after starting the server (s)", fmt(first, 1)],
               ["app: worst control latency while running (s)", f"{worst:.2f}"]]
    for name in cold:
        summary.append([f"app: fresh machine, {name}: playing after starting the server (s)",
                        f"{cold[name]['playing_s']:.1f}"])
    return SectionResult("app", "The app in a browser", md, data={"runs": runs, "batch_s": batch, "cold": cold},
                         summary=summary)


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
        last = pause(page, probe)
        time.sleep(1.0)
        page.screenshot(path=str(path), full_page=True)
        page.close()
    return last
