"""Bench section ``soak``: hours without a leak, and a clean stop every time.

Three tabs of ``puffviz app`` (copper, 4,000 particles, collisions on) play for 30 minutes, each starting again
when its run reaches the end, while the server's resident memory is sampled; every page's script errors and error
messages are collected. Then the tabs close one by one (each session's worker must stop within 3 s: the server logs
when it does), and SIGTERM stops the server. Then ten shorter rounds of the hardest case seen: three tabs that
restart their runs at the same moment over and over, closed, and SIGTERM; each must end with status 0 and nothing
on the server's output that tells of freed memory or a dying thread.
"""

from __future__ import annotations

import contextlib
import re
import time

import numpy as np

from .browser import PageProbe, ServedApp, chromium_executable, launch_chromium, press_play
from .framework import SectionResult, load_average, table

SOAK_S = 1800.0
BASELINE_AT_S = 300.0
MEMORY_TOLERANCE = 0.10
STOP_WITHIN_S = 3.0
STOP_ROUNDS = 10                   # (none with --quick: the test suite runs one, tests/test_app_start.py)
STOP_QUERY = "scene=copper&particles=4000&play=true"
BAD_EXIT = re.compile(r"corrupted|malloc|free\(\)|double free|Fatal Python error|Segmentation|Aborted|"
                      r"Traceback|std::", re.I)
STOPPED = re.compile(r"session worker stopped at ([0-9.]+)")


def rss_bytes(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def open_tabs(browser, server, query: str, n: int = 3):
    tabs = []
    for _ in range(n):
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        errors = []
        page.on("pageerror", lambda exc, errors=errors: errors.append(str(exc)))
        page.goto(server.url(query))
        probe = PageProbe(page)
        probe.wait_readout(lambda r: r["seq"] >= 1, timeout=180)
        tabs.append((page, probe, errors))
    return tabs


def page_messages(page) -> list:
    """The texts of the page's visible error messages (the app's alert)."""
    alert = page.locator(".puff-alert").first
    return [alert.text_content() or "error shown"] if alert.count() and alert.is_visible() else []


def close_and_time_stops(server, tabs) -> list:
    """Close the tabs one at a time; for each, seconds from closing it to its worker's "stopped" line in the log."""
    waits = []
    for page, _probe, _errors in tabs:
        seen = len(STOPPED.findall(server.log_text()))
        closed = time.time()
        page.close()
        end = time.monotonic() + 30
        while time.monotonic() < end:
            found = STOPPED.findall(server.log_text())
            if len(found) > seen:
                waits.append(float(found[seen]) - closed)
                break
            time.sleep(0.1)
        else:
            waits.append(float("inf"))
    return waits


def soak(seconds: float, baseline_at: float, log=print) -> dict:
    with ServedApp(timeout=180) as server, launch_chromium() as browser:
        tabs = open_tabs(browser, server, "scene=copper&particles=4000&play=true")
        t0 = time.monotonic()
        samples, restarts, messages = [], 0, []
        next_sample = 0.0
        while time.monotonic() - t0 < seconds:
            now = time.monotonic() - t0
            if now >= next_sample:
                samples.append((now, rss_bytes(server.proc.pid)))
                next_sample += 10.0
            for page, probe, _errors in tabs:
                r = probe.readout()
                if r["status"] in ("finished", "paused") and press_play(page):
                    restarts += 1
                messages += page_messages(page)
            time.sleep(1.0)
        # the level at the end as well: on a loaded machine a loop pass can outlast the sampling period, and the
        # drift needs a sample at or after baseline_at
        samples.append((time.monotonic() - t0, rss_bytes(server.proc.pid)))
        ran = [(p, pr.readout()) for p, pr, _ in tabs]
        errors = [e for _, _, errs in tabs for e in errs]
        waits = close_and_time_stops(server, tabs)
        rc = server.stop()
        text = server.log_text()
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples], float)
    k = min(int(np.searchsorted(t, baseline_at)), len(t) - 1)
    base = float(rss[k])
    after = rss[k:]
    drift = float(after.max() / base - 1.0)
    log(f"  soak: {seconds:.0f} s, {restarts} restarts, memory {base / 2**20:.0f} MiB at {baseline_at:.0f} s, "
        f"largest {after.max() / 2**20:.0f} MiB ({100 * drift:+.1f} %), stops {waits}, exit {rc}")
    return dict(seconds=seconds, restarts=restarts, rss_samples=samples, baseline_rss=base, drift=drift,
                page_errors=errors, page_messages=sorted(set(messages)), stop_waits_s=waits, exit_status=rc,
                bad_output=BAD_EXIT.findall(text), final_times=[r["t"] for _, r in ran])


