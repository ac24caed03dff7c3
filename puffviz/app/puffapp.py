"""The app's page: a live 3-D puff with linked plots of lateral dispersion, velocity variance and R11.

    puffviz app                        # or: panel serve apps/puff.py; then open http://localhost:5006/puff

In a notebook the same object displays inline::

    import panel as pn; pn.extension()
    from puffviz.app import PuffApp
    app = PuffApp(scene="classroom-puff"); app            # app.play(), app.pause(), app.step(), app.reset()

What it shows: the puff in 3-D, drawn by :class:`puffviz.render.view.PuffView` (the scene shared with
``puffviz movie``): particles at their unwrapped positions in cm, coloured by their collision count (or speed, or
species) with a colour bar, the stations y/M = 41, 73, 171 as squares, rulers in cm and a y/M gauge, the camera
following the puff (drag on the picture to orbit, the wheel zooms; or the view sliders). Below it, three Bokeh plots
(:mod:`.plots`) fed from ``Simulation.statistics()`` of the same state the picture shows: <X²>(t) (with the Snyder &
Lumley hollow-glass points when that scene runs), <u_p²>(t), and R11(Δt) at each station, drawn as the puff passes
it. Compare mode runs the scene twice with the same seed, without and with collisions, in two viewports and on the
same plots (dashed: without, solid: with).

The page and its worker (:mod:`.worker`): when the worker has a new frame it says so, and :meth:`PuffApp.refresh`
runs on the session's event loop at its next tick, takes the latest frame and puts the picture, the readouts and
the new statistics rows on the page in one message (in a notebook, where there is no session, a periodic callback
takes them every PULL_PERIOD_MS). Controls are parameters with bounds (so a widget cannot hold an impossible value)
and only set values that the worker reads before its next frame. Closing the tab stops the worker within
TAB_GONE_MS and a WATCH_PERIOD_MS: a slow periodic callback reads the session's connection count
(:meth:`PuffApp._tab_gone`); ``pn.state.on_session_destroyed`` stops it too, when Bokeh discards the session.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import weakref

import panel as pn
import param

from ..analysis.reference import REFERENCE_SPECIES, sl_points
from ..palette import APP_ACCENT, APP_HEADER
from ..render.view import COLOR_BY
from ..scenes import SceneError, list_scenes, load_scene
from ..units import MS
from .orbit import DRAG_DEGREES_PER_PIXEL, WHEEL_ZOOM_PER_UNIT, OrbitImage
from .plots import Plots
from .plots import GasPlots
from .worker import (COMPARE_CHOICES, DEFAULT_SCENE, MAX_SPEED, RATE_WINDOW, VIEW_SIZE, Frame, PuffWorker, RunConfig,
                     ViewConfig)

log = logging.getLogger("puffviz.app")

TAB_GONE_MS = 300               # a session without its tab's connection this long: the tab has closed
WATCH_PERIOD_MS = 100           # a served page looks for its closed tab (and any frame not yet taken) this often
PULL_PERIOD_MS = 10             # a notebook's page takes the latest frame this often (three times the frame rate)
PLOT_PERIOD = 0.25             # s: the plots follow the picture at most this often while running (and at every
                               # pause, end and new run): a plot redraw costs the browser more than a picture
MAX_PARTICLES = 100_000
_LIVE = weakref.WeakSet()


def live_apps() -> list:
    """The apps of this process whose worker thread is still running (one per open session)."""
    return [a for a in list(_LIVE) if a.worker.alive]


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

    scene = param.Selector(default=DEFAULT_SCENE, objects=_scene_titles(), doc="scene preset (the shipped scenes)")
    particles = param.Integer(default=12800, bounds=(1, MAX_PARTICLES), doc="particles per puff")
    collisions = param.Boolean(default=True, doc="exact hard-sphere collisions")
    compare = param.Boolean(default=False, doc="run two sets side by side (same seed): compare_sets")
    compare_sets = param.Selector(default=COMPARE_CHOICES[0], objects=list(COMPARE_CHOICES),
                                  doc="what compare puts side by side (left, right): without collisions, with "
                                      "collisions and independent eddies, with collisions and coherent eddies")
    restitution = param.Number(default=1.0, bounds=(0.0, 1.0), step=0.01,
                               doc="e, normal restitution (1: elastic, 0: perfectly inelastic)")
    tangential_restitution = param.Number(default=1.0, bounds=(-1.0, 1.0), step=0.05,
                                          doc="β, tangential restitution (+1 rough, -1 smooth, 0 sticking)")
    seed = param.Integer(default=0, bounds=(0, 2 ** 31 - 1), doc="random seed")
    speed = param.Number(default=MAX_SPEED, bounds=(1.0, MAX_SPEED), step=1.0,
                         doc="simulation speed: simulated ms per second of wall time; the top of the scale runs as "
                             "fast as the engine can; below it, slow motion, at the same picture rate")
    color_by = param.Selector(default="collisions", objects=list(COLOR_BY), doc="particle colour")
    azimuth = param.Number(default=35.0, bounds=(-180.0, 180.0), step=5.0, doc="camera azimuth, degrees")
    elevation = param.Number(default=12.0, bounds=(-80.0, 80.0), step=5.0, doc="camera elevation, degrees")
    zoom = param.Number(default=1.0, bounds=(0.25, 4.0), step=0.05, doc="camera zoom (> 1: closer)")
    follow = param.Boolean(default=True, doc="camera follows the puff")
    playing = param.Boolean(default=False, doc="run (True) or pause (False)")

    _physics = ("scene", "particles", "collisions", "compare", "compare_sets", "restitution", "tangential_restitution",
                "seed")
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
        self._plots_at = 0.0            # wall time of the last plot update
        self._plots_key = None
        self._readout_said = None
        self._progress_text = None
        self._callback = None
        self._doc = None                # the served document (its session tells whether the tab is still there)
        self._push_lock = threading.Lock()
        self._push_pending = False      # a refresh for a new frame is scheduled on the server's event loop
        self._figures_for = None        # the run whose new figures are scheduled for the next tick
        self._connected = False         # whether the tab's connection has been seen
        self._closed = False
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

    # -------------------------------------------------------------- values
    def run_config(self) -> RunConfig:
        return RunConfig(scene=self.scene, particles=int(self.particles), collisions=bool(self.collisions),
                         compare=bool(self.compare), compare_sets=str(self.compare_sets),
                         restitution=float(self.restitution),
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
        self.worker.on_frame = None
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
            "compare": W.Checkbox.from_param(self.param.compare, label="Compare side by side (same seed)"),
            "compare_sets": W.Select.from_param(self.param.compare_sets, label="Compare: left | right",
                                                sizing_mode="stretch_width"),
            "restitution": W.FloatSlider.from_param(self.param.restitution, label="e, normal restitution",
                                                    sizing_mode="stretch_width"),
            "tangential_restitution": W.FloatSlider.from_param(self.param.tangential_restitution,
                                                               label="β, tangential restitution",
                                                               sizing_mode="stretch_width"),
            "seed": W.IntInput.from_param(self.param.seed, label="Seed", sizing_mode="stretch_width"),
            "speed": W.FloatSlider.from_param(self.param.speed, label="Speed (simulated ms per s; top: full)",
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
        self.progress = pn.pane.Alert("", alert_type="info", visible=False, sizing_mode="stretch_width",
                                      css_classes=["puff-progress"])
        self.sidebar = pn.Column(
            pn.pane.Markdown("#### Run", margin=(0, 5)),
            pn.Row(self._play_widget, self._step_widget, self._reset_widget, sizing_mode="stretch_width"),
            w["speed"],
            pn.pane.Markdown("#### Physics (a change restarts the run)", margin=(0, 5)),
            w["scene"], w["particles"], w["collisions"], w["compare"], w["compare_sets"], w["restitution"],
            w["tangential_restitution"], w["seed"],
            pn.pane.Markdown("#### View", margin=(0, 5)),
            w["color_by"], w["azimuth"], w["elevation"], w["zoom"], w["follow"],
            sizing_mode="stretch_width", name="controls")
        self.image = OrbitImage(sizing_mode="stretch_width", max_width=VIEW_SIZE[0] * 2, name="view3d",
                                margin=(0, 5), css_classes=["puff-view3d"])
        self.image.param.watch(self._dragged, ["drag"])
        self.image.param.watch(self._wheeled, ["wheel"])
        self.plot_row = pn.Row(sizing_mode="stretch_width", name="plots")
        self.main = pn.Column(self.alert, self.progress, pn.Row(self.image, sizing_mode="stretch_width"),
                              self.readout, self.plot_row, sizing_mode="stretch_width", name="main")

    def __panel__(self):
        self._start_refreshing()
        return pn.Row(pn.Column(self.sidebar, width=330), self.main, sizing_mode="stretch_width")

    def page(self, title: str = "puffviz · a puff of heavy particles in grid turbulence"):
        """The served page: a template with the controls in its sidebar."""
        self._start_refreshing()
        return pn.template.FastListTemplate(title=title, sidebar=[self.sidebar], main=[self.main],
                                            sidebar_width=340, main_max_width="1500px",
                                            header_background=APP_HEADER, accent_base_color=APP_ACCENT)

    def _start_refreshing(self) -> None:
        if self._callback is not None or self._closed:
            return
        if pn.state.curdoc is None and not _in_notebook():
            return      # plain Python (no server, no notebook): the caller refreshes by hand
        self._doc = pn.state.curdoc
        served = getattr(self._doc, "session_context", None) is not None    # its session comes after the page
        if served:
            # the worker says when a frame is ready, and the page takes it on the server's next tick. Polling
            # every PULL_PERIOD_MS instead cost the server about 1.9 ms of CPU a poll (bokeh's and panel's callback
            # machinery, whatever the callback does): 19 % of a core for each open tab, even a paused one, against
            # 2 % with the watch callback alone (bench section app)
            self.worker.on_frame = self._frame_ready
        self._callback = pn.state.add_periodic_callback(self.refresh,
                                                        period=WATCH_PERIOD_MS if served else PULL_PERIOD_MS)
        self._callback.log = False
        try:
            pn.state.on_session_destroyed(self.close)
        except Exception:  # noqa: BLE001 - a notebook has no session to destroy; close() stops it by hand
            pass

    # -------------------------------------------------------------- messages
    def message(self, text: str, kind: str = "danger") -> None:
        """Show ``text`` above the picture (kind "danger": an error, cleared by the next run; "warning": kept)."""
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
    def _session(self):
        """The server's session of this page (bokeh's ServerSession), or None (a notebook, or plain Python)."""
        return getattr(getattr(self._doc, "session_context", None), "session", None)

    def _frame_ready(self) -> None:
        """The worker has a new frame (called on its thread): refresh on the server's next tick, once however many
        frames come before it (the refresh takes the latest). Bokeh allows this one call from any thread."""
        with self._push_lock:
            if self._push_pending or self._closed:
                return
            self._push_pending = True
        try:
            self._doc.add_next_tick_callback(self._pushed)
        except Exception:  # noqa: BLE001 - the session is being torn down; the watch callback stops the page
            with self._push_lock:
                self._push_pending = False

    def _pushed(self) -> None:
        with self._push_lock:
            self._push_pending = False      # a frame that comes during this refresh schedules the next one
        if not self._closed:
            self.refresh()

    def _tab_gone(self) -> bool:
        """Whether the tab of this page has closed: its session had a connection and has had none for TAB_GONE_MS.

        Bokeh discards such a session itself, but only at a moment when no callback of it waits for the document,
        which a page refreshed at every frame on a busy server rarely is: the worker of a closed tab ran on for
        seconds. A session that has not connected yet (the page still loading) is not gone."""
        session = self._session()
        if session is None:
            return False
        if session.connection_count > 0:
            self._connected = True
            return False
        return self._connected and session.milliseconds_since_last_unsubscribe >= TAB_GONE_MS

    def refresh(self) -> Frame | None:
        """Put the worker's latest frame on the page: the picture and readouts, and (at most every PLOT_PERIOD while
        running, and at once at a pause, the end or a new run) the new plot data, in one message. A new run whose
        plots need new figures gets them in a message of their own (see :meth:`_figures_later`)."""
        if self._tab_gone():
            log.info("session tab gone at %.3f (wall clock)", time.time())
            self.close()
            return None
        frame = self.worker.take()
        if frame is None:
            return None
        if frame.error is not None:
            self.last_error = frame.error
            self._frame = frame
            with pn.io.hold():
                self.message(frame.error, "danger")
                self.playing = False
            return frame
        with pn.io.hold():
            now = time.perf_counter()
            if frame.progress != self._progress_text:
                self._progress_text = frame.progress
                self.progress.object = frame.progress or ""
                self.progress.visible = frame.progress is not None
            plots_due = False
            if frame.statistics is not None and not self._figures_later(frame):
                if frame.run_id != self._shown_run:
                    self._new_plots(frame)
                    plots_due = True
                plots_due = (plots_due or not frame.running or frame.finished
                             or now - self._plots_at >= PLOT_PERIOD)
                if plots_due:
                    self._plots.update(frame, self._sl_points)
                    self._plots_at = now
            if frame.jpeg is not None:
                self.image.param.update(meta=self._frame_meta(frame), jpeg=frame.jpeg)
                self._frames_shown.append(now)
            while self._frames_shown and now - self._frames_shown[0] > RATE_WINDOW:
                self._frames_shown.pop(0)
            # the readout's text follows as the plots do (a paragraph of HTML redrawn 30 times a second costs the
            # browser more than the picture), and at once when what it says changes otherwise
            said = (self._status(frame), frame.view, frame.run_id, frame.progress)
            if plots_due or frame.statistics is None or said != self._readout_said:
                self._readout_said = said
                self.readout.object = self._readout_html(frame)
            if self.playing and frame.finished:
                self.playing = False
        if plots_due and self._session() is None:      # a notebook's page (a served one sends its changes)
            try:
                pn.io.push_notebook(*self.plot_row.objects)
            except Exception:  # noqa: BLE001 - not displayed in a notebook
                pass
        self._frame = frame
        self.frames_shown += 1
        return frame

    @staticmethod
    def _layout_of(frame: Frame) -> tuple:
        """What decides the plots' figures (a run with the same layout reuses them)."""
        lag = frame.statistics[0].lag
        return (frame.gas is not None, tuple(frame.labels), tuple(frame.species), tuple(frame.stations),
                float(lag[-1]) if len(lag) else 0.0)

    def _figures_later(self, frame: Frame) -> bool:
        """Whether a served page leaves this frame's plots for later, because they need new figures: the picture
        goes out first, and the figures (serialised by the server and built by the browser, about half a second of
        each on a first start, which held back the pictures behind them) follow on the next tick. A run about to
        play waits for its first picture at t > 0, so that the page shows it playing before the figures come."""
        if frame.run_id == self._shown_run or self._session() is None:
            return False
        if self._plots is not None and self._layout_of(frame) == self._plots_key:
            return False        # the same figures, emptied: cheap
        if self._figures_for == frame.run_id:
            return True         # already scheduled
        if frame.running and not frame.time > 0:
            return True         # a run about to play: its first picture at t > 0 goes out before the figures
        self._figures_for = frame.run_id
        self._doc.add_next_tick_callback(self._late_figures)
        return True

    def _late_figures(self) -> None:
        run, self._figures_for = self._figures_for, None
        frame = self._frame
        if self._closed or frame is None or frame.statistics is None or frame.run_id != run:
            return              # a newer run is on the page: its own refresh makes its plots
        with pn.io.hold():
            self._new_plots(frame)
            self._plots.update(frame, self._sl_points)
            self._plots_at = time.perf_counter()

    def _new_plots(self, frame: Frame) -> None:
        """The plots of a new run: the same figures emptied when the layout is the same (a restart keeps the page's
        models, so nothing piles up in the document), new ones otherwise."""
        key = self._layout_of(frame)
        if self._plots is not None and key == self._plots_key:
            self._plots.reset()
            self._shown_run = frame.run_id
            return
        self._plots_key = key
        if frame.gas is not None:
            self._plots = GasPlots(frame.labels)
            self._sl_points = None
            self.plot_row.objects = [pn.pane.Bokeh(f, sizing_mode="stretch_width") for f in self._plots.figures]
            self._shown_run = frame.run_id
            return
        with_ref = REFERENCE_SPECIES in [s.lower() for s in frame.species]
        self._sl_points = sl_points() if with_ref else None
        origin = None if self._sl_points is None else self._sl_points.origin_y_over_m
        lag = frame.statistics[0].lag
        self._plots = Plots(frame.labels, frame.species, frame.stations, self._sl_points is not None, origin,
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

    @staticmethod
    def _status(f: Frame) -> str:
        if f.progress is not None:
            return "preparing"
        if f.finished:
            return "finished"
        return "running" if f.running else "paused"

    def _frame_meta(self, f: Frame) -> dict:
        """What the picture shows, as the image's data- attributes (what scripts and tests read)."""
        v = f.view
        return dict(seq=f.seq, run=f.run_id, t=f"{f.time:.6f}", status=self._status(f), labels="|".join(f.labels),
                    azimuth=f"{v.azimuth:g}", colorBy=v.color_by, particles=f.n_particles, scene=f.scene_name,
                    collisions="|".join(str(c) for c in f.collisions))

    def _readout_html(self, f: Frame) -> str:
        status = self._status(f)
        cols = f.labels
        head = "".join(f"<th>{c}</th>" for c in cols) if len(cols) > 1 else "<th></th>"
        rows = [("y/M of the puff", [f"{y:.1f}" for y in f.y_over_m]),
                ("binary collisions", [f"{c:,}" for c in f.collisions])]
        if f.gas is not None:
            rows = [("binary collisions", [f"{c:,}" for c in f.collisions]),
                    ("collisions per particle per s, measured", [_rate(g["measured_rate"]) for g in f.gas]),
                    ("Enskog's, at the measured temperature", [_rate(g["enskog_rate"]) for g in f.gas]),
                    ("kT/m from the velocities (cm²/s²)", [f"{g['kt_over_m'] * 1e4:.1f}" for g in f.gas])]
        body = "".join(f"<tr><td>{name}</td>{''.join(f'<td>{v}</td>' for v in vals)}</tr>" for name, vals in rows)
        ev = "—" if f.events_per_s is None else f"{f.events_per_s:,.0f}"
        rate = self.view_rate()
        speed = f"{f.sim_speed * MS:.0f} ms/s" if f.running else "—"
        if f.running and f.full_speed:
            speed += " <span class='dim'>(full)</span>"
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


def _rate(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value:.2f}"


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
