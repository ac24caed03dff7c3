"""What the runs mean: statistics on disk, reference data, theory, the flow calibration and the paper's figures.

    results.py      RunResults: a run's statistics and description; written to and read from a folder
    run.py          run_scene (a scene to its end time, for its statistics); Displacement (<X²> from a later origin)
    reference.py    the Snyder & Lumley hollow-glass points (the one reader of their file) and their time origin
    theory.py       the closed-form R11 of the model without collisions, at a station
    calibration.py  the fit of the decay-law constants to the hollow-glass points (``puffviz calibrate``)
    figures.py      the paper's Figs. 1-4 from RunResults (matplotlib)
    paper.py        the whole reproduction (``puffviz figures``): the runs, the figures, the collision totals and
                    the summary tables

Nothing here draws in 3-D or serves a page; everything takes scenes, simulations or stored results.
"""
