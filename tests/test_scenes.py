"""The four Snyder & Lumley scenes and scene-file validation.

References: the release rules of the paper's puffs as the scenes fix them (puffviz/scenes.py: lattice 20 x 32 x 20,
gap one diameter so centre spacing
2d, centre at y/M = 20, initial velocity = mean flow - terminal velocity, lateral period from the volume fraction
alpha = N (pi/6) d³ / (W² H) = 0.0089 with H = 32 x 2d), recomputed here; the terminal velocity from the brentq
force balance of tests/conftest.py; and, for bad files, the rule that the error names the field and the allowed
range.
"""

import math

import numpy as np
import pytest

from puffviz.scenes import SceneError, list_scenes, load_scene

pytestmark = pytest.mark.usefixtures("single_numba_thread")

M = 0.0254
V = 6.55
SCENES = {"hollow-glass": (46.5e-6, 260.0), "corn-pollen": (87.0e-6, 1000.0), "glass": (87.0e-6, 2500.0),
          "copper": (46.5e-6, 8900.0)}


def test_the_four_scenes_are_shipped():
    assert set(SCENES) <= set(list_scenes())


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_release_follows_the_design(name, terminal_speed):
    """Lattice, spacing, centre, initial velocity and volume fraction of each preset, recomputed independently.

    Tolerances: positions and the period are built from the same few operations, so 1e-9 relative; the initial
    velocity is compared with the brentq terminal velocity to 1e-9 relative.
    """
    d, rho_p = SCENES[name]
    scene = load_scene(name)
    assert [(s.diameter, s.density) for s in scene.species] == [(d, rho_p)]
    assert scene.until_y_over_m == 171.0
    a = scene.initial_arrays()
    x = a["positions"]
    n = 12800
    assert x.shape == (n, 3) and a["velocities"].shape == (n, 3)
    np.testing.assert_array_equal(a["diameters"], d)
    np.testing.assert_array_equal(a["densities"], rho_p)

    # a 20 x 32 x 20 lattice (x, y, z) with centre spacing 2d, every site used once
    index = np.rint((x - x.min(axis=0)) / (2 * d))
    np.testing.assert_allclose(index * 2 * d + x.min(axis=0), x, rtol=0, atol=1e-9 * d)
    assert [len(np.unique(index[:, c])) for c in range(3)] == [20, 32, 20]
    assert len({tuple(row) for row in index.astype(int)}) == n
    # centred at y/M = 20 (and on the axis laterally)
    np.testing.assert_allclose(x.mean(axis=0), [0.0, 20 * M, 0.0], rtol=0, atol=1e-9 * M)
    np.testing.assert_allclose((x.max(axis=0) + x.min(axis=0)) / 2, [0.0, 20 * M, 0.0], rtol=0, atol=1e-9 * M)

    # initial velocity: mean flow minus the terminal settling velocity, no lateral velocity
    v_t = terminal_speed(d, rho_p)
    np.testing.assert_allclose(a["velocities"], np.tile([0.0, V - v_t, 0.0], (n, 1)), rtol=1e-9, atol=0)

    # lateral period from alpha = N (pi/6) d³ / (W² H), H = 32 * 2d
    W = a["lateral_period"]
    alpha = n * math.pi / 6 * d ** 3 / (W ** 2 * 32 * 2 * d)
    assert alpha == pytest.approx(0.0089, rel=1e-9)
    assert W > 20 * 2 * d     # the lattice fits in the period
    assert scene.physical_params().lateral_period == W


@pytest.mark.parametrize("count", [1, 7, 500, 3000])
def test_particle_count_override(count):
    """with_changes(particles=N) (what --particles N does) gives N particles, still centred at y/M = 20 on a
    lattice of spacing 2d, and a Simulation built from it has N particles."""
    scene = load_scene("corn-pollen").with_changes(particles=count, collisions=False)
    a = scene.initial_arrays()
    assert a["positions"].shape == (count, 3)
    d = 87e-6
    index = (a["positions"] - a["positions"].min(axis=0)) / (2 * d)
    np.testing.assert_allclose(index, np.rint(index), rtol=0, atol=1e-6)
    assert scene.build().n_particles == count


# ---------------------------------------------------------------------- bad scene files
BASE = """\
[scene]
name = "test"
seed = 0

[[species]]
name = "glass"
diameter = 87e-6
density = 2500.0

[release]
kind = "lattice"
count = 200
shape = [20, 32, 20]
gap = 1.0
height_over_m = 20.0
volume_fraction = 0.0089

[params]
collisions = false

[run]
until_y_over_m = 171.0
"""


def write(tmp_path, text):
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


def test_the_base_file_is_valid(tmp_path):
    scene = load_scene(write(tmp_path, BASE))
    assert scene.initial_arrays()["positions"].shape == (200, 3)


def edit(old, new):
    assert old in BASE, old
    return BASE.replace(old, new)


