"""The ground station of the VS ego-rotation sensor (the only package that imports Qt)."""

import time as _time

#: when the process started, as near as the package knows (it is imported first): the monitor's
#: `--stats` "first_frame_s" counts from here
STARTED = _time.monotonic()
