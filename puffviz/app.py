"""The Panel app: a live 3-D puff with linked plots of lateral dispersion, velocity variance and R11.

    panel serve apps/puff.py --check-unused-sessions 1000 --unused-session-lifetime 1000
                                  # then open http://localhost:5006/puff (the flags: a closed tab stops within ~2 s)

In a notebook the same object displays inline::

    import panel as pn; pn.extension()
    from puffviz.app import PuffApp
    app = PuffApp(scene="classroom-puff"); app            # app.play(), app.pause(), app.step(), app.reset()

What it shows: the puff in 3-D, drawn by :class:`puffviz.view.PuffView` (the scene shared with ``puffviz movie``):
particles at their unwrapped positions in cm, coloured by their collision count (or speed, or species) with a colour
bar, the stations y/M = 41, 73, 171 as squares, rulers in cm and a y/M gauge, the camera following the puff (drag on
the picture to orbit, the wheel zooms; or the view sliders). Below it, three Bokeh plots fed from ``Simulation.statistics()`` of the same state
the picture shows: <X²>(t) (with the Snyder & Lumley hollow-glass points when that scene runs), <u_p²>(t), and
R11(Δt) at each station, drawn as the puff passes it. Compare mode runs the scene twice with the same seed, without
and with collisions, in two viewports and on the same plots (dashed: without, solid: with).

How it runs (threads): every session has one :class:`PuffWorker` thread that owns the simulations and the PyVista
scene. All VTK work happens on that thread (an off-screen GL context belongs to the thread that made it), and the
engine runs there too. The engine holds the GIL while it advances, so the worker interleaves: it advances by as
much simulated time as fits in a frame (the measured cost of the last steps sets it, capped by the "simulation
speed" control), renders a JPEG and keeps only the latest frame. A periodic callback on the session's event loop
(:meth:`PuffApp.refresh`) takes that frame and puts the picture, the readouts and the new statistics rows on the page
in one message, so the plots show exactly the state the picture shows. Controls only set values that the worker
reads before its next frame: a physics control (scene, particles, collisions, compare, e, β, seed) rebuilds the run
(and keeps playing if it was); a view control (colour, camera) re-renders the current state at once. Closing the tab
stops the worker (``pn.state.on_session_destroyed``); an error in a step stops the run and shows its message on the
page, the server carries on.

URL parameters (``/puff?scene=glass&particles=2000&compare=1``): scene, particles, collisions, compare, e, beta,
seed, speed (simulated ms per second), color_by, play (start at once). A bad value is named in a message on the page
and the default is used instead.
"""

from __future__ import annotations

import base64
import dataclasses
import math
import threading
import time
import traceback
import weakref

import numpy as np
import panel as pn
import param
from panel.custom import JSComponent

from .puffs import Puffs
from .scenes import SceneError, list_scenes, load_scene
from .view import COLOR_BY, PuffView

CM = 100.0          # m -> cm
CM2 = 1e4           # m² -> cm², m²/s² -> cm²/s²
MS = 1e3            # s -> ms

FRAME_PERIOD = 0.08            # s: the worker aims at one view update every 80 ms (12.5 per second)
PULL_PERIOD_MS = 20            # the page takes the latest frame this often (four times the frame rate)
RENDER_MARGIN = 0.006          # s of each frame for snapshots, statistics and bookkeeping
MIN_IDLE = 0.012               # s of each frame left to the page's event loop (the engine and VTK hold the GIL)
MIN_STEP = 1e-5                # s: the smallest simulated step of a frame (a frame always moves the run on)
VIEW_SIZE = (1024, 576)        # pixels of the 3-D picture (16:9; the page scales it to the width it has)
JPEG_QUALITY = 80
MAX_PARTICLES = 100_000
DEFAULT_SCENE = "copper"
RATE_WINDOW = 2.0              # s of wall time over which frame, event and simulation rates are measured

STATION_COLORS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e")    # one per station, in order
SPECIES_COLORS = {"copper": "#c8641e", "glass": "#2e8b57", "corn pollen": "#8e4fa8", "hollow glass": "#2f78c4"}
OTHER_COLORS = ("#b8860b", "#d1495b", "#00798c", "#555555")
RUN_DASH = {"without collisions": "dashed", "with collisions": "solid"}


# ---------------------------------------------------------------------- what a run and a view are
@dataclasses.dataclass(frozen=True)
class RunConfig:
    """The physics of a run; changing any of it means a new run. Names follow the scene and ``engine.Params``."""
    scene: str = DEFAULT_SCENE
    particles: int = 12800
    collisions: bool = True
    compare: bool = False
    restitution: float = 1.0              # e
    tangential_restitution: float = 1.0   # β
    seed: int = 0

    def build_scene(self):
        """The configured Scene (SceneError, naming the field, for a value the scene refuses)."""
        return load_scene(self.scene).with_changes(
            particles=int(self.particles), seed=int(self.seed), restitution=float(self.restitution),
            tangential_restitution=float(self.tangential_restitution))


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    color_by: str = "collisions"
    azimuth: float = 35.0       # degrees
    elevation: float = 12.0     # degrees
    zoom: float = 1.0
    follow: bool = True


@dataclasses.dataclass
class Frame:
    """One view update: the picture and everything the page shows beside it, all of the same simulated state."""
    seq: int                      # increases by one per frame of a worker
    run_id: int                   # increases with every new run (the page then starts its plots afresh)
    jpeg: bytes | None
    time: float                   # s
    end_time: float               # s, where the run stops
    labels: list                  # one per puff
    species: list                 # species names
    stations: tuple               # y/M
    scene_name: str
    n_particles: int
    y_over_m: list                # mean height / M of each puff
    collisions: list              # binary collisions of each puff
    statistics: list              # engine.Statistics of each puff
    origin_curves: list           # per puff: (t0 s, t (K,) s, x2 (K,) m²) of the reference species counted from t0
    events_per_s: float | None    # engine events (collisions + eddy changes) per wall second, all puffs
    collisions_per_s: float
    sim_speed: float              # simulated s per wall s over the last seconds while running
    running: bool
    finished: bool
    view: ViewConfig
    error: str | None = None
    made_at: float = 0.0          # time.perf_counter() when the frame was finished


