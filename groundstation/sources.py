"""Opening a source from its configuration: the live sensor, the simulated one, or a recording."""

from __future__ import annotations

from .recording.replay import ReplayConfig, open_replay
from .streams.hub import DataHub
from .streams.live import LiveConfig, LiveSource
from .streams.simulated import SimulatedConfig, SimulatedSource

SourceConfig = LiveConfig | SimulatedConfig | ReplayConfig


def open_source(hub: DataHub, config: SourceConfig):
    """The source for a LiveConfig, SimulatedConfig or ReplayConfig (ValueError with a sentence if
    it cannot open)."""
    if isinstance(config, ReplayConfig):
        return open_replay(hub, config.path)
    if isinstance(config, SimulatedConfig):
        return SimulatedSource(hub, config)
    return LiveSource(hub, config)