def stop_round(browser, query: str = STOP_QUERY) -> dict:
    """Three tabs of ``query`` restarting at the same moment, over and over; closed; SIGTERM. (The test suite runs
    one round of it on a small puff: tests/test_app_start.py.)"""
    with ServedApp(timeout=180) as server:
        tabs = open_tabs(browser, server, query)
        for _ in range(4):
            for page, _probe, _errors in tabs:
                page.get_by_role("button", name="↺  Reset").click()
            time.sleep(0.5)
            for page, probe, _errors in tabs:
                if probe.readout()["status"] != "running":
                    press_play(page)
            time.sleep(1.0)
        errors = [e for _, _, errs in tabs for e in errs]
        pictures = [probe.readout()["seq"] for _, probe, _ in tabs]
        waits = close_and_time_stops(server, tabs)
        rc = server.stop()
        text = server.log_text()
    bad = BAD_EXIT.findall(text)
    return dict(exit_status=rc, bad_output=bad, page_errors=errors, stop_waits_s=waits, pictures=pictures,
                clean=rc == 0 and not bad and not errors, log_tail=text[-3000:])


def section_soak(cfg):
    """``puffviz bench`` section: the 30-minute soak of three tabs and ten clean stops (see the module docstring)."""
    if chromium_executable() is None:
        return SectionResult("soak", "Hours without a leak", "Chromium is not installed: not measured.",
                             data={"skipped": "no chromium"})
    seconds = 20.0 if cfg.quick else SOAK_S
    baseline_at = 5.0 if cfg.quick else BASELINE_AT_S
    rounds = 0 if cfg.quick else STOP_ROUNDS
    cfg.log(f"  soak: three tabs for {seconds:.0f} s")
    s = soak(seconds, baseline_at, log=cfg.log)
    stops = []
    with launch_chromium() if rounds else contextlib.nullcontext() as browser:
        for k in range(rounds):
            cfg.log(f"  soak: concurrent restarts and SIGTERM, round {k + 1}/{rounds}")
            stops.append(stop_round(browser))
    clean = sum(r["clean"] for r in stops)
    all_waits = s["stop_waits_s"] + [w for r in stops for w in r["stop_waits_s"]]
    ok_mem = abs(s["drift"]) <= MEMORY_TOLERANCE
    ok_pages = not s["page_errors"] and not s["page_messages"]
    ok_stop = max(all_waits) <= STOP_WITHIN_S
    ok_exit = s["exit_status"] == 0 and not s["bad_output"]
    rows = [["three tabs playing, each restarting at the end", f"{s['seconds'] / 60:.1f} min, {s['restarts']} restarts",
             f"{SOAK_S / 60:.0f} min"],
            [f"server memory: largest after {baseline_at / 60:.1f} min against the level then",
             f"{100 * s['drift']:+.1f} % ({s['baseline_rss'] / 2**20:.0f} MiB)",
             f"within {100 * MEMORY_TOLERANCE:.0f} %: {'met' if ok_mem else 'not met'}"],
            ["errors on the pages (script errors, error messages)",
             f"{len(s['page_errors'])}, {len(s['page_messages'])}", f"none: {'met' if ok_pages else 'not met'}"],
            ["worker stopped after its tab closed, worst (s)", f"{max(all_waits):.2f} (of {len(all_waits)})",
             f"<= {STOP_WITHIN_S:g} s: {'met' if ok_stop else 'not met'}"],
            ["SIGTERM after the soak: exit status, glibc or thread messages",
             f"{s['exit_status']}, {len(s['bad_output'])}", f"0, none: {'met' if ok_exit else 'not met'}"],
            ["SIGTERM after concurrent restarts in three tabs: clean stops",
             f"{clean} of {rounds}" if rounds else "not run (--quick)",
             f"{STOP_ROUNDS} of {STOP_ROUNDS}: {'met' if rounds and clean == rounds else 'not met'}"]]
    md = (f"`puffviz app` in a fresh process, three headless Chromium tabs of copper (4,000 particles, collisions "
          f"on, full speed). Memory: the server process's resident set, sampled every 10 s. Load average at the "
          f"end: {load_average()}.\n\n" + table(["quantity", "value", "target"], rows))
    summary = [["app soak: memory drift after the first 5 min; clean SIGTERM stops",
                f"{100 * s['drift']:+.1f} %; " + (f"{clean} of {rounds}" if rounds else "stops not run (--quick)")]]
    return SectionResult("soak", "Hours without a leak", md, data={"soak": s, "stops": stops}, summary=summary)
