"""The paper's figures (Avila & Rodríguez-Meza 2004) from loaded run statistics, with matplotlib (Agg, no pyplot).

The functions take :class:`puffviz.analysis.results.RunResults` (from ``load_results`` or ``from_simulation``
there), never engine internals, and return a ``matplotlib.figure.Figure``; save it
with :func:`save_figure`. Styles follow the paper: Copper dotted line and (x), Glass dashed and (o), Corn pollen
dash-dot and (+), Hollow glass solid and (*). A first results set is drawn as lines; an optional second set
(``compare``, e.g. the same scenes with collisions) as symbols, which gives the paper's Fig. 2 from the same
function as Fig. 1, and Figs. 3-4 from :func:`fig_r11`.

Units on the axes: t in ms, <X²> in cm², <u_p²> in cm²/s².
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ..files import atomic_path
from ..palette import REFERENCE_COLOR, paper_style
from ..units import CM2, MS
from .reference import ReferencePoints

# paper's order in the captions: heaviest first
PAPER_ORDER = ["copper", "glass", "corn pollen", "hollow glass"]


def style_for(name: str, k: int = 0) -> dict:
    """Colour, line style and marker of a species (the paper's for its four particles; puffviz.palette)."""
    return paper_style(name, k)


@dataclasses.dataclass(frozen=True)
class OriginCurve:
    """A model <X²> counted the way the reference points count it: from each particle's position at ``t0``.

    t0: s since release (when the puff passes ``origin_y_over_m``); tau (s) since t0; x2 (m²) at t0 + tau.
    species: the species name it belongs to (for its colour).
    """
    t0: float
    tau: np.ndarray
    x2: np.ndarray
    origin_y_over_m: float
    species: str = "hollow glass"


def passage_time(results, y_over_m: float, species: int = 0) -> float:
    """Time (s) at which the mean height of ``species`` reaches y/M (linear interpolation), NaN if never."""
    st = results.statistics
    h = st.mean_height[:, species] / results.grid_mesh
    if len(h) == 0 or h[-1] < y_over_m:
        return math.nan
    if h[0] >= y_over_m:
        return float(st.time[0])
    k = int(np.argmax(h >= y_over_m))
    return float(np.interp(y_over_m, h[k - 1:k + 1], st.time[k - 1:k + 1]))


def _place_points(points: ReferencePoints, runs) -> tuple:
    """(t (s) on the figure's time-since-release axis, caption text)."""
    if points.origin_y_over_m is None:
        return points.t, (f"S&L points plotted against time since release: their time origin is not recorded with "
                          f"the data, and {points.origin_note}.")
    # the hollow-glass run (or the first one) sets when the puff passes the origin station
    ref = None
    for results, s in runs:
        if results.species_names[s].lower() == "hollow glass":
            ref = (results, s)
            break
    if ref is None and runs:
        ref = runs[0]
    release = float(ref[0].statistics.mean_height[0, ref[1]] / ref[0].grid_mesh) if ref else math.nan
    if ref is None or not points.origin_y_over_m > release:
        return points.t, (f"S&L points plotted against time since release (time origin y/M = "
                          f"{points.origin_y_over_m:g}, {points.origin_note}).")
    t0 = passage_time(ref[0], points.origin_y_over_m, ref[1])
    return points.t + t0, (f"S&L points shifted by {t0 * MS:.0f} ms, when the {ref[0].species_names[ref[1]]} puff "
                           f"passes their time origin y/M = {points.origin_y_over_m:.3g} ({points.origin_note}); "
                           f"they count displacement from there.")


# ---------------------------------------------------------------------- figures
def _runs(results_by_scene) -> list:
    """[(RunResults, species index, label)] in the paper's order (heaviest first), then the rest."""
    items = list(results_by_scene.items()) if isinstance(results_by_scene, dict) else \
        [(r.scene, r) for r in results_by_scene]
    runs = [(r, s) for _, r in items for s in range(len(r.species_names))]
    names = [r.species_names[s].lower() for r, s in runs]

    def order(k):
        return (PAPER_ORDER.index(names[k]) if names[k] in PAPER_ORDER else len(PAPER_ORDER), k)

    repeated = {n for n in names if names.count(n) > 1}
    out = []
    for k in sorted(range(len(runs)), key=order):
        r, s = runs[k]
        label = r.species_names[s]
        label = label[:1].upper() + label[1:]
        if names[k] in repeated:
            label = f"{label} ({r.scene})"
        out.append((r, s, label))
    return out


def _symbols(ax, t, y, style, n_marks=25, label=None):
    """Every few samples as the paper's symbol (the with-collisions convention)."""
    step = max(1, len(t) // n_marks)
    ax.plot(t[::step], y[::step], linestyle="none", marker=style["marker"], color=style["color"],
            markersize=5, markerfacecolor="none", label=label)


def fig_dispersion(results_by_scene, sl_points: ReferencePoints | None = None, compare=None,
                   title: str | None = None, caption: str | None = None, yscale: str = "linear",
                   from_origin: OriginCurve | None = None) -> Figure:
    """Paper Fig. 1 (lines; ``compare`` None) or Fig. 2 (``compare``: a second results set, drawn as symbols).

    results_by_scene: {scene name: RunResults} (or a list of RunResults); every species of every run is drawn.
    (a) <X²> (cm²) against t (ms), with the S&L points when given; (b) <u_p²> (cm²/s²) against t (ms).
    The caption (below the axes) says what the lines and symbols are and which time origin the points use; it is
    also kept as ``fig.puffviz_caption``. ``yscale="log"`` makes the light and heavy particles readable together
    (their <X²> differ by orders of magnitude); the t = 0 samples (zero) are then left out.
    ``from_origin``: the model's <X²> counted from the points' time origin (thin line with dots), which is what the
    points measure when their origin is a station after the release; the run's own lines count from the release.
    """
    if yscale not in ("linear", "log"):
        raise ValueError(f"fig_dispersion: yscale must be 'linear' or 'log', got {yscale!r}")
    runs = _runs(results_by_scene)
    if not runs:
        raise ValueError("fig_dispersion: no results to plot")
    n_keys = len(runs) + (sl_points is not None) + (from_origin is not None)
    key_height = 0.3 * math.ceil(n_keys / 3) + 0.5  # inches: legend rows (3 a row) and up to 3 caption lines
    fig = Figure(figsize=(11, 4.6 + key_height), layout="constrained")
    # a bottom row for the legend and the caption: below the panels they never hide a curve
    grid = fig.add_gridspec(2, 2, height_ratios=[3.6, key_height])
    ax_x, ax_u = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
    ax_key = fig.add_subplot(grid[1, :])
    ax_key.set_axis_off()
    for k, (r, s, label) in enumerate(runs):
        st = r.statistics
        style = style_for(r.species_names[s], k)
        line = dict(color=style["color"], linestyle=style["linestyle"], linewidth=1.8)
        ax_x.plot(st.time * MS, st.lateral_dispersion[:, s] * CM2, label=label, **line)
        ax_u.plot(st.time * MS, st.lateral_velocity_variance[:, s] * CM2, label=label, **line)
    notes = []
    if compare is not None:
        for k, (r, s, label) in enumerate(_runs(compare)):
            st = r.statistics
            style = style_for(r.species_names[s], k)
            _symbols(ax_x, st.time * MS, st.lateral_dispersion[:, s] * CM2, style)
            _symbols(ax_u, st.time * MS, st.lateral_velocity_variance[:, s] * CM2, style)
        notes.append(f"Lines: {_describe(runs)}; symbols: {_describe(_runs(compare))}.")
    else:
        notes.append(f"Lines: {_describe(runs)}.")
    if sl_points is not None:
        t_pts, note = _place_points(sl_points, [(r, s) for r, s, _ in runs])
        ax_x.plot(t_pts * MS, sl_points.x2 * CM2, linestyle="none", marker="*", markersize=9, color=REFERENCE_COLOR,
                  label=sl_points.label)
        notes.append(note)
    if from_origin is not None:
        style = style_for(from_origin.species)
        name = from_origin.species[:1].upper() + from_origin.species[1:]
        ax_x.plot((from_origin.t0 + from_origin.tau) * MS, from_origin.x2 * CM2, color=style["color"],
                  linestyle="-", linewidth=0.9, marker=".", markersize=4,
                  label=f"{name}, counted from y/M = {from_origin.origin_y_over_m:.3g}")
        notes.append(f"The thin line with dots is the model's {from_origin.species} counted the same way, from each "
                     f"particle's position at t = {from_origin.t0 * MS:.0f} ms; the other lines count from the "
                     f"release.")
    ax_x.set(xlabel="t (ms)", ylabel=r"$\langle X^2 \rangle$ (cm$^2$)", title=r"(a) lateral dispersion")
    ax_u.set(xlabel="t (ms)", ylabel=r"$\langle u_p^2 \rangle$ (cm$^2$/s$^2$)",
             title=r"(b) lateral velocity variance")
    for ax in (ax_x, ax_u):
        ax.set_xlim(left=0)
        if yscale == "log":
            # four decades below the largest value: the first instants after release (X² ~ t⁴) would squash the rest
            top = max((np.nanmax(line.get_ydata()) for line in ax.get_lines() if len(line.get_ydata())), default=1.0)
            ax.set_yscale("log", nonpositive="mask")
            ax.set_ylim(bottom=top * 1e-4, top=top * 2.0)
        else:
            ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
    handles, labels = ax_x.get_legend_handles_labels()
    if compare is not None:  # each species' line with its symbol (the with/without convention of Fig. 2)
        handles = [Line2D([], [], color=h.get_color(), linestyle=h.get_linestyle(), linewidth=h.get_linewidth(),
                          marker=style_for(r.species_names[s], k)["marker"], markerfacecolor="none")
                   for k, (h, (r, s, _)) in enumerate(zip(handles, runs))] + handles[len(runs):]
    ax_key.legend(handles, labels, loc="upper center", ncol=min(3, len(labels)), fontsize=9, frameon=False,
                  borderaxespad=0.0, columnspacing=2.5)
    if title:
        fig.suptitle(title)
    text = caption if caption is not None else " ".join(notes)
    if text:
        _caption(ax_key, text)
    fig.puffviz_caption = text
    return fig


def _caption(ax, text: str, fontsize: float = 8.5) -> None:
    """Text at the bottom of the (axis-less) axes ``ax``, wrapped to the figure's width."""
    chars = int(ax.figure.get_figwidth() * 72 / (0.52 * fontsize))  # ~half an em per character
    ax.text(0.5, 0.0, "\n".join(textwrap.wrap(text, chars)), transform=ax.transAxes, ha="center", va="bottom",
            fontsize=fontsize)


def _describe(runs) -> str:
    """'12,800 particles, seed 0, without collisions' (the common description of a results set)."""
    parts = set()
    for r, _, _ in runs:
        coll = "with collisions" if r.collisions_enabled else "without collisions"
        n = r.summary.get("particles")
        parts.add((f"{n:,} particles" if isinstance(n, int) else "?", coll))
    return "; ".join(f"{n}, {c}" for n, c in sorted(parts))


def fig_r11(results, compare=None, species=None, title: str | None = None, theory=None,
            theory_label: str = "closed form, without collisions") -> Figure:
    """Paper Figs. 3-4: R11 against lag (ms) at each station (one panel each, y/M = 41, 73, 171).

    results: one RunResults (lines); compare: the same scene another way, e.g. with collisions (symbols).
    species: a name or index to draw (default: every species of the run). Stations whose lag window has no data
    yet are labelled so. theory: one entry per station, (lag s, R11) or None, drawn as a thin solid black line
    (the paper's Fig. 4 analytic curve; e.g. :func:`puffviz.analysis.theory.r11_at_station`), labelled ``theory_label``.
    """
    st = results.statistics
    names = results.species_names
    if species is None:
        which = list(range(len(names)))
    else:
        which = [names.index(species) if isinstance(species, str) else int(species)]
    n_st = len(st.station_y_over_m)
    if n_st == 0:
        raise ValueError("fig_r11: the run has no stations")
    fig = Figure(figsize=(4.0 * n_st, 4.0), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, n_st, sharey=True))
    for i, ax in enumerate(axes):
        y = st.station_y_over_m[i]
        any_data = False
        for k, s in enumerate(which):
            style = style_for(names[s], k)
            r = st.r11[i, :, s]
            if np.any(np.isfinite(r)):
                any_data = True
            ax.plot(st.lag * MS, r, color=style["color"], linestyle=style["linestyle"], linewidth=1.8,
                    label=f"{names[s]}, {'with' if results.collisions_enabled else 'without'} collisions")
            if compare is not None:
                cs = compare.statistics
                c = compare.species_names.index(names[s]) if names[s] in compare.species_names else s
                _symbols(ax, cs.lag * MS, cs.r11[i, :, c], style,
                         label=f"{names[s]}, {'with' if compare.collisions_enabled else 'without'} collisions")
        if theory is not None and i < len(theory) and theory[i] is not None:
            t_lag, t_r11 = theory[i]
            ax.plot(np.asarray(t_lag) * MS, np.asarray(t_r11), color=REFERENCE_COLOR, linestyle="-", linewidth=1.1,
                    label=theory_label, zorder=1)
        if not any_data:
            ax.text(0.5, 0.5, "no data: station not reached", transform=ax.transAxes, ha="center", color="gray")
        t_s = st.station_time[i]
        when = f", t$_s$ = {t_s * MS:.0f} ms" if np.isfinite(t_s) else ""
        ax.set(xlabel=r"$\Delta t$ (ms)", title=f"y/M = {y:g}{when}")
        ax.axhline(0.0, color="gray", linewidth=0.6)
        ax.set_xlim(0, st.lag[-1] * MS if len(st.lag) else 1)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel(r"$R_{11}(\Delta t)$")
    axes[0].legend(loc="upper right", fontsize=8, frameon=False)
    total = results.summary.get("collisions_total")
    if title is None:
        title = f"{results.summary.get('title') or results.scene}: lateral velocity autocorrelation"
        if compare is not None and compare.collisions_enabled:
            title += f" (binary collisions: {compare.summary.get('collisions_total', 0):,})"
        elif results.collisions_enabled and total is not None:
            title += f" (binary collisions: {total:,})"
    fig.suptitle(title)
    return fig


def save_figure(fig: Figure, path, dpi: int = 150) -> Path:
    """Write ``fig`` (PNG, or by the suffix) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        # the constrained layout already fits everything (bbox "tight" would undo it)
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    return path
