"""Pictures of the puff in 3-D and files for other viewers.

    view.py     PuffView: the one PyVista scene of the puff (built once, updated in place), shared by the app and
                the movie
    movie.py    render_movie: off-screen mp4/gif through the observation loop (``puffviz movie``)
    export.py   export_frames: VTK PolyData frames and a .pvd time series for ParaView and OVITO (``puffviz export``)
    frames.py   what those share: RenderError, frame sizes, the scene and the frame times

PyVista and VTK are imported only when a view is built, so importing this package costs nothing.
"""
