"""The app in a Jupyter kernel, as the README shows it: ``pn.extension()``, then ``PuffApp(...)`` as the last
expression of a cell displays the page inline (a Panel/Bokeh bundle), and the app runs on the kernel's event loop
between cells (periodic callbacks only run while the kernel waits), so a later cell finds pictures and plot data.

The notebook runs through nbclient in a fresh kernel of this interpreter (ipykernel), as a person's would.
"""

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

CELLS = [
    "import panel as pn; pn.extension()\n"
    "from puffviz.app import PuffApp",
    'app = PuffApp(scene="classroom-puff", particles=300, speed=200)\n'
    "app",
    "app.play()",
    # the kernel's loop runs the app between cells: give it time (up to 30 s; the plots follow the picture at most
    # four times a second), then look
    "import asyncio\n"
    "for _ in range(600):\n"
    "    await asyncio.sleep(0.05)\n"
    "    if app.frame is not None and app.frame.time > 0.02 and app._plots.n_rows > 5:\n"
    "        break\n"
    "f = app.frame\n"
    "print('FRAME', f.seq, f.time, f.running, len(f.jpeg), app.image.jpeg == f.jpeg, app._plots.n_rows)",
    "app.close(); app.worker.thread.join(10); print('ALIVE', app.worker.alive)",
]


def test_puffapp_displays_inline_and_runs_in_a_kernel(tmp_path, warm_engine):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in CELLS])
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path":
                                                                                                   str(tmp_path)}})
    client.execute()
    display = nb.cells[1].outputs
    kinds = {k for out in display for k in out.get("data", {})}
    # Panel's inline display: an HTML bundle and the model to execute in the page
    assert "application/vnd.holoviews_exec.v0+json" in kinds, kinds
    assert "text/html" in kinds
    printed = "".join(out.get("text", "") for out in nb.cells[3].outputs)
    assert printed.startswith("FRAME"), nb.cells[3].outputs
    _, seq, t, running, size, shown, rows = printed.split()
    assert int(seq) > 1 and float(t) > 0.02, printed
    assert int(size) > 1000 and shown == "True", "the picture did not reach the displayed image"
    assert int(rows) > 5, "the plots took no statistics rows"
    assert "ALIVE False" in "".join(out.get("text", "") for out in nb.cells[4].outputs)
