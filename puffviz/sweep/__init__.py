"""Ensembles and parameter sweeps on Dask: ``puffviz sweep SWEEP.toml --out DIR``.

    spec.py        the sweep file: base scene, parameters to vary, seeds -> every run's Scene and key
    store.py       the sweep's folder: one file per finished run, and the manifest
    run.py         the runs on a Dask cluster (local or remote), stored as they arrive, failures reported
    aggregate.py   per point: ensemble means and 95 % Student-t confidence intervals
    figures.py     those ensembles drawn (``puffviz figures --sweep DIR``)

The names below are the package's public face; each lives in the module named beside it.
"""

from .aggregate import (AGGREGATE_JSON, AGGREGATE_NPZ, COLLISIONS_CSV, CONFIDENCE, Ensemble, PointAggregate,
                        SweepAggregate, aggregate, ensemble, save_aggregate)
from .run import (ALLOWED_FAILURES, TASK_PREFIX, SweepReport, engine_version, local_cluster, run_sweep, simulate,
                  warm_kernels)
from .spec import (Run, Sweep, SweepError, check_buildable, list_sweeps, load_sweep, point_label, point_scene, run_key,
                   sweep_from_dict)
from .store import FAILURES_FILE, MANIFEST_FILE, RUNS_DIR, SWEEP_COPY, load_run, run_path, save_run, write_manifest

__all__ = ["AGGREGATE_JSON", "AGGREGATE_NPZ", "ALLOWED_FAILURES", "COLLISIONS_CSV", "CONFIDENCE", "FAILURES_FILE",
           "MANIFEST_FILE", "RUNS_DIR", "SWEEP_COPY", "TASK_PREFIX", "Ensemble", "PointAggregate", "Run", "Sweep",
           "SweepAggregate", "SweepError", "SweepReport", "aggregate", "check_buildable", "engine_version", "ensemble",
           "list_sweeps", "load_run", "load_sweep", "local_cluster", "point_label", "point_scene", "run_key",
           "run_path", "run_sweep", "save_aggregate", "save_run", "simulate", "sweep_from_dict", "warm_kernels",
           "write_manifest"]
