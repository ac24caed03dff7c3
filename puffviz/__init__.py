"""puffviz: see and measure how a puff of heavy particles disperses in grid turbulence, and what collisions do to it.

The product on top of the numerical engine (``engine``: numpy and numba only). Dependencies point one way, and
``tests/test_architecture.py`` checks it::

    apps/puff.py                       the Panel app file: thin wiring over puffviz.app
      -> front ends   cli/ app/ bench/      what a person runs: commands, the browser app, the benchmarks
      -> features     scenes observe analysis/ render/ sweep/
      -> base         data/ files palette progress units
      -> engine

with no import cycle, no private name taken from another module, and no private attribute of ``Simulation`` read
outside the engine. Only ``cli`` imports the command modules, and only ``cli`` (and the tests) import ``bench``.

The map
    scenes.py       a scene (TOML: particles, release, flow, switches, stations, seed) -> engine.Simulation
    observe.py      Puffs (one scene as one puff, or two for compare) and the one observation loop with writers
    analysis/       run statistics on disk, the Snyder & Lumley reference points, the closed-form R11, the flow
                    calibration, the paper's figures and their reproduction (``puffviz figures``)
    render/         the 3-D view (PyVista), movies (mp4/gif) and VTK export, all through the observation loop
    sweep/          sweep files, runs on Dask, stored results, ensemble statistics and their figures
    app/            the browser app (Panel): a worker thread per session and the page
    bench/          ``puffviz bench``: a framework and one module per measurement
    cli/            ``puffviz``: one module per command
    data/           package data: the scenes, example sweeps, reference data and the calibration record
    files.py        atomic writes and writable folders; palette.py colours; units.py display units;
                    progress.py the progress bar (tqdm); lazy.py a package's names loaded on first use

The run order of every front end: load a scene (``load_scene``), build its simulations (``Puffs``), observe them
at the times the front end needs (``observe.observe``: advance every puff to t, then hand the snapshots to each
writer), then read the engine's streaming statistics (``Simulation.statistics()``), which do not depend on when it
was observed. For example::

    from puffviz import load_scene, run_scene
    results = run_scene(load_scene("classroom-puff"))      # RunResults: the statistics and a summary

The names below are loaded on first use, so that a command imports only what it needs (``puffviz app`` starts
compiling the engine's kernels before numba, Panel and VTK are imported).
"""

from .lazy import lazy_names

_HOMES = {"run_scene": ".analysis.run", "Puffs": ".observe", "render_movie": ".render.movie", "Scene": ".scenes",
          "SceneError": ".scenes", "list_scenes": ".scenes", "load_scene": ".scenes"}

__all__ = ["Puffs", "Scene", "SceneError", "list_scenes", "load_scene", "render_movie", "run_scene"]

__getattr__, __dir__ = lazy_names(__name__, _HOMES)
