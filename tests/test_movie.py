"""``puffviz movie`` / render_movie: the files decode (imageio, an independent reader) to the frames asked for, the
frames show a puff that moves, compare mode has two different halves, and bad arguments stop before anything is
written — also when rendering fails or is interrupted half way.
"""

import os

import numpy as np
import pytest

pytest.importorskip("pyvista")
iio = pytest.importorskip("imageio.v3")

from puffviz import cli  # noqa: E402
from puffviz.render.frames import RenderError  # noqa: E402
from puffviz.render.movie import render_movie  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")

SMALL = dict(particles=300, size=(160, 96), progress=False)


def frames_of(path):
    return iio.imread(path, index=None)[..., :3]


def non_background(frame):
    """Pixels clearly brighter than the dark background gradient (its brightest rows are about (42, 48, 64))."""
    return frame.max(axis=-1) > 110


def test_short_mp4_decodes_to_the_frames_asked_for(tmp_path):
    out = tmp_path / "short.mp4"
    result = render_movie("copper", out, collisions=False, frames=6, fps=12, **SMALL)
    assert out.exists() and result.path == out
    assert [p.name for p in tmp_path.iterdir()] == ["short.mp4"]        # no temporary file left
    video = frames_of(out)
    assert video.shape == (6, 96, 160, 3)
    import imageio.v2
    with imageio.v2.get_reader(out, format="FFMPEG") as reader:
        meta = reader.get_meta_data()
    assert meta["fps"] == pytest.approx(12, rel=0.01) and meta["codec"] == "h264"
    assert tuple(meta["size"]) == (160, 96)
    # not blank: every frame has drawn pixels (text, gauge, bar, particles) and contrast
    for frame in video:
        assert non_background(frame).sum() > 100
        assert frame.std() > 10
    # changes over time: the clock and the puff (its growth and the gauge's marker) differ from first to last
    diff = np.abs(video[0].astype(int) - video[-1].astype(int)).max(axis=-1)
    assert (diff > 60).sum() > 100
    assert result.frames == 6 and result.simulate_s > 0 and result.render_s > 0 and result.encode_s > 0
    assert result.end_time == pytest.approx((171 - 20) * 0.0254 / (6.55 - 0.4865), rel=0.02)


def test_gif_frame_count_and_size(tmp_path):
    out = tmp_path / "short.gif"
    render_movie("copper", out, collisions=False, frames=5, fps=10, **SMALL)
    video = frames_of(out)
    assert video.shape == (5, 96, 160, 3)
    assert not np.array_equal(video[0], video[-1])
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(out).st_mode & 0o777 == 0o666 & ~mask      # the permissions of any new file, not mkstemp's 0600


def test_collided_particles_are_coloured_differently(tmp_path):
    """The classroom puff with collisions, at its end (nearly every particle has collided): warm colours where
    the same puff without collisions is blue-grey."""
    kw = dict(frames=2, size=(320, 192), particles=400, progress=False, view_options=dict(show_stations=False))
    on, off = tmp_path / "on.gif", tmp_path / "off.gif"
    render_movie("classroom-puff", on, collisions=True, until_y_over_m=40, **kw)
    render_movie("classroom-puff", off, collisions=False, until_y_over_m=40, **kw)
    centre = (slice(40, 160), slice(60, 250))
    warm = {}
    for name, path in (("on", on), ("off", off)):
        frame = frames_of(path)[-1][centre].astype(int)
        px = frame[frame.max(axis=-1) > 110]
        assert len(px) > 100
        warm[name] = np.mean(px[:, 0] - px[:, 2] > 40)
    assert warm["off"] < 0.05 and warm["on"] > 0.5, warm


def test_compare_shows_two_viewports(tmp_path):
    out = tmp_path / "compare.gif"
    render_movie("classroom-puff", out, compare=True, frames=3, size=(320, 160), particles=400, progress=False,
                 until_y_over_m=40)
    video = frames_of(out)
    assert video.shape == (3, 160, 320, 3)
    last = video[-1].astype(int)
    left, right = last[:, :160], last[:, 160:]
    for half in (left, right):
        assert non_background(half).sum() > 150
    # different: the right one (with collisions) has warm particles, the left none; the halves differ as pictures
    body = (slice(30, 130), slice(30, 120))
    lpx, rpx = left[body][non_background(left[body])], right[body][non_background(right[body])]
    assert np.mean(lpx[:, 0] - lpx[:, 2] > 40) < 0.05 < 0.3 < np.mean(rpx[:, 0] - rpx[:, 2] > 40)
    assert np.abs(left - right).mean() > 2


def test_command_line_writes_the_movie(tmp_path, capsys):
    out = tmp_path / "cli.mp4"
    rc = cli.main(["movie", "--scene", "copper", "--out", str(out), "--no-collisions", "--size", "160x96",
                   "--frames", "4", "--particles", "200", "--color-by", "speed"])
    assert rc == 0
    assert frames_of(out).shape == (4, 96, 160, 3)
    captured = capsys.readouterr()
    assert "4 frames 160x96" in captured.out and "cli.mp4" in captured.out


