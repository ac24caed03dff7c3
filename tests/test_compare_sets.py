"""Compare mode with any two of {no collisions, independent eddies, coherent eddies} (puffviz.observe.COMPARE_SETS):
the pair's parsing and scenes, a movie of two sets, the command line, the app, and a sweep over eddy_model."""

import numpy as np
import pytest

from puffviz import cli
from puffviz.observe import DEFAULT_COMPARE, Puffs, compare_pair, puff_scenes
from puffviz.render.frames import RenderError
from puffviz.render.movie import render_movie
from puffviz.scenes import load_scene


def test_compare_pair_parsing():
    """True is the paper's pair; a string or a tuple names two different sets; anything else is refused naming the
    allowed sets."""
    assert compare_pair(True) == DEFAULT_COMPARE == ("no-collisions", "independent")
    assert compare_pair(False) is None and compare_pair(None) is None
    assert compare_pair("no-collisions, coherent") == ("no-collisions", "coherent")
    assert compare_pair(("coherent", "independent")) == ("coherent", "independent")
    for bad in ("coherent", "coherent,coherent", "a,b", ("independent",), 3, "no-collisions,independent,coherent"):
        with pytest.raises(ValueError, match="no-collisions, independent, coherent"):
            compare_pair(bad)


def test_puff_scenes_of_each_pair():
    """Each set is the scene with the right switches; the default labels stay those of the paper's pair; same seed."""
    scene = load_scene("classroom-puff")
    scenes, labels = puff_scenes(scene, compare=True)
    assert labels == ["without collisions", "with collisions"]
    assert [(s.params.collisions, s.params.eddy_model) for s in scenes] == [(False, "independent"),
                                                                           (True, "independent")]
    scenes, labels = puff_scenes(scene, compare="no-collisions,coherent")
    assert [(s.params.collisions, s.params.eddy_model) for s in scenes] == [(False, "independent"),
                                                                           (True, "coherent")]
    assert labels == ["without collisions", "with collisions, coherent eddies"]
    scenes, labels = puff_scenes(scene, compare=("independent", "coherent"))
    assert [s.params.eddy_model for s in scenes] == ["independent", "coherent"]
    assert labels == ["with collisions, independent eddies", "with collisions, coherent eddies"]
    assert len({s.seed for s in scenes}) == 1
    with pytest.raises(ValueError, match="leave out collisions"):
        puff_scenes(scene, collisions=True, compare="independent,coherent")


def test_independent_against_coherent_puffs_differ_only_by_eddies():
    """Puffs of the pair (independent, coherent): the same release; after 20 ms both collided, the coherent one
    (a classroom puff of 300 particles, smaller than an eddy) far less; its particles see far fewer distinct fluid
    velocities (neighbours share their cell's)."""
    scene = load_scene("classroom-puff").with_changes(particles=300)
    puffs = Puffs(scene, compare=("independent", "coherent"))
    a, b = puffs.sims
    np.testing.assert_array_equal(a.snapshot().position, b.snapshot().position)
    puffs.advance(0.02)
    ca, cb = a.counters["collisions"], b.counters["collisions"]
    ua = np.unique(a.snapshot().fluid_velocity_seen, axis=0)
    ub = np.unique(b.snapshot().fluid_velocity_seen, axis=0)
    print(f"\n[compare independent | coherent] collisions {ca} | {cb}; distinct seen velocities {len(ua)} | {len(ub)}")
    assert ca > cb and len(ub) < len(ua) / 10


def test_movie_of_two_sets(tmp_path):
    """A gif of no-collisions | coherent: two viewports, both with particles; a bad pair is refused before anything
    is written."""
    import imageio.v3 as iio

    out = tmp_path / "pair.gif"
    render_movie("classroom-puff", out, compare="no-collisions,coherent", frames=3, size=(320, 160), particles=300,
                 progress=False, until_y_over_m=30)
    video = iio.imread(out, index=None)[..., :3]
    assert video.shape == (3, 160, 320, 3)
    last = video[-1].astype(int)
    for half in (last[:, :160], last[:, 160:]):
        assert (half.max(axis=-1) > 110).sum() > 100
    with pytest.raises(RenderError, match="compare"):
        render_movie("classroom-puff", tmp_path / "bad.gif", compare="coherent,nothing", frames=3, size=(320, 160))
    assert not (tmp_path / "bad.gif").exists()


def test_command_line_compare_pairs(tmp_path, capsys):
    """``--compare A,B`` takes a pair; ``--compare`` alone the default; a bad pair exits 2 with one line naming
    --compare, and writes nothing."""
    out = tmp_path / "m.gif"
    rc = cli.main(["movie", "--scene", "classroom-puff", "--out", str(out), "--compare", "independent,coherent",
                   "--size", "320x160", "--frames", "2", "--particles", "200", "--until-y-over-m", "25"])
    assert rc == 0 and out.exists()
    capsys.readouterr()
    bad = tmp_path / "bad.gif"
    rc = cli.main(["movie", "--scene", "classroom-puff", "--out", str(bad), "--compare", "coherent",
                   "--size", "320x160", "--frames", "2", "--particles", "200"])
    err = capsys.readouterr().err
    assert rc == 2 and "--compare" in err and len(err.strip().splitlines()) == 1 and not bad.exists()


def test_app_compare_sets(warm_engine):
    """The app's compare with the pair no-collisions | coherent: two puffs with those switches and labels; the URL
    parameter compare_sets takes the pairs offered and refuses others."""
    pytest.importorskip("panel")
    from puffviz.app import PuffApp
    from puffviz.app.serve import url_settings

    app = PuffApp(scene="classroom-puff", particles=300, compare=True, compare_sets="no-collisions,coherent")
    try:
        f = app.wait_for_frame(60)
        assert f.labels == ["without collisions", "with collisions, coherent eddies"]
        a, b = app.worker.puffs.sims
        assert (a.params.collisions, a.params.eddy_model) == (False, "independent")
        assert (b.params.collisions, b.params.eddy_model) == (True, "coherent")
    finally:
        app.close()
        app.worker.thread.join(10)
    given, problems = url_settings({"compare_sets": "independent,coherent"})
    assert given == {"compare_sets": "independent,coherent"} and not problems
    given, problems = url_settings({"compare_sets": "coherent,nothing"})
    assert not given and problems and "compare_sets" in problems[0]


def test_sweep_varies_eddy_model(tmp_path):
    """A sweep file may vary eddy_model like any Params field (its points carry it to the scene); a misspelt value
    is refused at load, naming the field."""
    from puffviz import sweep as sw

    path = tmp_path / "eddies.toml"
    path.write_text('[sweep]\nname = "eddies"\ntitle = "t"\nseeds = 1\n[fixed]\nparticles = 100\nduration = 0.005\n'
                    '[vary]\nscene = ["copper"]\neddy_model = ["independent", "coherent"]\n')
    sweep = sw.load_sweep(path)
    assert [s.params.eddy_model for s in sweep.scenes] == ["independent", "coherent"]
    sims = [s.build().advance(0.005) for s in sweep.scenes]
    assert all(sim.time == 0.005 for sim in sims)
    path.write_text(path.read_text().replace('"coherent"]', '"coherant"]'))
    with pytest.raises(sw.SweepError, match="eddy_model"):
        sw.load_sweep(path)
