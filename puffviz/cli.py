"""The ``puffviz`` command line: ``puffviz run | figures | calibrate | bench | movie | export | sweep``.

``main(argv)`` returns the exit status: 0 on success, 2 on bad input (a one-line message naming the flag, no
traceback). Subcommands living in other modules (``calibrate``, ``bench``) add themselves through
``register(subparsers)``; they may raise :class:`UsageError` for bad input and use the argument types below.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from . import bench, calibrate, movie, sweep
from .progress import Progress, format_duration

SIMULATED_CHUNK = 0.010  # s of simulated time between progress-bar updates
FIG1_SCENES = ("hollow-glass", "corn-pollen", "glass", "copper")


class UsageError(Exception):
    """Bad command-line input; the message (one line) names the flag. The command exits with status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message, and no SystemExit from deep inside
        raise UsageError(f"{self.prog}: error: {message}")


# ---------------------------------------------------------------------- argument types
def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def seed_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2**63 - 1, got {text!r}") from None
    if not 0 <= value < 2 ** 63:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2**63 - 1, got {text!r}")
    return value


def writable_dir(path, flag: str = "--out") -> Path:
    """Create ``path`` if needed and check that files can be written there; UsageError naming ``flag`` if not."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".puffviz-write-test-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        reason = err.strerror or str(err)
        raise UsageError(f"{flag}: cannot write to {str(out)!r}: {reason}") from None
    return out


# ---------------------------------------------------------------------- scenes
def _load_scene(name: str):
    from .scenes import SceneError, load_scene
    try:
        return load_scene(name)
    except SceneError as err:
        raise UsageError(f"--scene: {err}") from None


def _configure(scene, particles=None, seed=None, collisions=None):
    """The scene with the command-line overrides; ``collisions`` None follows the scene file."""
    from .scenes import SceneError
    wanted = scene.params.collisions if collisions is None else collisions
    for flag, key, value in (("--particles", "particles", particles), ("--seed", "seed", seed)):
        if value is not None:
            try:
                scene = scene.with_changes(**{key: value})
            except SceneError as err:
                raise UsageError(f"{flag}: {err}") from None
    try:
        return scene.with_changes(collisions=wanted)
    except SceneError as err:
        raise UsageError(f"--collisions: {err}") from None


def _advance_in_chunks(scene, label: str | None = None, stream=None):
    """Build ``scene`` and advance it to ``scene.end_time()`` in ~10 ms chunks behind a progress bar.

    Returns (Simulation, wall s, CPU s); both times include the build (and numba compilation when the cache is cold).
    """
    end = scene.end_time()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    with Progress(total=end, label=label or scene.name, stream=stream) as bar:
        sim = scene.build()
        n_chunks = max(1, math.ceil(end / SIMULATED_CHUNK - 1e-9))
        for i in range(1, n_chunks + 1):
            t = min(end, i * SIMULATED_CHUNK)
            sim.advance(t)
            bar.update(t)
    return sim, time.perf_counter() - wall0, time.process_time() - cpu0


def run_scene(scene, label: str | None = None, stream=None):
    """:func:`_advance_in_chunks`, as :class:`puffviz.results.RunResults` (wall time = build + advance)."""
    from .results import from_simulation
    sim, wall, _ = _advance_in_chunks(scene, label, stream)
    return from_simulation(sim, scene, wall_time=wall)


def dispersion_from(scene, t0: float, taus, label: str | None = None, stream=None):
    """<X²> (m²) counted from each particle's position at ``t0`` (s), at ``t0 + taus``: how the S&L points count.

    Mean over particles and both lateral components, as the engine's <X²>; ``scene`` is run again from the release
    (the same seed gives the same trajectories).
    """
    import numpy as np
    taus = np.asarray(taus, float)
    sim = scene.build()
    end = t0 + float(taus[-1])
    with Progress(total=end, label=label or f"{scene.name} from t = {t0 * 1e3:.0f} ms", stream=stream) as bar:
        for i in range(1, max(1, math.ceil(t0 / SIMULATED_CHUNK - 1e-9)) + 1):
            sim.advance(min(t0, i * SIMULATED_CHUNK))
            bar.update(sim.time)
        x0 = sim.snapshot().position[:, [0, 2]]
        x2 = np.empty(len(taus))
        for k, tau in enumerate(taus):
            sim.advance(t0 + tau)
            x2[k] = np.mean((sim.snapshot().position[:, [0, 2]] - x0) ** 2)
            bar.update(sim.time)
    return x2


# ---------------------------------------------------------------------- run
def _summary_lines(results) -> list:
    st = results.statistics
    s = results.summary
    coll = "on" if s["collisions_enabled"] else "off"
    lines = [f"{s['scene']}: {s['particles']:,} particles, seed {s['seed']}, collisions {coll}",
             f"  wall time {format_duration(s['wall_time_s'])}, {s['samples']:,} samples every "
             f"{s['sample_interval_s'] * 1e3:g} ms to t = {s['end_time_s'] * 1e3:.0f} ms"]
    passed = " / ".join("-" if t is None else f"{t * 1e3:.0f}" for t in s["station_time_s"])
    stations = " / ".join(f"{y:g}" for y in s["stations_y_over_m"])
    lines.append(f"  stations y/M {stations} passed at t = {passed} ms")
    for k, name in enumerate(results.species_names):
        x2 = st.lateral_dispersion[-1, k] * 1e4
        u2 = st.lateral_velocity_variance[-1, k] * 1e4
        lines.append(f"  {name}: final <X²> = {x2:.4g} cm², <u_p²> = {u2:.4g} cm²/s²")
    lines.append(f"  binary collisions: {s['collisions_total']:,}" + ("" if s["collisions_enabled"] else " (off)"))
    return lines


def cmd_run(args) -> int:
    from .figures import fig_dispersion, fig_r11, load_sl_points, save_figure
    from .results import RESULT_FILES, save_results
    scene = _configure(_load_scene(args.scene), args.particles, args.seed, args.collisions)
    out = writable_dir(args.out if args.out is not None else Path("out") / f"run-{scene.name}")
    results = run_scene(scene)
    save_results(results, out)
    points = load_sl_points() if "hollow glass" in [n.lower() for n in results.species_names] else None
    figs = [save_figure(fig_dispersion({scene.name: results}, sl_points=points, title=scene.title),
                        out / "dispersion.png"),
            save_figure(fig_r11(results), out / "r11.png")]
    print("\n".join(_summary_lines(results)))
    print(f"  wrote {out}/: {' '.join(RESULT_FILES + tuple(f.name for f in figs))}")
    return 0


# ---------------------------------------------------------------------- figures
PAPER_COLLISIONS = {"corn-pollen": 49769, "copper": 42307}  # total binary collisions, paper Figs. 3 and 4
PAPER_PARTICLES = 12800


def _run_for_figures(scene, label: str):
    """Like :func:`run_scene`, keeping the engine's event counters and the CPU time.

    Returns (RunResults, {"wall_time_s", "cpu_time_s", "counters", "lateral_period_m", "simulated_s"}).
    """
    from .results import from_simulation
    sim, wall, cpu = _advance_in_chunks(scene, label)
    info = {"wall_time_s": wall, "cpu_time_s": cpu, "counters": sim.counters,
            "lateral_period_m": sim.params.lateral_period, "simulated_s": scene.end_time()}
    return from_simulation(sim, scene, wall_time=wall, cpu_time_s=cpu), info


def _collision_report(scenes, runs_on, infos_on, infos_off) -> dict:
    """The totals beside the paper's, with what describes the runs (for collisions.json / collisions.txt)."""
    report = {"paper": {"source": "Avila & Rodriguez-Meza (2004), Figs. 3 and 4", "particles": PAPER_PARTICLES,
                        "total_binary_collisions": dict(PAPER_COLLISIONS)},
              "scenes": {}}
    for name, r in runs_on.items():
        scene = scenes[name]
        n = int(r.summary["particles"])
        total = int(r.summary["collisions_total"])
        sp = scene.species[0]
        period = infos_on[name]["lateral_period_m"]
        entry = {
            "particles": n, "seed": int(r.summary["seed"]), "total_binary_collisions": total,
            "collisions_per_particle": total / n,
            "paper_total": PAPER_COLLISIONS.get(name),
            "ratio_to_paper": (total / PAPER_COLLISIONS[name]) if name in PAPER_COLLISIONS else None,
            "comparable_with_paper": n == PAPER_PARTICLES and name in PAPER_COLLISIONS,
            "diameter_m": sp.diameter, "density_kg_m3": sp.density,
            "lateral_period_m": period,
            "volume_fraction": scene.release.volume_fraction,
            "simulated_s": infos_on[name]["simulated_s"],
            "wall_time_s": infos_on[name]["wall_time_s"], "cpu_time_s": infos_on[name]["cpu_time_s"],
            "wall_time_without_collisions_s": infos_off.get(name, {}).get("wall_time_s"),
            "cpu_time_without_collisions_s": infos_off.get(name, {}).get("cpu_time_s"),
            "engine_counters": infos_on[name]["counters"],
        }
        report["scenes"][name] = entry
    return report


