"""Figures of a sweep (``puffviz figures --sweep DIR``): ensemble means with 95 % confidence bands per point.

The functions take a :class:`puffviz.sweep.aggregate.SweepAggregate` (from ``aggregate`` there) and return a
``matplotlib.figure.Figure`` (Agg, no pyplot):

- :func:`fig_sweep_dispersion`: <X²>(t) (cm²) and <u_p²>(t) (cm²/s²) against t (ms);
- :func:`fig_sweep_r11`: R11 against the lag (ms) at each station;
- :func:`fig_sweep_collisions`: total binary collisions per run against the release's volume fraction, one line
  per combination of the other varied parameters, and the cumulative collisions against time.

Lines are the ensemble means, bands (and error bars) the 95 % Student-t confidence intervals of the means.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from ..analysis.figures import save_figure
from ..units import CM2, MS

SYMBOLS = {"volume_fraction": "α", "restitution": "e", "tangential_restitution": "β", "particles": "N",
           "duration": "t_end", "collisions": "collisions"}
NAMES = {"restitution": "normal restitution e", "tangential_restitution": "tangential restitution β",
         "particles": "particles N", "duration": "run duration (s)"}
SPECIES_STYLES = ("-", "--", "-.", ":")


def axis_label(values: dict) -> str:
    """'α = 0.0089, e = 0.8, collisions on' from a point's varied values."""
    parts = []
    for key, v in values.items():
        if key == "scene":
            parts.append(str(v))
        elif key == "collisions":
            parts.append("collisions " + ("on" if v else "off"))
        else:
            text = f"{v:.4g}" if isinstance(v, float) else str(v)
            parts.append(f"{SYMBOLS.get(key, key)} = {text}")
    return ", ".join(parts)


def _colors(n: int) -> list:
    if n <= 20:
        cmap = colormaps["tab10" if n <= 10 else "tab20"]
        return [cmap(i) for i in range(n)]
    cmap = colormaps["viridis"]
    return [cmap(i / max(1, n - 1)) for i in range(n)]


def _with_runs(agg) -> list:
    return [p for p in agg.points if p.n_runs > 0]


def _runs_text(points) -> str:
    ns = sorted({p.n_runs for p in points})
    if not ns:
        return "no runs"
    return f"n = {ns[0]} runs per point" if len(ns) == 1 else f"n = {ns[0]}–{ns[-1]} runs per point"


def _label(p, agg) -> str:
    return axis_label(p.values) or agg.name


def _band(ax, x, ens, scale, color, linestyle, label):
    mean = ens.mean * scale
    ax.plot(x, mean, color=color, linestyle=linestyle, lw=1.4, label=label)
    ok = np.isfinite(ens.half_width)
    if ok.any():
        ax.fill_between(x, np.where(ok, ens.low * scale, np.nan), np.where(ok, ens.high * scale, np.nan),
                        color=color, alpha=0.25, lw=0)


def _legend(fig, axes, n_entries):
    handles, labels = axes[0].get_legend_handles_labels()
    if not handles:
        return
    if n_entries <= 6:
        axes[0].legend(handles, labels, fontsize=8, frameon=False, loc="best")
    else:
        fig.legend(handles, labels, fontsize=7, frameon=False, loc="outside right upper")


