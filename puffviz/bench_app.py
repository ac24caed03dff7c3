"""The app's speed, measured in a real browser: ``puffviz bench --sections app``.

The app file is served as a user serves it (``panel serve apps/puff.py`` in a fresh process) and driven by Debian's
Chromium through Playwright, headless. A small probe in the page records, with the page's own clock, every change of
the 3-D picture (a new JPEG in the image), every change of the readouts (which carry the frame's number, simulated
time, status, camera and colour) and of the plotted time series (the last time in its Bokeh data source). From these:

- view updates per second: new pictures per second of wall time while running (the default page: the copper scene,
  12,800 particles, collisions on);
- first frame: wall time from starting the server process (numba cache warm) to the first picture on the page;
- control latency: from the browser's input event (a click or key press) to the first readout that shows the
  change applied (camera azimuth, colour, pause, play), while running;
- plot lag: for each new readout time t, the wall time until the plot holds every statistics sample up to t.

The same pieces (:class:`ServedApp`, :func:`launch_chromium`, :class:`PageProbe`) drive the browser tests.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
APP_FILE = ROOT / "apps" / "puff.py"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# sessions whose tab has closed are destroyed (and their worker stopped) within about two seconds
SESSION_FLAGS = ["--check-unused-sessions", "1000", "--unused-session-lifetime", "1000"]
TARGET_FPS = 10.0
TARGET_FIRST_FRAME_S = 15.0
TARGET_LATENCY_S = 0.5
TARGET_PLOT_LAG_S = 1.0


def warm_engine() -> None:
    """Compile (or load from numba's cache) every kernel a run uses (advance with and without collisions, snapshot,
    statistics), so that a server started afterwards finds the cache warm."""
    from .scenes import load_scene
    for collisions in (True, False):
        sim = load_scene("classroom-puff").with_changes(particles=200, collisions=collisions).build()
        sim.advance(0.003)
        sim.snapshot()
        sim.statistics()


def chromium_executable() -> str | None:
    """Debian's Chromium (``playwright install`` is not needed), or None."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def launch_chromium():
    """A headless Chromium through Playwright: yields the Browser."""
    from playwright.sync_api import sync_playwright
    exe = chromium_executable()
    if exe is None:
        raise RuntimeError("Chromium is not installed (apt-get install chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


class ServedApp:
    """``panel serve apps/puff.py`` in a child process on a free port; ``url(query)`` for the page.

    ``start_s``: from starting the process to the server answering ``/liveness``.
    """

    def __init__(self, timeout: float = 90.0, env: dict | None = None, log_path=None):
        self.port = free_port()
        self.started_at = time.perf_counter()
        cmd = [sys.executable, "-m", "panel", "serve", str(APP_FILE), "--port", str(self.port), "--address",
               "127.0.0.1", "--allow-websocket-origin", f"127.0.0.1:{self.port}", "--liveness", *SESSION_FLAGS]
        self._log = open(log_path, "wb") if log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, cwd=str(ROOT), stdout=self._log, stderr=subprocess.STDOUT,
                                     env={**os.environ, **(env or {})})
        end = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"panel serve exited with status {self.proc.returncode}")
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/liveness", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > end:
                self.close()
                raise TimeoutError(f"panel serve did not answer within {timeout} s")
            time.sleep(0.1)
        self.start_s = time.perf_counter() - self.started_at

    def url(self, query: str = "") -> str:
        return f"http://127.0.0.1:{self.port}/puff" + (f"?{query}" if query else "")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self._log is not subprocess.DEVNULL:
            self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_PROBE_JS = r"""
() => {
  if (window.__puff) return;
  const P = window.__puff = {img: [], ro: [], plot: [], input: [], els: {}};
  const deepFind = (root, sel) => {
    const hit = root.querySelector(sel);
    if (hit) return hit;
    for (const n of root.querySelectorAll('*')) {
      if (n.shadowRoot) { const r = deepFind(n.shadowRoot, sel); if (r) return r; }
    }
    return null;
  };
  P.find = (key, sel) => {
    let el = P.els[key];
    if (!el || !el.isConnected) { el = P.els[key] = deepFind(document, sel); }
    return el;
  };
  for (const type of ['pointerdown', 'keydown', 'click']) {
    document.addEventListener(type, () => P.input.push([type, performance.now()]), true);
  }
  let lastSrc = null, lastSeq = null, lastPlot = null;
  const tick = () => {
    const now = performance.now();
    let img = P.els.img;
    if (!img || !img.isConnected) {
      const host = P.find('view', '.puff-view3d');
      img = P.els.img = host ? (deepFind(host.shadowRoot || host, 'img') || deepFind(host, 'img')) : null;
    }
    if (img) {
      const src = img.getAttribute('src') || '';
      const key = src.length + ':' + src.slice(-48);
      if (key !== lastSrc) { lastSrc = key; P.img.push(now); }
    }
    const ro = P.find('ro', '.readout[data-seq]');
    if (ro && ro.dataset.seq !== lastSeq) {
      lastSeq = ro.dataset.seq;
      P.ro.push([now, Number(ro.dataset.seq), Number(ro.dataset.run), Number(ro.dataset.t), ro.dataset.status,
                 Number(ro.dataset.azimuth), ro.dataset.colorBy, ro.dataset.labels, ro.dataset.collisions]);
    }
    let tPlot = null;
    if (window.Bokeh) {
      for (const doc of window.Bokeh.documents) {
        const src = doc.get_model_by_name('puff-timeseries');
        if (src) { const t = src.data.t; tPlot = t && t.length ? Number(t[t.length - 1]) : -1; break; }
      }
    }
    if (tPlot !== null && tPlot !== lastPlot) { lastPlot = tPlot; P.plot.push([now, tPlot]); }
  };
  P.timer = setInterval(tick, 5);
}
"""


