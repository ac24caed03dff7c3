"""Serving the app: the page of one browser session, configured from its URL, and the server of ``puffviz app``.

``panel serve apps/puff.py --warm`` and ``puffviz app`` serve the same :func:`page` at ``/puff``; both start compiling
the engine's kernels when the server starts (:func:`prepare`; ``--warm`` makes ``panel serve`` run the app file at
start-up, without it the first visitor starts them), and a page opened meanwhile shows the released puff and what it
waits for. The URL's query sets the
first run, e.g. ``/puff?scene=hollow-glass&particles=4000&compare=true&play=true``; the names are those of
:data:`URL_PARAMETERS`. Panel parses the query (``pn.state.location``, numbers and JSON values such as ``true``)
and every value is checked by its parameter's own bounds; a value a parameter refuses is named in a message on the
page and the default is used. Afterwards the URL follows the controls (``pn.state.location.sync``), so the address
of a page always reproduces its settings.
"""

from __future__ import annotations

import asyncio
import copy
import json
import logging
import signal
import sys

import panel as pn
import param

from . import warmup, worker
from .puffapp import PuffApp

URL_PARAMETERS = {"scene": "scene", "particles": "particles", "collisions": "collisions", "compare": "compare",
                  "compare_sets": "compare_sets", "restitution": "e", "tangential_restitution": "beta", "seed": "seed",
                  "speed": "speed", "color_by": "color_by", "playing": "play"}
ROUTE = "puff"
TITLE = "puffviz"
# Bokeh discards a session that has had no connection for SESSION_LIFETIME_MS, checking every SESSION_CHECK_MS. A
# new session has none until its page has loaded its scripts and connected: on a busy first start that took
# seconds, and with 500 ms the session was discarded before it connected, so that the page started over in a
# second session (2.3 s later with a cold cache, 4.4 s with a warm one). A closed tab's worker does not wait for
# this: the page stops it itself within half a second (PuffApp._tab_gone).
SESSION_CHECK_MS = 1_000
SESSION_LIFETIME_MS = 15_000


def url_settings(query: dict) -> tuple:
    """({parameter: value}, [problem, ...]) from a parsed URL query: each value is checked by a copy of the app's
    own parameter, so that nothing is built before the values are known."""
    checker = type("PuffApp", (param.Parameterized,),
                   {name: copy.copy(PuffApp.param[name]) for name in URL_PARAMETERS})()
    given, problems = {}, []
    for name, key in URL_PARAMETERS.items():
        if key not in query:
            continue
        value = query[key]
        try:
            setattr(checker, name, value)
        except ValueError as err:
            problems.append(f"URL parameter {key}={value!r}: {err} The default is used.")
        else:
            given[name] = value
    return given, problems


def app_from_url(query: dict) -> PuffApp:
    """An app with the settings of a parsed URL query; each refused value named in a warning on the page."""
    given, problems = url_settings(query)
    app = PuffApp(**given)
    for text in problems:
        app.message(text, "warning")
    return app


def page():
    """The served page of one session: an app configured from the URL, in its template."""
    pn.extension(notifications=False, sizing_mode="stretch_width")
    location = pn.state.location
    app = app_from_url(location.query_params if location is not None else {})
    if location is not None:
        location.sync(app, URL_PARAMETERS, on_error=lambda refused: None)   # refused values were named above

        def correct_address(*_):
            # a refused value must not stay in the address bar: the browser reports its own address (the search
            # string) once the page has loaded, sometimes after the page's onload; whenever it does, the values in
            # use are written over any that differ (which changes the search once more, to values that agree)
            want = url_query(app)
            have = location.query_params
            if any(key in have and _differs(have[key], value) for key, value in want.items()):
                location.update_query(**want)

        location.param.watch(correct_address, "search")
        pn.state.onload(lambda: location.update_query(**url_query(app)))
    return app.page()


def _differs(parsed, written: str) -> bool:
    """Whether a query value as Panel parsed it differs from one as :func:`url_query` writes it."""
    try:
        value = json.loads(written)
    except ValueError:
        value = written
    return parsed != value


def url_query(app: PuffApp) -> dict:
    """The app's settings as URL query values (the way ``pn.state.location.sync`` writes them)."""
    out = {}
    for name, key in URL_PARAMETERS.items():
        value = app.param[name].serialize(getattr(app, name))
        out[key] = value if isinstance(value, str) else json.dumps(value)
    return out


def prepare() -> None:
    """Start compiling the engine's kernels in the background (once per process; see :mod:`.warmup`), and warm
    the drawing thread with a throwaway picture (:func:`.worker.warm_drawing`)."""
    warmup.start()
    worker.warm_drawing()


def shutdown() -> None:
    """Stop every session's worker, then the drawing thread (every view freed there), then the compiling children."""
    worker.shutdown()


def serve(port: int = 5006, address: str | None = None, show: bool = False, allow_origin=None):
    """Serve :func:`page` at ``/puff`` on ``port`` until Ctrl-C or SIGTERM (``puffviz app``), then stop cleanly:
    the event loop ends, the server closes, and :func:`shutdown` ends the app's threads before the interpreter
    does."""
    logger = logging.getLogger("puffviz")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
    prepare()
    server = pn.serve({ROUTE: page}, port=port, address=address, show=show, title=TITLE,
                      websocket_origin=allow_origin, liveness=True, start=False,
                      check_unused_sessions_milliseconds=SESSION_CHECK_MS,
                      unused_session_lifetime_milliseconds=SESSION_LIFETIME_MS)
    loop = server.io_loop.asyncio_loop if hasattr(server.io_loop, "asyncio_loop") else asyncio.get_event_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, server.io_loop.stop)
        except (NotImplementedError, RuntimeError, ValueError):   # not the main thread, or no signals here
            pass
    try:
        server.start()
        server.io_loop.start()
    finally:
        try:
            server.stop()
        finally:
            shutdown()
