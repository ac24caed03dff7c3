"""The ``puffviz`` command line: ``puffviz run | figures | calibrate | bench``.

``main(argv)`` returns the exit status: 0 on success, 2 on bad input (a one-line message naming the flag, no
traceback). Subcommands living in other modules (``calibrate``, ``bench``) add themselves through
``register(subparsers)``; they may raise :class:`UsageError` for bad input and use the argument types below.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from . import bench, calibrate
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


def collisions_available() -> bool:
    """Whether this engine implements collisions (engine/collisions.py)."""
    return importlib.util.find_spec("engine.collisions") is not None


def _configure(scene, particles=None, seed=None, collisions=None):
    """The scene with the command-line overrides; ``collisions`` None follows the scene file."""
    from .scenes import SceneError
    wanted = scene.params.collisions if collisions is None else collisions
    if wanted and not collisions_available():
        if collisions:
            raise UsageError("--collisions: this engine does not implement collisions yet; run with --no-collisions")
        print(f"note: scene {scene.name!r} asks for collisions, which this engine does not implement yet; "
              f"running without them (as with --no-collisions)", file=sys.stderr)
        wanted = False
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


def run_scene(scene, label: str | None = None, stream=None):
    """Build ``scene`` and advance it to ``scene.end_time()`` in ~10 ms chunks behind a progress bar.

    Returns :class:`puffviz.results.RunResults` (wall time = build + advance, numba compilation included when the
    cache is cold).
    """
    from .results import from_simulation
    end = scene.end_time()
    start = time.perf_counter()
    with Progress(total=end, label=label or scene.name, stream=stream) as bar:
        sim = scene.build()
        n_chunks = max(1, math.ceil(end / SIMULATED_CHUNK - 1e-9))
        for i in range(1, n_chunks + 1):
            t = min(end, i * SIMULATED_CHUNK)
            sim.advance(t)
            bar.update(t)
    wall = time.perf_counter() - start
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
def cmd_figures(args) -> int:
    import numpy as np

    from .figures import OriginCurve, fig_dispersion, fig_r11, load_sl_points, passage_time, save_figure
    from .results import save_results
    out = writable_dir(args.out)
    results = {}
    for name in FIG1_SCENES:
        scene = _configure(_load_scene(name), args.particles, args.seed, collisions=False)
        results[name] = run_scene(scene)
        save_results(results[name], out / "runs" / name)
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
    for name in ("corn-pollen", "copper"):
        paths.append(save_figure(fig_r11(results[name]), out / f"r11-{name}.png"))
    for name, r in results.items():
        print(_summary_lines(r)[0] + f", wall time {format_duration(r.summary['wall_time_s'])}")
    print(f"caption: {fig.puffviz_caption}")
    print(f"wrote {' '.join(str(p) for p in paths)} and the statistics under {out / 'runs'}/")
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

    p = sub.add_parser("figures", help="reproduce the paper's Fig. 1 (four particles, no collisions)",
                       description="Run hollow glass, corn pollen, glass and copper without collisions and draw "
                       "Fig. 1 ((a) <X²> with the Snyder & Lumley points, (b) <u_p²>) plus R11 at the stations.")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--particles", type=positive_int, metavar="N", help="particles per scene (default: the scenes' 12,800)")
    p.add_argument("--seed", type=seed_int, metavar="S", help="random seed (default: the scenes')")
    p.set_defaults(func=cmd_figures)

    calibrate.register(sub)
    bench.register(sub)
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
