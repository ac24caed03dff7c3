"""``puffviz bench --quick``: the report is written, and the drag-refresh work-precision numbers show the real
property of the approximation — the error against an independent solve_ivp reference (eq. 1 with f continuous) falls
at first order as the refresh interval shrinks — rather than the code agreeing with itself.

The quick bench takes about six and a half minutes alone on two cores, and up to fifteen beside the rest of the suite:
most of it is the cold starts, which compile every kernel in fresh processes with empty numba caches, and the app's
sections in Chromium.
"""

import json

import pytest

from puffviz import bench
from puffviz.bench.framework import SNYDER_LUMLEY
from puffviz.cli import main


@pytest.fixture(scope="module")
def report(quick_bench_report):
    """The quick bench's report folder: it runs in a process of its own from the start of the session
    (tests/conftest.py: QuickBench), and a status other than 0 fails its tests with the end of its log."""
    return quick_bench_report


def test_report_and_plots_are_written(report):
    text = (report / "report.md").read_text()
    for section in ("Copper without collisions", "Drag refresh"):
        assert section in text
    for png in ("copper-timing.png", "drag-refresh-work-precision.png"):
        data = (report / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert f"]({png})" in text
    results = json.loads((report / "results.json").read_text())
    assert results["quick"] is True
    copper = results["sections"]["copper"]
    assert copper["eddies"] > 0 and copper["samples"] == 833
    # a cold start with an empty cache compiles; it must cost more than the warm run it precedes
    cold = copper["cold_empty_cache"][0]
    assert cold["build_s"] + cold["advance_s"] > copper["warm"]["default"]["total"]["median"]
    assert set(results["sections"]) == set(bench.SECTIONS)


def test_summary_table_holds_the_sections_headline_numbers(report):
    """summary.md (what the README's speed table copies) has one row per headline number of the sections, and its
    numbers are those of results.json."""
    summary = (report / "summary.md").read_text()
    results = json.loads((report / "results.json").read_text())["sections"]
    assert "| measurement | value |" in summary
    assert "no collisions: warm run" in summary and "with collisions: warm run" in summary
    speedup = results["sweep"]["configs"]["2 workers x 1 thread"]["speedup_vs_1_worker"]["median"]
    assert f"| {speedup:.2f} |" in summary


def test_two_runs_at_once_on_two_threads_give_the_run_alone(report):
    """The collisions section's two runs advanced at once on two threads (one numba thread each): each finds the
    collisions of the same scene run alone, since a run depends on its seed only, not on what other threads do
    meanwhile; and the ratio of their wall time to the run alone's is reported. Its size is the bench's to judge
    (about 1 on two free cores, 2 if the runs took turns): it is not a pass or fail here, on a busy machine."""
    together = json.loads((report / "results.json").read_text())["sections"]["collisions"]["two_at_once"]
    assert together["collisions"] and all(c[0] > 0 and c == [c[0]] * 3 for c in together["collisions"])
    assert together["ratio"]["median"] > 0 and together["both"]["median"] > 0


def test_collision_totals_section_counts_each_variant(report):
    """The totals section runs its four variants; each count is the engine's cumulative collision count, so the
    first 50 ms hold no more than the whole run, and another seed (other eddies) gives another total."""
    totals = json.loads((report / "results.json").read_text())["sections"]["totals"]["variants"]
    base = totals["as the scene is"]["total"]
    assert base > 0
    assert totals["seed 1"]["total"] != base
    assert all(v["first_50_ms"] <= v["total"] for v in totals.values())


def test_drag_refresh_error_falls_at_first_order(report):
    results = json.loads((report / "results.json").read_text())["sections"]["drag-refresh"]
    assert set(results["species"]) == set(SNYDER_LUMLEY)
    for name, s in results["species"].items():
        assert s["same_fluid_velocity"], name
        bound = [r for r in s["rows"] if r["error_bound"]]
        rows = [r for r in s["rows"] if not r["error_bound"]]
        assert rows[0]["interval_s"] is None
        # shrinking h never makes it worse; once h is shorter than the eddy lifetime it makes it strictly better
        for a, b in zip(rows, rows[1:]):
            for key in ("max_dx", "rms_dx", "max_dv", "rms_dv"):
                assert b[key] <= a[key] * (1 + 1e-9), (name, key, a["setting"], b["setting"])
        shorter = [r for r in rows[1:] if r["interval_s"] < 0.5 * results["eddy_lifetime"]]
        assert len(shorter) >= 2, name
        for a, b in zip(shorter, shorter[1:]):
            ratio = a["interval_s"] / b["interval_s"]
            for key in ("max_dx", "max_dv"):
                # first order: the error falls by about the factor h falls by
                assert 0.6 * ratio < a[key] / b[key] < 1.6 * ratio, (name, key, a["setting"], b["setting"])
        # the finest setting is far more accurate than the paper's choice, and far above the reference's own error
        assert rows[-1]["max_dv"] < 0.25 * rows[0]["max_dv"], name
        assert s["reference_floor_dv"] < 1e-3 * rows[-1]["max_dv"], name
        assert s["reference_floor_dx"] < 1e-3 * rows[-1]["max_dx"], name
        # the refreshes it costs are the ones the interval asks for
        assert rows[0]["refreshes_per_particle"] == 0
        assert rows[-1]["refreshes_per_particle"] > rows[-2]["refreshes_per_particle"] > 0
        # the error bound: a tighter tolerance is never less accurate, and never cheaper in refreshes; its velocity
        # error stays below the paper's choice (which holds f for a whole eddy)
        bound.sort(key=lambda r: -r["tolerance"])
        for a, b in zip(bound, bound[1:]):
            assert b["max_dv"] <= a["max_dv"] * (1 + 1e-9), (name, a["setting"], b["setting"])
            assert b["refreshes_per_particle"] >= a["refreshes_per_particle"], (name, a["setting"], b["setting"])
        assert bound[-1]["max_dv"] <= rows[0]["max_dv"], name


def test_unknown_section_is_a_clear_error(tmp_path, capsys):
    assert main(["bench", "--quick", "--out", str(tmp_path), "--sections", "copper,nonsense"]) == 2
    err = capsys.readouterr().err
    assert "--sections" in err and "nonsense" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(bench.BenchError, match="nonsense"):
        bench.run_bench(tmp_path, sections=["nonsense"])
    assert list(tmp_path.iterdir()) == []      # refused before anything was written


def test_gas_rates_follow_enskog_between_the_two_volume_fractions(report):
    """Over the same simulated time the gas at 0.10 collides more often than at 0.05 by Enskog's factor
    phi g(sigma) with the Carnahan-Starling contact value g = (1 - phi/2) / (1 - phi)^3: 2.29. With some 4,000 and
    9,000 collisions in the quick run the count ratio is good to about 2 % (one standard deviation); 10 % is 5."""
    gas = json.loads((report / "results.json").read_text())["sections"]["gas"]["fractions"]
    g = lambda phi: (1 - phi / 2) / (1 - phi) ** 3
    expected = 0.10 * g(0.10) / (0.05 * g(0.05))
    counts = {phi: gas[phi]["engine_runs"][0]["collisions"] for phi in ("0.05", "0.1")}
    assert gas["0.05"]["simulated_s"] == gas["0.1"]["simulated_s"]
    assert counts["0.1"] / counts["0.05"] == pytest.approx(expected, rel=0.10), counts
    assert "--peer-edmd" in (report / "report.md").read_text()       # without a peer the report says how


def test_compile_section_lists_kernels_and_a_scene_without_collisions_compiles_none_of_theirs(report):
    """Copper has independent eddies: neither of its runs compiles the coherent eddies' partition (only the two empty
    bodies that its dispatch chooses for an independent-eddy scene's constants, engine/partition.py: enter_next_cell)."""
    comp = json.loads((report / "results.json").read_text())["sections"]["compile"]
    free, coll = comp["without collisions"], comp["with collisions"]
    assert free["collision_kernels"] == []
    for cold in (free["cold"][0], coll["one_process"][0]):
        partition = [k for k in cold["kernels"] if k.startswith("engine.partition.")]
        assert partition and all(k.endswith("<locals>.<lambda>") for k in partition), partition
    assert "engine.collisions.run_block" in coll["collision_kernels"]
    # each engine kernel is compiled once, for one signature: numba's compile events count it (a counter started at
    # a literal 0 in block_pairs compiled sweep_rows, scan_far_into, scan_far, extended and _grow_pairs twice); a
    # compile ahead in a second process relies on it (engine/ahead.py)
    assert free["compiled_more_than_once"] == {} and coll["compiled_more_than_once"] == {}, \
        (free["compiled_more_than_once"], coll["compiled_more_than_once"])
    assert free["cold"][0]["kernels"] and free["cold"][0]["compile_s"] > 0
    assert coll["warm"][0]["compile_s"] == 0.0          # the second process loads every kernel from the cache


def test_a_cold_start_with_collisions_loads_the_event_loop_its_child_compiled_and_runs_the_same(report):
    """The default cold start with collisions: a child compiled the event loop (engine/ahead.py), so this process's
    compile events have no run_block, the one-process run's have it, and all runs (compiled ahead, in one process,
    from the filled cache) give the same statistics and collision log, hash for hash. Without collisions there is no
    Collider and nothing is compiled ahead."""
    comp = json.loads((report / "results.json").read_text())["sections"]["compile"]
    free, coll = comp["without collisions"], comp["with collisions"]
    cold, single = coll["cold"][0], coll["one_process"][0]
    assert [(j["kernel"], j["state"]) for j in cold["ahead"]] == [("engine.collisions.run_block", "done")]
    assert "engine.collisions.run_block" not in cold["kernels"]
    assert "engine.collisions.run_block" in single["kernels"] and single["ahead"] == []
    # the later start finds the child's marker and starts none
    assert [(j["kernel"], j["state"]) for j in coll["warm"][0]["ahead"]] == [("engine.collisions.run_block",
                                                                             "cached")]
    assert len(coll["result_shas"]) == 1 and len(free["result_shas"]) == 1
    assert cold["collisions"] > 0 and cold["logged"] == cold["collisions"]      # the hash holds a real log
    assert free["cold"][0]["ahead"] == []


def test_peer_edmd_folder_is_checked_before_anything_runs(tmp_path, capsys):
    assert main(["bench", "--sections", "gas", "--out", str(tmp_path / "o"), "--peer-edmd",
                 str(tmp_path / "nowhere")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "Cell").mkdir()
    (tmp_path / "Cell" / "mdCell.c").write_text("int N = 4000;\n")
    assert main(["bench", "--sections", "gas", "--out", str(tmp_path / "o"), "--peer-edmd",
                 str(tmp_path / "Cell")]) == 2
    err = capsys.readouterr().err
    assert "mdCell.h" in err and "mt19937ar.c" in err and not (tmp_path / "o").exists()


FAKE_PEER = r'''
#include <stdio.h>
double maxtime = 10;
int makesnapshots = 1;
double writeinterval = 1;
int initialconfig = 0;
double packfrac = 0.49;
int N = 4000;
int main() { printf("Collisions: %d\n", (int)(N * 1000 + packfrac * 100 + maxtime + initialconfig * 7)); return 0; }
'''


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler")
def test_the_peer_is_built_with_the_benchs_settings(tmp_path):
    """A stand-in for the peer whose reported count encodes its compile-time settings: the bench must set N,
    the packing fraction, the FCC start and the run length in the copy it compiles, and read the last count."""
    from puffviz.bench.gas import build_peer, run_peer
    src = tmp_path / "Cell"
    src.mkdir()
    (src / "mdCell.c").write_text(FAKE_PEER)
    (src / "mdCell.h").write_text("")
    (src / "mt19937ar.c").write_text("")
    exe = build_peer(src, tmp_path / "work", 500, 0.1, 20.0)
    out = run_peer(exe)
    assert out["collisions"] == 500 * 1000 + 10 + 20 + 7
    assert (src / "mdCell.c").read_text() == FAKE_PEER          # the user's copy is left as it was


def test_collision_accuracy_section_measures_the_stepped_detection(report):
    """The collision-accuracy section (--quick: 1,000 particles to 120 ms): the exact run is its own reference (all
    of its collisions found, no error); every stepped run's counts are the engine's (the first 50 ms hold no more
    than the whole run, and the share found is a share); the finer step finds more of the exact run's collisions
    in the first 50 ms and misses fewer overlaps, less deeply, than the step ten times coarser (the straight-line
    error of a step grows with the step); the work-precision plot is written."""
    text = (report / "report.md").read_text()
    assert "](collision-accuracy.png)" in text
    assert (report / "collision-accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads((report / "results.json").read_text())["sections"]["collision-accuracy"]
    assert set(data["scenes"]) == {"copper", "corn-pollen"}
    for name, s in data["scenes"].items():
        rows = s["rows"]
        exact = rows["exact"]
        assert exact["found_share"] == 1.0 and exact["max_abs_error"] == 0.0, name
        for label, r in rows.items():
            assert 0 < r["first_50_ms"] <= r["total"], (name, label)
            assert 0.0 <= r["found_share"] <= 1.0, (name, label)
        fine, coarse = rows["step 0.1 ms, reach"], rows["step 1 ms, reach"]
        assert fine["found_share_first_50_ms"] > coarse["found_share_first_50_ms"], name
        assert fine["missed_overlaps"] < coarse["missed_overlaps"], name
        assert fine["deepest_overlap"] < coarse["deepest_overlap"], name
        assert s["noise"]["found_share"] is None and s["noise"]["max_abs_error"] > 0, name


def test_paper_totals_section_counts_each_hypothesis(report):
    """The paper-totals section runs each variant on copper and corn pollen; its ways of counting one run are
    bound as they must be (distinct pairs <= binary collisions, particles that collided <= twice the distinct pairs
    and <= the particles; the collision counts of the particles add up to twice the binary collisions; the first
    50 ms no more than the whole run), and a wider release gap gives fewer collisions early (the lattice is less
    dense)."""
    data = json.loads((report / "results.json").read_text())["sections"]["paper-totals"]
    by_label = {v["label"]: v for v in data["variants"]}
    for v in data["variants"]:
        for name, c in v["scenes"].items():
            assert c["distinct_pairs"] <= c["total"], (v["label"], name)
            assert c["particles_collided"] <= min(2 * c["distinct_pairs"], 1000), (v["label"], name)
            assert c["first_50_ms"] <= c["total"] and c["per_particle_sum"] == 2 * c["total"], (v["label"], name)
        assert v["ratio"] == v["scenes"]["corn-pollen"]["total"] / v["scenes"]["copper"]["total"]
    base, wide = by_label["exact engine, default scenes"], by_label["gap 2 d"]
    for name in ("copper", "corn-pollen"):
        assert wide["scenes"][name]["first_50_ms"] < base["scenes"][name]["first_50_ms"], name


def test_the_median_interval_is_the_sign_test_s():
    """framework.median_interval against the textbook order statistics of the sign test's interval at 95 % (n = 9:
    the 2nd and 8th; n = 32: the 10th and 23rd; n = 5: none), and its coverage of a known median by simulation:
    at least 95 % of 4,000 lognormal samples of each size (the interval is conservative: its exact level is 0.961
    at n = 9 and 0.980 at n = 32), with a margin of three binomial standard errors (0.01)."""
    import numpy as np

    from puffviz.bench.framework import median_interval

    assert median_interval(np.arange(1.0, 10.0)) == (2.0, 8.0)
    assert median_interval(np.arange(1.0, 33.0)) == (10.0, 23.0)
    assert all(np.isnan(median_interval([1.0, 2.0, 3.0, 4.0, 5.0])))
    rng = np.random.default_rng(7)
    for n in (9, 15, 32):
        cover = np.mean([lo <= 1.0 <= hi for lo, hi in (median_interval(rng.lognormal(0.0, 0.3, n))
                                                         for _ in range(4000))])
        assert cover >= 0.95 - 0.01, (n, cover)
