"""Opening a source from its configuration: the live sensor, the simulated one, or a recording."""

from __future__ import annotations

from .recording.replay import ReplayConfig, open_replay
from .streams.hub import DataHub
from .streams.live import LiveConfig, LiveSource
import sys

from .streams.simulated import SimulatedConfig, SimulatedSource, starting_text

SourceConfig = LiveConfig | SimulatedConfig | ReplayConfig


def announce_start(config: SourceConfig, prog: str, out=None) -> None:
    """Before a simulated sensor is started (seconds of its processes' imports and world): one line
    on stderr saying so, and how long the last start here took."""
    if isinstance(config, SimulatedConfig):
        print(f"{prog}: {starting_text(config)}", file=out or sys.stderr, flush=True)


def open_source(hub: DataHub, config: SourceConfig):
    """The source for a LiveConfig, SimulatedConfig or ReplayConfig (ValueError with a sentence if
    it cannot open)."""
    if isinstance(config, ReplayConfig):
        return open_replay(hub, config.path)
    if isinstance(config, SimulatedConfig):
        return SimulatedSource(hub, config)
    return LiveSource(hub, config)
