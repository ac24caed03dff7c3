"""``puffviz sweep`` on a local Dask cluster of 2 worker processes (1 task thread, 1 numba thread each), started once
for this module.

What the results are compared against, and why the tolerances are what they are:

- the same scenes built directly (``load_scene(...).with_changes(...)``, not through the sweep file) and run one by
  one in this process with ``puffviz.analysis.run.run_scene`` (what ``puffviz run`` does: ~10 ms chunks) on
  numba's 2 threads. The engine is deterministic per seed and its sums do not depend on the thread count or on
  how often ``advance`` is called, so the workers' runs (one ``advance``, 1 thread) must be bitwise equal: any
  difference is a bug, not round-off;
- ``scipy.stats.t.interval`` on those in-process runs for the confidence intervals (1e-12 relative: the same
  numbers summed in another order);
- files on disk (count, modification time, the id written into each) for resuming and for a killed worker.

The in-process runs come first: with a cold numba cache they compile the kernels once, here, and the workers load
them from the on-disk cache (checked: no worker run takes compile time).
"""

import dataclasses
import json
import os
import signal
import time

import numba
import numpy as np
import pytest
from matplotlib.image import imread
from scipy import stats

from puffviz import sweep as sw
from puffviz.analysis.run import run_scene
from puffviz.cli import main
from puffviz.scenes import SceneError, load_scene

pytest.importorskip("distributed")

PARTICLES = 256
DURATION = 0.3       # s: the puff passes y/M = 41 and 73 (R11 windows of 50 ms full), not 171
LAG_WINDOW = 0.05
ALPHAS = (0.0089, 0.03)
RESTITUTIONS = (0.7, 1.0)
SEEDS = (0, 1, 2)
TINY = f"""
[sweep]
name = "tiny"
title = "Tiny copper sweep"
scene = "copper"
seeds = {len(SEEDS)}

[fixed]
particles = {PARTICLES}
duration = {DURATION}
lag_window = {LAG_WINDOW}

[vary]
volume_fraction = [{ALPHAS[0]}, {ALPHAS[1]}]
restitution = {{ start = {RESTITUTIONS[0]}, stop = {RESTITUTIONS[1]}, step = 0.3 }}
"""
COLD_COMPILE_S = 15.0   # a cold compile with collisions takes ~40 s; a warm 256-particle run takes ~0.2 s


def _direct_scene(alpha, e, seed):
    scene = load_scene("copper").with_changes(particles=PARTICLES, volume_fraction=alpha, restitution=e, seed=seed,
                                              lag_window=LAG_WINDOW)
    return dataclasses.replace(scene, duration=DURATION)


@pytest.fixture(scope="module")
def reference():
    """{(alpha, e, seed): engine.Statistics} run one by one in this process, and the numba threads used."""
    import io
    previous = numba.get_num_threads()
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    threads = numba.get_num_threads()
    try:
        runs = {(a, e, s): run_scene(_direct_scene(a, e, s), stream=io.StringIO()).statistics
                for a in ALPHAS for e in RESTITUTIONS for s in SEEDS}
    finally:
        numba.set_num_threads(previous)
    return runs, threads


