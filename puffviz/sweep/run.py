"""Running a sweep on Dask's distributed scheduler: every run of a sweep that its folder does not hold yet.

A run is :func:`simulate`: a plain function of a Scene (picklable in, small arrays out), the same on a worker as in
this process. The driver (:func:`run_sweep`) submits the runs, stores each as it arrives (:mod:`.store`), reports
failures without stopping the others, and at the end aggregates the folder (:mod:`.aggregate`).

Worker deaths: a task whose worker dies is rescheduled by Dask; after :data:`ALLOWED_FAILURES` deaths it is reported
as failed (the scheduler's ``allowed-failures``, set on a local cluster). A task that had finished on a worker
that died before its result was fetched is computed again by Dask as well: the driver waits for the new result
rather than reporting the run failed. A task that raises is not retried: the engine is deterministic, so a rerun of
the same scene and seed raises the same error.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import socket
import sys
import time
import traceback
from concurrent.futures import CancelledError
from pathlib import Path
from typing import Callable

import numpy as np

from engine import Simulation, Statistics

from ..files import write_text
from ..progress import advance_to, bar, format_duration
from .aggregate import AGGREGATE_JSON, AGGREGATE_NPZ, COLLISIONS_CSV, aggregate, save_aggregate
from .spec import Sweep, SweepError
from .store import FAILURES_FILE, RUNS_DIR, run_path, save_run, write_manifest

ALLOWED_FAILURES = 3     # worker deaths one task may cause before the scheduler marks it failed (Dask's default)
TASK_PREFIX = "puffviz-run-"


# ---------------------------------------------------------------------- one run
def engine_version() -> str:
    """The name of the engine's numba cache folder, a digest of the engine's sources (the engine sets numba's cache
    folder when it is imported): runs with different engines differ."""
    import numba
    return Path(numba.config.CACHE_DIR).name


def simulate(scene) -> dict:
    """Run ``scene`` from its release to ``scene.end_time()`` in this process.

    Returns {"arrays": every array of engine.Statistics (SI), "info": how the run went (wall and CPU time s,
    host, pid, numba threads, engine version, particles, seed)}. Picklable in and out: this is the Dask task.
    """
    import numba
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sim = scene.build()
    sim.advance(scene.end_time())
    st = sim.statistics()
    arrays = {field: np.array(getattr(st, field)) for field in Statistics._fields}
    info = {"wall_time_s": time.perf_counter() - wall0, "cpu_time_s": time.process_time() - cpu0,
            "host": socket.gethostname(), "pid": os.getpid(), "numba_threads": int(numba.get_num_threads()),
            "engine": engine_version(), "particles": int(sim.n_particles), "seed": int(sim.seed),
            "collisions_enabled": bool(sim.params.collisions)}
    return {"arrays": arrays, "info": info}



# ---------------------------------------------------------------------- running a sweep
@dataclasses.dataclass
class SweepReport:
    """What a call of :func:`run_sweep` did: runs in the sweep, found on disk already, computed now, failed."""
    total: int
    reused: int
    computed: int
    failed: list              # [{"point", "label", "seed", "key", "error", "traceback"}]
    wall_s: float
    task_times_s: list        # wall time of each run computed now, as measured on its worker
    workers: int = 0
    interrupted: bool = False



class Progress:
    """The sweep's progress bar (runs done, failed) and its notes; a final line on ``stream`` in every case."""

    def __init__(self, label, total, done, stream):
        self.label, self.total, self.done, self.failed = label, total, done, 0
        self.stream = stream
        self.start = time.perf_counter()
        self.bar = bar(total, label=label, unit="runs", stream=stream)
        advance_to(self.bar, done)

    def advance(self, failed: bool = False) -> None:
        if failed:
            self.failed += 1
            self.bar.set_postfix_str(f"{self.failed} failed", refresh=False)
        else:
            self.done += 1
        advance_to(self.bar, self.done + self.failed)

    def note(self, text) -> None:
        self.bar.write(text, file=self.stream)

    def close(self) -> None:
        self.bar.close()
        left = self.total - self.done - self.failed
        print(f"{self.label}: {self.done}/{self.total} runs done, {left} left, {self.failed} failed, "
              f"{format_duration(time.perf_counter() - self.start)}", file=self.stream, flush=True)


