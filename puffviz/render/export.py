"""Particles for ParaView and OVITO: ``puffviz export`` writes VTK PolyData frames and a ``.pvd`` time series.

    puffviz export --scene copper --out frames/ --frames 50

The scene is run from its release and the particles are written at equal steps of simulated time (the same frame
times as a movie, :mod:`.frames`: t = 0 to the puff at y/M = ``until_y_over_m``, or the scene's fixed duration),
through the observation loop of :mod:`puffviz.observe` with a :class:`VtkWriter`, one XML
PolyData file per frame, ``NAME_0000.vtp`` ..., each holding one vertex per particle at its unwrapped position, in
**SI units** (m, m/s, s), with point data

    position (N, 3) m, velocity (N, 3) m/s, angular_velocity (N, 3) rad/s, diameter (N,) m,
    species (N,) int32 (index into the field data ``species_names``), collision_count (N,) int32

and field data ``time`` (s), ``scene`` and ``species_names``. ``NAME.pvd`` lists the frames with their times:
ParaView opens it as one animation (File > Open > NAME.pvd; use "Point Gaussian" or "Points" representation).
OVITO reads the .vtp files (File > Load File, as a sequence ``NAME_*.vtp``). Every file is written under a temporary
name and renamed when complete, and the .pvd last, so that it only ever lists complete frames.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..files import OutputError, atomic_path, write_text, writable_folder
from ..observe import Puffs, Writer, observe
from .frames import MAX_FRAMES, RenderError, check_int, frame_times, prepare_scene

DEFAULT_FRAMES = 50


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
    mesh.point_data["angular_velocity"] = np.ascontiguousarray(np.asarray(snapshot.angular_velocity, np.float64))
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
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, name in entries:
        lines.append(f'    <DataSet timestep="{float(t)!r}" group="" part="0" file={quoteattr(str(name))}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    return write_text(path, "\n".join(lines))


class VtkWriter(Writer):
    """Each observation as ``NAME_kkkk.vtp`` in ``folder`` (the first puff); at close, ``NAME.pvd`` listing them."""

    def __init__(self, folder: Path, scene, frames: int):
        self.folder, self.scene = Path(folder), scene
        self.digits = max(4, len(str(frames - 1)))
        self.files, self.entries = [], []
        self.pvd = None

    def write(self, observation) -> None:
        mesh = snapshot_polydata(observation.snapshots()[0], self.scene.species_names, self.scene.name)
        name = f"{self.scene.name}_{len(self.files):0{self.digits}d}.vtp"
        with atomic_path(self.folder / name) as tmp:
            mesh.save(tmp, binary=True)
        self.files.append(self.folder / name)
        self.entries.append((observation.time, name))

    def close(self) -> None:
        self.pvd = write_pvd(self.folder / f"{self.scene.name}.pvd", self.entries)


def export_frames(scene, out, *, frames: int = DEFAULT_FRAMES, collisions: bool | None = None,
                  until_y_over_m: float | None = None, particles: int | None = None, seed: int | None = None,
                  progress: bool = True, stream=None) -> ExportResult:
    """Run ``scene`` (name, path or Scene) and write ``frames`` .vtp files and ``NAME.pvd`` into the folder ``out``.

    Frame k is at t = k * T / (frames - 1), T the time the puff's mean height reaches ``until_y_over_m`` (default:
    the scene's) or the scene's fixed duration. ``collisions`` None follows the scene file. Bad arguments raise
    :class:`~puffviz.render.frames.RenderError` naming the argument before anything is written.
    """
    frames = check_int("frames", frames, 1, MAX_FRAMES)
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise RenderError("out", f"{str(folder)!r} is a file; give a folder")
    scene, end = prepare_scene(scene, particles, seed, until_y_over_m)
    try:
        writable_folder(folder)
    except OutputError as err:
        raise RenderError("out", str(err)) from None
    start = time.perf_counter()
    times = frame_times(end, frames)
    writer = VtkWriter(folder, scene, frames)
    observe(Puffs(scene, collisions=collisions), times, [writer], label=f"export {scene.name}", count=True,
            stream=stream, progress=progress)
    return ExportResult(folder=folder, pvd=writer.pvd, files=writer.files, times=times,
                        particles=scene.release.count, wall_s=time.perf_counter() - start)