def fig_sweep_dispersion(agg, title: str | None = None) -> Figure:
    """<X²>(t) and <u_p²>(t) per point: mean (line) and 95 % confidence band."""
    points = _with_runs(agg)
    fig = Figure(figsize=(12.5, 5.0), layout="constrained")
    ax_x, ax_u = fig.subplots(1, 2)
    colors = _colors(len(points))
    entries = 0
    for p, c in zip(points, colors):
        species = p.species or ["particles"]
        for s, name in enumerate(species):
            ls = SPECIES_STYLES[s % len(SPECIES_STYLES)]
            label = _label(p, agg) + (f" ({name})" if len(species) > 1 else "")
            t = p.time * MS
            _band(ax_x, t, _species(p.stats["lateral_dispersion"], s), CM2, c, ls, label)
            _band(ax_u, t, _species(p.stats["lateral_velocity_variance"], s), CM2, c, ls, label)
            entries += 1
    ax_x.set_xlabel("t (ms)")
    ax_x.set_ylabel(r"lateral dispersion $\langle X^2 \rangle$ (cm$^2$)")
    ax_u.set_xlabel("t (ms)")
    ax_u.set_ylabel(r"lateral velocity variance $\langle u_p^2 \rangle$ (cm$^2$/s$^2$)")
    ax_x.set_title("(a) lateral dispersion", fontsize=10)
    ax_u.set_title("(b) lateral velocity variance", fontsize=10)
    for ax in (ax_x, ax_u):
        ax.grid(True, alpha=0.3)
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
    _legend(fig, [ax_x, ax_u], entries)
    fig.suptitle(title or f"{agg.title}\n<X²> and <u_p²>: ensemble means, bands 95 % confidence intervals of the "
                 f"mean (Student t, {_runs_text(points)})", fontsize=11)
    return fig


def fig_sweep_r11(agg, title: str | None = None) -> Figure:
    """R11(Δt) at each station per point: mean (line) and 95 % confidence band."""
    points = _with_runs(agg)
    stations = points[0].stations if points else np.zeros(0)
    n_st = max(1, len(stations))
    fig = Figure(figsize=(4.6 * n_st + 1.0, 4.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, n_st, sharey=True))
    colors = _colors(len(points))
    entries = 0
    for k, ax in enumerate(axes):
        reached = False
        for p, c in zip(points, colors):
            if k >= len(p.stations):
                continue
            species = p.species or ["particles"]
            for s, name in enumerate(species):
                ens = _species(p.stats["r11"], s)
                sub = type(ens)(mean=ens.mean[k], std=ens.std[k], half_width=ens.half_width[k], n=ens.n[k])
                reached |= bool(np.isfinite(sub.mean).any())
                label = _label(p, agg) + (f" ({name})" if len(species) > 1 else "")
                _band(ax, p.lag * MS, sub, 1.0, c, SPECIES_STYLES[s % len(SPECIES_STYLES)], label)
                entries += k == 0
        y = stations[k] if k < len(stations) else float("nan")
        ax.set_title(f"y/M = {y:g}" + ("" if reached else " (not reached)"), fontsize=10)
        ax.set_xlabel("lag Δt (ms)")
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.grid(True, alpha=0.3)
        lag_max = max((float(p.lag[-1]) for p in points if len(p.lag)), default=0.0) * MS
        ax.set_xlim(0, lag_max if lag_max > 0 else None)
        if not reached:
            ax.text(0.5, 0.5, "the puff's mean height does not reach\nthis station before the runs end",
                    ha="center", va="center", transform=ax.transAxes, fontsize=9, color="0.4")
    axes[0].set_ylabel(r"$R_{11}(\Delta t)$")
    _legend(fig, list(axes), entries)
    fig.suptitle(title or f"{agg.title}\nR11 at the stations: ensemble means, bands 95 % confidence intervals of "
                 f"the mean (Student t, {_runs_text(points)})", fontsize=11)
    return fig


def _collision_x(agg, points):
    """The x axis of the collision totals: the volume fraction, unless it is the same in every point and another
    numeric parameter varies (then that one). Returns (key, label)."""
    if len({p.info["volume_fraction"] for p in points}) > 1:
        return "volume_fraction", r"solids volume fraction $\alpha$ of the release"
    for key, values in agg.axes:
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if key != "volume_fraction" and numeric and len(values) > 1:
            return key, NAMES.get(key, key)
    return "volume_fraction", r"solids volume fraction $\alpha$ of the release"