def _collision_text(report) -> str:
    lines = ["Total binary collisions (puffviz figures), beside the paper's (Avila & Rodriguez-Meza 2004, 12,800 "
             "particles)", ""]
    head = f"{'scene':<14}{'particles':>10}{'collisions':>12}{'per particle':>14}{'paper':>9}{'ratio':>8}" \
           f"{'wall':>13}{'CPU':>13}"
    lines += [head, "-" * len(head)]
    for name, e in report["scenes"].items():
        paper = f"{e['paper_total']:,}" if e["paper_total"] else "-"
        ratio = f"{e['ratio_to_paper']:.2f}" if e["ratio_to_paper"] is not None else "-"
        lines.append(f"{name:<14}{e['particles']:>10,}{e['total_binary_collisions']:>12,}"
                     f"{e['collisions_per_particle']:>14.2f}{paper:>9}{ratio:>8}"
                     f"{format_duration(e['wall_time_s']):>13}{format_duration(e['cpu_time_s']):>13}")
    if any(not e["comparable_with_paper"] and e["paper_total"] for e in report["scenes"].values()):
        lines += ["", "note: the paper's totals are for 12,800 particles; these runs used fewer, so the totals are "
                  "not comparable (collisions grow faster than the particle count at the same volume fraction)."]
    lines += ["", "Release and domain as DESIGN.md section 2 fixes them (not tuned to the paper): 20 x 32 x 20 lattice, "
              "one-diameter gaps, lateral period from alpha = 0.0089 with the lattice height; wall and CPU times "
              "include the numba start-up of the first run."]
    return "\n".join(lines) + "\n"


