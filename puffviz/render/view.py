"""The one PyVista scene of the puff, shared by the Panel app (``apps/puff.py``) and the movie (``puffviz movie``).

:class:`PuffView` builds the 3-D scene once and :meth:`PuffView.update` changes it in place from a snapshot (any
object with the attributes of ``engine.Snapshot``: ``time`` s, ``position`` (N, 3) m unwrapped, ``velocity`` (N, 3)
m/s, ``collision_count`` (N,), ``species`` (N,)), so that a frame costs one array assignment per array and one
render — nothing is rebuilt::

    view = PuffView(scene, size=(1280, 720))              # compare=True: two viewports side by side
    view.update(sim.snapshot())                            # compare: view.update([snap_without, snap_with])
    rgb = view.screenshot()                                # (H, W, 3) uint8; view.encode("JPEG") gives bytes

What the scene shows, per viewport: the particles as points drawn as small shaded spheres (a fixed size in pixels:
the real particles, 46.5-87 µm, would be invisible next to a puff centimetres wide) at their physical, unwrapped
positions in **cm** (y up, the distance from the grid); a colour bar (collisions per particle, speed relative to
the puff, or species); the stations (y/M = 41, 73, 171 by default) as translucent horizontal squares that follow the
puff laterally with a "y/M = 41" label, and as ticks on a gauge along the left edge that shows where the puff is on
its way through the tunnel; rulers in cm (height y above the grid, and lateral x) on two edges of a box that moves
with the puff; and text: the scene title, the viewport's label and particle count, t, the puff's mean height y/M and
the binary collisions so far (sum of the per-particle counts / 2).

The camera follows the puff: it looks at the particles' mean position, from a fixed direction (``azimuth``,
``elevation``, degrees) and at a distance that keeps about three standard deviations of the puff in view. The
distance is smoothed in *simulated* time (zooming out within a few ms, zooming in over ~50 ms), so the picture is
the same whether updates come every 2 ms of simulated time (a movie) or irregularly (the app). An app may change
``azimuth``, ``elevation`` and ``zoom`` at any time (orbit and zoom while following), or set ``follow = False`` and
drive ``view.plotter.camera`` itself. In compare mode the viewports share one camera (the same scale and place for
both), aimed at both puffs.

Threads: VTK's off-screen context belongs to the thread that created it. Create, update and render a view on one
thread only (the app: one worker thread per session, :mod:`puffviz.app.worker`).

Off-screen rendering needs no display: without ``DISPLAY`` this module asks VTK for its EGL window
(``VTK_DEFAULT_OPENGL_WINDOW``) before VTK is first imported, which skips a failing X probe and its warning.
"""

from __future__ import annotations

import importlib.util
import io
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..palette import (COLLISION_COLORMAP, NO_COLLISION_COLOR, SPEED_COLORMAP, VIEW_BACKGROUND, VIEW_BACKGROUND_BOTTOM,
                       VIEW_BACKGROUND_TOP, VIEW_BORDER, VIEW_DIM_TEXT, VIEW_LABEL, VIEW_TEXT, rgb, species_color,
                       station_color)
from ..units import CM
from .frames import check_size
from .occlusion import Occlusion

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

COLOR_BY = ("collisions", "speed", "species")
DEFAULT_SIZE = (1280, 720)
TEXT_COLOR = VIEW_TEXT
DIM_TEXT_COLOR = VIEW_DIM_TEXT

# camera: keep about this many standard deviations of the puff in view, with this smoothing (simulated seconds)
VIEW_SIGMAS = 3.0
ZOOM_OUT_TIME = 0.004
ZOOM_IN_TIME = 0.05
VIEW_ANGLE = 30.0                # degrees, vertical field of view
MIN_HALF_EXTENT = 0.15           # cm: never zoom in further than this (a handful of particles)
MIN_FONT = 9                     # pixels: small frames (a gif for a web page) keep their labels legible


def _font_file(bold: bool = False) -> str | None:
    """DejaVu Sans from matplotlib's data (it has µ, ρ, ² and ≥; VTK's built-in Arial lacks Greek), or None."""
    spec = importlib.util.find_spec("matplotlib")
    if spec is None or spec.origin is None:
        return None
    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    path = Path(spec.origin).parent / "mpl-data" / "fonts" / "ttf" / name
    return str(path) if path.exists() else None