@pytest.fixture(scope="module")
def client(reference):
    with sw.local_cluster(workers=2, numba_threads=1) as c:
        c.wait_for_workers(2)
        yield c


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweepfile") / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture(scope="module")
def computed(client, tiny_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny-sweep")
    sweep = sw.load_sweep(tiny_file)
    report = sw.run_sweep(sweep, out, client=client, stream=_Sink())
    return sweep, out, report


class _Sink:
    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def _point_of(sweep, run):
    values = sweep.points[run.point]
    return values["volume_fraction"], values["restitution"], run.seed


# ---------------------------------------------------------------------- the volume-fraction knob
def test_volume_fraction_override_sets_the_lateral_period():
    """alpha = N (pi/6) d³ / (W² H) with H the lattice height (the scenes' release rule), solved for W here; 1e-12
    relative (a square root of the same product)."""
    base = load_scene("copper")
    d = base.species[0].diameter
    for alpha in (0.00445, 0.0089, 0.03):
        scene = base.with_changes(volume_fraction=alpha)
        assert scene.release.volume_fraction == alpha
        n = scene.release.count
        height = 32 * 2 * d
        w = np.sqrt(n * np.pi / 6 * d ** 3 / (alpha * height))
        np.testing.assert_allclose(scene.physical_params().lateral_period, w, rtol=1e-12)
    for bad in (0.0, -0.01, 0.6, "dense", True):
        with pytest.raises(SceneError, match="volume_fraction"):
            base.with_changes(volume_fraction=bad)
    with pytest.raises(SceneError, match="volume_fraction.*smaller than the lattice"):
        base.with_changes(volume_fraction=0.3)   # W = 0.87 mm < the 1.86 mm wide lattice


# ---------------------------------------------------------------------- the sweep file
def test_tiny_sweep_points_and_keys(tiny_file):
    sweep = sw.load_sweep(tiny_file)
    assert sweep.axes == (("volume_fraction", ALPHAS), ("restitution", RESTITUTIONS))
    assert sweep.points == tuple({"volume_fraction": a, "restitution": e} for a in ALPHAS for e in RESTITUTIONS)
    assert [(_point_of(sweep, r)) for r in sweep.runs] == [(a, e, s) for a in ALPHAS for e in RESTITUTIONS
                                                           for s in SEEDS]
    # each run's scene is the one built directly (same key: the key hashes every physical field and the seed)
    for run in sweep.runs:
        direct = _direct_scene(*_point_of(sweep, run))
        assert sw.run_key(direct) == run.key
        assert dataclasses.replace(direct, source=run.scene.source) == run.scene
    assert len({r.key for r in sweep.runs}) == len(sweep.runs)
    # cosmetic fields do not change the key; a physical one or the seed does
    scene = sweep.runs[0].scene
    assert sw.run_key(dataclasses.replace(scene, name="other", title="t", description="d")) == sweep.runs[0].key
    assert sw.run_key(scene.with_changes(seed=99)) != sweep.runs[0].key
    assert sw.run_key(scene.with_changes(tangential_restitution=0.5)) != sweep.runs[0].key


def test_a_sweep_varies_the_eddy_model(tmp_path, capsys):
    """eddy_model is an engine.Params field like any other: a sweep over the two models gives one point each, whose
    runs' scenes carry it (compared with the scene built directly, by run key) and differ only there; a model that
    does not exist is refused up front, naming the file's field and the choices."""
    path = tmp_path / "eddies.toml"
    path.write_text("[sweep]\nscene = 'copper'\nseeds = 2\n[fixed]\nparticles = 200\nduration = 0.01\n"
                    "collisions = true\n[vary]\neddy_model = ['independent', 'coherent']\n")
    sweep = sw.load_sweep(path)
    assert sweep.axes == (("eddy_model", ("independent", "coherent")),)
    assert [r.scene.params.eddy_model for r in sweep.runs] == ["independent"] * 2 + ["coherent"] * 2
    for run in sweep.runs:
        direct = load_scene("copper").with_changes(particles=200, collisions=True,
                                                   eddy_model=run.scene.params.eddy_model, seed=run.scene.seed)
        assert sw.run_key(dataclasses.replace(direct, duration=0.01)) == run.key
    assert len({r.key for r in sweep.runs}) == 4
    path.write_text(path.read_text().replace("'coherent'", "'swirly'"))
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "eddy_model" in err and "swirly" in err and "Traceback" not in err, err


def test_ranges(tmp_path):
    """Ranges against numpy's linspace / geomspace and the plain arithmetic of start + k step (rounded to 12
    significant digits, so 0.1 steps give 0.3, not 0.30000000000000004)."""
    path = tmp_path / "ranges.toml"
    path.write_text("[sweep]\nscene = 'copper'\nseeds = 1\n[fixed]\nduration = 0.01\n[vary]\n"
                    "particles = { start = 100, stop = 400, num = 4 }\n"
                    "restitution = { start = 0.7, stop = 1.0, step = 0.1 }\n"
                    "sample_interval = { start = 1e-4, stop = 1e-3, num = 3, log = true }\n")
    axes = dict(sw.load_sweep(path).axes)
    assert axes["particles"] == (100, 200, 300, 400) and all(type(v) is int for v in axes["particles"])
    assert axes["restitution"] == (0.7, 0.8, 0.9, 1.0)
    np.testing.assert_allclose(axes["sample_interval"], np.geomspace(1e-4, 1e-3, 3), rtol=1e-11)


def test_shipped_sweep_files_are_valid():
    """The example sweeps ship as package data and load by name."""
    names = sw.list_sweeps()
    assert {"copper-volume-fraction", "restitution"} <= set(names)
    for name in names:
        sweep = sw.load_sweep(name)
        assert sweep.runs and len(sweep.runs) == len(sweep.points) * len(sweep.seeds)
        assert sweep.source == f"{name}.toml"


def test_binary_or_unknown_sweep_file_is_refused(tmp_path, capsys):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"[sweep]\nname = '\xff\xfe'\n")
    with pytest.raises(sw.SweepError, match="binary.toml: not a text file"):
        sw.load_sweep(path)
    with pytest.raises(sw.SweepError, match="unknown sweep 'no-such-sweep'.*copper-volume-fraction"):
        sw.load_sweep("no-such-sweep")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "not a text file" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


