"""Dependencies point one way (DESIGN.md section 4 and style rule 1): apps -> puffviz -> engine -> (numpy, numba).

Reference: the design's dependency rule itself, checked two ways: by what a fresh interpreter has loaded after
importing the engine, and by the import statements in the engine's source (parsed with ast, so that an import
inside a function, which the first check cannot see, is caught too).
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENGINE = ROOT / "engine"
FORBIDDEN = ("panel", "param", "pyvista", "vtk", "matplotlib", "bokeh")
ALLOWED_THIRD_PARTY = {"numpy", "numba"}


def test_importing_engine_loads_no_gui_or_plotting_library():
    """In a fresh interpreter, import engine (and every engine submodule): none of the GUI/plotting packages, nor
    puffviz, may appear in sys.modules."""
    code = (
        "import importlib, json, pkgutil, sys\n"
        "import engine\n"
        "top = sorted(m for m in sys.modules if m.split('.')[0] in %r)\n"
        "for info in pkgutil.iter_modules(engine.__path__):\n"
        "    importlib.import_module('engine.' + info.name)\n"
        "every = sorted(m for m in sys.modules if m.split('.')[0] in %r)\n"
        "print(json.dumps({'after_import': top, 'after_submodules': every, 'file': engine.__file__}))\n"
    ) % (FORBIDDEN + ("puffviz",), FORBIDDEN + ("puffviz",))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(result["file"]).resolve() == ENGINE / "__init__.py"
    assert result["after_import"] == [], result
    assert result["after_submodules"] == [], result


def _imported_top_level_names(path):
    names = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names += [(alias.name.split(".")[0], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.append((node.module.split(".")[0], node.lineno))
    return names


def test_engine_source_imports_only_numpy_numba_and_the_standard_library():
    """Every import statement in engine/*.py (at any depth, relative imports excepted) names numpy, numba or a
    standard-library module (sys.stdlib_module_names)."""
    allowed = ALLOWED_THIRD_PARTY | set(sys.stdlib_module_names)
    sources = sorted(ENGINE.rglob("*.py"))
    assert len(sources) >= 5
    bad = [f"{p.relative_to(ROOT)}:{line}: import {name}"
           for p in sources for name, line in _imported_top_level_names(p) if name not in allowed]
    assert not bad, "engine imports outside numpy, numba and the standard library:\n" + "\n".join(bad)


def test_the_source_check_sees_nested_imports(tmp_path):
    """The ast check itself: it finds imports inside functions and ``from x.y import z``, and skips relative ones."""
    probe = tmp_path / "probe.py"
    probe.write_text("import os\nfrom . import sibling\n\ndef f():\n    from matplotlib import pyplot\n"
                     "    import pyvista.plotting as pv\n")
    assert _imported_top_level_names(probe) == [("os", 1), ("matplotlib", 5), ("pyvista", 6)]