def fig_sweep_collisions(agg, title: str | None = None) -> Figure:
    """(a) total binary collisions per run (mean, 95 % CI error bars) against the release's volume fraction, one
    line per combination of the other varied parameters (against another varied number when every point has the
    same volume fraction); (b) cumulative collisions against time per point (bands)."""
    points = [p for p in _with_runs(agg) if p.info.get("collisions", True)]
    off = len(_with_runs(agg)) - len(points)
    fig = Figure(figsize=(13.5, 5.4), layout="constrained")
    ax_a, ax_t = fig.subplots(1, 2)
    key, xlabel = _collision_x(agg, points)
    x_of = (lambda p: p.info["volume_fraction"]) if key == "volume_fraction" else (lambda p: p.values[key])
    groups = {}
    for p in points:
        rest = {k: v for k, v in p.values.items() if k != key}
        groups.setdefault(axis_label(rest), []).append(p)
    colors = _colors(len(groups))
    markers = "osD^vP*Xh<>p"
    for k, ((name, members), c) in enumerate(zip(groups.items(), colors)):
        members = sorted(members, key=x_of)
        x = np.array([x_of(p) for p in members], float)
        mean = np.array([float(p.stats["collisions_total"].mean) for p in members])
        half = np.array([float(p.stats["collisions_total"].half_width) for p in members])
        ax_a.errorbar(x, mean, yerr=np.where(np.isfinite(half), half, 0.0), color=c, marker=markers[k % len(markers)],
                      ms=5, capsize=4, lw=1.4, label=name or agg.name)
    ax_a.set_xlabel(xlabel)
    ax_a.set_ylabel("binary collisions per run (mean, 95 % CI)")
    against = "the volume fraction" if key == "volume_fraction" else SYMBOLS.get(key, key)
    same = ""
    if key != "volume_fraction" and points:
        same = f" (α = {points[0].info['volume_fraction']:.4g} in every point)"
    ax_a.set_title(f"(a) total binary collisions against {against}{same}", fontsize=10)
    ax_a.set_ylim(bottom=0)
    if groups and (len(groups) > 1 or next(iter(groups))):
        if len(groups) <= 6:
            ax_a.legend(fontsize=8, frameon=False, loc="lower right")
        else:
            ax_a.legend(fontsize=7, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    point_colors = _colors(len(points))
    for p, c in zip(points, point_colors):
        _band(ax_t, p.time * MS, p.stats["collisions"], 1.0, c, "-", _label(p, agg))
    ax_t.set_xlabel("t (ms)")
    ax_t.set_ylabel("binary collisions so far (mean, 95 % CI)")
    ax_t.set_title("(b) cumulative collisions", fontsize=10)
    ax_t.set_xlim(left=0)
    ax_t.set_ylim(bottom=0)
    if len(points) <= 6 and points:
        ax_t.legend(fontsize=8, frameon=False, loc="lower right")
    elif points:
        fig.legend(*ax_t.get_legend_handles_labels(), fontsize=7, frameon=False, loc="outside right upper")
    for ax in (ax_a, ax_t):
        ax.grid(True, alpha=0.3)
    if not points:
        for ax in (ax_a, ax_t):
            ax.text(0.5, 0.5, "collisions are off in every point", ha="center", va="center", transform=ax.transAxes)
    note = f"; {off} point(s) with collisions off left out" if off else ""
    fig.suptitle(title or f"{agg.title}\nbinary collisions: ensemble means, 95 % confidence intervals of the mean "
                 f"(Student t, {_runs_text(points)}{note})", fontsize=11)
    return fig


def _species(ens, s):
    """The Ensemble of one species (last axis) of a per-species quantity."""
    return type(ens)(mean=ens.mean[..., s], std=ens.std[..., s], half_width=ens.half_width[..., s],
                     n=ens.n[..., s])


def write_sweep_figures(agg, out) -> list:
    """Draw the three figures of ``agg`` into the folder ``out``; returns their paths."""
    out = Path(out)
    return [save_figure(fig_sweep_dispersion(agg), out / "sweep-dispersion.png"),
            save_figure(fig_sweep_r11(agg), out / "sweep-r11.png"),
            save_figure(fig_sweep_collisions(agg), out / "sweep-collisions.png")]