BAD = {
    "negative diameter": (edit("diameter = 87e-6", "diameter = -87e-6"), ["diameter", "> 0"]),
    "zero diameter": (edit("diameter = 87e-6", "diameter = 0.0"), ["diameter", "> 0"]),
    "diameter not a number": (edit("diameter = 87e-6", 'diameter = "big"'), ["diameter", "> 0"]),
    "NaN diameter": (edit("diameter = 87e-6", "diameter = nan"), ["diameter", "finite"]),
    "density below the fluid": (edit("density = 2500.0", "density = 1.0"), ["density", "fluid density 1.205"]),
    "NaN density": (edit("density = 2500.0", "density = nan"), ["density", "finite"]),
    "infinite volume fraction": (edit("volume_fraction = 0.0089", "volume_fraction = inf"),
                                 ["volume_fraction", "finite"]),
    "NaN in params": (edit("collisions = false", "collisions = false\ngravity = nan"), ["gravity", "finite"]),
    "unknown top-level table": (BASE + "\n[extra]\na = 1\n", ["extra", "unknown"]),
    "unknown key in [scene]": (edit("seed = 0", 'seed = 0\ncolour = "red"'), ["colour", "[scene]"]),
    "unknown key in [[species]]": (edit("density = 2500.0", 'density = 2500.0\nshape = "sphere"'),
                                   ["shape", "[[species]]"]),
    "unknown key in [release]": (edit("gap = 1.0", "gap = 1.0\ngapp = 2.0"), ["gapp", "[release]"]),
    "unknown key in [params]": (edit("collisions = false", "collisions = false\nviscosity = 1e-5"),
                                ["viscosity", "[params]"]),
    "unknown key in [run]": (edit("until_y_over_m = 171.0", "until_y_over_m = 171.0\nuntil = 3"),
                             ["until", "[run]"]),
    "empty species list": ("species = []\n" + BASE.split("[[species]]")[0] + "[release]" + BASE.split("[release]")[1],
                           ["species", "at least one"]),
    "no species": (BASE.split("[[species]]")[0] + "[release]" + BASE.split("[release]")[1],
                   ["species", "at least one"]),
    "count 0": (edit("count = 200", "count = 0"), ["count", "from 1"]),
    "count negative": (edit("count = 200", "count = -5"), ["count", "from 1"]),
    "count not an integer": (edit("count = 200", "count = 12.5"), ["count", "integer"]),
    "station below the release": (edit("collisions = false", "collisions = false\nstations = [10.0]"),
                                  ["stations", "10.0", "20", "171"]),
    "station beyond the run": (edit("collisions = false", "collisions = false\nstations = [500.0]"),
                               ["stations", "500.0", "20", "171"]),
    "stations not numbers": (edit("collisions = false", 'collisions = false\nstations = ["a"]'), ["stations"]),
    "bad Params value": (edit("collisions = false", "collisions = false\nrestitution = 2.0"),
                         ["restitution", "<= 1"]),
    "negative seed": (edit("seed = 0", "seed = -1"), ["seed", "from 0"]),
    "unknown release kind": (edit('kind = "lattice"', 'kind = "cloud"'), ["kind", "lattice", "gas"]),
    "release below the virtual origin": (edit("height_over_m = 20.0", "height_over_m = -50.0"),
                                         ["height_over_m", "virtual origin"]),
    "not TOML": (BASE + "\n[[[\n", ["TOML"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scene_file_is_rejected_naming_the_field(tmp_path, case):
    text, words = BAD[case]
    with pytest.raises(SceneError) as err:
        load_scene(write(tmp_path, text)).initial_arrays()
    message = str(err.value)
    for word in words:
        assert word in message, (case, word, message)
    assert "scene.toml" in message    # and names the file


def test_bad_overrides_are_rejected():
    scene = load_scene("copper")
    with pytest.raises(SceneError, match="particles"):
        scene.with_changes(particles=0)
    with pytest.raises(SceneError, match="seed"):
        scene.with_changes(seed=-3)
    with pytest.raises(SceneError, match="stations"):
        scene.with_changes(stations=(5.0,))
    with pytest.raises(SceneError, match="restitution"):
        scene.with_changes(restitution=1.5)


def test_binary_scene_file_is_refused_like_any_bad_scene(tmp_path, capsys):
    """A file that is not UTF-8 text (here: bytes of a PNG header and a lone 0xff) gives a SceneError naming the file
    and the first bad byte, and the command line one line with exit status 2, not a UnicodeDecodeError."""
    from puffviz.cli import main
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe" + bytes(range(256)))
    with pytest.raises(SceneError) as err:
        load_scene(path)
    message = str(err.value)
    assert "binary.toml" in message and "not a text file" in message and "0x89" in message
    assert main(["run", "--scene", str(path), "--out", str(tmp_path / "out")]) == 2
    out = capsys.readouterr().err
    assert "--scene" in out and "not a text file" in out and len(out.strip().splitlines()) == 1
    assert "Traceback" not in out and "UnicodeDecodeError" not in out


def test_every_shipped_scene_loads_and_builds():
    """Every scene file in the package loads, validates and builds a Simulation of 125 of its particles (enough for
    the small gas box to keep its period above four diameters; the scenes are package data, found through
    importlib.resources)."""
    names = list_scenes()
    assert len(names) >= 7
    for name in names:
        scene = load_scene(name)
        assert scene.name == name
        small = scene.with_changes(particles=min(125, scene.release.count))
        assert small.build().n_particles == small.release.count


def test_unknown_scene_name_lists_the_known_ones():
    with pytest.raises(SceneError) as err:
        load_scene("no-such-scene")
    for name in SCENES:
        assert name in str(err.value)
