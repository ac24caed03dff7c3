"""The puffviz app: ``panel serve apps/puff.py --warm``, then open http://localhost:5006/puff (the same as
``puffviz app``). ``--warm`` runs this file once when the server starts, which starts compiling the engine's kernels
then (without it, the first visitor starts them).

URL parameters configure the first run, e.g. /puff?scene=hollow-glass&particles=4000&compare=true&play=true (see
puffviz/app/serve.py). The app object itself (puffviz.app.PuffApp) also displays in a notebook.
"""

import panel as pn

from puffviz.app import page, prepare

prepare()

if pn.state.served:
    page().servable(title="puffviz")
