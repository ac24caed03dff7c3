"""The browser app (Panel): a live 3-D puff with linked plots, one worker thread per session.

    worker.py   PuffWorker: a session's engine thread (its simulations), asking for pictures on its canvas
    gl.py       the process's one drawing thread (every VTK object of every session) and its encoding thread
    warmup.py   the engine's kernels compiled in the background from server start, with progress for the page
    gas.py      the gas lesson: speeds against Maxwell-Boltzmann, the collision rate against Enskog's
    puffapp.py  PuffApp: the controls, the picture, the readouts; takes the worker's frames
    plots.py    the three Bokeh plots of one run
    orbit.py    the picture as a component that reports drags and wheel turns
    serve.py    the page of a served session (from its URL) and the server of ``puffviz app``

The names below are loaded on first use: importing the package (or its light ``warmup`` module) does not import
Panel, Bokeh and VTK, so that ``puffviz app`` starts compiling the engine's kernels before it spends seconds on
those imports.
"""

from ..lazy import lazy_names

_HOMES = {"PuffApp": ".puffapp", "live_apps": ".puffapp", "URL_PARAMETERS": ".serve", "page": ".serve",
          "prepare": ".serve", "serve": ".serve", "shutdown": ".serve"}

__all__ = ["URL_PARAMETERS", "PuffApp", "live_apps", "page", "prepare", "serve", "shutdown"]

__getattr__, __dir__ = lazy_names(__name__, _HOMES)
