"""A sweep's folder: what one finished run leaves there, and the manifest that describes the sweep.

    DIR/runs/KEY.npz     one per finished run: every array of engine.Statistics plus ``meta`` (JSON: point, seed,
                         worker, wall time, engine version); KEY is the run's key (:func:`.spec.run_key`)
    DIR/sweep.toml       the sweep file as given
    DIR/sweep.json       the points and the run keys of each: enough to aggregate without the scene files

Every file is written to a temporary name and renamed (:mod:`puffviz.files`): a run file there is always
complete, so a rerun of the sweep computes only the runs without one.
"""

from __future__ import annotations

import datetime
import json
import uuid
from pathlib import Path

import numpy as np

from engine import Statistics

from ..files import atomic_path, write_text
from .spec import Run, Sweep

RUNS_DIR = "runs"
MANIFEST_FILE = "sweep.json"
SWEEP_COPY = "sweep.toml"
FAILURES_FILE = "failures.json"


def run_path(out, key: str) -> Path:
    return Path(out) / RUNS_DIR / f"{key}.npz"


def save_run(out, run: Run, result: dict, sweep_name: str = "", label: str = "") -> Path:
    """Store one finished run as ``runs/KEY.npz`` (flushed to the disk, then renamed: complete or absent)."""
    path = run_path(out, run.key)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"key": run.key, "seed": run.seed, "point": run.point, "label": label, "sweep": sweep_name,
            "scene": run.scene.name, "species": run.scene.species_names,
            "saved": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "saved_id": uuid.uuid4().hex, **result["info"]}
    with atomic_path(path, durable=True) as tmp:
        np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **result["arrays"])
    return path


def load_run(path) -> tuple:
    """(arrays, meta) of a stored run: arrays as engine.Statistics fields, meta the JSON written with them."""
    with np.load(path) as stored:
        meta = json.loads(str(stored["meta"]))
        arrays = {f: stored[f] for f in Statistics._fields}
    return arrays, meta


def write_manifest(sweep: Sweep, out) -> None:
    out = Path(out)
    (out / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    write_text(out / MANIFEST_FILE, json.dumps(sweep.manifest(), indent=1) + "\n")
    if sweep.text:
        write_text(out / SWEEP_COPY, sweep.text)
