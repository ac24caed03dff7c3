"""The browser app (Panel): a live 3-D puff with linked plots, one worker thread per session.

    worker.py   PuffWorker: a session's engine thread (its simulations), asking for pictures on its canvas
    gl.py       the process's one drawing thread (every VTK object of every session) and its encoding thread
    warmup.py   the engine's kernels compiled in the background from server start, with progress for the page
    gas.py      the gas lesson: speeds against Maxwell-Boltzmann, the collision rate against Enskog's
    page.py     PuffApp: the controls, the picture, the readouts; takes the worker's frames
    plots.py    the three Bokeh plots of one run
    orbit.py    the picture as a component that reports drags and wheel turns
    serve.py    the page of a served session (from its URL) and the server of ``puffviz app``
"""

from .page import PuffApp, live_apps
from .serve import URL_PARAMETERS, page, prepare, serve, shutdown

__all__ = ["URL_PARAMETERS", "PuffApp", "live_apps", "page", "prepare", "serve", "shutdown"]
