"""A run's statistics on disk: write them to a folder and read them back.

A results folder holds

- ``statistics.npz``: every array of :class:`engine.Statistics` (SI units), plus the species names;
- ``dispersion.csv``: time (s) and, per species, <X²> (m²), <u_p²> (m²/s²) and the mean height (y/M);
- ``r11.csv``: lag (s) and R11 per station and species (empty cells where the lag window has no data);
- ``summary.json``: scene, seed, particles, collisions on/off and total, wall time, number of samples, station
  passage times, species names and counts, the grid mesh used for y/M.

``statistics.npz`` is the authoritative copy (full precision); the CSV files are for people and spreadsheets
(17 significant digits, so they read back the same numbers). Every file is written to a temporary name and renamed
when complete (:mod:`puffviz.files`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from pathlib import Path

import numpy as np

from engine import Statistics

from ..files import atomic_path, write_text

STATISTICS_FILE = "statistics.npz"
DISPERSION_FILE = "dispersion.csv"
R11_FILE = "r11.csv"
SUMMARY_FILE = "summary.json"
RESULT_FILES = (STATISTICS_FILE, DISPERSION_FILE, R11_FILE, SUMMARY_FILE)


@dataclasses.dataclass(frozen=True)
class RunResults:
    """The statistics of one run and what describes it.

    statistics: an :class:`engine.Statistics` (SI; arrays (K, S) with S species).
    summary: a dict as in ``summary.json`` (scene, seed, particles, collisions_enabled, wall_time_s, ...).
    """
    statistics: Statistics
    summary: dict

    @property
    def scene(self) -> str:
        return str(self.summary.get("scene", ""))

    @property
    def species_names(self) -> list:
        names = self.summary.get("species")
        if names:
            return list(names)
        return [f"species {s + 1}" for s in range(self.statistics.lateral_dispersion.shape[1])]

    @property
    def collisions_enabled(self) -> bool:
        return bool(self.summary.get("collisions_enabled", False))

    @property
    def grid_mesh(self) -> float:
        return float(self.summary.get("grid_mesh_m", 0.0254))

    def species_index(self, name: str) -> int:
        return self.species_names.index(name)


def from_simulation(sim, scene=None, wall_time: float | None = None, **extra) -> RunResults:
    """RunResults of a finished (or running) Simulation; ``scene`` (a puffviz Scene) fills in the description."""
    stats = sim.statistics()
    summary = {
        "scene": scene.name if scene is not None else "",
        "title": scene.title if scene is not None else "",
        "seed": int(sim.seed),
        "particles": int(sim.n_particles),
        "species": list(scene.species_names) if scene is not None else None,
        "collisions_enabled": bool(sim.params.collisions),
        "wall_time_s": None if wall_time is None else float(wall_time),
        "grid_mesh_m": float(sim.params.grid_mesh),
        "sample_interval_s": float(sim.params.sample_interval),
        "lag_window_s": float(sim.params.lag_window),
        "lateral_period_m": sim.params.lateral_period,
        "engine_counters": sim.counters,
    }
    summary.update(extra)
    return RunResults(stats, _complete_summary(summary, stats))


def _complete_summary(summary: dict, stats: Statistics) -> dict:
    """Add the numbers that follow from the statistics themselves."""
    s = dict(summary)
    if not s.get("species"):
        s["species"] = [f"species {k + 1}" for k in range(stats.lateral_dispersion.shape[1])]
    s["samples"] = int(len(stats.time))
    s["end_time_s"] = float(stats.time[-1]) if len(stats.time) else 0.0
    s["collisions_total"] = int(stats.collisions[-1]) if len(stats.collisions) else 0
    s["species_count"] = [int(c) for c in stats.species_count]
    s["stations_y_over_m"] = [float(y) for y in stats.station_y_over_m]
    s["station_time_s"] = [None if not np.isfinite(t) else float(t) for t in stats.station_time]
    return s


# ---------------------------------------------------------------------- writing
def save_results(results: RunResults, out_dir) -> Path:
    """Write ``results`` to the folder ``out_dir`` (created if needed); returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    st = results.statistics
    names = results.species_names
    with atomic_path(out / STATISTICS_FILE) as tmp:
        np.savez_compressed(tmp, species_names=np.array(names, dtype=str),
                            **{field: np.asarray(getattr(st, field)) for field in Statistics._fields})

    tags = [_tag(n) for n in names]
    height = st.mean_height / results.grid_mesh
    with atomic_path(out / DISPERSION_FILE) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s"] + [f"X2_m2_{t}" for t in tags] + [f"up2_m2_s2_{t}" for t in tags]
                   + [f"mean_height_y_over_m_{t}" for t in tags])
        for k in range(len(st.time)):
            w.writerow([_num(st.time[k])] + [_num(v) for v in st.lateral_dispersion[k]]
                       + [_num(v) for v in st.lateral_velocity_variance[k]] + [_num(v) for v in height[k]])

    with atomic_path(out / R11_FILE) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        cols = [(i, s) for i in range(len(st.station_y_over_m)) for s in range(len(names))]
        w.writerow(["lag_s"] + [f"R11_y{_station(st.station_y_over_m[i])}_{tags[s]}" for i, s in cols])
        for l in range(len(st.lag)):
            w.writerow([_num(st.lag[l])] + [_num(st.r11[i, l, s]) for i, s in cols])

    summary = _complete_summary(results.summary, st)
    write_text(out / SUMMARY_FILE, json.dumps(summary, indent=2, ensure_ascii=False, default=_plain) + "\n")
    return out


def _plain(value):
    """JSON for numpy scalars in a summary (e.g. engine counters)."""
    return value.item() if hasattr(value, "item") else str(value)


def _tag(name: str) -> str:
    return re.sub(r"[^0-9A-Za-z]+", "_", name).strip("_") or "species"


def _station(y: float) -> str:
    return f"{y:g}".replace(".", "p")


def _num(v) -> str:
    v = float(v)
    return "" if not np.isfinite(v) else repr(v)


# ---------------------------------------------------------------------- reading
def load_results(folder) -> RunResults:
    """Read a folder written by :func:`save_results` back (from ``statistics.npz`` and ``summary.json``)."""
    folder = Path(folder)
    path = folder / STATISTICS_FILE
    if not path.exists():
        raise FileNotFoundError(f"{folder}: no {STATISTICS_FILE} here (not a puffviz results folder)")
    with np.load(path) as data:
        missing = [f for f in Statistics._fields if f not in data]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing}")
        stats = Statistics(**{f: data[f] for f in Statistics._fields})
        names = [str(n) for n in data["species_names"]] if "species_names" in data else None
    summary_path = folder / SUMMARY_FILE
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if names and not summary.get("species"):
        summary["species"] = names
    return RunResults(stats, _complete_summary(summary, stats))


def read_csv(path) -> dict:
    """A CSV written here as {column name: float array} (empty cells are NaN)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    return {name: np.array([float(r[j]) if r[j] != "" else np.nan for r in body]) for j, name in enumerate(header)}