BAD_FILES = [
    # (what is wrong, file text, words the message must contain)
    ("unknown parameter", "[sweep]\nscene = 'copper'\nseeds = 2\n[vary]\nrestitutoin = [0.5, 1.0]\n",
     ["[vary]", "unknown parameter", "restitutoin"]),
    ("empty list", "[sweep]\nscene = 'copper'\nseeds = 2\n[vary]\nrestitution = []\n",
     ["[vary]", "restitution", "empty"]),
    ("empty range (num)", "[sweep]\nscene = 'copper'\nseeds = 2\n[vary]\nrestitution = {start = 0.5, stop = 1.0, "
     "num = 0}\n", ["[vary]", "restitution", "empty"]),
    ("empty range (step)", "[sweep]\nscene = 'copper'\nseeds = 2\n[vary]\nrestitution = {start = 1.0, stop = 0.5, "
     "step = 0.1}\n", ["[vary]", "restitution", "empty"]),
    ("value the scene rejects", "[sweep]\nscene = 'copper'\nseeds = 2\n[vary]\nrestitution = [0.5, 1.5]\n",
     ["[vary]", "restitution = 1.5", "<= 1"]),
    ("volume fraction too dense for the lattice", "[sweep]\nscene = 'copper'\nseeds = 2\n[vary]\n"
     "volume_fraction = [0.0089, 0.3]\n", ["[vary]", "volume_fraction = 0.3", "smaller than the lattice"]),
    ("fixed value the scene rejects", "[sweep]\nscene = 'copper'\nseeds = 2\n[fixed]\nparticles = 0\n",
     ["[fixed]", "particles"]),
    ("unknown base scene", "[sweep]\nscene = 'no-such-scene'\nseeds = 2\n", ["[sweep]", "scene", "no-such-scene"]),
    ("unknown scene on an axis", "[sweep]\nseeds = 2\n[vary]\nscene = ['copper', 'unobtainium']\n",
     ["[vary]", "scene", "unobtainium"]),
    ("seeds < 1", "[sweep]\nscene = 'copper'\nseeds = 0\n", ["[sweep]", "seeds = 0"]),
    ("seeds missing", "[sweep]\nscene = 'copper'\n", ["[sweep]", "seeds is missing"]),
    ("a period the release sets", "[sweep]\nscene = 'copper'\nseeds = 1\n[vary]\nlateral_period = [0.01]\n",
     ["[vary]", "lateral_period", "volume_fraction"]),
    ("range with num and step", "[sweep]\nscene = 'copper'\nseeds = 1\n[vary]\nrestitution = {start = 0.5, "
     "stop = 1.0, num = 3, step = 0.1}\n", ["[vary]", "restitution", "exactly one of num and step"]),
    ("a value listed twice", "[sweep]\nscene = 'copper'\nseeds = 1\n[vary]\nrestitution = [0.5, 0.5]\n",
     ["[vary]", "restitution", "more than once"]),
    ("a parameter in [fixed] and [vary]", "[sweep]\nscene = 'copper'\nseeds = 1\n[fixed]\nrestitution = 0.5\n"
     "[vary]\nrestitution = [0.5, 1.0]\n", ["restitution", "both [fixed] and [vary]"]),
    ("an unknown table key", "[sweep]\nscene = 'copper'\nseeds = 1\nseed = 3\n", ["[sweep]", "seed"]),
    ("a run that would never end", "[sweep]\nscene = 'copper'\nseeds = 1\n[fixed]\nmean_flow = -6.55\n",
     ["[fixed]", "mean_flow", "duration"]),
]