def _theory_curves(scene, stations, lag):
    """Closed-form R11 without collisions at each station (puffviz.theory), and the constants it used."""
    from .theory import station_model
    curves, models = [], []
    for y in stations:
        try:
            m = station_model(scene, float(y), lag=lag)
        except ValueError as err:
            print(f"note: no closed-form R11 at y/M = {y:g}: {err}", file=sys.stderr)
            curves.append(None)
            continue
        curves.append((m.lag, m.r11))
        models.append(m)
    return curves, models


def _write_theory_csv(path, models):
    with open(path, "w") as fh:
        fh.write("# closed-form R11 of the model without collisions (puffviz/theory.py), local stationary "
                 "approximation at each station\n")
        for m in models:
            fh.write(f"# y/M = {m.y_over_m:g}: T = {m.T!r} s (T_I = {m.T_I!r} s, t_cross = {m.t_cross!r} s), "
                     f"tau = {m.tau!r} s, slip = {m.slip!r} m/s, sigma^2 = {m.sigma2!r} m^2/s^2\n")
        fh.write("lag_s," + ",".join(f"R11_y{m.y_over_m:g}" for m in models) + "\n")
        for k in range(len(models[0].lag) if models else 0):
            fh.write(f"{float(models[0].lag[k])!r}," + ",".join(f"{float(m.r11[k])!r}" for m in models) + "\n")