def _distributed():
    try:
        import distributed
    except ImportError:
        raise SweepError("puffviz sweep runs on Dask: install dask[distributed] (pip install 'puffviz[sweep]')") \
            from None
    return distributed


@contextlib.contextmanager
def local_cluster(workers: int, numba_threads: int = 1, allowed_failures: int = ALLOWED_FAILURES,
                  dashboard: bool = False):
    """A Dask LocalCluster of ``workers`` processes with one task thread each and ``numba_threads`` numba threads
    per process (NUMBA_NUM_THREADS; BLAS and OpenMP pools at 1); yields a Client, closes both on exit.

    ``dashboard``: serve Dask's dashboard (needs bokeh) on a free port (``client.dashboard_link``); without it the
    scheduler's small HTTP server still binds a free port, never a fixed one another cluster may hold.
    """
    distributed = _distributed()
    env = {"NUMBA_NUM_THREADS": str(int(numba_threads)), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    cluster = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                       dashboard_address=":0" if dashboard else None, silence_logs=logging.ERROR,
                                       env=env, scheduler_kwargs={"allowed_failures": int(allowed_failures),
                                                                  "dashboard": bool(dashboard),
                                                                  "dashboard_address": ":0"})
    try:
        with distributed.Client(cluster) as client:
            yield client
    finally:
        cluster.close()


