"""The puffviz app: ``panel serve apps/puff.py``, then open http://localhost:5006/puff (the same as ``puffviz app``).

URL parameters configure the first run, e.g. /puff?scene=hollow-glass&particles=4000&compare=true&play=true (see
puffviz/app/serve.py). The app object itself (puffviz.app.PuffApp) also displays in a notebook.
"""

import panel as pn

from puffviz.app import page

if pn.state.served:
    page().servable(title="puffviz")
