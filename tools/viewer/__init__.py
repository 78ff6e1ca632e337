"""``lbds view``: the data-analysis page of thesis Fig. 4.14, served on 127.0.0.1.

Shows a recording (MCAP, with its ``RUN.sync.json`` when present) or a benchmark split (HDF5):
the whole run's rotational motion with every exposure marked, the frame at a clicked instant,
the motion during its exposure, its PSF grid, thumbnails, and corner detection on demand::

    from lbds.tools.viewer import serve

    serve("run.mcap", port=0, open_browser=True, announce=print)
"""

from lbds.tools.viewer.server import BackgroundViewer, build_app, open_source, serve

__all__ = ["BackgroundViewer", "build_app", "open_source", "serve"]
