"""The paper's results reproduced: ``puffviz figures --out DIR`` (Avila & Rodríguez-Meza 2004, Figs. 1-4).

:func:`reproduce` runs hollow glass, corn pollen, glass and copper without collisions, then again with collisions
(same seed, same release), and writes to ``out``:

- ``fig1.png``, ``fig1-log.png``, ``fig1.txt``: Fig. 1, without collisions, with the Snyder & Lumley points (and, when
  the flow calibration counts the points from a station after the release, the model counted the same way:
  ``hollow-glass-from-origin.csv``);
- ``fig2.png``, ``fig2-log.png``, ``fig2.txt``: Fig. 2, <X²> and <u_p²> without collisions (lines) and with (symbols);
- ``fig3.png``, ``fig4.png``: R11 of corn pollen and copper at y/M = 41, 73, 171, with the closed-form R11 without
  collisions for copper (``r11-theory-copper.csv`` holds it, with the T and tau it used);
- ``collisions.txt``, ``collisions.json``: total binary collisions beside the paper's 49,769 (corn pollen) and
  42,307 (copper), per particle, wall and CPU time of every run, the engine's counters;
- ``summary.md``: the tables of the results (collision totals; what collisions do to <X²>, <u_p²> and R11), the
  source of the README's summary;
- ``runs/SCENE/`` and ``runs/SCENE-collisions/``: every run's statistics (:mod:`puffviz.analysis.results`).

Without collisions only (``with_collisions=False``): Fig. 1 and ``r11-corn-pollen.png``, ``r11-copper.png``.

The release and the domain are the scenes' (:mod:`puffviz.scenes`), fixed before any comparison with the paper and
not tuned to it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..files import write_text
from ..progress import format_duration
from ..scenes import load_scene
from ..units import MS
from .figures import OriginCurve, fig_dispersion, fig_r11, passage_time, save_figure
from .reference import sl_points
from .results import save_results
from .run import dispersion_from, run_scene
from .theory import station_model

SCENES = ("hollow-glass", "corn-pollen", "glass", "copper")
PAPER_COLLISIONS = {"corn-pollen": 49769, "copper": 42307}  # total binary collisions, paper Figs. 3 and 4
PAPER_PARTICLES = 12800
PAPER_SOURCE = "Avila & Rodriguez-Meza (2004), Figs. 3 and 4"


@dataclasses.dataclass
class Reproduction:
    """What :func:`reproduce` made: the runs (RunResults by scene name), the files, the collision report."""
    without: dict
    with_collisions: dict
    paths: list
    report: dict | None
    caption: str


def configured(name: str, particles=None, seed=None, collisions: bool = False):
    """The scene ``name`` with the overrides (SceneError naming the field if one is refused)."""
    scene = load_scene(name)
    if particles is not None:
        scene = scene.with_changes(particles=particles)
    if seed is not None:
        scene = scene.with_changes(seed=seed)
    return scene.with_changes(collisions=collisions)


def reproduce(out, particles=None, seed=None, with_collisions: bool = True, log=None, stream=None) -> Reproduction:
    """Run the four scenes and write the figures and tables listed in the module docstring to the folder ``out``.

    ``log`` (default: stderr) gets one line per run; ``stream`` the progress bars.
    """
    out = Path(out)
    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    n_runs = len(SCENES) * (2 if with_collisions else 1)
    step = 0
    scenes, without, with_c = {}, {}, {}
    for collisions, runs in ((False, without), (True, with_c)):
        if collisions and not with_collisions:
            break
        for name in SCENES:
            step += 1
            scene = configured(name, particles, seed, collisions)
            scenes.setdefault(name, scene)
            what = "with" if collisions else "without"
            log(f"[{step}/{n_runs}] {name} {what} collisions ({scene.release.count:,} particles)")
            runs[name] = run_scene(scene, f"{name}, {'collisions' if collisions else 'no collisions'}",
                                   stream=stream)
            save_results(runs[name], out / "runs" / (f"{name}-collisions" if collisions else name))
            if collisions:
                log(f"    {runs[name].summary['collisions_total']:,} binary collisions")

    # ---- Fig. 1 (without collisions, with the Snyder & Lumley points)
    points = sl_points()
    from_origin = None
    hollow = without["hollow-glass"]
    if points.origin_y_over_m is not None and \
            points.origin_y_over_m > hollow.statistics.mean_height[0, 0] / hollow.grid_mesh:
        # the points count displacement from a later station: draw the model counted the same way next to them
        t0 = passage_time(hollow, points.origin_y_over_m)
        taus = np.linspace(0.0, 1.05 * float(points.t[-1]), 43)
        x2 = dispersion_from(scenes["hollow-glass"], t0, taus, label=f"hollow-glass from y/M "
                             f"{points.origin_y_over_m:.3g}", stream=stream)
        from_origin = OriginCurve(t0=t0, tau=taus, x2=x2, origin_y_over_m=points.origin_y_over_m)
        write_text(out / "hollow-glass-from-origin.csv",
                   f"# hollow glass <X²> counted from each particle's position at t0 = {t0!r} s (puff passes y/M = "
                   f"{points.origin_y_over_m!r}); tau = time since t0\ntau_s,X2_m2\n"
                   + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(taus, x2)))
    title = "Fig. 1: heavy particles without collisions"
    fig = fig_dispersion(without, sl_points=points, title=title, from_origin=from_origin)
    paths = [save_figure(fig, out / "fig1.png"),
             save_figure(fig_dispersion(without, sl_points=points, title=title + " (log scale)", yscale="log",
                                        from_origin=from_origin), out / "fig1-log.png"),
             write_text(out / "fig1.txt", fig.puffviz_caption + "\n")]

    # ---- the closed-form R11 without collisions, for copper
    copper = without["copper"]
    curves, models = theory_curves(scenes["copper"], copper.statistics.station_y_over_m, copper.statistics.lag, log)
    if models:
        paths.append(write_text(out / "r11-theory-copper.csv", theory_csv(models)))

    report = None
    if not with_collisions:
        for name in ("corn-pollen", "copper"):
            paths.append(save_figure(fig_r11(without[name], theory=curves if name == "copper" else None),
                                     out / f"r11-{name}.png"))
    else:
        title2 = "Fig. 2: without collisions (lines), with collisions (symbols)"
        fig2 = fig_dispersion(without, compare=with_c, title=title2)
        paths += [save_figure(fig2, out / "fig2.png"),
                  save_figure(fig_dispersion(without, compare=with_c, title=title2 + ", log scale", yscale="log"),
                              out / "fig2-log.png"),
                  write_text(out / "fig2.txt", fig2.puffviz_caption + "\n")]
        for fig_no, name, styles in (("3", "corn-pollen", "dash-dot line"), ("4", "copper", "dotted line")):
            n_coll = with_c[name].summary["collisions_total"]
            t = (f"Fig. {fig_no}: {name.replace('-', ' ')} R11, without collisions ({styles}), with collisions "
                 f"(symbols)" + (", closed form without collisions (solid)" if name == "copper" else "")
                 + f"\nbinary collisions: {n_coll:,} (paper: {PAPER_COLLISIONS[name]:,})")
            paths.append(save_figure(fig_r11(without[name], compare=with_c[name], title=t,
                                             theory=curves if name == "copper" else None), out / f"fig{fig_no}.png"))
        report = collision_report(scenes, without, with_c)
        paths += [write_text(out / "collisions.json", json.dumps(report, indent=2) + "\n"),
                  write_text(out / "collisions.txt", collision_text(report))]
    paths.append(write_text(out / "summary.md", summary_markdown(without, with_c, report)))
    return Reproduction(without=without, with_collisions=with_c, paths=paths, report=report,
                        caption=fig.puffviz_caption)


# ---------------------------------------------------------------------- the closed form
def theory_curves(scene, stations, lag, log=print):
    """Closed-form R11 without collisions at each station (:mod:`.theory`) and the models it used."""
    curves, models = [], []
    for y in stations:
        try:
            m = station_model(scene, float(y), lag=lag)
        except ValueError as err:
            log(f"note: no closed-form R11 at y/M = {y:g}: {err}")
            curves.append(None)
            continue
        curves.append((m.lag, m.r11))
        models.append(m)
    return curves, models


def theory_csv(models) -> str:
    lines = ["# closed-form R11 of the model without collisions (puffviz/analysis/theory.py), local stationary "
             "approximation at each station"]
    for m in models:
        lines.append(f"# y/M = {m.y_over_m:g}: T = {m.T!r} s (T_I = {m.T_I!r} s, t_cross = {m.t_cross!r} s), "
                     f"tau = {m.tau!r} s, slip = {m.slip!r} m/s, sigma^2 = {m.sigma2!r} m^2/s^2")
    lines.append("lag_s," + ",".join(f"R11_y{m.y_over_m:g}" for m in models))
    for k in range(len(models[0].lag)):
        lines.append(f"{float(models[0].lag[k])!r}," + ",".join(f"{float(m.r11[k])!r}" for m in models))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- collision totals
def collision_report(scenes, without, with_c) -> dict:
    """The totals beside the paper's, with what describes the runs (collisions.json)."""
    report = {"paper": {"source": PAPER_SOURCE, "particles": PAPER_PARTICLES,
                        "total_binary_collisions": dict(PAPER_COLLISIONS)}, "scenes": {}}
    for name, r in with_c.items():
        s, sp = r.summary, scenes[name].species[0]
        n, total = int(s["particles"]), int(s["collisions_total"])
        off = without.get(name)
        report["scenes"][name] = {
            "particles": n, "seed": int(s["seed"]), "total_binary_collisions": total,
            "collisions_per_particle": total / n, "paper_total": PAPER_COLLISIONS.get(name),
            "ratio_to_paper": total / PAPER_COLLISIONS[name] if name in PAPER_COLLISIONS else None,
            "comparable_with_paper": n == PAPER_PARTICLES and name in PAPER_COLLISIONS,
            "diameter_m": sp.diameter, "density_kg_m3": sp.density, "lateral_period_m": s["lateral_period_m"],
            "volume_fraction": scenes[name].release.volume_fraction, "simulated_s": s["end_time_s"],
            "wall_time_s": s["wall_time_s"], "cpu_time_s": s["cpu_time_s"],
            "wall_time_without_collisions_s": off.summary["wall_time_s"] if off else None,
            "cpu_time_without_collisions_s": off.summary["cpu_time_s"] if off else None,
            "engine_counters": s["engine_counters"],
        }
    return report


