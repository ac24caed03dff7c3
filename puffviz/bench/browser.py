"""Driving the served app in a real browser: the server in its own process, Chromium through Playwright, and a
probe that records, with the page's own clock, what the page shows.

The probe records every change of the 3-D picture (a new JPEG in the image), every change of what the picture says
it shows (its data- attributes: the frame's number, simulated time, status, camera and colour; the probe's
"readouts") and of the plotted time series (the last time in its Bokeh data source). The ``app`` bench section
(:mod:`.app`) and the browser tests use these pieces.

The probe is part of what it measures (it runs in the page it times), so it does little: the picture's changes are
recorded by a MutationObserver as they happen, and the plots' data are looked at every 20 ms (their times are
within 20 ms). It had polled everything every 5 ms.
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

import numpy as np

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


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


def cpu_seconds(pid: int) -> float:
    """CPU time (user and system, s) a process has used so far, from /proc (Linux); NaN where there is none."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class ServedApp:
    """The app served in a child process on a free port: ``puffviz app``, or ``panel serve APP_FILE`` when
    ``app_file`` is given (e.g. the checkout's apps/puff.py); ``url(query)`` for the page.

    ``start_s``: from starting the process to the server answering ``/liveness``. The server's output goes to
    ``log_path`` (default: a temporary file), readable with :meth:`log_text`; :meth:`stop` ends it with SIGTERM, as
    a service manager would, and returns its exit status.
    """

    def __init__(self, app_file=None, timeout: float = 90.0, env: dict | None = None, log_path=None, cwd=None):
        import tempfile
        self.port = free_port()
        self.started_at = time.perf_counter()
        if app_file is None:
            cmd = [sys.executable, "-m", "puffviz", "app", "--port", str(self.port), "--address", "127.0.0.1"]
        else:
            # Bokeh's session lifetimes as ``puffviz app`` sets them
            from ..app.serve import SESSION_CHECK_MS, SESSION_LIFETIME_MS
            cmd = [sys.executable, "-m", "panel", "serve", str(app_file), "--warm", "--port", str(self.port),
                   "--address", "127.0.0.1", "--allow-websocket-origin", f"127.0.0.1:{self.port}", "--liveness",
                   "--check-unused-sessions", str(SESSION_CHECK_MS), "--unused-session-lifetime",
                   str(SESSION_LIFETIME_MS)]
        if log_path is None:
            self._log = tempfile.NamedTemporaryFile(prefix="puffviz-served-", suffix=".log", delete=False)
            self.log_path = self._log.name
            self._temporary_log = True
        else:
            self._temporary_log = False
            self._log = open(log_path, "wb")
            self.log_path = str(log_path)
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdout=self._log, stderr=subprocess.STDOUT,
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

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM, then wait for the exit (SIGKILL after ``timeout`` s); the exit status (negative: a signal)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode

    def log_text(self) -> str:
        with open(self.log_path, "rb") as f:
            return f.read().decode("utf-8", "replace")

    def close(self) -> None:
        self.stop(10.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        if self._temporary_log:
            os.unlink(self.log_path)


PROBE_JS = r"""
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
  let lastSrc = null, lastSeq = null, lastPlot = null, source = null, watched = null, lookups = 0;
  // the picture: recorded when its attributes change (an observer, called at once), not by polling
  const record = () => {
    const img = P.els.img;
    if (!img) return;
    const now = performance.now();
    const src = img.getAttribute('src') || '';
    if (src !== lastSrc) { lastSrc = src; P.img.push(now); }
    const ro = img.dataset;
    if (ro.seq !== undefined && ro.seq !== lastSeq) {
      lastSeq = ro.seq;
      P.ro.push([now, Number(ro.seq), Number(ro.run), Number(ro.t), ro.status, Number(ro.azimuth), ro.colorBy,
                 ro.labels, ro.collisions]);
    }
  };
  const observer = new MutationObserver(record);
  // the image element (found again if the page replaced it) and the plots' data source, every 20 ms
  const tick = () => {
    let img = P.els.img;
    if (!img || !img.isConnected) {
      const host = P.find('view', '.puff-view3d');
      img = P.els.img = host ? (deepFind(host.shadowRoot || host, 'img') || deepFind(host, 'img')) : null;
    }
    if (img !== watched) {
      observer.disconnect();
      watched = img;
      if (img) { observer.observe(img, {attributes: true}); record(); }
    }
    // the source is looked up by name again every 240 ms (a new run may bring new figures), not at every tick:
    // the lookup visits every model of the page
    lookups += 1;
    if (window.Bokeh && (source === null || lookups % 12 === 0)) {
      source = null;
      for (const doc of window.Bokeh.documents) {
        try { source = doc.get_model_by_name('puff-timeseries'); } catch (e) { source = null; }
        if (source) break;
      }
    }
    let tPlot = null;
    if (source) { const t = source.data.t; tPlot = t && t.length ? Number(t[t.length - 1]) : -1; }
    if (tPlot !== null && tPlot !== lastPlot) { lastPlot = tPlot; P.plot.push([performance.now(), tPlot]); }
  };
  P.timer = setInterval(tick, 20);
}
"""


class PageProbe:
    """Records, in the page, picture changes, readout changes and plot data changes (see the module docstring)."""

    def __init__(self, page):
        self.page = page
        page.evaluate(PROBE_JS)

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


def click(page, label: str):
    """Click the page's button named ``label``."""
    page.get_by_role("button", name=label).click()


def press_play(page) -> bool:
    """Press Play unless the toggle says Pause (playing is on: the run is running or about to, as right after a
    Reset of a playing page, whose readout is not "running" yet). Returns whether it pressed."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    button = page.get_by_role("button", name="Play")
    if not button.count():
        return False
    try:
        button.click(timeout=2000)
    except PlaywrightTimeout:           # it turned into Pause meanwhile
        return False
    return True


def pause(page, probe: "PageProbe", timeout: float = 30.0) -> dict:
    """Bring the page to a stop and return the readout that shows it stopped.

    Play and Pause are one toggle whose label follows the state, and a run that reaches its end turns it back to
    Play by itself: a run read as running can end before a click on "Pause" lands, and then there is no such button
    to press. So this presses Pause only while there is one, and waits for a readout that is not running. A click
    that landed is not repeated: on a loaded machine the server may take seconds to answer it, and a second click
    answered after the first would play again."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r = probe.readout()
        if r["status"] != "running":
            return r
        button = page.get_by_role("button", name="Pause")
        try:
            button.click(timeout=1000)
        except PlaywrightTimeout:           # the label changed under us: the readout says what happened
            continue
        try:
            return probe.wait_readout(lambda r: r["status"] != "running", timeout=max(0.1, end - time.monotonic()),
                                      after=probe.last_input())
        except TimeoutError:
            break
    raise TimeoutError(f"the page did not stop within {timeout} s (last readout: {probe.readout()})")
