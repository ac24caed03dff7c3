"""The app's three linked Bokeh plots: <X²>(t), <u_p²>(t) and R11(Δt) at the stations.

One :class:`Plots` per run layout (puffs x species x stations). :meth:`Plots.update` takes a worker Frame: the new
statistics rows are streamed, the R11 curves and the reference curves replaced, so the plots always show the state
of the picture that came with them. Colours are the project's (:mod:`puffviz.palette`): one per species, one per
station, dashed lines for the run without collisions in compare mode.
"""

from __future__ import annotations

import numpy as np

from ..analysis.reference import REFERENCE_SPECIES
from ..palette import REFERENCE_COLOR, RUN_DASH, species_color, station_color
from ..units import CM, CM2, MS


class Plots:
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
                color = species_color(self.species[s], s)
                self.fig_x2.line("t", f"x2_{r}_{s}", source=self.ts, color=color, line_dash=dash, line_width=2,
                                 legend_label=label(r, s))
                self.fig_up2.line("t", f"up2_{r}_{s}", source=self.ts, color=color, line_dash=dash,
                                  line_width=2, legend_label=label(r, s))
        if with_reference:
            origin = "" if reference_origin is None else f", counted from y/M = {reference_origin:.3g}"
            self.fig_x2.scatter("t", "x2", source=self.sl, marker="circle", size=7, fill_color="white",
                                line_color=REFERENCE_COLOR, line_width=1.5,
                                legend_label="Snyder & Lumley (1971)" + origin)
            if reference_origin is not None:
                for r in range(n_r):
                    self.fig_x2.line("t", "x2", source=self.origin[r], color=species_color(REFERENCE_SPECIES),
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
                                  color=station_color(st), legend_label=lab)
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

    def reset(self) -> None:
        """Empty every curve for a new run of the same layout (the figures and sources stay in the page)."""
        self.ts.data = {k: [] for k in self.ts.data}
        self.r11.data = {k: [] for k in self.r11.data}
        for src in self.origin:
            src.data = {"t": [], "x2": []}
        self.sl.data = {"t": [], "x2": []}
        self.n_rows = 0
        self.reference = None

    def update(self, frame, sl_points) -> None:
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


class GasPlots:
    """The gas lesson's two Bokeh figures: the speed histogram against Maxwell-Boltzmann at the measured
    temperature, and the measured collision rate against Enskog's over time (one line pair per puff)."""

    def __init__(self, labels):
        from bokeh.models import ColumnDataSource
        from bokeh.plotting import figure

        self.labels = list(labels)
        common = dict(height=300, sizing_mode="stretch_width", toolbar_location="right",
                      tools="pan,box_zoom,wheel_zoom,reset,save")
        self.hist = [ColumnDataSource({"left": [], "right": [], "top": []}, name=f"puff-speed-hist-{r}")
                     for r in range(len(self.labels))]
        self.curve = [ColumnDataSource({"v": [], "pdf": []}, name=f"puff-maxwell-{r}")
                      for r in range(len(self.labels))]
        self.rate = ColumnDataSource({"t": [], **{f"measured_{r}": [] for r in range(len(self.labels))},
                                      **{f"enskog_{r}": [] for r in range(len(self.labels))}}, name="puff-gas-rate")
        self.fig_speed = figure(title="Speeds |v − <v>| against Maxwell–Boltzmann at the measured temperature",
                                x_axis_label="speed (cm/s)", y_axis_label="probability density (s/cm)", **common)
        self.fig_rate = figure(title="Collisions per particle per second: measured and Enskog's",
                               x_axis_label="t (ms)", y_axis_label="collisions / (particle s)", **common)
        several = len(self.labels) > 1
        for r, lab in enumerate(self.labels):
            color = station_color(r)
            suffix = f", {lab}" if several else ""
            self.fig_speed.quad(left="left", right="right", top="top", bottom=0.0, source=self.hist[r],
                                fill_color=color, fill_alpha=0.35, line_color=color, legend_label=f"simulation{suffix}")
            self.fig_speed.line("v", "pdf", source=self.curve[r], color=REFERENCE_COLOR, line_width=2,
                                line_dash=RUN_DASH.get(lab, "solid") if several else "solid",
                                legend_label=f"Maxwell–Boltzmann{suffix}")
            self.fig_rate.line("t", f"measured_{r}", source=self.rate, color=color, line_width=2,
                               legend_label=f"measured{suffix}")
            self.fig_rate.line("t", f"enskog_{r}", source=self.rate, color=REFERENCE_COLOR, line_width=2,
                               line_dash="dashed", legend_label=f"Enskog (Carnahan–Starling g(σ)){suffix}")
        for fig in (self.fig_speed, self.fig_rate):
            fig.title.text_font_size = "11pt"
            fig.min_border_left = 50
            fig.legend.location = "top_right"
            fig.legend.label_text_font_size = "9pt"
            fig.legend.background_fill_alpha = 0.75
            fig.legend.click_policy = "hide"
        self.fig_rate.legend.location = "bottom_right"
        self.figures = [self.fig_speed, self.fig_rate]
        self.n_rows = 0          # (the interface of Plots)

    def reset(self) -> None:
        """Empty every curve for a new run of the same layout."""
        for src in self.hist:
            src.data = {"left": [], "right": [], "top": []}
        for src in self.curve:
            src.data = {"v": [], "pdf": []}
        self.rate.data = {k: [] for k in self.rate.data}

    def update(self, frame, sl_points=None) -> None:
        """The histogram and curve of this frame (replaced), and one more point of each rate (streamed)."""
        row = {"t": [frame.time * MS]}
        ok = False
        for r, g in enumerate(frame.gas):
            edges = np.asarray(g["edges"]) * CM
            self.hist[r].data = {"left": edges[:-1], "right": edges[1:], "top": np.asarray(g["density"]) / CM}
            self.curve[r].data = {"v": np.asarray(g["v"]) * CM, "pdf": np.asarray(g["pdf"]) / CM}
            row[f"measured_{r}"] = [float(g["measured_rate"])]
            row[f"enskog_{r}"] = [float(g["enskog_rate"])]
            ok = ok or np.isfinite(g["measured_rate"])
        if ok:
            self.rate.stream(row, rollover=5000)