class PageProbe:
    """Records, in the page, picture changes, readout changes and plot data changes (see the module docstring)."""

    def __init__(self, page):
        self.page = page
        page.evaluate(_PROBE_JS)

    def now(self) -> float:
        return float(self.page.evaluate("performance.now()"))

    def data(self) -> dict:
        return self.page.evaluate("({img: window.__puff.img, ro: window.__puff.ro, plot: window.__puff.plot, "
                                  "input: window.__puff.input})")

    def readout(self) -> dict | None:
        ro = self.data()["ro"]
        if not ro:
            return None
        now, seq, run, t, status, az, color, labels, coll = ro[-1]
        return dict(at=now, seq=seq, run=run, t=t, status=status, azimuth=az, color_by=color,
                    labels=labels.split("|") if labels else [],
                    collisions=[int(c) for c in coll.split("|")] if coll else [])

    def wait_readout(self, condition, timeout: float = 30.0, after: float | None = None) -> dict:
        """Poll until the latest readout satisfies ``condition``; the first readout (at or after the page time
        ``after``, ms) that did is returned."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for rec in self.data()["ro"]:
                now, seq, run, t, status, az, color, labels, coll = rec
                if after is not None and now < after:
                    continue
                r = dict(at=now, seq=seq, run=run, t=t, status=status, azimuth=az, color_by=color,
                         labels=labels.split("|") if labels else [],
                         collisions=[int(c) for c in coll.split("|")] if coll else [])
                if condition(r):
                    return r
            time.sleep(0.02)
        raise TimeoutError(f"the readouts did not show the expected state within {timeout} s "
                           f"(last: {self.readout()})")

    def last_input(self) -> float:
        inputs = self.data()["input"]
        return float(inputs[-1][1]) if inputs else float("nan")

    def view_rate(self, t0: float, t1: float) -> float:
        """Picture changes per second between page times t0 and t1 (ms)."""
        img = np.array(self.data()["img"])
        n = int(np.sum((img >= t0) & (img <= t1)))
        return n / ((t1 - t0) / 1000.0)

    def plot_lags(self, sample_interval_ms: float, t0: float, t1: float) -> np.ndarray:
        """Seconds from each new readout time (between page times t0 and t1) until the plot held its samples."""
        d = self.data()
        plot = np.array([p for p in d["plot"]], float).reshape(-1, 2)
        lags = []
        for rec in d["ro"]:
            at, t_s = rec[0], rec[3]
            if not t0 <= at <= t1 or rec[4] != "running":
                continue
            need = np.floor(t_s * 1000.0 / sample_interval_ms + 1e-9) * sample_interval_ms - 1e-6
            ok = plot[plot[:, 1] >= need]
            if len(ok) == 0:
                continue
            lags.append(max(0.0, (ok[0, 0] - at) / 1000.0))
        return np.array(lags)


def _click(page, label: str):
    page.get_by_role("button", name=label).click()


def measure(page, probe: PageProbe, seconds: float = 10.0, log=print, latency_repeats: int = 3) -> dict:
    """Press play and measure the running page: view rate, plot lag, and control latencies while running."""
    out = {}
    _click(page, "Play")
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
            _click(page, "Play")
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
        _click(page, "Pause")
        r = probe.wait_readout(lambda r: r["status"] == "paused", timeout=10, after=probe.last_input())
        lat["pause (click)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.4)
        _click(page, "Play")
        r = probe.wait_readout(lambda r: r["status"] == "running", timeout=10, after=probe.last_input())
        lat["play (click)"].append((r["at"] - probe.last_input()) / 1000.0)
        time.sleep(0.6)
    out["latency_s"] = {k: dict(median=float(np.median(v)), max=float(np.max(v)), n=len(v)) for k, v in lat.items()}
    if probe.readout()["status"] == "running":
        _click(page, "Pause")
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
    from .bench import SectionResult, _table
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
    md = (f"`panel serve apps/puff.py` in a fresh process (numba cache warm), the default page ({r0['scene']}, "
          f"{r0['particles']:,} particles, {', '.join(r0['labels'])}), headless Debian Chromium through Playwright "
          f"on the same machine; {seconds:g} s of running per measurement, {repeats} measurement(s): median "
          "(min..max). Latency: from the browser's input event to the first readout showing the change applied "
          "(the readouts and the picture arrive in one message).\n\n"
          + _table(["quantity", "value", "target"], rows))
    return SectionResult("app", "The app in a browser", md, data={"runs": runs})


def screenshot_app(path, query: str = "compare=1&speed=1000", until_ms: float = 450.0,
                   viewport=(1600, 1120), timeout: float = 900.0) -> dict:
    """Serve the app, run the page given by ``query`` until the readout shows ``until_ms`` of simulated time, pause
    and save a screenshot of the whole page to ``path`` (how ``assets/app.png`` is made). Returns the last readout."""
    with ServedApp() as server, launch_chromium() as browser:
        page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
        page.goto(server.url(query))
        probe = PageProbe(page)
        probe.wait_readout(lambda r: r["seq"] >= 1, timeout=120)
        _click(page, "Play")
        probe.wait_readout(lambda r: r["t"] * 1000.0 >= until_ms, timeout=timeout)
        _click(page, "Pause")
        last = probe.wait_readout(lambda r: r["status"] == "paused", timeout=30, after=probe.last_input())
        time.sleep(1.0)
        page.screenshot(path=str(path), full_page=True)
        page.close()
    return last