def binary_collisions(snapshot) -> int:
    """Binary collisions so far: every collision adds one to the count of each of its two particles."""
    return int(np.asarray(snapshot.collision_count, dtype=np.int64).sum() // 2)


def centre_and_spread(pos):
    """The mean and the standard deviation of (N, 3) positions, per axis. As weighted sums (one matrix-vector product
    each): numpy's mean and std along the first axis of an (N, 3) array took 7 ms at 100,000 particles, these 0.3 ms.
    The variance as <x²> - <x>² cancels where the puff is far from the origin and narrow: for 100,000 particles 4.3 m
    up and 1 cm wide, sigma is within 5e-10 of numpy's (tests/test_view.py), far below what a camera framing or a
    ruler can show."""
    w = np.full(pos.shape[0], 1.0 / pos.shape[0])
    mean = w @ pos
    return mean, np.sqrt(np.maximum(w @ (pos * pos) - mean * mean, 0.0))


class _Viewport:
    """The actors of one viewport (one puff): everything :meth:`PuffView.update` touches."""

    def __init__(self, renderer, label: str):
        self.renderer = renderer
        self.label = label
        self.snapshot = None
        self.mesh = None        # every particle
        self.drawn = None       # what the actor draws: the mesh, or the particles that can show (cull_hidden)
        self.occlusion = None
        self.actor = None
        self.stations = []      # (y cm, fill actor, edge actor, label actor)
        self.texts = {}
        self.gauge_marker = None
        self.gauge_marker_points = None
        self.axes = None
        self.stats = None
        self.species_key = None     # the species array last set (they do not change within a run)
        self.speed_time = None      # time of the snapshot whose speeds are set


def nice_step(span: float, target: int = 4) -> float:
    """A round tick spacing (1, 2 or 5 x 10^k) giving about ``target`` intervals over ``span``."""
    raw = max(span, 1e-12) / target
    e = math.floor(math.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10 ** e >= raw * (1 - 1e-9):
            return m * 10 ** e
    return 10.0 ** (e + 1)


class _Rulers:
    """Axes in cm along two edges of a box around the puff: a vertical ruler (y, height above the grid) on the left
    and a horizontal one (x) along the bottom, with ticks at round values that scroll as the puff moves.

    Lines live in world coordinates (cm); the labels are 2-D text placed at world points, so they stay upright and
    legible at any zoom. (vtkCubeAxesActor's 2-D labels did not show in the second of two viewports.)
    """

    MAX_LABELS = 8

    def __init__(self, view: "PuffView", renderer):
        import vtk
        self.view = view
        self.renderer = renderer
        h = view.size[1]
        self.poly = vtk.vtkPolyData()
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputData(self.poly)
        self.actor = vtk.vtkActor()
        self.actor.SetMapper(mapper)
        self.actor.GetProperty().SetColor(*rgb(DIM_TEXT_COLOR))
        self.actor.GetProperty().SetLineWidth(2.0)
        self.actor.GetProperty().LightingOff()
        self.actor.PickableOff()
        renderer.AddActor(self.actor)
        self.labels = {"y": [], "x": []}
        for axis in self.labels:
            for _ in range(self.MAX_LABELS):
                t = self._world_text(0.019 * h, right=(axis == "y"), top=(axis == "x"))
                self.labels[axis].append(t)
        self.titles = {"y": self._world_text(0.02 * h, right=False, top=False),
                       "x": self._world_text(0.02 * h, right=False, top=False)}
        self.titles["y"].SetInput("y (cm)")
        self.titles["x"].SetInput("x (cm)")

    def _world_text(self, size, right, top):
        import vtk
        t = vtk.vtkTextActor()
        t.GetPositionCoordinate().SetCoordinateSystemToWorld()
        prop = self.view._text_prop(t.GetTextProperty(), size, DIM_TEXT_COLOR)
        prop.SetJustification(2 if right else 0)
        prop.SetVerticalJustification(2 if top else 1)
        t.SetVisibility(False)
        self.renderer.AddViewProp(t)
        return t

    def update(self, centre, lat: float, ver: float) -> None:
        import vtk
        from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
        cx, cy, cz = centre
        x0, x1 = cx - lat, cx + lat
        y0, y1 = cy - ver, cy + ver
        zf = cz + lat                                   # the front edge (towards the default camera)
        segments = [((x0, y0, zf), (x0, y1, zf)), ((x0, y0, zf), (x1, y0, zf))]
        tick = 0.025 * max(lat, ver)
        for axis, lo, hi in (("y", y0, y1), ("x", x0, x1)):
            step = nice_step(hi - lo, 4 if axis == "y" else 2)
            digits = max(0, -math.floor(math.log10(step) + 1e-9))
            values = np.arange(math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9) + 1) * step
            values = values[: self.MAX_LABELS]
            for k, t in enumerate(self.labels[axis]):
                if k < len(values):
                    v = float(values[k])
                    text = f"{0.0 if abs(v) < step * 1e-6 else v:.{digits}f}"
                    if axis == "y":
                        segments.append(((x0 - tick, v, zf), (x0, v, zf)))
                        t.GetPositionCoordinate().SetValue(x0 - 1.6 * tick, v, zf)
                        t.SetInput(text + " ")      # a space between the number and its tick
                    else:
                        segments.append(((v, y0 - tick, zf), (v, y0, zf)))
                        t.GetPositionCoordinate().SetValue(v, y0 - 1.6 * tick, zf)
                        t.SetInput(text)
                    t.SetVisibility(True)
                else:
                    t.SetVisibility(False)
        self.titles["y"].GetPositionCoordinate().SetValue(x0, y1 + 2.5 * tick, zf)
        self.titles["y"].SetVisibility(True)
        self.titles["x"].GetPositionCoordinate().SetValue(x1 + 1.5 * tick, y0 + 1.5 * tick, zf)
        self.titles["x"].SetVisibility(True)
        pts = np.array([p for seg in segments for p in seg], dtype=np.float64)
        points = vtk.vtkPoints()
        points.SetData(numpy_to_vtk(pts, deep=True))
        lines = vtk.vtkCellArray()
        lines.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 2 * len(segments) + 1, 2, dtype=np.int64), deep=True),
                      numpy_to_vtkIdTypeArray(np.arange(2 * len(segments), dtype=np.int64), deep=True))
        self.poly.SetPoints(points)
        self.poly.SetLines(lines)
        self.poly.Modified()


