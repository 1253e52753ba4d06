"""The matplotlib names the renderer draws with, on the Agg backend (no display needed).

Imported on first use only, through :func:`flowkit_motion.render.stick.matplotlib_api`:
every command imports the renderer, and matplotlib takes about a second to import, which
only a command that draws should pay.
"""

from __future__ import annotations

import matplotlib
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from PIL import Image

matplotlib.use("Agg", force=False)

__all__ = ["FFMpegWriter", "Figure", "FigureCanvasAgg", "Image", "LineCollection", "PillowWriter", "matplotlib"]