@pytest.mark.parametrize("case, text, words", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_bad_sweep_file_is_refused_naming_the_field(case, text, words, tmp_path):
    path = tmp_path / "bad-sweep.toml"
    path.write_text(text)
    with pytest.raises(sw.SweepError) as err:
        sw.load_sweep(path)
    message = str(err.value)
    for word in words:
        assert word in message, (case, word, message)
    assert "bad-sweep.toml" in message, message


def test_bad_sweep_file_is_refused_before_any_task_starts(client, tmp_path, capsys):
    """Only the last point is bad: nothing may reach the scheduler (its transition counter does not move) and no
    run folder is made."""
    path = tmp_path / "late-error.toml"
    path.write_text("[sweep]\nscene = 'copper'\nseeds = 2\n[fixed]\nparticles = 64\nduration = 0.01\n[vary]\n"
                    "restitution = [0.9, 1.0]\nvolume_fraction = [0.0089, 0.02, 0.3]\n")
    count = lambda: client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.transition_counter)
    idle = lambda: client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) == 0
    deadline = time.time() + 10
    while not idle() and time.time() < deadline:   # tasks of an earlier test may still be being forgotten
        time.sleep(0.05)
    before = count()
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--scheduler", client.scheduler.address]) == 2
    err = capsys.readouterr().err
    assert "late-error.toml" in err and "volume_fraction = 0.3" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert count() == before
    assert not (out / sw.RUNS_DIR).exists()


# ---------------------------------------------------------------------- running
def test_sweep_on_two_workers_equals_runs_one_by_one_in_process(computed, reference):
    sweep, out, report = computed
    ref, in_process_threads = reference
    assert report.computed == len(sweep.runs) == 12 and report.reused == 0 and not report.failed
    assert report.workers == 2
    pids = set()
    for run in sweep.runs:
        arrays, meta = sw.load_run(sw.run_path(out, run.key))
        expected = ref[_point_of(sweep, run)]
        for field in expected._fields:
            np.testing.assert_array_equal(arrays[field], np.asarray(getattr(expected, field)), err_msg=field)
        assert meta["seed"] == run.seed and meta["key"] == run.key
        assert meta["numba_threads"] == 1
        assert meta["engine"] == sw.engine_version(), "the engine's sources changed during the test"
        assert meta["wall_time_s"] < COLD_COMPILE_S, meta   # loaded from the numba cache, not compiled
        pids.add(meta["pid"])
    assert os.getpid() not in pids and len(pids) == 2   # both workers ran, neither is this process
    if numba.config.NUMBA_NUM_THREADS >= 2:
        assert in_process_threads == 2   # so the equality above also checks independence of the thread count
    # the stored files are all there is: no temporary file left behind
    assert sorted(p.name for p in (out / sw.RUNS_DIR).iterdir()) == sorted(f"{r.key}.npz" for r in sweep.runs)


