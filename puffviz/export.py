"""Particles for ParaView and OVITO: ``puffviz export`` writes VTK PolyData frames and a ``.pvd`` time series.

    puffviz export --scene copper --out frames/ --frames 50

The scene is run from its release and the particles are written at equal steps of simulated time (the same frame
times as ``puffviz movie``: t = 0 to the puff at y/M = ``until_y_over_m``, or the scene's fixed duration), one XML
PolyData file per frame, ``NAME_0000.vtp`` ..., each holding one vertex per particle at its unwrapped position, in
**SI units** (m, m/s, s), with point data

    position (N, 3) m, velocity (N, 3) m/s, angular_velocity (N, 3) rad/s, diameter (N,) m,
    species (N,) int32 (index into the field data ``species_names``), collision_count (N,) int32

and field data ``time`` (s), ``scene`` and ``species_names``. ``NAME.pvd`` lists the frames with their times:
ParaView opens it as one animation (File > Open > NAME.pvd; use "Point Gaussian" or "Points" representation).
OVITO reads the .vtp files (File > Load File, as a sequence ``NAME_*.vtp``). The .pvd is written last, through a
temporary name, so that it only ever lists complete frames.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .progress import Progress, format_duration

DEFAULT_FRAMES = 50
MAX_FRAMES = 100_000


@dataclasses.dataclass
class ExportResult:
    folder: Path
    pvd: Path
    files: list          # the .vtp paths, in time order
    times: np.ndarray    # s
    particles: int
    wall_s: float


def snapshot_polydata(snapshot, species_names=(), scene_name: str = ""):
    """A pyvista.PolyData of one snapshot (SI units; see the module docstring for the arrays)."""
    import pyvista as pv
    pos = np.ascontiguousarray(np.asarray(snapshot.position, dtype=np.float64))
    mesh = pv.PolyData(pos)          # one vertex cell per particle, so ParaView draws them without a filter
    mesh.point_data["position"] = pos
    mesh.point_data["velocity"] = np.ascontiguousarray(np.asarray(snapshot.velocity, dtype=np.float64))
    omega = getattr(snapshot, "angular_velocity", None)
    if omega is not None:
        mesh.point_data["angular_velocity"] = np.ascontiguousarray(np.asarray(omega, dtype=np.float64))
    mesh.point_data["diameter"] = np.asarray(snapshot.diameter, dtype=np.float64)
    mesh.point_data["species"] = np.asarray(snapshot.species).astype(np.int32)
    mesh.point_data["collision_count"] = np.asarray(snapshot.collision_count).astype(np.int32)
    mesh.field_data["time"] = np.array([float(snapshot.time)])
    mesh.field_data["scene"] = [str(scene_name)]
    names = [str(s) for s in species_names] or ["species 0"]
    mesh.field_data["species_names"] = names
    return mesh


def write_pvd(path, entries) -> Path:
    """Write a ParaView collection file listing (time s, file name relative to the .pvd) entries, atomically."""
    path = Path(path)
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, name in entries:
        lines.append(f'    <DataSet timestep="{float(t)!r}" group="" part="0" file={quoteattr(str(name))}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write("\n".join(lines))
        from .movie import _normal_permissions
        _normal_permissions(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def export_frames(scene, out, *, frames: int = DEFAULT_FRAMES, collisions: bool | None = None,
                  until_y_over_m: float | None = None, particles: int | None = None, seed: int | None = None,
                  progress: bool = True, stream=None) -> ExportResult:
    """Run ``scene`` (name, path or Scene) and write ``frames`` .vtp files and ``NAME.pvd`` into the folder ``out``.

    Frame k is at t = k * T / (frames - 1), T the time the puff's mean height reaches ``until_y_over_m`` (default:
    the scene's) or the scene's fixed duration. ``collisions`` None follows the scene file. Bad arguments raise
    :class:`puffviz.movie.MovieError` naming the argument before anything is written.
    """
    from .movie import MovieError, _Null, _check_int, _normal_permissions, prepare_scene
    frames = _check_int("frames", frames, 1, MAX_FRAMES)
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise MovieError("out", f"{str(folder)!r} is a file; give a folder")
    scene, end = prepare_scene(scene, particles, seed, until_y_over_m)
    if collisions is not None:
        scene = scene.with_changes(collisions=bool(collisions))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".puffviz-write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise MovieError("out", f"cannot write to {str(folder)!r}: {err.strerror or err}") from None

    start = time.perf_counter()
    times = np.linspace(0.0, end, frames) if frames > 1 else np.array([0.0])
    digits = max(4, len(str(frames - 1)))
    files, entries = [], []
    sim = scene.build()
    with Progress(total=frames, label=f"export {scene.name}", stream=stream if progress else _Null()) as bar:
        for k, t in enumerate(times):
            sim.advance(float(t))
            mesh = snapshot_polydata(sim.snapshot(), scene.species_names, scene.name)
            name = f"{scene.name}_{k:0{digits}d}.vtp"
            path = folder / name
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".partial.vtp", dir=folder)
            os.close(fd)
            try:
                mesh.save(tmp, binary=True)
                _normal_permissions(Path(tmp))
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            files.append(path)
            entries.append((float(t), name))
            bar.update(k + 1)
    pvd = write_pvd(folder / f"{scene.name}.pvd", entries)
    return ExportResult(folder=folder, pvd=pvd, files=files, times=times, particles=scene.release.count,
                        wall_s=time.perf_counter() - start)


# ---------------------------------------------------------------------- command line
def register(subparsers) -> None:
    """Add the ``export`` subcommand (called by :func:`puffviz.movie.register`)."""
    from .movie import _int_arg
    p = subparsers.add_parser(
        "export", help="write the particles as VTK PolyData frames + a .pvd time series (ParaView, OVITO)",
        description="Run a scene and write the particles at equal steps of simulated time as NAME_0000.vtp ... "
        "(positions, velocity, angular velocity, diameter, species, collision count; SI units) and NAME.pvd, "
        "which ParaView opens as one animation.")
    p.add_argument("--scene", required=True, metavar="NAME", help="scene name (assets/scenes/NAME.toml) or a .toml path")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--frames", type=_int_arg, default=DEFAULT_FRAMES, metavar="N",
                   help=f"number of frames (default {DEFAULT_FRAMES})")
    p.add_argument("--particles", type=_int_arg, default=None, metavar="N", help="particles (default: the scene's)")
    p.add_argument("--seed", type=_int_arg, default=None, metavar="S", help="random seed (default: the scene's)")
    p.add_argument("--until-y-over-m", type=float, default=None, metavar="Y",
                   help="last frame when the puff's mean height reaches y/M = Y (default: the scene's, 171)")
    p.add_argument("--collisions", action=argparse.BooleanOptionalAction, default=None,
                   help="hard-sphere collisions on or off (default: as the scene file says)")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from .movie import MovieError, usage_error
    try:
        r = export_frames(args.scene, args.out, frames=args.frames, collisions=args.collisions,
                          until_y_over_m=args.until_y_over_m, particles=args.particles, seed=args.seed)
    except MovieError as err:
        raise usage_error(err) from None
    print(f"wrote {len(r.files)} frames ({r.particles:,} particles, t = 0 to {r.times[-1] * 1e3:.0f} ms) to "
          f"{r.folder}/ in {format_duration(r.wall_s)}; open {r.pvd} in ParaView")
    return 0