@contextlib.contextmanager
def _client(client, scheduler, workers, numba_threads, n_tasks, stream, dashboard=False):
    if client is not None:
        yield client
        return
    distributed = _distributed()
    if scheduler:
        try:
            c = distributed.Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as err:
            raise SweepError(f"--scheduler: cannot connect to {scheduler!r}: {err}") from None
        try:
            n = len(c.scheduler_info()["workers"])
            print(f"scheduler {scheduler}: {n} worker(s)" + ("; the runs wait until workers join" if n == 0 else ""),
                  file=stream, flush=True)
            yield c
        finally:
            c.close()
        return
    cores = os.cpu_count() or 1
    n = int(workers) if workers else max(1, min(cores, n_tasks))
    threads = int(numba_threads) if numba_threads else max(1, cores // n)
    with local_cluster(n, threads, dashboard=dashboard) as c:
        link = f", dashboard {c.dashboard_link}" if dashboard and _has_dashboard(c) else ""
        print(f"local Dask cluster: {n} worker process(es), {threads} numba thread(s) each{link}", file=stream,
              flush=True)
        yield c


def _has_dashboard(client) -> bool:
    try:
        return client.run_on_scheduler(lambda dask_scheduler: "dashboard" in dask_scheduler.services and
                                       "bokeh" in sys.modules)
    except Exception:
        return False


def warm_kernels(sweep: Sweep) -> None:
    """Run a few particles of each kind of point for two samples in this process: with a cold numba cache this
    compiles the kernels once, here, and the local workers load them from the on-disk cache instead of each
    compiling them again."""
    seen = set()
    for scene in sweep.scenes:
        p = scene.params
        kind = (p.collisions, p.rotation, p.turbulence, p.turbulence_model, p.drag, p.record_collisions,
                p.drag_refresh_interval is None, p.eddy_crossing, len(scene.species))
        if kind in seen:
            continue
        seen.add(kind)
        a = scene.initial_arrays()
        params = p.replace(lateral_period=a["lateral_period"], vertical_period=a["vertical_period"])
        k = min(8, len(a["diameters"]))
        sim = Simulation.from_arrays(params, a["positions"][:k], a["velocities"][:k], a["diameters"][:k],
                                     a["densities"][:k], seed=scene.seed, species=a["species"][:k])
        sim.advance(2 * p.sample_interval)




def run_sweep(sweep: Sweep, out, client=None, scheduler: str | None = None, workers: int | None = None,
              numba_threads: int | None = None, stream=None, on_result: Callable | None = None,
              write_aggregate: bool = True, dashboard: bool = False) -> SweepReport:
    """Compute every run of ``sweep`` that ``out`` does not hold yet, storing each as it arrives.

    Runs on ``client`` (a dask.distributed Client) if given, else on the scheduler at ``scheduler``
    ('tcp://host:8786'), else on a LocalCluster of ``workers`` processes (default: one per core, at most one per
    run) with ``numba_threads`` numba threads each (default: cores / workers; ``dashboard``: Dask's dashboard on a
    free port, its address printed). Progress (runs done, left, failed)
    and each failure (point, seed, error) go to ``stream`` (stderr). ``on_result(run, path)`` is called in this
    process after each run is stored. Failed runs do not stop the others. On KeyboardInterrupt the tasks not
    finished are cancelled and what was stored stays: calling again continues. Returns a :class:`SweepReport`.
    """
    stream = sys.stderr if stream is None else stream
    out = Path(out)
    write_manifest(sweep, out)
    unique = {}
    for run in sweep.runs:
        unique.setdefault(run.key, run)
    done = {k for k in unique if run_path(out, k).exists()}
    pending = [r for k, r in unique.items() if k not in done]
    total = len(unique)
    print(f"sweep {sweep.name}: {len(sweep.points)} point(s) x {len(sweep.seeds)} seed(s) = {total} run(s); "
          f"{len(done)} stored already, {len(pending)} to compute", file=stream, flush=True)
    report = SweepReport(total=total, reused=len(done), computed=0, failed=[], wall_s=0.0, task_times_s=[])
    start = time.perf_counter()
    if pending:
        if client is None and not scheduler:
            warm_kernels(sweep)
        with _client(client, scheduler, workers, numba_threads, len(pending), stream, dashboard) as c:
            report.workers = len(c.scheduler_info()["workers"])
            _compute(c, sweep, out, pending, report, len(done), total, stream, on_result)
    report.wall_s = time.perf_counter() - start
    if report.failed:
        write_text(out / FAILURES_FILE, json.dumps(report.failed, indent=1) + "\n")
        print(f"sweep {sweep.name}: {len(report.failed)} run(s) failed (listed in {out / FAILURES_FILE}); the "
              f"others are stored", file=stream, flush=True)
    elif (out / FAILURES_FILE).exists():
        (out / FAILURES_FILE).unlink()
    if write_aggregate:
        agg = aggregate(out)
        save_aggregate(agg, out)
        missing = sum(p.n_expected - p.n_runs for p in agg.points)
        print(f"sweep {sweep.name}: wrote {out / AGGREGATE_JSON}, {out / AGGREGATE_NPZ} and {out / COLLISIONS_CSV}"
              + (f" ({missing} run(s) missing)" if missing else ""), file=stream, flush=True)
    return report



def _compute(client, sweep, out, pending, report, n_done, total, stream, on_result):
    distributed = _distributed()
    futures = {}
    for run in pending:
        fut = client.submit(simulate, run.scene, key=TASK_PREFIX + run.key, retries=0)
        futures[fut] = run
    progress = Progress(f"sweep {sweep.name}", total, n_done, stream)
    completed = distributed.as_completed(list(futures))
    try:
        for fut in completed:
            run = futures[fut]
            try:
                result = fut.result()
            except CancelledError:
                _fail(report, sweep, run, RuntimeError("the task was cancelled (its scheduler or client went away)"),
                      progress)
            except Exception as err:
                if fut.status != "error":
                    # the result was lost with its worker after the task finished (the status then is "lost" or
                    # "pending"): Dask computes the task again, so wait for it once more instead of giving up on it
                    completed.add(fut)
                    continue
                _fail(report, sweep, run, err, progress, fut.traceback())
            else:
                path = save_run(out, run, result, sweep.name, sweep.label(run.point))
                report.computed += 1
                report.task_times_s.append(float(result["info"]["wall_time_s"]))
                progress.advance()
                if on_result is not None:
                    on_result(run, path)
            del futures[fut]
            fut.release()
    except BaseException:   # KeyboardInterrupt, or an error in on_result: stop the rest, keep what is stored
        report.interrupted = True
        client.cancel(list(futures))
        progress.close()
        print(f"sweep {sweep.name}: stopped; {progress.done} of {total} runs are stored in {out / RUNS_DIR}; run the "
              f"same command again to compute the other {total - progress.done}", file=stream, flush=True)
        raise
    progress.close()


def _fail(report, sweep, run, err, progress, tb=None):
    text = f"{type(err).__name__}: {err}"
    tb_text = "".join(traceback.format_tb(tb)) if tb is not None else ""
    report.failed.append({"point": run.point, "label": sweep.label(run.point), "seed": run.seed, "key": run.key,
                          "error": text, "traceback": tb_text})
    progress.advance(failed=True)
    progress.note(f"  failed: {sweep.label(run.point)}, seed {run.seed}: {text}")
