"""Dependencies point one way: apps -> front ends (cli, app, bench) -> features (scenes, observe, analysis, render,
sweep) -> base (data, files, lazy, palette, progress, units) -> engine -> (numpy, numba).

Reference: the rule itself, checked three ways: by what a fresh interpreter has loaded after importing the engine;
by the import statements of every module (parsed with ast, so that an import inside a function, which the first
check cannot see, counts too): no cycle, no private name taken from another module, no import against the layers;
and by the attribute reads of every module outside the engine (no private attribute of a Simulation).
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENGINE = ROOT / "engine"
FORBIDDEN = ("panel", "param", "pyvista", "vtk", "matplotlib", "bokeh")
ALLOWED_THIRD_PARTY = {"numpy", "numba"}
PACKAGES = ("engine", "puffviz", "apps")

# the layers, lowest first; a module may import its own layer and the layers below
LAYERS = [
    ("engine", ("engine",)),
    ("base", ("puffviz.data", "puffviz.files", "puffviz.lazy", "puffviz.palette", "puffviz.progress",
              "puffviz.units")),
    ("features", ("puffviz.scenes", "puffviz.observe", "puffviz.analysis", "puffviz.render", "puffviz.sweep")),
    ("front ends", ("puffviz.app", "puffviz.bench", "puffviz.cli")),
    ("apps", ("apps",)),
]
# the package's own __init__ (its public face) sits with the features; python -m puffviz is the command line
PACKAGE_FACES = {"puffviz": "features", "puffviz.__main__": "front ends"}
# front ends that only the command line (and the tests) may import
CLI_ONLY = ("puffviz.cli", "puffviz.bench")
PRIVATE_ALLOWED = set()   # (importer, module, name) exceptions: none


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


# ---------------------------------------------------------------------- the project's own import graph
def project_modules(root=ROOT) -> dict:
    """{dotted module name: path} of every module of the project's packages."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _owner(name, modules):
    """The project module a dotted name lives in (the longest module prefix), or None."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def import_edges(modules) -> list:
    """(importer, imported module, name or None, line) for every import of a project module, at any depth."""
    edges = []
    for mod, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    target = _owner(alias.name, modules)
                    if target and target != mod:
                        edges.append((mod, target, None, node.lineno))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_package else mod.split(".")[:-1]
                    base = base[:len(base) - node.level + 1]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module
                for alias in node.names:
                    full = f"{base}.{alias.name}"
                    if full in modules:                 # a submodule: from . import scenes
                        if full != mod:
                            edges.append((mod, full, None, node.lineno))
                        continue
                    target = _owner(base, modules)
                    if target and target != mod:
                        edges.append((mod, target, alias.name, node.lineno))
    return edges


def cycles(edges) -> list:
    """The strongly connected groups of more than one module (Tarjan's algorithm, iterative)."""
    graph = {}
    for a, b, _, _ in edges:
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set())
    index, low, on_stack, stack, groups = {}, {}, set(), [], []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    group = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        group.append(w)
                        if w == node:
                            break
                    if len(group) > 1:
                        groups.append(sorted(group))
    return groups


def layer_of(module) -> str | None:
    if module in PACKAGE_FACES:
        return PACKAGE_FACES[module]
    for name, prefixes in LAYERS:
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return name
    return None


@pytest.fixture(scope="module")
def graph():
    modules = project_modules()
    return modules, import_edges(modules)


def test_every_module_has_a_layer(graph):
    modules, _ = graph
    assert [m for m in modules if layer_of(m) is None] == []


def test_no_import_cycle(graph):
    _, edges = graph
    assert cycles(edges) == []


def test_no_private_name_is_taken_from_another_module(graph):
    _, edges = graph
    taken = [f"{a}:{line} takes {name} from {b}" for a, b, name, line in edges
             if name and name.startswith("_") and (a, b, name) not in PRIVATE_ALLOWED]
    assert taken == []


def test_imports_follow_the_layers(graph):
    _, edges = graph
    order = [name for name, _ in LAYERS]
    against = [f"{a} ({layer_of(a)}):{line} imports {b} ({layer_of(b)})" for a, b, _, line in edges
               if order.index(layer_of(b)) > order.index(layer_of(a))]
    assert against == []


def test_only_the_command_line_imports_the_commands_and_the_bench(graph):
    _, edges = graph
    outside = [f"{a}:{line} imports {b}" for a, b, _, line in edges
               if any(b == p or b.startswith(p + ".") for p in CLI_ONLY)
               and not (a.startswith("puffviz.cli") or a == "puffviz.__main__" or a.split(".")[:2] == b.split(".")[:2])]
    assert outside == []


def test_every_register_and_command_lives_in_the_command_line(graph):
    modules, _ = graph
    found = []
    for mod, path in modules.items():
        if mod.startswith("puffviz.cli"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef) and (node.name == "register" or node.name.startswith("cmd_")):
                found.append(f"{mod}.{node.name}")
    assert found == []


def private_simulation_reads(modules) -> list:
    """Every attribute starting with one underscore read, outside engine/, on a name that holds a Simulation: names
    assigned from ``X.build()``, ``Simulation(...)`` or ``Simulation.from_arrays(...)``, names ``sim`` and
    ``simulation``, and ``sims[...]`` / ``.sim`` / ``.sims`` of anything."""
    bad = []
    for mod, path in modules.items():
        if mod.startswith("engine"):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        holders = {"sim", "simulation"}
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call):
                f = node.value.func
                name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
                if name in ("build", "Simulation", "from_arrays"):
                    holders |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                v = node.value.value if isinstance(node.value, ast.Subscript) else node.value
                held = (isinstance(v, ast.Name) and v.id in holders) or \
                    (isinstance(v, ast.Attribute) and v.attr in ("sims", "sim"))
                if held:
                    bad.append(f"{mod}:{node.lineno} reads .{node.attr}")
    return bad


def test_no_private_attribute_of_a_simulation_is_read_outside_the_engine(graph):
    modules, _ = graph
    assert private_simulation_reads(modules) == []


def test_the_checks_catch_what_they_look_for(tmp_path):
    """The graph checks themselves, on a small made-up project: a cycle through a lazy import, a private name, an
    import against the layers and a simulation's private attribute are all found."""
    (tmp_path / "engine").mkdir()
    (tmp_path / "engine" / "__init__.py").write_text("")
    (tmp_path / "engine" / "core.py").write_text("_hidden = 1\n")
    pkg = tmp_path / "puffviz"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "scenes.py").write_text("from engine.core import _hidden\n\ndef f():\n    from . import observe\n")
    (pkg / "observe.py").write_text("from .scenes import f\nfrom .cli import main\n")
    (pkg / "cli.py").write_text("def main():\n    sim = scene.build()\n    return sim._state\n")
    (tmp_path / "apps").mkdir()
    modules = project_modules(tmp_path)
    edges = import_edges(modules)
    assert cycles(edges) == [["puffviz.observe", "puffviz.scenes"]]
    assert [(a, b, n) for a, b, n, _ in edges if n and n.startswith("_")] == [("puffviz.scenes", "engine.core",
                                                                               "_hidden")]
    order = [name for name, _ in LAYERS]
    assert [(a, b) for a, b, _, _ in edges if order.index(layer_of(b)) > order.index(layer_of(a))] == [
        ("puffviz.observe", "puffviz.cli")]
    assert private_simulation_reads(modules) == ["puffviz.cli:3 reads ._state"]