def test_aggregate_matches_scipy_t_intervals(computed, reference):
    sweep, out, _ = computed
    ref, _ = reference
    agg = sw.aggregate(out)
    assert [p.values for p in agg.points] == list(sweep.points)
    for p in agg.points:
        runs = [ref[(p.values["volume_fraction"], p.values["restitution"], s)] for s in SEEDS]
        assert p.n_runs == p.n_expected == len(SEEDS) and p.seeds == list(SEEDS)
        for name, samples in (("collisions_total", np.array([r.collisions[-1] for r in runs], float)),
                              ("lateral_dispersion", np.stack([r.lateral_dispersion for r in runs])),
                              ("lateral_velocity_variance", np.stack([r.lateral_velocity_variance for r in runs])),
                              ("r11", np.stack([r.r11 for r in runs]))):
            e = p.stats[name]
            mean = samples.mean(axis=0)
            sem = stats.sem(samples, axis=0)
            with np.errstate(invalid="ignore"):
                lo, hi = stats.t.interval(0.95, len(runs) - 1, loc=mean, scale=sem)
            spread = np.isfinite(sem) & (sem > 0)
            np.testing.assert_allclose(e.mean, mean, rtol=1e-12, atol=0, err_msg=name)
            np.testing.assert_allclose(e.low[spread], lo[spread], rtol=1e-12, atol=0, err_msg=name)
            np.testing.assert_allclose(e.high[spread], hi[spread], rtol=1e-12, atol=0, err_msg=name)
            # no spread (R11 at lag 0 is 1 in every run; <X²> at t = 0): the interval is the mean itself
            same = np.isfinite(sem) & (sem == 0)
            np.testing.assert_array_equal(e.half_width[same], 0.0)
        # y/M = 171 is not reached in 0.3 s: no data, so no mean and no interval (not zeros)
        r11 = p.stats["r11"]
        assert np.all(np.isnan(r11.mean[2])) and np.all(r11.n[2] == 0)
        assert np.all(np.isfinite(r11.mean[:2])) and np.all(r11.n[:2] == len(SEEDS))
    # the files written next to the runs say the same
    summary = json.loads((out / sw.AGGREGATE_JSON).read_text())
    for p, entry in zip(agg.points, summary["points"]):
        assert entry["collisions_total"]["mean"] == float(p.stats["collisions_total"].mean)
        assert entry["collisions_total"]["ci_low"] == float(p.stats["collisions_total"].low)
    rows = (out / sw.COLLISIONS_CSV).read_text().splitlines()
    assert rows[0].startswith("point,volume_fraction,restitution,scene,particles,collisions,runs,collisions_mean")
    assert len(rows) == 1 + len(agg.points)
    with np.load(out / sw.AGGREGATE_NPZ) as data:
        np.testing.assert_array_equal(data["point3/r11/mean"], agg.points[3].stats["r11"].mean)


def test_figures_of_a_sweep(computed, tmp_path, capsys):
    _, out, _ = computed
    assert main(["figures", "--sweep", str(out), "--out", str(tmp_path)]) == 0
    for name in ("sweep-dispersion.png", "sweep-r11.png", "sweep-collisions.png"):
        image = imread(tmp_path / name)
        assert image.shape[0] > 500 and image.shape[1] > 1000
        # drawn on: a good share of the pixels is neither white nor the frame
        assert (image[..., :3].mean(axis=2) < 0.9).mean() > 0.01, name
    assert "4 point(s), 12 run(s)" in capsys.readouterr().out
    assert main(["figures", "--sweep", str(tmp_path)]) == 2   # not a sweep folder
    assert "--sweep" in capsys.readouterr().err


def test_stopped_sweep_resumes_without_recomputing(client, tiny_file, reference, tmp_path):
    """Stopped (KeyboardInterrupt) after 5 runs are stored: exactly those 5 are on disk; a rerun computes the other 7
    and leaves the 5 untouched (same file, same id written into it)."""
    sweep = sw.load_sweep(tiny_file)
    stored = []

    def stop_after_five(run, path):
        stored.append(path)
        if len(stored) == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sw.run_sweep(sweep, tmp_path, client=client, stream=_Sink(), on_result=stop_after_five)
    files = sorted((tmp_path / sw.RUNS_DIR).glob("*.npz"))
    assert sorted(files) == sorted(stored) and len(files) == 5
    before = {p.name: (p.stat().st_mtime_ns, sw.load_run(p)[1]["saved_id"]) for p in files}
    sink = _Sink()
    report = sw.run_sweep(sweep, tmp_path, client=client, stream=sink)
    assert (report.reused, report.computed, report.failed) == (5, 7, [])
    assert "5 stored already, 7 to compute" in sink.text
    after = sorted((tmp_path / sw.RUNS_DIR).glob("*.npz"))
    assert len(after) == 12
    for name, (mtime, saved_id) in before.items():
        p = tmp_path / sw.RUNS_DIR / name
        assert (p.stat().st_mtime_ns, sw.load_run(p)[1]["saved_id"]) == (mtime, saved_id)
    ref, _ = reference
    for run in sweep.runs:
        arrays, _ = sw.load_run(sw.run_path(tmp_path, run.key))
        np.testing.assert_array_equal(arrays["lateral_dispersion"], ref[_point_of(sweep, run)].lateral_dispersion)
    # a third call has nothing to do
    assert sw.run_sweep(sweep, tmp_path, client=client, stream=_Sink()).computed == 0