@pytest.mark.parametrize("args, flag", [
    (["--scene", "no-such-scene"], "--scene"),
    (["--size", "0x96"], "--size"),
    (["--size", "-160x96"], "--size"),
    (["--size", "161x96"], "--size"),                       # odd
    (["--size", "168x96"], "--size"),                       # even, but not a multiple of 16 for mp4
    (["--size", "big"], "--size"),
    (["--color-by", "temperature"], "--color-by"),
    (["--fps", "0"], "--fps"),
    (["--frames", "1"], "--frames"),
    (["--particles", "0"], "--particles"),
    (["--until-y-over-m", "5"], "--until-y-over-m"),
    (["--collisions", "--compare"], "--compare"),
    (["--max-collisions", "0"], "--max-collisions"),
])
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, args, flag):
    out = tmp_path / "bad.mp4"
    argv = ["movie", "--scene", "copper", "--out", str(out), "--size", "160x96", "--frames", "3",
            "--particles", "100"]
    argv += args
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and flag in err, err
    assert list(tmp_path.iterdir()) == []


def test_bad_output_paths(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    (tmp_path / "dir.mp4").mkdir()
    for out, words in ((blocker / "movie.mp4", "not a folder"), (tmp_path / "missing" / "m.mp4", "does not exist"),
                       (tmp_path / "movie.avi", ".mp4 or .gif"), (tmp_path / "dir.mp4", "is a folder")):
        rc = cli.main(["movie", "--scene", "copper", "--out", str(out), "--size", "160x96", "--frames", "3"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "--out" in err and words in err and len(err.splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "dir.mp4"]
    # a gif may be any even size; odd is refused
    with pytest.raises(RenderError, match="even"):
        render_movie("copper", tmp_path / "odd.gif", size=(161, 96), frames=2, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "dir.mp4"]


@pytest.mark.parametrize("failure", [KeyboardInterrupt, RuntimeError])
def test_interrupt_or_error_leaves_no_file(tmp_path, monkeypatch, failure):
    """Ctrl-C (KeyboardInterrupt) or an error on the third frame: no movie, no temporary file, and an older movie
    of the same name is left as it was."""
    from puffviz.render import view
    out = tmp_path / "movie.mp4"
    out.write_bytes(b"an older movie")
    calls = {"n": 0}
    real = view.PuffView.screenshot

    def failing(self):
        calls["n"] += 1
        if calls["n"] == 3:
            raise failure("stop")
        return real(self)

    monkeypatch.setattr(view.PuffView, "screenshot", failing)
    with pytest.raises(failure):
        render_movie("copper", out, collisions=False, frames=6, **SMALL)
    assert [p.name for p in tmp_path.iterdir()] == ["movie.mp4"]
    assert out.read_bytes() == b"an older movie"


def test_simulated_ahead_gives_the_same_states_and_frames(tmp_path):
    """A movie simulated ahead in a child process (the default) shows exactly the states the same puffs reach in
    this process (the engine is deterministic for a seed): equal snapshots at every frame time, and the same mp4
    bytes as a movie simulated and drawn in turn. A failing child is reported, not hung on."""
    from puffviz.observe import AheadPuffs, Puffs
    from puffviz.render.frames import frame_times, prepare_scene

    scene, end = prepare_scene("classroom-puff", particles=300, until_y_over_m=30)
    times = frame_times(end, 5)
    ahead = AheadPuffs(scene, times, compare=True)
    here = Puffs(scene, compare=True)
    try:
        for t in times:
            got = ahead.observe(t).snapshots()
            want = here.observe(t).snapshots()
            for g, w in zip(got, want):
                np.testing.assert_array_equal(g.position, w.position)
                np.testing.assert_array_equal(g.collision_count, w.collision_count)
        assert ahead.advance_s > 0 and ahead.build_s > 0
    finally:
        ahead.close()
    a, b = tmp_path / "ahead.mp4", tmp_path / "in-turn.mp4"
    kw = dict(compare=True, frames=4, size=(320, 192), particles=300, until_y_over_m=30, progress=False)
    render_movie("classroom-puff", a, ahead=True, **kw)
    render_movie("classroom-puff", b, ahead=False, **kw)
    import imageio.v2 as iio
    ra, rb = iio.get_reader(str(a)), iio.get_reader(str(b))
    for fa, fb in zip(ra, rb):
        np.testing.assert_array_equal(fa, fb)
    bad = AheadPuffs(scene, [0.002, 0.001])        # the engine refuses to go back in time
    try:
        bad.observe(0.002)
        with pytest.raises(RuntimeError, match="the simulation failed: ValueError: advance"):
            bad.observe(0.001)
    finally:
        bad.close()
