"""A regular install, not an editable one: what a user gets from ``pip install .``.

The package is built from a copy of this checkout and installed with pip into a temporary folder (``--target``,
without dependencies: those of this environment serve). Then, from another folder, with only that install on the
path for puffviz and the engine, the installed code must find every shipped scene, the reference data and the
calibration record through importlib.resources (not through a checkout beside it), import the app, and the
installed ``puffviz`` script must run a scene.

The installed command runs the classroom scene as it is (collisions on), with 20 particles, and numba's compiler is
switched off in the installed processes (``NUMBA_DISABLE_JIT=1``: the kernels run as plain Python). Why: numba
keys its on-disk cache by the source file's folder, so an install in a new folder would compile every kernel
afresh, one to two minutes on a small machine, for nothing this test asks about; the compiled engine is what the
rest of the suite runs.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(target folder, environment for running the install)."""
    base = tmp_path_factory.mktemp("install")
    source = base / "source"
    source.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc")
    for name in ("engine", "puffviz"):
        shutil.copytree(ROOT / name, source / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    target = base / "site"
    out = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target),
                          str(source)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(target)
    return target, env


def test_the_install_ships_the_data_and_not_the_checkout(installed):
    target, _ = installed
    assert (target / "puffviz" / "data" / "calibration.json").is_file()
    assert not (target / "engine" / "flow_calibration.json").exists()
    for name in ("copper", "hollow-glass", "classroom-puff"):
        assert (target / "puffviz" / "data" / "scenes" / f"{name}.toml").is_file()
    assert (target / "bin" / "puffviz").is_file()


def test_installed_package_finds_its_scenes_and_data(installed, tmp_path):
    target, env = installed
    code = (
        "import json, puffviz, engine\n"
        "from puffviz import list_scenes, load_scene\n"
        "from puffviz.analysis.reference import sl_points\n"
        "from puffviz.analysis.calibration import shipped_record\n"
        "from puffviz.sweep import list_sweeps, load_sweep\n"
        "import puffviz.app\n"
        "names = list_scenes()\n"
        "scenes = [load_scene(n) for n in names]\n"
        "points = sl_points()\n"
        "print(json.dumps({'puffviz': puffviz.__file__, 'engine': engine.__file__, 'scenes': names,\n"
        "                  'particles': [s.release.count for s in scenes], 'points': len(points.t),\n"
        "                  'origin': points.origin_y_over_m, 'record': shipped_record()['constants'],\n"
        "                  'sweeps': [load_sweep(n).name for n in list_sweeps()]}))\n")
    # (loading a sweep builds a Simulation of a few particles of each point: no compiling here either)
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={**env, "NUMBA_DISABLE_JIT": "1"},
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(found["puffviz"]).is_relative_to(target) and Path(found["engine"]).is_relative_to(target)
    shipped = sorted(p.stem for p in (ROOT / "puffviz" / "data" / "scenes").glob("*.toml"))
    assert found["scenes"] == shipped and len(shipped) >= 7
    assert found["points"] == 9 and found["origin"] is not None
    assert found["sweeps"] == ["copper-volume-fraction", "restitution"]
    from engine import Params
    assert found["record"] == {k: getattr(Params(), k) for k in found["record"]}


def test_installed_command_runs_the_classroom_scene(installed, tmp_path):
    target, env = installed
    out = subprocess.run([str(target / "bin" / "puffviz"), "run", "--scene", "classroom-puff", "--particles", "20",
                          "--out", str(tmp_path / "out")], cwd=tmp_path, env={**env, "NUMBA_DISABLE_JIT": "1"},
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "classroom-puff: 20 particles, seed 0, collisions on" in out.stdout
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["scene"] == "classroom-puff" and summary["samples"] > 800 and summary["collisions_enabled"] is True