def _total_cells(e) -> dict:
    """One scene's collision report as text cells."""
    return {"collisions": f"{e['total_binary_collisions']:,}", "per_particle": f"{e['collisions_per_particle']:.2f}",
            "paper": f"{e['paper_total']:,}" if e["paper_total"] else "–",
            "ratio": f"{e['ratio_to_paper']:.2f}" if e["ratio_to_paper"] is not None else "–",
            "wall": format_duration(e["wall_time_s"]), "cpu": format_duration(e["cpu_time_s"])}


def collision_text(report) -> str:
    lines = [f"Total binary collisions (puffviz figures), beside the paper's ({PAPER_SOURCE}, "
             f"{PAPER_PARTICLES:,} particles)", ""]
    head = (f"{'scene':<14}{'particles':>10}{'collisions':>12}{'per particle':>14}{'paper':>9}{'ratio':>8}"
            f"{'wall':>13}{'CPU':>13}")
    lines += [head, "-" * len(head)]
    for name, e in report["scenes"].items():
        c = _total_cells(e)
        lines.append(f"{name:<14}{e['particles']:>10,}{c['collisions']:>12}{c['per_particle']:>14}{c['paper']:>9}"
                     f"{c['ratio']:>8}{c['wall']:>13}{c['cpu']:>13}")
    if any(not e["comparable_with_paper"] and e["paper_total"] for e in report["scenes"].values()):
        lines += ["", "note: the paper's totals are for 12,800 particles; these runs used fewer, so the totals are "
                  "not comparable (collisions grow faster than the particle count at the same volume fraction)."]
    lines += ["", "Release and domain as the scenes fix them (not tuned to the paper): 20 x 32 x 20 lattice, "
              "one-diameter gaps, lateral period from alpha = 0.0089 with the lattice height; wall and CPU times "
              "include the numba start-up of the first run."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- the summary tables
def _at(stats, t: float, column) -> float:
    return float(np.interp(t, stats.time, column)) if len(stats.time) and t <= stats.time[-1] else math.nan


def collision_effects(off, on, y_over_m: float = 171.0, t_variance: float = 0.1, t_mean_from: float = 0.05) -> dict:
    """Ratios with / without collisions of the first species of two runs of one scene:
    <X²> when each puff passes ``y_over_m``; <u_p²> at ``t_variance`` and its mean over t >= ``t_mean_from``; the R11
    integral time (the integral of R11 over the lags both runs reached, trapezoidal) at each station."""
    out = {}
    x2 = [_at(r.statistics, passage_time(r, y_over_m), r.statistics.lateral_dispersion[:, 0]) for r in (off, on)]
    out["x2_at_passage"] = x2[1] / x2[0]
    up = [_at(r.statistics, t_variance, r.statistics.lateral_velocity_variance[:, 0]) for r in (off, on)]
    out["up2_at"] = up[1] / up[0]
    means = [float(np.mean(r.statistics.lateral_velocity_variance[r.statistics.time >= t_mean_from, 0]))
             for r in (off, on)]
    out["up2_mean"] = means[1] / means[0]
    ratios = []
    for i in range(len(off.statistics.station_y_over_m)):
        # over the lags that both runs reached (a run may end a few samples before its last window is full)
        a, b = off.statistics.r11[i, :, 0], on.statistics.r11[i, :, 0]
        both = np.isfinite(a) & np.isfinite(b)
        k = len(both) if both.all() else int(np.argmin(both))      # the leading lags that both runs reached
        lag = off.statistics.lag[:k]
        ratios.append(float(np.trapezoid(b[:k], lag) / np.trapezoid(a[:k], lag)) if k > 1 else math.nan)
    out["r11_integral"] = ratios
    out["stations"] = [float(y) for y in off.statistics.station_y_over_m]
    return out


def summary_markdown(without, with_c, report) -> str:
    """The summary tables (markdown): collision totals beside the paper's, and what collisions do."""
    any_run = next(iter(without.values()))
    n, seed = any_run.summary["particles"], any_run.summary["seed"]
    lines = [f"`puffviz figures`: {n:,} particles per scene, seed {seed}.", ""]
    if report is None:
        lines.append("Runs without collisions only (`--no-collisions-only`): no collision totals.")
        return "\n".join(lines) + "\n"
    lines += ["| scene | binary collisions | per particle | paper | ratio | wall / CPU with collisions |",
              "|---|---|---|---|---|---|"]
    for name, e in report["scenes"].items():
        c = _total_cells(e)
        lines.append(f"| {name.replace('-', ' ')} | {c['collisions']} | {c['per_particle']} | {c['paper']} | "
                     f"{c['ratio']} | {c['wall']} / {c['cpu']} |")
    effects = {name: collision_effects(without[name], with_c[name]) for name in with_c if name in without}
    stations = " / ".join(f"{y:g}" for y in next(iter(effects.values()))["stations"]) if effects else ""
    lines += ["", "What collisions do (with / without, same seed):", "",
              f"| scene | `<X²>` when the puff passes y/M 171 | `<u_p²>` at {0.1 * MS:.0f} ms / mean over t ≥ "
              f"{0.05 * MS:.0f} ms | R11 integral time at y/M {stations} |", "|---|---|---|---|"]
    for name, e in effects.items():
        lines.append(f"| {name.replace('-', ' ')} | {e['x2_at_passage']:.2f} | {e['up2_at']:.2f} / "
                     f"{e['up2_mean']:.2f} | {' / '.join(f'{v:.2f}' for v in e['r11_integral'])} |")
    return "\n".join(lines) + "\n"