def test_killed_worker_loses_no_result_and_the_sweep_completes(client, tiny_file, reference, tmp_path):
    """After the first run is stored, the worker process holding a task is killed (SIGKILL, by pid). Dask reschedules
    its tasks; every stored file stays as it was, the sweep completes, and the numbers are still the in-process
    ones."""
    sweep = sw.load_sweep(tiny_file)
    killed = {}

    def kill_a_busy_worker(run, path):
        if killed:
            return
        processing = {w: keys for w, keys in client.processing().items() if keys}
        assert processing, "no worker holds a task after the first result"
        worker = sorted(processing, key=lambda w: -len(processing[w]))[0]
        pid = client.run(os.getpid, workers=[worker])[worker]
        killed.update(pid=pid, keys=set(processing[worker]), stored={
            p.name: p.stat().st_mtime_ns for p in (tmp_path / sw.RUNS_DIR).glob("*.npz")})
        os.kill(pid, signal.SIGKILL)

    report = sw.run_sweep(sweep, tmp_path, client=client, stream=_Sink(), on_result=kill_a_busy_worker)
    assert killed and killed["keys"]
    assert not report.failed and report.computed == 12
    deadline = time.time() + 10
    while time.time() < deadline and _alive(killed["pid"]):
        time.sleep(0.1)
    assert not _alive(killed["pid"])
    for name, mtime in killed["stored"].items():   # nothing stored before the kill was touched
        assert (tmp_path / sw.RUNS_DIR / name).stat().st_mtime_ns == mtime
    ref, _ = reference
    rerun = 0
    for run in sweep.runs:
        arrays, meta = sw.load_run(sw.run_path(tmp_path, run.key))
        if sw.TASK_PREFIX + run.key in killed["keys"]:
            assert meta["pid"] != killed["pid"]   # computed again elsewhere
            rerun += 1
        for field in ("lateral_dispersion", "lateral_velocity_variance", "r11", "collisions"):
            np.testing.assert_array_equal(arrays[field], np.asarray(getattr(ref[_point_of(sweep, run)], field)))
    assert rerun == len(killed["keys"])
    client.wait_for_workers(2, timeout=30)   # the nanny restarted it, for the tests after this one



def test_a_result_lost_with_its_worker_is_computed_again(client, tiny_file, reference, tmp_path):
    """A run that has finished on a worker but whose result the driver has not fetched yet, when that worker dies:
    Dask computes it again, and the driver must wait for it instead of reporting the run failed. Made
    deterministic: after the first result is stored, wait until another task's result sits in a worker's memory,
    kill that worker, and hold the driver until its client has heard of the loss (so that the future is no longer
    "finished" when the driver gets to it)."""
    sweep = sw.load_sweep(tiny_file)
    killed = {}

    def kill_a_worker_holding_a_result(run, path):
        if killed:
            return
        mine = sw.TASK_PREFIX + run.key
        deadline = time.time() + 30
        held = {}
        while not held and time.time() < deadline:
            held = {str(k): w for k, w in client.who_has().items() if str(k).startswith(sw.TASK_PREFIX)
                    and str(k) != mine and w and not sw.run_path(tmp_path, str(k)[len(sw.TASK_PREFIX):]).exists()}
            time.sleep(0.005)
        assert held, "no finished result waited in a worker's memory"
        key, workers = sorted(held.items())[0]
        pid = client.run(os.getpid, workers=list(workers))[workers[0]]
        killed.update(pid=pid, key=key)
        os.kill(pid, signal.SIGKILL)
        # hold the driver until this client has heard that the result is gone (its future is then "lost", or
        # "pending" again while the task is recomputed)
        deadline = time.time() + 20
        while time.time() < deadline and client.futures[key].status == "finished":
            time.sleep(0.002)
        killed["status"] = client.futures[key].status

    report = sw.run_sweep(sweep, tmp_path, client=client, stream=_Sink(), on_result=kill_a_worker_holding_a_result)
    assert killed and killed["status"] != "finished"
    assert report.failed == [] and report.computed == 12
    ref, _ = reference
    for run in sweep.runs:
        arrays, meta = sw.load_run(sw.run_path(tmp_path, run.key))
        if sw.TASK_PREFIX + run.key == killed["key"]:
            assert meta["pid"] != killed["pid"]   # its lost result was computed again elsewhere
        for field in ("lateral_dispersion", "lateral_velocity_variance", "r11", "collisions"):
            np.testing.assert_array_equal(arrays[field], np.asarray(getattr(ref[_point_of(sweep, run)], field)))
    client.wait_for_workers(2, timeout=30)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie (killed, not yet reaped by its nanny) counts as dead
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_failed_runs_are_reported_and_the_others_complete(client, tmp_path, capsys):
    """A point whose puff falls below the decay law's origin passes validation (the release is above it) but its runs
    raise in the engine: they are reported with the point and the error, the other point's runs are stored, and
    the command exits 1."""
    path = tmp_path / "falling.toml"
    path.write_text("[sweep]\nname = 'falling'\nscene = 'copper'\nseeds = 2\n[fixed]\nparticles = 64\n"
                    "duration = 0.3\n[vary]\nmean_flow = [6.55, -6.55]\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--scheduler", client.scheduler.address]) == 1
    captured = capsys.readouterr()
    assert "failed: mean_flow=-6.55, seed 0: RuntimeError" in captured.err
    assert "failed: mean_flow=-6.55, seed 1: RuntimeError" in captured.err
    assert "virtual origin" in captured.err
    assert "4/4 runs" not in captured.err and "2/4 runs done, 0 left, 2 failed" in captured.err
    sweep = sw.load_sweep(path)
    stored = {p.stem for p in (out / sw.RUNS_DIR).glob("*.npz")}
    assert stored == {r.key for r in sweep.runs if sweep.points[r.point]["mean_flow"] > 0}
    failures = json.loads((out / sw.FAILURES_FILE).read_text())
    assert sorted(f["seed"] for f in failures) == [0, 1]
    assert all(f["label"] == "mean_flow=-6.55" and "RuntimeError" in f["error"] for f in failures)
    agg = sw.aggregate(out)
    assert [(p.n_runs, p.n_expected) for p in agg.points] == [(2, 2), (0, 2)]


