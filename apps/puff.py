"""The puffviz app: ``panel serve apps/puff.py``, then open http://localhost:5006/puff.

URL parameters configure the first run, e.g. /puff?scene=hollow-glass&particles=4000&compare=1&play=1
(see puffviz/app.py). The app object itself (puffviz.app.PuffApp) also displays in a notebook.
"""

import panel as pn

from puffviz.app import serve_page

pn.extension(notifications=False, sizing_mode="stretch_width")

if pn.state.served:
    serve_page(pn.state.session_args).servable(title="puffviz")
