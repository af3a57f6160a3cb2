"""The monitor's views: thin views that redraw from plain numpy arrays.

Every widget has a `show(...)` method that the monitor's 30-60 Hz redraw timer calls with the
newest data, as the monitor's model (`monitor.model`, no Qt) prepared it: the views decide nothing
of what to show; no widget owns a thread, a socket or a timer. `show()` is cheap by construction:
all graphics items are made once in the constructor and only fed new data,
the point buffers handed to Qt are preallocated and reused, the arrow geometry is built with numpy
without a Python loop per arrow, the view ranges are fixed (never auto-range), pens and brushes are
made once, and the QPainter dial repaints only when what it shows has changed.

Coordinates in `CameraView` are those of `pg.ImageItem`: pixel (row r, col c) covers the square
[c, c+1) x [r, r+1), so a pixel's centre is at (x, y) = (c + 0.5, r + 0.5), the column bands of the
VS cells end exactly at x = 24k, the HS row bands at y = 80 and 160, and the image circle
(centre 119.5 in pixel indices, radius 120 px; docs/conventions.md section 3) is centred at
(120, 120) in the view. Flow samples are drawn from the centre of their pixel.
"""

from .camera import CameraView
from .common import crossing_to_index
from .dial import AxisDial
from .links import LinkPanel
from .profile import ProfilePlot
from .strips import StripCharts

__all__ = ["AxisDial", "CameraView", "LinkPanel", "ProfilePlot", "StripCharts", "crossing_to_index"]