def test_run_key_is_the_same_in_another_process(client, tiny_file):
    sweep = sw.load_sweep(tiny_file)
    scenes = [r.scene for r in sweep.runs[:3]]
    assert client.gather(client.map(sw.run_key, scenes, pure=False)) == [r.key for r in sweep.runs[:3]]


def test_cli_refuses_workers_with_a_scheduler(tiny_file, tmp_path, capsys):
    assert main(["sweep", str(tiny_file), "--out", str(tmp_path), "--scheduler", "tcp://127.0.0.1:1",
                 "--workers", "2"]) == 2
    assert "--workers" in capsys.readouterr().err


def test_cli_on_its_own_local_cluster(tmp_path, capsys):
    """Without --scheduler the command starts (and stops) a local cluster; a second call finds every run stored."""
    path = tmp_path / "two-runs.toml"
    path.write_text("[sweep]\nname = 'two-runs'\nscene = 'copper'\nseeds = 2\n[fixed]\nparticles = 64\n"
                    "duration = 0.02\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--threads", "1"]) == 0
    captured = capsys.readouterr()
    assert "local Dask cluster: 1 worker process(es), 1 numba thread(s) each" in captured.err
    assert "2/2 runs done, 0 left, 0 failed" in captured.err
    assert "2 runs (0 stored before, 2 computed, 0 failed)" in captured.out
    assert len(list((out / sw.RUNS_DIR).glob("*.npz"))) == 2
    assert main(["sweep", str(path), "--out", str(out)]) == 0
    assert "2 runs (2 stored before, 0 computed, 0 failed)" in capsys.readouterr().out


def test_runs_of_two_engine_versions_are_flagged(computed, tmp_path, capsys):
    import shutil
    sweep, out, _ = computed
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    run = sweep.runs[0]
    arrays, meta = sw.load_run(sw.run_path(copy, run.key))
    sw.save_run(copy, run, {"arrays": arrays, "info": {**meta, "engine": "engine-0000000000000000"}})
    agg = sw.aggregate(copy)
    assert agg.points[0].engines == sorted({meta["engine"], "engine-0000000000000000"})
    assert "2 engine versions" in capsys.readouterr().err
    assert [len(p.engines) for p in agg.points[1:]] == [1, 1, 1]
