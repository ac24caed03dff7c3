"""The browser app (Panel): a live 3-D puff with linked plots, one worker thread per session.

    worker.py   PuffWorker: owns a session's simulations and 3-D view, makes its frames
    page.py     PuffApp: the controls, the picture, the readouts; takes the worker's frames
    plots.py    the three Bokeh plots of one run
    orbit.py    the picture as a component that reports drags and wheel turns
    serve.py    the page of a served session (from its URL) and the server of ``puffviz app``
"""

from .page import PuffApp, live_apps
from .serve import URL_PARAMETERS, page, serve

__all__ = ["URL_PARAMETERS", "PuffApp", "live_apps", "page", "serve"]