def _sl_reference():
    """The S&L hollow-glass points (figures.ReferencePoints: t s since their time origin, x2 m², origin y/M), or
    None when the data file is missing."""
    from .figures import load_sl_points
    return load_sl_points()


REFERENCE_SPECIES = "hollow glass"
_LIVE = weakref.WeakSet()


def live_apps() -> list:
    """The apps of this process whose worker thread is still running (one per open session)."""
    return [a for a in list(_LIVE) if a.worker.alive]


# ---------------------------------------------------------------------- the worker thread
class PuffWorker:
    """Owns the simulations and the PuffView of one session; every engine and VTK call happens on its thread.

    The page talks to it only through the methods below, which set values under a lock and wake the thread;
    :meth:`take` hands over the latest frame (older ones are dropped, never queued).
    """

    def __init__(self, run: RunConfig, view: ViewConfig, speed: float, size=VIEW_SIZE):
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending_run = run
        self._view_cfg = view
        self._view_dirty = True
        self._speed = float(speed)
        self._running = False
        self._steps = 0
        self._latest = None
        self._seq = 0
        self._run_id = 0
        self.size = tuple(size)
        self.puffs = None
        self.view = None
        self.scene = None
        self._end = math.inf
        self._finished = False
        self._error = None
        self._cost = None            # wall s per simulated s of the last advances
        self._render_s = 0.03        # wall s of the last render + encode
        self._history = []           # (wall, sim time, events, collisions) while running
        self._origin = []            # per puff: None or (t0, reference positions (n, 2), mask)
        self._origin_curves = []
        self._shown_running = None   # the running state the last frame showed
        self._advanced_last = False  # the last loop advanced the run
        self._building = False       # a run is being built
        self.thread = threading.Thread(target=self._loop, name="puffviz-worker", daemon=True)
        self.thread.start()

    # -------------------------------------------------------------- called from the page (any thread)
    def reset(self, run: RunConfig, keep_running: bool | None = None) -> None:
        with self._lock:
            self._pending_run = run
            if keep_running is not None:
                self._running = keep_running
            self._steps = 0
        self._wake.set()

    def set_view(self, view: ViewConfig) -> None:
        with self._lock:
            self._view_cfg = view
            self._view_dirty = True
        self._wake.set()

    def set_speed(self, speed: float) -> None:
        with self._lock:
            self._speed = float(speed)

    def set_running(self, on: bool) -> None:
        with self._lock:
            self._running = bool(on)
            if on and (self._finished or self.puffs is None) and self._pending_run is None and not self._building:
                # play after the end, or after a run that failed: start the last settings again
                self._pending_run = getattr(self, "_last_run", None)
            self._history = []
        self._wake.set()

    def step(self) -> None:
        with self._lock:
            self._running = False
            self._steps += 1
        self._wake.set()

    def take(self) -> Frame | None:
        with self._lock:
            frame, self._latest = self._latest, None
        return frame

    @property
    def running(self) -> bool:
        return self._running

    def stop(self, join: float | None = 5.0) -> None:
        """Stop the thread (after the step in progress) and free the scene."""
        self._stop.set()
        self._wake.set()
        if join and threading.current_thread() is not self.thread:
            self.thread.join(join)

    @property
    def alive(self) -> bool:
        return self.thread.is_alive()

    # -------------------------------------------------------------- the thread
    numba_threads = None      # numba threads of the worker's engine calls (None: numba's default)

    def _loop(self) -> None:
        if self.numba_threads:
            import numba
            numba.set_num_threads(min(int(self.numba_threads), numba.config.NUMBA_NUM_THREADS))
        try:
            while not self._stop.is_set():
                t_start = time.perf_counter()
                self._wake.clear()
                with self._lock:
                    run, self._pending_run = self._pending_run, None
                    self._building = run is not None
                    view_cfg, view_dirty, self._view_dirty = self._view_cfg, self._view_dirty, False
                    steps, self._steps = self._steps, 0
                    running, speed = self._running, self._speed
                draw = False
                if run is not None:
                    try:
                        self._new_run(run)
                    finally:
                        self._building = False
                    if self.view is not None and self.puffs is not None:
                        try:
                            self._apply_view(view_cfg)
                            self._publish(view_cfg)      # the release at once: the first frame comes first
                        except Exception as err:  # noqa: BLE001
                            self._fail("drawing the frame failed", err)
                    continue
                if self.view is not None and view_dirty:
                    self._apply_view(view_cfg)
                    draw = True
                if self._shown_running is not None and self._shown_running != running:
                    draw = True         # play or pause: the page's status follows at once
                # a control is answered with a frame before the next step (but a stream of control changes, such as
                # a dragged slider, still lets every other frame advance)
                answer_first = draw and not steps and self._advanced_last
                self._advanced_last = False
                if self.puffs is not None and not self._finished and (running or steps) and not answer_first:
                    try:
                        self._advance(speed if running else None, steps)
                        self._advanced_last = draw = True
                    except Exception as err:  # noqa: BLE001 - any failure of a step goes to the page
                        self._fail("the simulation step failed", err)
                        continue        # the error is the latest frame: no picture of the failed state after it
                if draw and self.view is not None and self.puffs is not None:
                    try:
                        self._publish(view_cfg)
                    except Exception as err:  # noqa: BLE001
                        self._fail("drawing the frame failed", err)
                if self._running and not self._finished and self.puffs is not None:
                    # the engine and VTK hold the GIL: leave the page's event loop at least MIN_IDLE a frame
                    spare = max(MIN_IDLE, FRAME_PERIOD - (time.perf_counter() - t_start))
                    self._wake.wait(spare)      # a control wakes it early
                else:
                    self._wake.wait(0.5)
        finally:
            if self.view is not None:
                self.view.close()
                self.view = None
            self.puffs = None

    def _fail(self, what: str, err: BaseException) -> None:
        detail = "".join(traceback.format_exception_only(type(err), err)).strip()
        self._error = f"{what}: {detail}"
        with self._lock:
            self._running = False
        self._latest_error_frame()

    def _latest_error_frame(self) -> None:
        self._seq += 1
        frame = Frame(seq=self._seq, run_id=self._run_id, jpeg=None, time=math.nan, end_time=self._end, labels=[],
                      species=[], stations=(), scene_name="", n_particles=0, y_over_m=[], collisions=[],
                      statistics=[], origin_curves=[], events_per_s=None, collisions_per_s=0.0, sim_speed=0.0,
                      running=False, finished=self._finished, view=self._view_cfg, error=self._error,
                      made_at=time.perf_counter())
        # the page already shows "paused" with the error: no redraw for it, which would replace the error frame
        # before the page has taken it
        self._shown_running = False
        with self._lock:
            self._latest = frame

    def _new_run(self, run: RunConfig) -> None:
        self._last_run = run
        self._error = None
        self._finished = False
        self._cost = None
        self._history = []
        self.puffs = None
        self._run_id += 1
        try:
            scene = run.build_scene()
            puffs = Puffs(scene, collisions=None if run.compare else bool(run.collisions), compare=run.compare)
        except SceneError as err:
            self._fail("these settings cannot run", err)
            return
        except Exception as err:  # noqa: BLE001
            self._fail("building the run failed", err)
            return
        try:
            same = (self.view is not None and self.scene is not None and self.scene.name == scene.name
                    and self.view.compare == run.compare and [v.label for v in self.view.views] == puffs.labels)
            if not same:
                if self.view is not None:
                    self.view.close()
                    self.view = None
                self.view = PuffView(scene, size=self.size, compare=run.compare, labels=puffs.labels,
                                     n_particles=scene.release.count, color_by=self._view_cfg.color_by)
            self.view.reset_camera()
        except Exception as err:  # noqa: BLE001
            self._fail("building the 3-D view failed", err)
            return
        self.scene = scene
        self.puffs = puffs
        self._end = float(scene.end_time())
        self._origin = [None] * len(puffs.sims)
        self._origin_curves = [None] * len(puffs.sims)
        self._origin_y = None
        if REFERENCE_SPECIES in [n.lower() for n in scene.species_names] and scene.release.kind == "lattice":
            from .figures import calibration_time_origin
            y, _ = calibration_time_origin()
            if y is not None and y > scene.release.height_over_m:
                self._origin_y = y

    def _apply_view(self, cfg: ViewConfig) -> None:
        if cfg.color_by != self.view.color_by:
            self.view.set_color_by(cfg.color_by)
        self.view.set_camera(azimuth=cfg.azimuth, elevation=cfg.elevation, zoom=cfg.zoom, follow=cfg.follow)

    def _advance(self, speed: float | None, steps: int) -> None:
        """Running (speed in simulated s per wall s): as much as fits in a frame, at most speed x frame period;
        stepping: one statistics sample interval per step."""
        puffs = self.puffs
        now = puffs.time
        if speed is None:
            dt = steps * self.scene.params.sample_interval
        else:
            dt = speed * FRAME_PERIOD
            budget = FRAME_PERIOD - self._render_s - MIN_IDLE - RENDER_MARGIN
            if self._cost is not None and self._cost > 0:
                dt = min(dt, max(budget, 0.2 * FRAME_PERIOD) / self._cost)
            elif self._cost is None:
                dt = min(dt, self.scene.params.sample_interval)    # first step of a run: learn its cost
            dt = max(dt, MIN_STEP)
        target = min(self._end, now + dt)
        t0 = time.perf_counter()
        puffs.advance(target)
        wall = time.perf_counter() - t0
        if target > now:
            cost = wall / (target - now)
            self._cost = cost if self._cost is None else 0.5 * self._cost + 0.5 * cost
        if target >= self._end:
            self._finished = True
            with self._lock:
                self._running = False

    def _rates(self, events_total, collisions_total, running):
        wall = time.perf_counter()
        if running:
            self._history.append((wall, self.puffs.time, events_total, collisions_total))
        while self._history and wall - self._history[0][0] > RATE_WINDOW:
            self._history.pop(0)
        if len(self._history) < 2:
            return None, 0.0, 0.0
        (w0, s0, e0, c0), (w1, s1, e1, c1) = self._history[0], self._history[-1]
        dw = max(w1 - w0, 1e-9)
        ev = None if e0 is None or e1 is None else (e1 - e0) / dw
        return ev, (c1 - c0) / dw, (s1 - s0) / dw

    def _origin_curve(self, i, snap):
        """The reference species' <X²> counted from its positions when the puff passes the data's origin station."""
        if self._origin_y is None:
            return None
        scene = self.scene
        names = [n.lower() for n in scene.species_names]
        k = names.index(REFERENCE_SPECIES)
        mask = np.asarray(snap.species) == k
        if not mask.any():
            return None
        pos = np.asarray(snap.position)[mask]
        if self._origin[i] is None:
            if pos[:, 1].mean() / scene.params.grid_mesh >= self._origin_y:
                self._origin[i] = (snap.time, pos[:, [0, 2]].copy())
                self._origin_curves[i] = ([snap.time], [0.0])
            return None if self._origin[i] is None else self._origin_curves[i]
        t0, ref = self._origin[i]
        if snap.time > self._origin_curves[i][0][-1]:
            d = pos[:, [0, 2]] - ref
            self._origin_curves[i][0].append(snap.time)
            self._origin_curves[i][1].append(float(np.mean(d ** 2)))
        return self._origin_curves[i]

    def _publish(self, view_cfg: ViewConfig) -> None:
        puffs = self.puffs
        snaps = puffs.snapshots()
        stats = puffs.statistics()
        events = puffs.events()
        t0 = time.perf_counter()
        self.view.update(snaps)
        jpeg = self.view.encode("JPEG", quality=JPEG_QUALITY)
        self._render_s = time.perf_counter() - t0
        collisions = [int(np.asarray(s.collision_count, np.int64).sum() // 2) for s in snaps]
        counted = [e["collisions"] + e["own_events"] for e in events if e["own_events"] is not None]
        ev_total = sum(counted) if counted else None      # the engine counts events in runs with collisions
        ev_rate, c_rate, sim_speed = self._rates(ev_total, sum(collisions), self._running)
        grid = self.scene.params.grid_mesh
        origin = [self._origin_curve(i, s) for i, s in enumerate(snaps)]
        self._seq += 1
        frame = Frame(
            seq=self._seq, run_id=self._run_id, jpeg=jpeg, time=float(puffs.time), end_time=self._end,
            labels=list(puffs.labels), species=list(self.scene.species_names), stations=tuple(self.scene.params.stations),
            scene_name=self.scene.name, n_particles=int(self.scene.release.count),
            y_over_m=[float(np.asarray(s.position)[:, 1].mean() / grid) for s in snaps], collisions=collisions,
            statistics=stats,
            origin_curves=[None if o is None else (self._origin[i][0], np.array(o[0]), np.array(o[1]))
                           for i, o in enumerate(origin)],
            events_per_s=ev_rate, collisions_per_s=c_rate, sim_speed=sim_speed, running=self._running,
            finished=self._finished, view=view_cfg, error=None, made_at=time.perf_counter())
        self._shown_running = frame.running
        with self._lock:
            self._latest = frame


# ---------------------------------------------------------------------- plots
class OrbitImage(JSComponent):
    """The streamed 3-D picture; dragging on it orbits the camera and the mouse wheel zooms.

    The browser adds up pointer movement and wheel steps and sends them at most every 50 ms as ``drag``
    [dx px, dy px, n] and ``wheel`` [delta, n] (n counts the messages, so equal deltas still trigger).
    """

    src = param.String(default="", doc="the picture as a data: URL")
    drag = param.List(default=[0.0, 0.0, 0], doc="pixels dragged since the last message, and a message count")
    wheel = param.List(default=[0.0, 0], doc="wheel delta since the last message, and a message count")

    _esm = """
export function render({ model }) {
  const img = document.createElement('img');
  img.alt = '3-D view of the puff (drag to orbit, wheel to zoom)';
  img.draggable = false;
  img.style.cssText = 'width: 100%; height: auto; display: block; cursor: grab; touch-action: none;';
  if (model.src) { img.src = model.src; }
  model.on('src', () => { img.src = model.src; });
  let last = null, dx = 0, dy = 0, dw = 0, n = 0, timer = null;
  const flush = () => {
    timer = null;
    if (dx || dy) { n += 1; model.drag = [dx, dy, n]; dx = 0; dy = 0; }
    if (dw) { n += 1; model.wheel = [dw, n]; dw = 0; }
  };
  const soon = () => { if (timer === null) { timer = setTimeout(flush, 50); } };
  img.addEventListener('pointerdown', (e) => {
    last = [e.clientX, e.clientY]; img.setPointerCapture(e.pointerId); img.style.cursor = 'grabbing';
    e.preventDefault();
  });
  img.addEventListener('pointermove', (e) => {
    if (last === null) { return; }
    dx += e.clientX - last[0]; dy += e.clientY - last[1]; last = [e.clientX, e.clientY]; soon();
  });
  const up = () => { last = null; img.style.cursor = 'grab'; };
  img.addEventListener('pointerup', up);
  img.addEventListener('pointercancel', up);
  img.addEventListener('wheel', (e) => { e.preventDefault(); dw += e.deltaY; soon(); }, { passive: false });
  return img;
}
"""


DRAG_DEGREES_PER_PIXEL = 0.4
WHEEL_ZOOM_PER_UNIT = 0.0015     # zoom x exp(-delta x this): one wheel notch (100) is about 14 %


def _in_notebook() -> bool:
    """Running in a Jupyter kernel (its event loop runs periodic callbacks)."""
    import sys
    if "ipykernel" not in sys.modules:
        return False
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def _species_color(name: str, k: int) -> str:
    return SPECIES_COLORS.get(name.lower(), OTHER_COLORS[k % len(OTHER_COLORS)])


class _Plots:
    """The three Bokeh figures of one run layout (puffs x species x stations) and their data sources."""

    def __init__(self, labels, species, stations, with_reference: bool, reference_origin, lag_window: float):
        from bokeh.models import ColumnDataSource
        from bokeh.plotting import figure

        self.labels, self.species, self.stations = list(labels), list(species), tuple(stations)
        n_r, n_s = len(self.labels), len(self.species)
        cols = {"t": []}
        for r in range(n_r):
            for s in range(n_s):
                cols[f"x2_{r}_{s}"] = []
                cols[f"up2_{r}_{s}"] = []
        self.ts = ColumnDataSource(cols, name="puff-timeseries")
        rcols = {"lag": []}
        for r in range(n_r):
            for st in range(len(self.stations)):
                rcols[f"r11_{r}_{st}"] = []
        self.r11 = ColumnDataSource(rcols, name="puff-r11")
        self.origin = [ColumnDataSource({"t": [], "x2": []}, name=f"puff-origin-{r}") for r in range(n_r)]
        self.sl = ColumnDataSource({"t": [], "x2": []}, name="puff-sl-points")
        common = dict(height=300, sizing_mode="stretch_width", toolbar_location="right",
                      tools="pan,box_zoom,wheel_zoom,reset,save")
        several = n_r > 1

        def label(r, s):
            return f"{self.species[s]}, {self.labels[r]}"

        self.fig_x2 = figure(title="Lateral dispersion <X²>(t)", x_axis_label="t (ms)",
                             y_axis_label="<X²> (cm²)", **common)
        self.fig_up2 = figure(title="Lateral velocity variance <u_p²>(t)", x_axis_label="t (ms)",
                              y_axis_label="<u_p²> (cm²/s²)", **common)
        for r in range(n_r):
            dash = RUN_DASH.get(self.labels[r], "solid")
            for s in range(n_s):
                color = _species_color(self.species[s], s)
                self.fig_x2.line("t", f"x2_{r}_{s}", source=self.ts, color=color, line_dash=dash, line_width=2,
                                 legend_label=label(r, s))
                self.fig_up2.line("t", f"up2_{r}_{s}", source=self.ts, color=color, line_dash=dash,
                                  line_width=2, legend_label=label(r, s))
        if with_reference:
            origin = "" if reference_origin is None else f", counted from y/M = {reference_origin:.3g}"
            self.fig_x2.scatter("t", "x2", source=self.sl, marker="circle", size=7, fill_color="white",
                                line_color="black", line_width=1.5, legend_label="Snyder & Lumley (1971)" + origin)
            if reference_origin is not None:
                for r in range(n_r):
                    self.fig_x2.line("t", "x2", source=self.origin[r], color=_species_color(REFERENCE_SPECIES, 0),
                                     line_width=1, line_dash="dotted" if several and r == 0 else "dotdash",
                                     legend_label=f"model{', ' + self.labels[r] if several else ''}{origin}")
        names = self.species
        r11_title = "R11(Δt) at the stations"
        if len(names) > 1:
            r11_title += f" ({names[0]})"
        self.fig_r11 = figure(title=r11_title, x_axis_label="Δt (ms)", y_axis_label="R11", y_range=(-0.25, 1.05),
                              x_range=(0.0, max(lag_window * MS, 1.0)), **common)
        for r in range(n_r):
            dash = RUN_DASH.get(self.labels[r], "solid")
            for st, y in enumerate(self.stations):
                # one legend entry per station (solid, the last run); in compare the dashed lines share one entry
                lab = f"y/M = {y:g}" if r == n_r - 1 else f"{self.labels[r]} (dashed)"
                self.fig_r11.line("lag", f"r11_{r}_{st}", source=self.r11, line_width=2, line_dash=dash,
                                  color=STATION_COLORS[st % len(STATION_COLORS)], legend_label=lab)
        for fig in (self.fig_x2, self.fig_up2, self.fig_r11):
            fig.title.text_font_size = "11pt"
            fig.min_border_left = 50
            fig.yaxis.formatter.power_limit_low = -6       # 0.0035, not 3.500e-3, early in a run
            if not fig.legend:
                continue
            fig.legend.location = "top_left"
            fig.legend.label_text_font_size = "9pt"
            fig.legend.background_fill_alpha = 0.75
            fig.legend.click_policy = "hide"
        self.fig_up2.legend.location = "bottom_right"      # <u_p²> rises to a peak and decays: keep its top clear
        if self.stations:
            self.fig_r11.legend.location = "top_right"
        self.n_rows = 0
        self.reference = None

    def update(self, frame: Frame, sl_points) -> None:
        """New statistics rows (stream), the whole R11 curves and the reference curves, from one frame."""
        stats = frame.statistics
        k = min(len(s.time) for s in stats)
        if k > self.n_rows:
            new = {"t": (np.asarray(stats[0].time[self.n_rows:k]) * MS).tolist()}
            for r, st in enumerate(stats):
                for s in range(len(self.species)):
                    new[f"x2_{r}_{s}"] = (np.asarray(st.lateral_dispersion[self.n_rows:k, s]) * CM2).tolist()
                    new[f"up2_{r}_{s}"] = (np.asarray(st.lateral_velocity_variance[self.n_rows:k, s]) * CM2).tolist()
            self.ts.stream(new)
            self.n_rows = k
        if self.stations:
            lag = np.asarray(stats[0].lag) * MS
            data = {"lag": lag}
            changed = False
            for r, st in enumerate(stats):
                for i in range(len(self.stations)):
                    curve = np.asarray(st.r11[i, :, 0], float)
                    data[f"r11_{r}_{i}"] = curve
                    changed = changed or bool(np.isfinite(curve).any())
            if changed:
                self.r11.data = data
        for r, oc in enumerate(frame.origin_curves):
            if oc is None or r >= len(self.origin):
                continue
            t0, t, x2 = oc
            if len(t) != len(self.origin[r].data["t"]):
                self.origin[r].data = {"t": (t * MS).tolist(), "x2": (x2 * CM2).tolist()}
            if sl_points is not None and self.reference != t0:
                self.sl.data = {"t": ((sl_points.t + t0) * MS).tolist(), "x2": (sl_points.x2 * CM2).tolist()}
                self.reference = t0
        if sl_points is not None and sl_points.origin_y_over_m is None and self.reference is None:
            self.sl.data = {"t": (sl_points.t * MS).tolist(), "x2": (sl_points.x2 * CM2).tolist()}
            self.reference = 0.0


# ---------------------------------------------------------------------- the app
def _scene_titles() -> dict:
    titles = {}
    for name in list_scenes():
        try:
            titles[load_scene(name).title] = name
        except SceneError:
            continue
    return titles


class PuffApp(pn.viewable.Viewer):
    """The live puff: controls in a sidebar, the 3-D view and the linked plots in the main area.

    Every control is a parameter (the same names as the scene and ``engine.Params`` fields), so the app can be
    driven from Python as well as from the page. ``PuffApp(...)`` starts its worker thread at once; the page
    ``refresh``-es every 20 ms; :meth:`close` (called when the browser tab closes) stops the worker.
    """

    scene = param.Selector(default=DEFAULT_SCENE, objects=_scene_titles(), doc="scene preset (assets/scenes)")
    particles = param.Integer(default=12800, bounds=(1, MAX_PARTICLES), doc="particles per puff")
    collisions = param.Boolean(default=True, doc="exact hard-sphere collisions")
    compare = param.Boolean(default=False, doc="run without and with collisions side by side (same seed)")
    restitution = param.Number(default=1.0, bounds=(0.0, 1.0), step=0.01,
                               doc="e, normal restitution (1: elastic, 0: perfectly inelastic)")
    tangential_restitution = param.Number(default=1.0, bounds=(-1.0, 1.0), step=0.05,
                                          doc="β, tangential restitution (+1 rough, -1 smooth, 0 sticking)")
    seed = param.Integer(default=0, bounds=(0, 2 ** 31 - 1), doc="random seed")
    speed = param.Number(default=100.0, bounds=(1.0, 1000.0), step=1.0,
                         doc="simulation speed: simulated ms per second of wall time, at most (the engine's own "
                             "pace caps it so that the view keeps updating)")
    color_by = param.Selector(default="collisions", objects=list(COLOR_BY), doc="particle colour")
    azimuth = param.Number(default=35.0, bounds=(-180.0, 180.0), step=5.0, doc="camera azimuth, degrees")
    elevation = param.Number(default=12.0, bounds=(-80.0, 80.0), step=5.0, doc="camera elevation, degrees")
    zoom = param.Number(default=1.0, bounds=(0.25, 4.0), step=0.05, doc="camera zoom (> 1: closer)")
    follow = param.Boolean(default=True, doc="camera follows the puff")
    playing = param.Boolean(default=False, doc="run (True) or pause (False)")

    _physics = ("scene", "particles", "collisions", "compare", "restitution", "tangential_restitution", "seed")
    _view = ("color_by", "azimuth", "elevation", "zoom", "follow")

    def __init__(self, **params):
        scene_given = "scene" in params
        super().__init__(**params)
        if scene_given:
            self._scene_defaults(keep=params)
        self._messages = []
        self._sl_points = None
        self._plots = None
        self._shown_run = None
        self._frame = None
        self._frames_shown = []         # wall times of frames put on the page
        self._callback = None
        self._closed = False
        self._served = bool(pn.state.served)     # (inspects the call stack: slow, asked once)
        self.frames_shown = 0
        self.last_error = None
        self.worker = PuffWorker(self.run_config(), self.view_config(), self.speed / MS)
        _LIVE.add(self)
        self._build_layout()
        self.param.watch(self._physics_changed, list(self._physics))
        self.param.watch(self._view_changed, list(self._view))
        self.param.watch(self._speed_changed, ["speed"])
        self.param.watch(self._playing_changed, ["playing"])
        if self.playing:
            self.worker.set_running(True)

    # -------------------------------------------------------------- construction from a URL
    @classmethod
    def from_query(cls, args: dict | None) -> "PuffApp":
        """An app configured from URL parameters (``pn.state.session_args``: name -> list of bytes). A bad value is
        named in a message on the page and left at its default."""
        args = args or {}
        given, problems = {}, []
        spec = {"scene": "scene", "particles": "particles", "collisions": "collisions", "compare": "compare",
                "e": "restitution", "restitution": "restitution", "beta": "tangential_restitution",
                "seed": "seed", "speed": "speed", "color_by": "color_by", "play": "playing"}
        for key, raw in args.items():
            if key not in spec:
                continue
            value = raw[-1] if isinstance(raw, (list, tuple)) and raw else raw
            if isinstance(value, bytes):
                value = value.decode("utf-8", "replace")
            name = spec[key]
            p = cls.param[name]
            try:
                if isinstance(p, param.Boolean):
                    low = str(value).strip().lower()
                    if low not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                        raise ValueError("must be 1 or 0 (true or false)")
                    v = low in ("1", "true", "yes", "on")
                elif isinstance(p, param.Integer):
                    lo, hi = p.bounds
                    text = str(value).strip()
                    if not (text.lstrip("+-").isdigit() and lo <= int(text) <= hi):
                        raise ValueError(f"must be an integer from {lo} to {hi}")
                    v = int(text)
                elif isinstance(p, param.Number):
                    v = float(str(value).strip())
                    lo, hi = p.bounds
                    if not (math.isfinite(v) and lo <= v <= hi):
                        raise ValueError(f"must be a number from {lo:g} to {hi:g}")
                elif name == "scene":
                    v = str(value)
                    if v not in list_scenes():
                        raise ValueError(f"unknown scene; known scenes: {', '.join(list_scenes())}")
                else:
                    v = str(value)
                    if v not in p.objects:
                        raise ValueError(f"must be one of {', '.join(p.objects)}")
            except ValueError as err:
                msg = str(err)
                if "invalid literal" in msg or "could not convert" in msg:
                    msg = "must be a number"
                problems.append(f"URL parameter {key}={value!r}: {msg}; the default is used")
                continue
            given[name] = v
        app = cls(**given)
        for text in problems:
            app._message(text, "warning")
        return app

    # -------------------------------------------------------------- values
    def run_config(self) -> RunConfig:
        return RunConfig(scene=self.scene, particles=int(self.particles), collisions=bool(self.collisions),
                         compare=bool(self.compare), restitution=float(self.restitution),
                         tangential_restitution=float(self.tangential_restitution), seed=int(self.seed))

    def view_config(self) -> ViewConfig:
        return ViewConfig(color_by=self.color_by, azimuth=float(self.azimuth), elevation=float(self.elevation),
                          zoom=float(self.zoom), follow=bool(self.follow))

    def _scene_defaults(self, keep=()) -> None:
        """Particles, collisions, e, β and seed from the scene file, except those named in ``keep``."""
        scene = load_scene(self.scene)
        p = scene.params
        values = dict(particles=min(MAX_PARTICLES, scene.release.count), collisions=bool(p.collisions),
                      restitution=max(self.param.restitution.bounds[0], float(p.restitution)),
                      tangential_restitution=float(p.tangential_restitution), seed=int(scene.seed))
        self.param.update(**{k: v for k, v in values.items() if k not in keep})

    # -------------------------------------------------------------- actions
    def play(self) -> None:
        self.playing = True

    def pause(self) -> None:
        self.playing = False

    def step(self, *_) -> None:
        """Pause, and advance by one statistics sample interval (1 ms for the puffs)."""
        if self.playing:
            self.playing = False
        self.worker.step()

    def reset(self, *_) -> None:
        """Start the run again from its release with the current settings (keeps playing if it was)."""
        self._clear_messages()
        self.worker.reset(self.run_config(), keep_running=self.playing)

    def close(self, *_) -> None:
        """Stop the worker and the page's callback (the tab is gone)."""
        self._closed = True
        if self._callback is not None:
            try:
                self._callback.stop()
            except Exception:  # noqa: BLE001 - the session may already be torn down
                pass
            self._callback = None
        self.worker.stop(join=None)

    # -------------------------------------------------------------- watchers
    def _physics_changed(self, *events) -> None:
        names = {e.name for e in events}
        if "scene" in names:
            # the scene's own particle count, collisions, e, β and seed (this calls back here once more, and the
            # worker keeps only the latest of the two resets)
            self._scene_defaults(keep=names - {"scene"})
        self._collisions_widget.disabled = bool(self.compare)
        self._clear_messages()
        self.worker.reset(self.run_config(), keep_running=self.playing)

    def _view_changed(self, *events) -> None:
        self.worker.set_view(self.view_config())

    def _dragged(self, event) -> None:
        """Drag on the picture: right/left orbits around the vertical, up/down changes the elevation."""
        dx, dy = float(event.new[0]), float(event.new[1])
        az = (self.azimuth - DRAG_DEGREES_PER_PIXEL * dx + 180.0) % 360.0 - 180.0
        lo, hi = self.param.elevation.bounds
        el = min(hi, max(lo, self.elevation + DRAG_DEGREES_PER_PIXEL * dy))
        self.param.update(azimuth=round(az, 1), elevation=round(el, 1))

    def _wheeled(self, event) -> None:
        lo, hi = self.param.zoom.bounds
        self.zoom = round(min(hi, max(lo, self.zoom * math.exp(-WHEEL_ZOOM_PER_UNIT * float(event.new[0])))), 3)

    def _speed_changed(self, *events) -> None:
        self.worker.set_speed(self.speed / MS)

    def _playing_changed(self, event) -> None:
        self.worker.set_running(bool(event.new))
        self._play_widget.label = "❚❚  Pause" if event.new else "▶  Play"
        self._play_widget.color = "warning" if event.new else "success"

    # -------------------------------------------------------------- the page
    def _build_layout(self) -> None:
        W = pn.widgets
        self._widgets = {
            "scene": W.Select.from_param(self.param.scene, label="Scene", sizing_mode="stretch_width"),
            "particles": W.IntInput.from_param(self.param.particles, label="Particles per puff", step=100,
                                               sizing_mode="stretch_width"),
            "collisions": W.Checkbox.from_param(self.param.collisions, label="Collisions (hard spheres)"),
            "compare": W.Checkbox.from_param(self.param.compare,
                                             label="Compare: without | with collisions (same seed)"),
            "restitution": W.FloatSlider.from_param(self.param.restitution, label="e, normal restitution",
                                                    sizing_mode="stretch_width"),
            "tangential_restitution": W.FloatSlider.from_param(self.param.tangential_restitution,
                                                               label="β, tangential restitution",
                                                               sizing_mode="stretch_width"),
            "seed": W.IntInput.from_param(self.param.seed, label="Seed", sizing_mode="stretch_width"),
            "speed": W.FloatSlider.from_param(self.param.speed, label="Simulation speed (simulated ms per s)",
                                              sizing_mode="stretch_width"),
            "color_by": W.RadioButtonGroup.from_param(self.param.color_by, label="Colour by",
                                                      sizing_mode="stretch_width"),
            "azimuth": W.FloatSlider.from_param(self.param.azimuth, label="Orbit: azimuth (°)",
                                                sizing_mode="stretch_width"),
            "elevation": W.FloatSlider.from_param(self.param.elevation, label="Orbit: elevation (°)",
                                                  sizing_mode="stretch_width"),
            "zoom": W.FloatSlider.from_param(self.param.zoom, label="Zoom", sizing_mode="stretch_width"),
            "follow": W.Checkbox.from_param(self.param.follow, label="Camera follows the puff"),
        }
        for name, widget in self._widgets.items():
            widget.css_classes = [f"puff-w-{name}"]
        self._collisions_widget = self._widgets["collisions"]
        self._collisions_widget.disabled = bool(self.compare)
        self._play_widget = W.Toggle.from_param(self.param.playing, label="▶  Play", color="success",
                                                sizing_mode="stretch_width")
        if self.playing:
            self._play_widget.label = "❚❚  Pause"
            self._play_widget.color = "warning"
        self._step_widget = W.Button(label="Step", sizing_mode="stretch_width",
                                     description="pause and advance by one statistics sample (1 ms for the puffs)")
        self._step_widget.on_click(self.step)
        self._reset_widget = W.Button(label="↺  Reset", sizing_mode="stretch_width")
        self._reset_widget.on_click(self.reset)
        w = self._widgets
        self.readout = pn.pane.HTML("<i>building the run…</i>", sizing_mode="stretch_width",
                                    stylesheets=[_READOUT_CSS], name="readout", css_classes=["puff-readout"])
        self.alert = pn.pane.Alert("", alert_type="danger", visible=False, sizing_mode="stretch_width",
                                   css_classes=["puff-alert"])
        self.sidebar = pn.Column(
            pn.pane.Markdown("#### Run", margin=(0, 5)),
            pn.Row(self._play_widget, self._step_widget, self._reset_widget, sizing_mode="stretch_width"),
            w["speed"],
            pn.pane.Markdown("#### Physics (a change restarts the run)", margin=(0, 5)),
            w["scene"], w["particles"], w["collisions"], w["compare"], w["restitution"],
            w["tangential_restitution"], w["seed"],
            pn.pane.Markdown("#### View", margin=(0, 5)),
            w["color_by"], w["azimuth"], w["elevation"], w["zoom"], w["follow"],
            sizing_mode="stretch_width", name="controls")
        self.image = OrbitImage(sizing_mode="stretch_width", max_width=VIEW_SIZE[0] * 2, name="view3d",
                                margin=(0, 5), css_classes=["puff-view3d"])
        self.image.param.watch(self._dragged, ["drag"])
        self.image.param.watch(self._wheeled, ["wheel"])
        self.plot_row = pn.Row(sizing_mode="stretch_width", name="plots")
        self.main = pn.Column(self.alert, pn.Row(self.image, sizing_mode="stretch_width"),
                              self.readout, self.plot_row, sizing_mode="stretch_width", name="main")

    def __panel__(self):
        self._start_refreshing()
        return pn.Row(pn.Column(self.sidebar, width=330), self.main, sizing_mode="stretch_width")

    def page(self, title: str = "puffviz · a puff of heavy particles in grid turbulence"):
        """The served page: a template with the controls in its sidebar."""
        self._start_refreshing()
        return pn.template.FastListTemplate(title=title, sidebar=[self.sidebar], main=[self.main],
                                            sidebar_width=340, main_max_width="1500px",
                                            header_background="#1f2733", accent_base_color="#2f78c4")

    def _start_refreshing(self) -> None:
        if self._callback is not None or self._closed:
            return
        if pn.state.curdoc is None and not _in_notebook():
            return      # plain Python (no server, no notebook): the caller refreshes by hand
        self._callback = pn.state.add_periodic_callback(self.refresh, period=PULL_PERIOD_MS)
        self._callback.log = False
        try:
            pn.state.on_session_destroyed(self.close)
        except Exception:  # noqa: BLE001 - a notebook has no session to destroy; close() stops it by hand
            pass

    # -------------------------------------------------------------- messages
    def _message(self, text: str, kind: str = "danger") -> None:
        self._messages.append((text, kind))
        kinds = [k for _, k in self._messages]
        self.alert.alert_type = "danger" if "danger" in kinds else "warning"
        self.alert.object = "\n\n".join(t for t, _ in self._messages)
        self.alert.visible = True

    def _clear_messages(self) -> None:
        self._messages = [(t, k) for t, k in self._messages if k == "warning"]
        if not self._messages:
            self.alert.visible = False
            self.alert.object = ""

    # -------------------------------------------------------------- refresh (the session's event loop)
    def refresh(self) -> Frame | None:
        """Put the worker's latest frame on the page: picture, readouts and new plot data, in one message."""
        frame = self.worker.take()
        if frame is None:
            return None
        if frame.error is not None:
            self.last_error = frame.error
            self._frame = frame
            with pn.io.hold():
                self._message(frame.error, "danger")
                self.playing = False
            return frame
        with pn.io.hold():
            now = time.perf_counter()
            if frame.run_id != self._shown_run:
                self._new_plots(frame)
            self._plots.update(frame, self._sl_points)
            self.image.src = "data:image/jpeg;base64," + base64.b64encode(frame.jpeg).decode("ascii")
            self._frames_shown.append(now)
            while self._frames_shown and now - self._frames_shown[0] > RATE_WINDOW:
                self._frames_shown.pop(0)
            self.readout.object = self._readout_html(frame)
            if self.playing and frame.finished:
                self.playing = False
        if not self._served:
            try:
                pn.io.push_notebook(*self.plot_row.objects)
            except Exception:  # noqa: BLE001 - not displayed in a notebook
                pass
        self._frame = frame
        self.frames_shown += 1
        return frame

    def _new_plots(self, frame: Frame) -> None:
        with_ref = REFERENCE_SPECIES in [s.lower() for s in frame.species]
        self._sl_points = _sl_reference() if with_ref else None
        origin = None if self._sl_points is None else self._sl_points.origin_y_over_m
        lag = frame.statistics[0].lag
        self._plots = _Plots(frame.labels, frame.species, frame.stations, self._sl_points is not None, origin,
                             float(lag[-1]) if len(lag) else 0.0)
        self.plot_row.objects = [pn.pane.Bokeh(self._plots.fig_x2, sizing_mode="stretch_width"),
                                 pn.pane.Bokeh(self._plots.fig_up2, sizing_mode="stretch_width"),
                                 pn.pane.Bokeh(self._plots.fig_r11, sizing_mode="stretch_width")]
        self._shown_run = frame.run_id

    def view_rate(self) -> float:
        """View updates per second put on the page over the last seconds."""
        f = self._frames_shown
        if len(f) < 2:
            return 0.0
        return (len(f) - 1) / max(f[-1] - f[0], 1e-9)

    def _readout_html(self, f: Frame) -> str:
        if f.finished:
            status = "finished"
        elif f.running:
            status = "running"
        else:
            status = "paused"
        cols = f.labels
        head = "".join(f"<th>{c}</th>" for c in cols) if len(cols) > 1 else "<th></th>"
        rows = [("y/M of the puff", [f"{y:.1f}" for y in f.y_over_m]),
                ("binary collisions", [f"{c:,}" for c in f.collisions])]
        body = "".join(f"<tr><td>{name}</td>{''.join(f'<td>{v}</td>' for v in vals)}</tr>" for name, vals in rows)
        ev = "—" if f.events_per_s is None else f"{f.events_per_s:,.0f}"
        rate = self.view_rate()
        speed = f"{f.sim_speed * MS:.0f} ms/s" if f.running else "—"
        cells = [("t", f"{f.time * MS:.1f} ms <span class='dim'>of {f.end_time * MS:.0f}</span>"),
                 ("status", status),
                 ("events/s", ev),
                 ("collisions/s", f"{f.collisions_per_s:,.0f}" if f.running else "—"),
                 ("view updates/s", f"{rate:.1f}" if f.running else "—"),
                 ("simulated", speed)]
        big = "".join(f"<div class='cell'><div class='k'>{k}</div><div class='v'>{v}</div></div>" for k, v in cells)
        v = f.view
        cam = (f"camera: azimuth {v.azimuth:.0f}°, elevation {v.elevation:.0f}°, zoom {v.zoom:.2f}"
               f"{', following' if v.follow else ''} · colour: {v.color_by}")
        data = (f"data-seq='{f.seq}' data-run='{f.run_id}' data-t='{f.time:.6f}' data-status='{status}' "
                f"data-labels='{'|'.join(f.labels)}' data-azimuth='{v.azimuth:g}' data-color-by='{v.color_by}' "
                f"data-particles='{f.n_particles}' data-scene='{f.scene_name}' "
                f"data-collisions='{'|'.join(str(c) for c in f.collisions)}'")
        return (f"<div class='readout' {data}><div class='cells'>{big}</div>"
                f"<table><tr>{head}</tr>{body}</table>"
                f"<div class='dim camera'>{f.n_particles:,} particles per puff · {cam}</div></div>")

    # -------------------------------------------------------------- for scripts and tests
    def wait_for_frame(self, timeout: float = 30.0, condition=None) -> Frame:
        """Refresh until a frame arrives (and ``condition(frame)`` holds); TimeoutError after ``timeout`` s."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            frame = self.refresh()
            if frame is not None and (condition is None or condition(frame)):
                return frame
            if not self.worker.alive:
                raise RuntimeError("the worker thread has stopped")
            time.sleep(0.01)
        raise TimeoutError(f"no frame{' meeting the condition' if condition else ''} within {timeout} s")

    @property
    def frame(self) -> Frame | None:
        """The frame on the page now."""
        return self._frame


_READOUT_CSS = """
.readout { display: flex; flex-wrap: wrap; gap: 14px; align-items: flex-start; font-family: sans-serif;
           font-size: 14px; margin: 4px 0; }
.cells { display: flex; flex-wrap: wrap; gap: 8px; }
.cell { background: #f1f3f6; border-radius: 6px; padding: 4px 10px; min-width: 92px; }
.cell .k { font-size: 11px; color: #5b6472; text-transform: uppercase; letter-spacing: 0.03em; }
.cell .v { font-size: 16px; font-variant-numeric: tabular-nums; color: #1b2330; }
.dim { color: #7a8494; font-size: 12px; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; }
td, th { padding: 2px 10px; text-align: right; }
th { font-weight: 600; color: #3a4452; font-size: 12px; }
td:first-child { text-align: left; color: #5b6472; }
"""


def serve_page(query: dict | None = None):
    """The page for ``panel serve`` (``apps/puff.py``): an app from the URL's parameters in its template."""
    return PuffApp.from_query(query).page()
