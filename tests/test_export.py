"""``puffviz export``: the .vtp frames read back with pyvista (VTK's own XML reader) hold exactly the snapshots of an
independent run of the same scene and seed at the same times, and the .pvd (parsed here as plain XML) lists every
frame with its time.
"""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from puffviz import cli  # noqa: E402
from puffviz.render.export import export_frames  # noqa: E402
from puffviz.scenes import load_scene  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")


def test_frames_hold_the_snapshots_and_the_pvd_lists_them(tmp_path):
    frames = 4
    result = export_frames("copper-hollow-glass", tmp_path, frames=frames, particles=240, collisions=False,
                           until_y_over_m=60, progress=False)
    assert len(result.files) == frames
    # the .pvd, read as XML: one DataSet per frame, times at equal steps from 0, files that exist
    root = ET.parse(result.pvd).getroot()
    assert root.get("type") == "Collection"
    sets = root.find("Collection").findall("DataSet")
    times = np.array([float(d.get("timestep")) for d in sets])
    names = [d.get("file") for d in sets]
    assert len(sets) == frames and times[0] == 0.0
    np.testing.assert_allclose(np.diff(times), times[-1] / (frames - 1), rtol=1e-12)
    # the end: the puff's mean height at y/M = 60 at the mean rise speed of the two species (settling 48.6 and
    # 1.7 cm/s, as the scene file says)
    assert times[-1] == pytest.approx((60 - 20) * 0.0254 / (6.55 - 0.5 * (0.486 + 0.017)), rel=0.01)
    assert all((tmp_path / n).exists() for n in names)
    # ParaView's reader (through pyvista) sees the same series
    reader = pv.get_reader(str(result.pvd))
    np.testing.assert_allclose(reader.time_values, times)

    # an independent run of the same scene, seed and times
    scene = load_scene("copper-hollow-glass").with_changes(particles=240, collisions=False)
    sim = scene.build()
    for t, name in zip(times, names):
        sim.advance(t)
        snap = sim.snapshot()
        mesh = pv.read(tmp_path / name)
        assert mesh.n_points == 240 and mesh.n_cells == 240        # one vertex per particle
        np.testing.assert_array_equal(mesh.points, snap.position)
        np.testing.assert_array_equal(mesh.point_data["position"], snap.position)
        np.testing.assert_array_equal(mesh.point_data["velocity"], snap.velocity)
        np.testing.assert_array_equal(mesh.point_data["angular_velocity"], snap.angular_velocity)
        np.testing.assert_array_equal(mesh.point_data["diameter"], snap.diameter)
        np.testing.assert_array_equal(mesh.point_data["species"], snap.species)
        np.testing.assert_array_equal(mesh.point_data["collision_count"], snap.collision_count)
        assert float(mesh.field_data["time"][0]) == t
        assert list(mesh.field_data["species_names"]) == ["copper", "hollow glass"]
    assert set(np.unique(snap.species)) == {0, 1}
    assert not list(tmp_path.glob(".*"))                          # no temporary files left


def test_collision_counts_are_exported(tmp_path):
    result = export_frames("classroom-puff", tmp_path, frames=2, particles=300, collisions=True,
                           until_y_over_m=30, progress=False)
    last = pv.read(result.files[-1])
    counts = last.point_data["collision_count"]
    assert counts.dtype == np.int32 and counts.sum() > 0 and counts.sum() % 2 == 0


def test_command_line(tmp_path, capsys):
    out = tmp_path / "frames"
    rc = cli.main(["export", "--scene", "copper", "--out", str(out), "--frames", "3", "--particles", "100",
                   "--no-collisions", "--until-y-over-m", "30"])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["copper.pvd", "copper_0000.vtp", "copper_0001.vtp",
                                                     "copper_0002.vtp"]
    assert "copper.pvd" in capsys.readouterr().out


@pytest.mark.parametrize("args, flag", [
    (["--frames", "0"], "--frames"),
    (["--scene", "nope"], "--scene"),
    (["--particles", "-1"], "--particles"),
    (["--until-y-over-m", "nan"], "--until-y-over-m"),
])
def test_bad_arguments(tmp_path, capsys, args, flag):
    out = tmp_path / "frames"
    rc = cli.main(["export", "--scene", "copper", "--out", str(out), "--frames", "2", *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and flag in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_out_is_a_file(tmp_path, capsys):
    out = tmp_path / "a-file"
    out.write_text("x")
    rc = cli.main(["export", "--scene", "copper", "--out", str(out), "--frames", "2"])
    assert rc == 2 and "--out" in capsys.readouterr().err
    assert out.read_text() == "x"