def cmd_figures(args) -> int:
    import json

    import numpy as np

    from .figures import OriginCurve, fig_dispersion, fig_r11, load_sl_points, passage_time, save_figure
    from .results import save_results
    if args.sweep is not None:
        return cmd_figures_sweep(args)
    if args.out is None:
        raise UsageError("--out: required (the output folder), unless --sweep DIR draws a sweep's figures")
    out = writable_dir(args.out)
    with_collisions = not args.no_collisions_only
    n_runs = len(FIG1_SCENES) * (2 if with_collisions else 1)
    step = 0
    scenes, results, infos_off = {}, {}, {}
    for name in FIG1_SCENES:
        step += 1
        scene = _configure(_load_scene(name), args.particles, args.seed, collisions=False)
        scenes[name] = scene
        print(f"[{step}/{n_runs}] {name} without collisions ({scene.release.count:,} particles)", file=sys.stderr,
              flush=True)
        results[name], infos_off[name] = _run_for_figures(scene, f"{name}, no collisions")
        save_results(results[name], out / "runs" / name)
    runs_on, infos_on = {}, {}
    if with_collisions:
        for name in FIG1_SCENES:
            step += 1
            scene = _configure(_load_scene(name), args.particles, args.seed, collisions=True)
            print(f"[{step}/{n_runs}] {name} with collisions ({scene.release.count:,} particles)", file=sys.stderr,
                  flush=True)
            runs_on[name], infos_on[name] = _run_for_figures(scene, f"{name}, collisions")
            save_results(runs_on[name], out / "runs" / f"{name}-collisions")
            print(f"    {runs_on[name].summary['collisions_total']:,} binary collisions", file=sys.stderr, flush=True)

    # ---- Fig. 1 (without collisions, with the Snyder & Lumley points)
    points = load_sl_points()
    if points is None:
        print("note: the Snyder & Lumley points (assets/reference/snyder_lumley_hollow_glass_dispersion.csv) are "
              "missing; Fig. 1a is drawn without them", file=sys.stderr)
    from_origin = None
    hollow = results["hollow-glass"]
    if points is not None and points.origin_y_over_m is not None \
            and points.origin_y_over_m > hollow.statistics.mean_height[0, 0] / hollow.grid_mesh:
        # the points count displacement from a later station: draw the model counted the same way next to them
        t0 = passage_time(hollow, points.origin_y_over_m)
        taus = np.linspace(0.0, 1.05 * float(points.t[-1]), 43)
        scene = _configure(_load_scene("hollow-glass"), args.particles, args.seed, collisions=False)
        x2 = dispersion_from(scene, t0, taus, label=f"hollow-glass from y/M {points.origin_y_over_m:.3g}")
        from_origin = OriginCurve(t0=t0, tau=taus, x2=x2, origin_y_over_m=points.origin_y_over_m)
        with open(out / "hollow-glass-from-origin.csv", "w") as fh:
            fh.write(f"# hollow glass <X²> counted from each particle's position at t0 = {t0!r} s "
                     f"(puff passes y/M = {points.origin_y_over_m!r}); tau = time since t0\n")
            fh.write("tau_s,X2_m2\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(taus, x2)))
    title = "Fig. 1: heavy particles without collisions"
    fig = fig_dispersion(results, sl_points=points, title=title, from_origin=from_origin)
    paths = [save_figure(fig, out / "fig1.png"),
             save_figure(fig_dispersion(results, sl_points=points, title=title + " (log scale)", yscale="log",
                                        from_origin=from_origin), out / "fig1-log.png")]
    (out / "fig1.txt").write_text(fig.puffviz_caption + "\n")

    # ---- theory (closed-form R11 without collisions) for copper
    copper_off = results["copper"]
    curves, models = _theory_curves(scenes["copper"], copper_off.statistics.station_y_over_m,
                                    copper_off.statistics.lag)
    if models:
        _write_theory_csv(out / "r11-theory-copper.csv", models)

    if not with_collisions:
        for name in ("corn-pollen", "copper"):
            paths.append(save_figure(fig_r11(results[name], theory=curves if name == "copper" else None),
                                     out / f"r11-{name}.png"))
    else:
        # ---- Fig. 2: with and without collisions, the four particles
        title2 = "Fig. 2: without collisions (lines), with collisions (symbols)"
        fig2 = fig_dispersion(results, compare=runs_on, title=title2)
        paths += [save_figure(fig2, out / "fig2.png"),
                  save_figure(fig_dispersion(results, compare=runs_on, title=title2 + ", log scale", yscale="log"),
                              out / "fig2-log.png")]
        (out / "fig2.txt").write_text(fig2.puffviz_caption + "\n")
        # ---- Figs. 3 and 4: R11 with and without collisions
        for fig_no, name, styles in (("3", "corn-pollen", "dash-dot line"), ("4", "copper", "dotted line")):
            n_coll = runs_on[name].summary["collisions_total"]
            paper = PAPER_COLLISIONS[name]
            t = (f"Fig. {fig_no}: {name.replace('-', ' ')} R11, without collisions ({styles}), with collisions "
                 f"(symbols)" + (", closed form without collisions (solid)" if name == "copper" else "")
                 + f"\nbinary collisions: {n_coll:,} (paper: {paper:,})")
            paths.append(save_figure(fig_r11(results[name], compare=runs_on[name], title=t,
                                             theory=curves if name == "copper" else None),
                                     out / f"fig{fig_no}.png"))
        # ---- collision totals beside the paper's
        report = _collision_report(scenes, runs_on, infos_on, infos_off)
        (out / "collisions.json").write_text(json.dumps(report, indent=2) + "\n")
        text = _collision_text(report)
        (out / "collisions.txt").write_text(text)
        paths += [out / "collisions.txt", out / "collisions.json"]
        print(text, end="")
    for name, r in results.items():
        print(_summary_lines(r)[0] + f", wall time {format_duration(r.summary['wall_time_s'])}")
    for name, r in runs_on.items():
        print(_summary_lines(r)[0] + f", {r.summary['collisions_total']:,} binary collisions, wall time "
              f"{format_duration(r.summary['wall_time_s'])}")
    print(f"caption: {fig.puffviz_caption}")
    print(f"wrote {' '.join(str(p) for p in paths)} and the statistics under {out / 'runs'}/")
    return 0


def cmd_figures_sweep(args) -> int:
    """``puffviz figures --sweep DIR``: aggregate the stored runs of a sweep and draw them."""
    from .figures_sweep import write_sweep_figures
    from .sweep import aggregate, save_aggregate
    folder = Path(args.sweep)
    if not (folder / sweep.MANIFEST_FILE).is_file():
        raise UsageError(f"--sweep: {str(folder)!r} holds no {sweep.MANIFEST_FILE} (not a 'puffviz sweep --out' folder)")
    if args.particles is not None or args.seed is not None or args.no_collisions_only:
        raise UsageError("--sweep: draws stored runs; --particles, --seed and --no-collisions-only do not apply")
    out = writable_dir(args.out if args.out is not None else folder / "figures")
    agg = aggregate(folder)
    save_aggregate(agg, folder)
    paths = write_sweep_figures(agg, out)
    missing = sum(p.n_expected - p.n_runs for p in agg.points)
    print(f"{agg.name}: {len(agg.points)} point(s), {sum(p.n_runs for p in agg.points)} run(s)"
          + (f", {missing} missing (not computed or failed)" if missing else ""))
    print(f"wrote {' '.join(str(p) for p in paths)}")
    return 0


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="puffviz", description="A puff of heavy particles in decaying grid turbulence "
                     "(Avila & Rodríguez-Meza 2004): run scenes, make the paper's figures, calibrate, benchmark.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("run", help="run one scene, print a summary, write statistics and figures",
                       description="Run a scene to the end of its R11 lag window; write statistics.npz, "
                       "dispersion.csv, r11.csv, summary.json, dispersion.png and r11.png to --out.")
    p.add_argument("--scene", required=True, metavar="NAME", help="scene name (assets/scenes/NAME.toml) or path to a .toml file")
    p.add_argument("--particles", type=positive_int, metavar="N", help="number of particles (default: the scene's)")
    p.add_argument("--seed", type=seed_int, metavar="S", help="random seed (default: the scene's)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: ./out/run-NAME)")
    p.add_argument("--collisions", action=argparse.BooleanOptionalAction, default=None,
                   help="hard-sphere collisions on or off (default: as the scene file says)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("figures", help="reproduce the paper's Figs. 1-4 and its collision totals",
                       description="Run hollow glass, corn pollen, glass and copper without and with collisions (same "
                       "seed) and draw Fig. 1 ((a) <X²> with the Snyder & Lumley points, (b) <u_p²>, without "
                       "collisions), Fig. 2 (the same with collisions as symbols), Fig. 3 (corn pollen R11 at y/M = "
                       "41, 73, 171 with and without collisions), Fig. 4 (the same for copper, with the closed-form "
                       "R11 without collisions); write collisions.txt/.json (totals beside the paper's 49,769 and "
                       "42,307) and every run's statistics under DIR/runs/.")
    p.add_argument("--out", metavar="DIR", help="output folder (with --sweep: default DIR/figures)")
    p.add_argument("--particles", type=positive_int, metavar="N", help="particles per scene (default: the scenes' 12,800)")
    p.add_argument("--seed", type=seed_int, metavar="S", help="random seed (default: the scenes')")
    p.add_argument("--no-collisions-only", action="store_true",
                   help="only the runs without collisions: Fig. 1 and R11 of corn pollen and copper (fast)")
    p.add_argument("--sweep", metavar="DIR", help="instead: draw the results of 'puffviz sweep --out DIR' (means "
                   "with 95%% confidence bands of <X²>, <u_p²>, R11; collision totals against the volume fraction)")
    p.set_defaults(func=cmd_figures)

    calibrate.register(sub)
    bench.register(sub)
    movie.register(sub)  # movie and export
    sweep.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = None
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            parser.print_help(sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except UsageError as err:
        message = str(err)
        if not message.startswith("puffviz"):
            message = f"puffviz {getattr(args, 'command', '') or ''}: error: {message}".replace("  ", " ")
        print(message, file=sys.stderr)
        return 2
    except SystemExit as err:  # --help, or a subcommand that exits itself
        return err.code if isinstance(err.code, int) else (0 if err.code is None else 2)
    except KeyboardInterrupt:
        print("puffviz: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
