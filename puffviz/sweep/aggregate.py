"""Ensemble statistics of a stored sweep: per point, mean and 95 % Student-t confidence interval over the seeds.

:func:`aggregate` reads ``DIR/sweep.json`` and ``DIR/runs/*.npz`` (missing runs are left out and counted) and
gives, per point, the ensemble mean, standard deviation and confidence interval of <X²>(t), <u_p²>(t), R11 at the
stations, the cumulative collisions and the collision total; :func:`save_aggregate` writes them as
``aggregate.npz``, ``aggregate.json`` and ``collisions.csv``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..files import atomic_path, write_text
from .store import MANIFEST_FILE, load_run, run_path

CONFIDENCE = 0.95
AGGREGATE_NPZ = "aggregate.npz"
AGGREGATE_JSON = "aggregate.json"
COLLISIONS_CSV = "collisions.csv"
# the quantities aggregated per point (Statistics fields); the collision total is derived from them
AGGREGATED = ("lateral_dispersion", "lateral_velocity_variance", "r11", "collisions", "station_time")


@dataclasses.dataclass
class Ensemble:
    """Per entry over the runs of a point: mean, sample standard deviation, the half width of the 95 % Student-t
    confidence interval of the mean (t_{0.975, n-1} s / sqrt n) and its ends; ``n`` counts the finite values
    (R11 of a station not reached is NaN and left out). Where n < 2 the interval is NaN; where n = 0, the mean."""
    mean: np.ndarray
    std: np.ndarray
    half_width: np.ndarray
    n: np.ndarray

    @property
    def low(self):
        return self.mean - self.half_width

    @property
    def high(self):
        return self.mean + self.half_width


def ensemble(samples, confidence: float = CONFIDENCE) -> Ensemble:
    """Mean and Student-t confidence interval over axis 0 of ``samples`` (runs first), NaNs left out per entry."""
    from scipy import stats
    x = np.asarray(samples, float)
    finite = np.isfinite(x)
    n = finite.sum(axis=0)
    filled = np.where(finite, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, filled.sum(axis=0) / n, np.nan)
        dev = np.where(finite, x - mean, 0.0)
        var = np.where(n > 1, (dev ** 2).sum(axis=0) / (n - 1), np.nan)
        std = np.sqrt(var)
        t = stats.t.ppf(0.5 + confidence / 2.0, np.maximum(n - 1, 1))
        half = np.where(n > 1, t * std / np.sqrt(np.maximum(n, 1)), np.nan)
    return Ensemble(mean=mean, std=std, half_width=half, n=n)


@dataclasses.dataclass
class PointAggregate:
    index: int
    values: dict
    label: str
    info: dict               # the manifest's entry: scene, species, particles, volume_fraction, collisions, ...
    n_runs: int              # runs found
    n_expected: int
    seeds: list
    time: np.ndarray         # (K,) s
    lag: np.ndarray          # (L,) s
    stations: np.ndarray     # (n_st,) y/M
    stats: dict              # quantity -> Ensemble: lateral_dispersion (K, S), lateral_velocity_variance (K, S),
                             # r11 (n_st, L, S), collisions (K,), station_time (n_st,), collisions_total ()
    engines: list

    @property
    def species(self) -> list:
        return list(self.info.get("species") or [])


@dataclasses.dataclass
class SweepAggregate:
    name: str
    title: str
    axes: list               # [[name, values], ...]
    points: list             # PointAggregate per point (those with no run found have n_runs = 0 and empty stats)


def aggregate(out) -> SweepAggregate:
    """Ensemble means and 95 % confidence intervals per point of the sweep stored in ``out`` (from its runs/*.npz and
    sweep.json; missing runs are left out and counted)."""
    out = Path(out)
    manifest_path = out / MANIFEST_FILE
    if not manifest_path.exists():
        raise FileNotFoundError(f"{out}: no {MANIFEST_FILE} here (not a puffviz sweep folder)")
    manifest = json.loads(manifest_path.read_text())
    points = []
    for entry in manifest["points"]:
        found, seeds, engines = [], [], set()
        for r in entry["runs"]:
            path = run_path(out, r["key"])
            if not path.exists():
                continue
            try:
                arrays, meta = load_run(path)
            except (OSError, ValueError, KeyError) as err:
                print(f"warning: {path}: unreadable ({err}); left out", file=sys.stderr)
                continue
            found.append(arrays)
            seeds.append(int(r["seed"]))
            engines.add(meta.get("engine", "?"))
        stats = {}
        time_, lag, stations = np.zeros(0), np.zeros(0), np.zeros(0)
        if found:
            time_, lag, stations = found[0]["time"], found[0]["lag"], found[0]["station_y_over_m"]
            for a, seed in zip(found, seeds):
                if not (np.array_equal(a["time"], time_) and np.array_equal(a["lag"], lag)):
                    raise ValueError(f"{out}: point {entry['label']!r}: the run with seed {seed} has other sample "
                                     f"times than seed {seeds[0]}; the runs of a point must share the scene")
            for q in AGGREGATED:
                stats[q] = ensemble(np.stack([a[q] for a in found]))
            stats["collisions_total"] = ensemble(np.array([a["collisions"][-1] if len(a["collisions"]) else 0
                                                           for a in found], float))
        if len(engines) > 1:
            print(f"warning: {out}: the runs of point {entry['label']!r} come from {len(engines)} engine versions "
                  f"({', '.join(sorted(engines))}); delete runs/ to compute them all with one", file=sys.stderr)
        points.append(PointAggregate(index=int(entry["index"]), values=dict(entry["values"]), label=entry["label"],
                                     info=entry, n_runs=len(found), n_expected=len(entry["runs"]), seeds=seeds,
                                     time=time_, lag=lag, stations=stations, stats=stats,
                                     engines=sorted(engines)))
    return SweepAggregate(name=manifest["name"], title=manifest.get("title", manifest["name"]),
                          axes=manifest["axes"], points=points)


def save_aggregate(agg: SweepAggregate, out) -> None:
    """Write ``aggregate.npz`` (arrays 'point{i}/{quantity}/{mean,std,half_width,n}' and 'point{i}/{time,lag,
    stations}', SI), ``aggregate.json`` (per point: values, runs, collision totals) and ``collisions.csv``."""
    out = Path(out)
    arrays = {}
    summary = {"name": agg.name, "title": agg.title, "axes": agg.axes, "confidence": CONFIDENCE, "points": []}
    for p in agg.points:
        arrays[f"point{p.index}/time"] = p.time
        arrays[f"point{p.index}/lag"] = p.lag
        arrays[f"point{p.index}/stations"] = p.stations
        for q, e in p.stats.items():
            for field in ("mean", "std", "half_width", "n"):
                arrays[f"point{p.index}/{q}/{field}"] = np.asarray(getattr(e, field))
        entry = {"index": p.index, "values": p.values, "label": p.label, "runs": p.n_runs, "expected": p.n_expected,
                 "seeds": p.seeds, "engines": p.engines,
                 **{k: p.info.get(k) for k in ("scene", "species", "particles", "volume_fraction", "collisions",
                                               "restitution", "tangential_restitution", "end_time_s")}}
        if p.stats:
            c = p.stats["collisions_total"]
            entry["collisions_total"] = {"mean": _f(c.mean), "std": _f(c.std), "ci_low": _f(c.low),
                                         "ci_high": _f(c.high), "n": int(c.n)}
            entry["final"] = {q: _f(p.stats[q].mean[-1].mean()) for q in ("lateral_dispersion",
                                                                         "lateral_velocity_variance")}
        summary["points"].append(entry)
    with atomic_path(out / AGGREGATE_NPZ) as tmp:
        np.savez_compressed(tmp, **arrays)
    write_text(out / AGGREGATE_JSON, json.dumps(summary, indent=1) + "\n")
    names = [k for k, _ in agg.axes]
    described = [k for k in ("scene", "volume_fraction", "particles", "collisions") if k not in names]
    lines = [",".join(["point"] + names + described + ["runs", "collisions_mean", "collisions_std",
                                                        "collisions_ci95_low", "collisions_ci95_high"])]
    for p in agg.points:
        c = p.stats.get("collisions_total")
        nums = [c.mean, c.std, c.low, c.high] if c is not None else [np.nan] * 4
        cells = ([str(p.index)] + [_csv(p.values.get(k)) for k in names] + [_csv(p.info.get(k)) for k in described]
                 + [str(p.n_runs)] + ["" if not np.isfinite(v) else repr(float(v)) for v in nums])
        lines.append(",".join(cells))
    write_text(out / COLLISIONS_CSV, "\n".join(lines) + "\n")


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _csv(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    text = str(v) if not isinstance(v, (list, tuple)) else " ".join(map(str, v))
    return f'"{text}"' if "," in text else text