class PuffView:
    """The 3-D scene of one puff (or two side by side, ``compare=True``), built once, updated in place.

    Parameters
    ----------
    scene : puffviz.scenes.Scene, optional
        Supplies ``title``, ``grid_mesh`` (m), ``stations`` (y/M), ``species_names`` and the gauge's top
        (``until_y_over_m``) unless these are given explicitly.
    size : (width, height) in pixels of the whole window (both viewports in compare mode).
    compare : two viewports side by side, left ``labels[0]`` (default "without collisions"), right ``labels[1]``.
    labels : one label per viewport (shown under the title).
    color_by : "collisions" (per-particle count, 0 in blue-grey, 1.. ``max_collisions``+ in yellow to magenta),
        "speed" (|u_p - <u_p>|, cm/s: the particle's speed relative to the mean velocity of the particles of its
        species; the scale's top is a round number that only grows, so colours compare between frames) or "species".
    max_collisions : the colour scale's top; particles with more collisions take its colour ("≥ max").
    point_size : pixels (default: about height / 170).
    follow : the camera follows the puff on every update (else the caller owns ``plotter.camera``).
    azimuth, elevation : degrees, direction the camera looks from (0, 0: from +z, looking at -z, y up).
    zoom : > 1 brings the camera closer than the default framing.
    show_axes, show_gauge, show_stations : parts of the scene that can be left out.
    antialias : multisample anti-aliasing (off by default: on a software renderer it costs several times the frame).
    gradient : a dark vertical gradient behind the scene instead of a solid colour (slower).
    n_particles : particles to allocate for before the first update (any update may change the count).
    spheres : draw the points as small shaded spheres (default); False draws flat round-less points, which costs
        about two thirds as much per particle on a software renderer (the app uses them for very large puffs).
    cull_hidden : with flat points of a whole number of pixels, hand the renderer only the points that can show a
        pixel under the current camera (:mod:`.occlusion`: the same picture, pixel for pixel; of 100,000 copper
        particles about 15,000 show). False, or spheres: every particle is drawn. ``views[k].mesh`` holds every
        particle; ``views[k].drawn`` shares its points and draws those that showed at the last render.
    """

    def __init__(self, scene=None, *, title: str | None = None, grid_mesh: float | None = None,
                 stations: Sequence[float] | None = None, species_names: Sequence[str] | None = None,
                 until_y_over_m: float | None = None, release_y_over_m: float | None = None,
                 size=DEFAULT_SIZE, compare: bool = False, labels: Sequence[str] | None = None,
                 color_by: str = "collisions", max_collisions: int = 10, point_size: float | None = None,
                 follow: bool = True, azimuth: float = 35.0, elevation: float = 12.0, zoom: float = 1.0,
                 show_axes: bool = True, show_gauge: bool = True, show_stations: bool = True,
                 antialias: bool = False, gradient: bool = False, off_screen: bool = True, n_particles: int = 1,
                 spheres: bool = True, cull_hidden: bool = True):
        import pyvista as pv

        self._pv = pv
        if scene is not None:
            title = scene.title if title is None else title
            grid_mesh = scene.params.grid_mesh if grid_mesh is None else grid_mesh
            stations = tuple(scene.params.stations) if stations is None else stations
            species_names = scene.species_names if species_names is None else species_names
            if until_y_over_m is None and getattr(scene, "duration", None) is None:
                until_y_over_m = scene.until_y_over_m
            if release_y_over_m is None and scene.release.kind == "lattice":
                release_y_over_m = scene.release.height_over_m
        self.title = title or ""
        self.grid_mesh = float(grid_mesh if grid_mesh is not None else 0.0254)
        self.stations = tuple(float(s) for s in (stations or ()))
        self.species_names = list(species_names or [])
        self.release_y_over_m = release_y_over_m
        top = max([float(until_y_over_m or 0.0), *self.stations, 0.0])
        self.gauge_top = top * 1.04 if top > 0 else None
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
        if int(max_collisions) < 1:
            raise ValueError(f"max_collisions must be a positive integer, got {max_collisions!r}")
        self.size = check_size(size, multiple=1)
        self.compare = bool(compare)
        n_views = 2 if compare else 1
        if labels is None:
            labels = ("without collisions", "with collisions") if compare else ("",)
        labels = list(labels)
        if len(labels) != n_views:
            raise ValueError(f"labels: need {n_views} label(s), got {len(labels)}")
        self.color_by = color_by
        self.max_collisions = int(max_collisions)
        self.point_size = float(point_size) if point_size else max(2.0, round(self.size[1] / 170.0))
        self.follow = bool(follow)
        self.azimuth = float(azimuth)
        self.elevation = float(elevation)
        self.zoom = float(zoom)
        self.show_axes, self.show_gauge, self.show_stations = bool(show_axes), bool(show_gauge), bool(show_stations)
        self.spheres = bool(spheres)
        # culling is exact for opaque flat points of a whole number of pixels without multisampling only
        self.cull_hidden = (bool(cull_hidden) and not self.spheres and not antialias
                            and self.point_size == round(self.point_size))
        self._font = _font_file()
        self._bold_font = _font_file(bold=True)
        self._speed_top = 0.0
        self._cam_half = None       # smoothed half-extents (lateral, vertical), cm
        self._cam_time = None
        self._rendered_once = False

        theme = pv.themes.DocumentTheme()
        theme.multi_samples = 4 if antialias else 0
        theme.anti_aliasing = "msaa" if antialias else None
        theme.font.color = TEXT_COLOR
        theme.render_points_as_spheres = self.spheres
        shape = (1, 2) if compare else (1, 1)
        # one headlight instead of pyvista's five-light kit: the spheres keep their shading, and the points' fragment
        # shader (the largest part of a frame) runs about a third faster
        self.plotter = pv.Plotter(off_screen=off_screen, window_size=list(self.size), shape=shape, theme=theme,
                                  border=compare, border_color=VIEW_BORDER, border_width=2.0, lighting="none")
        self._luts = {name: self._make_lut(name) for name in COLOR_BY}
        self.views = []
        for i, label in enumerate(labels):
            self.plotter.subplot(0, i)
            if gradient:
                self.plotter.set_background(VIEW_BACKGROUND_BOTTOM, top=VIEW_BACKGROUND_TOP)
            else:
                self.plotter.set_background(VIEW_BACKGROUND)
            self.plotter.renderer.add_light(pv.Light(light_type="headlight"))
            vp = _Viewport(self.plotter.renderer, label)
            self._build_viewport(vp, i, int(n_particles))
            self.views.append(vp)
        self.scalar_bar = self._build_scalar_bar(len(self.views) - 1)
        if compare:
            self.plotter.link_views()
        self._apply_color_by()

    # ------------------------------------------------------------------ building (once)
    def _text_prop(self, prop, size: float, color=TEXT_COLOR, bold=False):
        prop.SetFontSize(max(MIN_FONT, int(round(size))))
        prop.SetColor(*rgb(color))
        font = self._bold_font if bold else self._font
        if font:
            prop.SetFontFamily(4)       # VTK_FONT_FILE
            prop.SetFontFile(font)
        else:
            prop.SetBold(bold)
        prop.SetShadow(False)
        return prop

    def _add_text(self, renderer, x: float, y: float, size: float, color=TEXT_COLOR, bold=False,
                  right=False, top=False, center=False):
        """A 2-D text actor at normalized viewport coordinates (x, y); its text is changed with SetInput."""
        import vtk
        actor = vtk.vtkTextActor()
        actor.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        actor.GetPositionCoordinate().SetValue(x, y)
        prop = self._text_prop(actor.GetTextProperty(), size, color, bold)
        prop.SetJustification(2 if right else (1 if center else 0))
        prop.SetVerticalJustification(2 if top else (1 if center else 0))
        actor.SetInput("")
        renderer.AddViewProp(actor)
        return actor

    def _build_viewport(self, vp: _Viewport, index: int, n: int) -> None:
        pv = self._pv
        h = self.size[1]
        ren = vp.renderer
        points = np.zeros((max(1, n), 3), np.float32)
        vp.mesh = pv.PolyData(points)
        for name in COLOR_BY:
            vp.mesh.point_data[name] = np.zeros(max(1, n), np.float32)
        if self.cull_hidden:
            vp.drawn = vp.mesh.copy()
            vp.occlusion = Occlusion()
        else:
            vp.drawn = vp.mesh
        vp.actor = self.plotter.add_mesh(vp.drawn, scalars="collisions", point_size=self.point_size,
                                         render_points_as_spheres=self.spheres, show_scalar_bar=False,
                                         lighting=True, ambient=0.35, diffuse=0.75, specular=0.2,
                                         reset_camera=False, name=f"puff-{index}")
        # stations: a translucent horizontal unit square at y, scaled and moved laterally with the puff
        if self.show_stations:
            for k, s in enumerate(self.stations):
                y = s * self.grid_mesh * CM
                color = station_color(k)
                square = pv.Plane(center=(0.0, y, 0.0), direction=(0.0, 1.0, 0.0), i_size=1.0, j_size=1.0)
                fill = self.plotter.add_mesh(square, color=color, opacity=0.13, lighting=False,
                                             reset_camera=False, name=f"station-{index}-{k}")
                edge = self.plotter.add_mesh(square.extract_feature_edges(boundary_edges=True, feature_edges=False,
                                                                          manifold_edges=False),
                                             color=color, line_width=2.0, lighting=False, reset_camera=False,
                                             name=f"station-edge-{index}-{k}")
                import vtk
                label = vtk.vtkBillboardTextActor3D()
                label.SetInput(f"y/M = {s:g}")
                self._text_prop(label.GetTextProperty(), 0.026 * h, color, bold=True)
                ren.AddViewProp(label)
                vp.stations.append((y, fill, edge, label))
        if self.show_axes:
            vp.axes = _Rulers(self, ren)
        # the title (first viewport only) shrinks to fit the viewport's width (DejaVu Sans Bold: ~0.62 em a character)
        width = self.size[0] / (2 if self.compare else 1)
        top_line = self.title if index == 0 else ""
        title_size = min(0.032 * h, 0.94 * width / (0.62 * max(1, len(top_line))))
        vp.texts["title"] = self._add_text(ren, 0.015, 0.975, title_size, bold=True, top=True)
        vp.texts["title"].SetInput(top_line)
        vp.texts["label"] = self._add_text(ren, 0.015, 0.975 - 0.052, 0.026 * h, color=VIEW_LABEL, top=True)
        info_size = min(0.028 * h, 0.96 * width / (0.6 * 46))
        vp.texts["info"] = self._add_text(ren, 0.015, 0.02, info_size)
        if self.show_gauge and self.gauge_top:
            self._build_gauge(vp)

    def _build_gauge(self, vp: _Viewport) -> None:
        """A vertical gauge at the left: y/M from 0 (the grid) to the last station, station ticks, puff marker."""
        import vtk
        from vtk.util.numpy_support import numpy_to_vtk
        h = self.size[1]
        x0, y_lo, y_hi = 0.03, 0.14, 0.84
        self._gauge_geometry = (x0, y_lo, y_hi)
        ren = vp.renderer

        def add_lines(segments, color, width):
            pts = vtk.vtkPoints()
            lines = vtk.vtkCellArray()
            for (xa, ya), (xb, yb) in segments:
                a = pts.InsertNextPoint(xa, ya, 0.0)
                b = pts.InsertNextPoint(xb, yb, 0.0)
                lines.InsertNextCell(2)
                lines.InsertCellPoint(a)
                lines.InsertCellPoint(b)
            poly = vtk.vtkPolyData()
            poly.SetPoints(pts)
            poly.SetLines(lines)
            return self._add_2d(ren, poly, color, width)

        gy = self._gauge_y
        add_lines([((x0, y_lo), (x0, y_hi))], DIM_TEXT_COLOR, 2.0)
        ticks = [((x0 - 0.006, gy(v)), (x0 + 0.006, gy(v))) for v in np.arange(0.0, self.gauge_top, 20.0)]
        add_lines(ticks, DIM_TEXT_COLOR, 1.0)
        for k, s in enumerate(self.stations):
            color = station_color(k)
            add_lines([((x0 - 0.012, gy(s)), (x0 + 0.012, gy(s)))], color, 3.0)
            t = self._add_text(ren, x0 + 0.017, gy(s), 0.022 * h, color=color, center=False)
            t.GetTextProperty().SetVerticalJustification(1)
            t.SetInput(f"{s:g}")
        if self.release_y_over_m is not None:
            add_lines([((x0 - 0.008, gy(self.release_y_over_m)), (x0 + 0.008, gy(self.release_y_over_m)))],
                      TEXT_COLOR, 1.5)
        self._add_text(ren, x0, y_hi + 0.025, 0.022 * h, color=DIM_TEXT_COLOR, center=True).SetInput("y/M")
        # the marker: a triangle pointing at the gauge, moved by setting its three points
        marker = np.array([[x0 - 0.004, 0.0, 0.0], [x0 - 0.02, 0.012, 0.0], [x0 - 0.02, -0.012, 0.0]])
        pts = vtk.vtkPoints()
        pts.SetData(numpy_to_vtk(marker, deep=True))
        tri = vtk.vtkCellArray()
        tri.InsertNextCell(3)
        for i in range(3):
            tri.InsertCellPoint(i)
        poly = vtk.vtkPolyData()
        poly.SetPoints(pts)
        poly.SetPolys(tri)
        vp.gauge_marker = self._add_2d(ren, poly, "#ffffff", 1.0)
        vp.gauge_marker_points = (pts, marker)
        vp.gauge_marker.SetVisibility(False)

    def _gauge_y(self, y_over_m: float) -> float:
        x0, y_lo, y_hi = self._gauge_geometry
        return y_lo + (y_hi - y_lo) * min(1.0, max(0.0, y_over_m / self.gauge_top))

    @staticmethod
    def _add_2d(renderer, poly, color, width):
        import vtk
        coord = vtk.vtkCoordinate()
        coord.SetCoordinateSystemToNormalizedViewport()
        mapper = vtk.vtkPolyDataMapper2D()
        mapper.SetInputData(poly)
        mapper.SetTransformCoordinate(coord)
        actor = vtk.vtkActor2D()
        actor.SetMapper(mapper)
        actor.GetProperty().SetColor(*rgb(color))
        actor.GetProperty().SetLineWidth(width)
        renderer.AddViewProp(actor)
        return actor

    def _make_lut(self, name: str):
        pv = self._pv
        import matplotlib  # noqa: F401  (colormaps only; Agg is never started)
        from matplotlib import colormaps
        lut = pv.LookupTable()
        if name == "collisions":
            m = self.max_collisions
            hot = colormaps[COLLISION_COLORMAP]
            colors = [rgb(NO_COLLISION_COLOR)]
            colors += [hot(0.97 - 0.55 * (k - 1) / max(1, m - 1))[:3] for k in range(1, m + 1)]
            lut.values = (np.array([[*c, 1.0] for c in colors]) * 255).astype(np.uint8)
            lut.scalar_range = (-0.5, m + 0.5)
            step = 1 if m <= 10 else int(math.ceil(m / 10))
            ann = {float(k): str(k) for k in range(0, m, step)}
            ann[float(m)] = f"≥{m}"
            lut.annotations = ann
        elif name == "speed":
            vir = colormaps[SPEED_COLORMAP]
            lut.values = (np.array([[*vir(0.12 + 0.88 * i / 255)[:3], 1.0] for i in range(256)]) * 255).astype(np.uint8)
            lut.scalar_range = (0.0, 1.0)
        else:
            names = self.species_names or ["species 0"]
            colors = [rgb(species_color(n, i)) for i, n in enumerate(names)]
            lut.values = (np.array([[*c, 1.0] for c in colors]) * 255).astype(np.uint8)
            lut.scalar_range = (-0.5, len(names) - 0.5)
            lut.annotations = {float(i): n for i, n in enumerate(names)}
        return lut

    def _build_scalar_bar(self, index: int):
        """The colour bar, through pyvista's add_scalar_bar, on viewport ``index`` (the right one in compare)."""
        h = self.size[1]
        self.plotter.subplot(0, index)
        # sized in pixels from the font, so that labels such as "≥10" fit beside the bar at any frame size
        font = max(MIN_FONT, 0.022 * h)
        bar_px = max(12.0, 0.028 * h)
        box_px = bar_px + font * (0.62 * 4 + 1.6) + 6
        vp_w = self.size[0] / (2 if self.compare else 1)
        right = 0.985 - 0.05 * h / vp_w
        # the title is a separate text above the bar: VTK's own sits inside the bar's box and gets squeezed
        bar = self.plotter.add_scalar_bar(title="", lookup_table=self._luts[self.color_by], vertical=True,
                                          position_x=right - box_px / vp_w, position_y=0.14, width=box_px / vp_w,
                                          height=0.66, n_labels=0, fmt="%.3g", color=DIM_TEXT_COLOR,
                                          label_font_size=int(round(font)), unconstrained_font_size=True,
                                          use_opacity=False)
        bar.SetBarRatio(bar_px / box_px)
        bar.SetMaximumWidthInPixels(int(box_px) + 1)
        bar.SetTextPositionToSucceedScalarBar()
        self._text_prop(bar.GetLabelTextProperty(), 0.022 * h, DIM_TEXT_COLOR)
        self._text_prop(bar.GetAnnotationTextProperty(), 0.022 * h, DIM_TEXT_COLOR)
        self._bar_title = self._add_text(self.views[index].renderer, 0.985, 0.86, 0.024 * h, right=True)
        return bar

    # ------------------------------------------------------------------ colour
    def set_color_by(self, color_by: str) -> None:
        """Colour by "collisions", "speed" or "species"; takes effect at once (arrays are kept for all three)."""
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
        self.color_by = color_by
        if color_by == "speed":
            for vp in self.views:
                self._set_speed(vp)
        self._apply_color_by()

    def _apply_color_by(self) -> None:
        lut = self._luts[self.color_by]
        if self.color_by == "speed":
            top = self._speed_top if self._speed_top > 0 else 1.0
            lut.scalar_range = (0.0, top)
        for vp in self.views:
            mapper = vp.actor.GetMapper()
            mapper.SetLookupTable(lut)
            mapper.SelectColorArray(self.color_by)
            mapper.SetScalarModeToUsePointFieldData()
            mapper.SetScalarRange(*lut.scalar_range)
            mapper.SetUseLookupTableScalarRange(True)
        bar = self.scalar_bar
        bar.SetLookupTable(lut)
        bar.SetMaximumNumberOfColors(lut.GetNumberOfTableValues())   # every colour of this table, not the first's
        categorical = self.color_by != "speed"
        bar.SetDrawAnnotations(categorical)
        bar.SetDrawTickLabels(not categorical)
        bar.SetNumberOfLabels(0 if categorical else 5)
        bar.SetLabelFormat("%.3g")
        bar.SetAnnotationLeaderPadding(max(3, int(0.008 * self.size[1])))
        self._bar_title.SetInput({"collisions": "collisions\nper particle",
                                  "speed": "speed relative\nto the puff (cm/s)",
                                  "species": "species"}[self.color_by])

    @staticmethod
    def _nice_ceiling(value: float) -> float:
        """The smallest of 1, 1.5, 2, 2.5, 3, 4, 5, 6, 8 x 10^k that is >= value (at most a third above it)."""
        if value <= 0:
            return 1.0
        e = math.floor(math.log10(value))
        for m in (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0):
            if m * 10 ** e >= value * (1 - 1e-12):
                return m * 10 ** e
        return 10.0 ** (e + 1)

    # ------------------------------------------------------------------ updating (every frame)
    def update(self, snapshots, render: bool = False) -> "PuffView":
        """Show new snapshots: one (single view) or a sequence of one per viewport (compare).

        Replaces the point coordinates and colour arrays of the existing meshes (new arrays, same meshes and actors:
        this also suits ``pn.pane.VTK``, which cannot follow in-place edits), moves the camera, the stations' squares,
        the axes box and the gauge marker, and rewrites the overlay text. ``render=True`` renders at once.
        """
        if not isinstance(snapshots, (list, tuple)) or hasattr(snapshots, "position"):
            snapshots = [snapshots]
        if len(snapshots) != len(self.views):
            raise ValueError(f"update: this view has {len(self.views)} viewport(s), got {len(snapshots)} snapshot(s)")
        for vp, snap in zip(self.views, snapshots):
            self._set_arrays(vp, snap)
        if self.color_by == "speed":
            self._apply_color_by()      # the speed scale only ever grows: colours stay comparable between frames
        self._update_camera()
        for vp in self.views:
            self._update_overlay(vp)
        if render:
            self.render()
        return self

    def _set_arrays(self, vp: _Viewport, snap) -> None:
        pv = self._pv
        pos = np.asarray(snap.position, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"snapshot.position must have shape (N, 3), got {pos.shape}")
        n = pos.shape[0]
        count = np.asarray(snap.collision_count)
        species = np.asarray(getattr(snap, "species", np.zeros(n, np.int64)))
        vel = np.asarray(snap.velocity, dtype=np.float64)
        if count.shape != (n,) or species.shape != (n,) or vel.shape != (n, 3):
            raise ValueError("snapshot arrays disagree in length: position (N, 3), velocity (N, 3), "
                             "collision_count (N,) and species (N,) must share N")
        if n == 0:
            raise ValueError("snapshot has no particles")
        if vp.mesh.n_points != n:
            fresh = pv.PolyData(np.zeros((n, 3), np.float32))
            vp.mesh.copy_from(fresh)
            vp.species_key = None
        vp.mesh.points = (pos * CM).astype(np.float32)
        vp.mesh.point_data["collisions"] = np.minimum(count, self.max_collisions).astype(np.float32)
        if vp.species_key is None or vp.species_key[0] is not species and not np.array_equal(vp.species_key[1],
                                                                                              species):
            vp.mesh.point_data["species"] = species.astype(np.float32)
            vp.species_key = (species, species.copy())
        vp.snapshot = snap
        vp.speed_time = None
        if self.color_by == "speed":
            self._set_speed(vp)
        centre, sigma = centre_and_spread(pos)
        vp.stats = dict(centre=centre * CM, sigma=sigma * CM, time=float(snap.time), collisions=binary_collisions(snap),
                        n=n)
        if self.cull_hidden:
            self._share_points(vp)      # the whole puff until the next render culls it (its bounds at once)

    def _set_speed(self, vp: _Viewport) -> None:
        """The speed colours of a viewport's snapshot (computed only while colouring by speed)."""
        snap = vp.snapshot
        if snap is None or vp.speed_time == float(snap.time):
            return
        vel = np.asarray(snap.velocity, dtype=np.float64)
        n = vel.shape[0]
        species = np.asarray(getattr(snap, "species", np.zeros(n, np.int64)))
        # speed relative to the mean velocity of the particle's own species (a mixture's species drift apart)
        kinds = np.unique(species)
        if len(kinds) == 1:
            rel = np.linalg.norm(vel - vel.mean(axis=0), axis=1) * CM
        else:
            rel = np.empty(n)
            for k in kinds:
                sel = species == k
                rel[sel] = np.linalg.norm(vel[sel] - vel[sel].mean(axis=0), axis=1) * CM
        vp.mesh.point_data["speed"] = rel.astype(np.float32)
        vp.speed_time = float(snap.time)
        top = float(np.partition(rel, int(0.99 * (n - 1)))[int(0.99 * (n - 1))]) if n > 1 else float(rel.max())
        if top > self._speed_top:
            self._speed_top = self._nice_ceiling(top)

    def _update_camera(self) -> None:
        stats = [vp.stats for vp in self.views]
        centre = np.mean([s["centre"] for s in stats], axis=0)
        spread = [abs(s["centre"][1] - centre[1]) for s in stats]
        lateral = max(max(s["sigma"][0], s["sigma"][2]) * VIEW_SIGMAS for s in stats)
        vertical = max(s["sigma"][1] * VIEW_SIGMAS + d for s, d in zip(stats, spread))
        wanted = np.maximum([lateral, vertical], MIN_HALF_EXTENT)
        t = stats[0]["time"]
        if self._cam_half is None or self._cam_time is None or t <= self._cam_time:
            half = wanted
        else:
            dt = t - self._cam_time
            tau = np.where(wanted > self._cam_half, ZOOM_OUT_TIME, ZOOM_IN_TIME)
            a = 1.0 - np.exp(-dt / tau)
            half = np.exp(np.log(self._cam_half) + a * (np.log(wanted) - np.log(self._cam_half)))
        self._cam_half, self._cam_time = half, t
        self._centre = centre
        lat, ver = half
        # the stations' squares and the axes box follow the puff laterally
        for vp in self.views:
            for y, fill, edge, label in vp.stations:
                side = 2.6 * lat
                for a in (fill, edge):
                    a.SetScale(side, 1.0, side)
                    a.SetPosition(centre[0], 0.0, centre[2])
                label.SetPosition(centre[0] + 0.62 * side, y, centre[2] + 0.62 * side)
            if vp.axes is not None:
                vp.axes.update(centre, lat, ver)
        if not self.follow:
            return
        w, h = self.size
        aspect = (w / len(self.views)) / h
        # the box seen from (azimuth, elevation): its projected half-width and half-height
        az, el = math.radians(self.azimuth), math.radians(self.elevation)
        proj_w = lat * (abs(math.cos(az)) + abs(math.sin(az)))
        proj_h = ver * math.cos(el) + lat * (abs(math.cos(az)) + abs(math.sin(az))) * abs(math.sin(el))
        need = max(proj_h, proj_w / aspect) * 1.28 / max(self.zoom, 1e-6)     # room for the text above and below
        dist = need / math.tan(math.radians(VIEW_ANGLE / 2)) + lat
        direction = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        cam = self.views[0].renderer.GetActiveCamera()
        cam.SetViewAngle(VIEW_ANGLE)
        cam.SetFocalPoint(*centre)
        cam.SetPosition(*(centre + dist * direction))
        cam.SetViewUp(0.0, 1.0, 0.0)
        reach = 4.0 * max(lat, ver)
        for vp in self.views:
            vp.renderer.ResetCameraClippingRange(centre[0] - reach, centre[0] + reach, centre[1] - reach,
                                                 centre[1] + reach, centre[2] - reach, centre[2] + reach)

    def _update_overlay(self, vp: _Viewport) -> None:
        s = vp.stats
        y_over_m = s["centre"][1] / CM / self.grid_mesh
        parts = [f"t = {s['time'] * 1e3:5.1f} ms", f"y/M = {y_over_m:5.1f}", f"collisions: {s['collisions']:,}"]
        vp.texts["info"].SetInput("    ".join(parts))
        count = f"{s['n']:,} particles"
        vp.texts["label"].SetInput(f"{vp.label}  ·  {count}" if vp.label else count)
        if vp.gauge_marker is not None:
            pts, marker = vp.gauge_marker_points
            moved = marker.copy()
            moved[:, 1] += self._gauge_y(y_over_m)
            for i, p in enumerate(moved):
                pts.SetPoint(i, *p)
            pts.Modified()
            vp.gauge_marker.SetVisibility(True)

    # ------------------------------------------------------------------ camera controls for the app
    def set_camera(self, azimuth: float | None = None, elevation: float | None = None, zoom: float | None = None,
                   follow: bool | None = None) -> None:
        """Orbit (degrees) and zoom while following; the next update or :meth:`render` applies them."""
        if azimuth is not None:
            self.azimuth = float(azimuth)
        if elevation is not None:
            self.elevation = float(max(-89.0, min(89.0, elevation)))
        if zoom is not None:
            if not zoom > 0:
                raise ValueError(f"zoom must be > 0, got {zoom!r}")
            self.zoom = float(zoom)
        if follow is not None:
            self.follow = bool(follow)
        if self.views[0].snapshot is not None:
            self._update_camera()

    def reset_camera(self) -> None:
        """Forget the smoothed framing: the next update frames the puff at once (after a reset of the run)."""
        self._cam_half = None
        self._cam_time = None

    # ------------------------------------------------------------------ output
    def render(self) -> None:
        """Render the window now (the camera as :meth:`update` left it, or as the caller set it)."""
        if self.cull_hidden:
            for vp in self.views:
                self._draw_visible(vp)
        if not self._rendered_once:
            # pyvista renders nothing before its first "show"/screenshot; this one keeps our camera (is_set)
            for vp in self.views:
                vp.renderer.camera.is_set = True
            self.plotter.screenshot(return_img=False)
            # the points in single precision relative to the puff, wherever it is (VTK's own choice left a puff
            # 4.3 m up and 0.5 mm wide unshifted, at positions rounded to a third of a pixel); the mapper that
            # draws them exists from the first render on, and the render below uses it
            for vp in self.views:
                inner = vp.actor.GetMapper().GetPolyDataMapper()
                if inner is not None:
                    inner.SetVBOShiftScaleMethod(inner.ALWAYS_AUTO_SHIFT_SCALE)
                    vp.mesh.GetPoints().GetData().Modified()     # its buffers are built again, shifted
            self._rendered_once = True
        self.plotter.render()

    def _draw_visible(self, vp: _Viewport) -> None:
        """Make ``vp.drawn`` draw the particles of ``vp.mesh`` that can show a pixel under the current camera: it
        shares the mesh's points and colour arrays (no copy, and the single-precision shift of the whole puff), and
        its vertices are those particles with the puff's extremes on each axis, so that its bounds, which VTK's
        camera and clipping-range resets read from the points its vertices use, are the whole puff's."""
        ren = vp.renderer
        cam = ren.GetActiveCamera()
        m = cam.GetCompositeProjectionTransformMatrix(ren.GetTiledAspectRatio(), -1, 1)
        matrix = np.array([[m.GetElement(r, c) for c in range(4)] for r in range(4)])
        keep = vp.occlusion.visible(vp.mesh.points, matrix, ren.GetSize(), self.point_size)
        self._share_points(vp, keep)

    def _share_points(self, vp: _Viewport, vertices=None) -> None:
        """``vp.drawn`` takes the mesh's points and colour arrays (shared, not copied), drawing ``vertices`` (indices;
        None: every particle)."""
        drawn = vp.drawn
        drawn.SetPoints(vp.mesh.GetPoints())
        drawn.GetPointData().ShallowCopy(vp.mesh.GetPointData())
        if vertices is None:
            vertices = np.arange(vp.mesh.n_points, dtype=np.int64)
        drawn.verts = self._pv.CellArray.from_regular_cells(vertices.reshape(-1, 1))

    def screenshot(self) -> np.ndarray:
        """Render and read back the window: (height, width, 3) uint8 RGB."""
        self.render()
        return self.read()

    def read(self) -> np.ndarray:
        """Read back what the last :meth:`render` drew: (height, width, 3) uint8 RGB."""
        return np.ascontiguousarray(np.asarray(self.plotter.image)[..., :3])

    def encode(self, fmt: str = "PNG", quality: int = 85) -> bytes:
        """The current frame as image bytes ("PNG" or "JPEG"), e.g. for ``pn.pane.PNG``/``pn.pane.JPG``."""
        from PIL import Image
        buf = io.BytesIO()
        kwargs = {"quality": int(quality)} if fmt.upper() in ("JPEG", "JPG") else {}
        Image.fromarray(self.screenshot()).save(buf, "JPEG" if fmt.upper() == "JPG" else fmt.upper(), **kwargs)
        return buf.getvalue()

    def project(self, points_m, viewport: int = 0) -> np.ndarray:
        """Pixel coordinates (column, row from the top) of points given in m, as the last render drew them."""
        ren = self.views[viewport].renderer
        out = []
        h = self.plotter.window_size[1]
        for p in np.asarray(points_m, float) * CM:
            ren.SetWorldPoint(*p, 1.0)
            ren.WorldToDisplay()
            x, y, _ = ren.GetDisplayPoint()
            out.append((x, h - 1 - y))
        return np.array(out)

    def close(self) -> None:
        self.plotter.close()

    def __enter__(self) -> "PuffView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
