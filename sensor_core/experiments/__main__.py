"""Command line: python -m sensor_core.experiments {velocity-tuning, receptive-fields, axis, rate, all}."""

import sys

from .cli import main

sys.exit(main())
