"""Starts a source and the monitor window in one QApplication; used by the command line."""

from __future__ import annotations

import sys

from PySide6 import QtCore, QtWidgets

from groundstation.bridge import FoxgloveBridge
from groundstation.monitor.window import MonitorWindow
from groundstation.streams.hub import DataHub
from groundstation.streams.live import LiveConfig
from groundstation.streams.simulated import SimulatedConfig
from groundstation.sources import open_source


def run_monitor(config: LiveConfig | SimulatedConfig, screenshot: str | None = None,
                quit_after: float | None = None, foxglove: tuple[str, int] | None = None) -> dict | None:
    """The monitor on a live or simulated source; with `foxglove` (host, port) it also serves the
    live topics to Foxglove. None (said on stderr) if the source or the server cannot be opened."""
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    hub = DataHub()
    bridge = None
    try:
        if foxglove is not None:
            bridge = FoxgloveBridge(hub, *foxglove)
        source = open_source(hub, config)
    except ValueError as exc:
        if bridge is not None:
            bridge.stop()
        print(f"groundstation: {exc}", file=sys.stderr)
        return None
    if bridge is not None:
        print(bridge.announcement(), file=sys.stderr)
    source.start()
    # a screenshot for documentation uses the default 1280x800 layout, not the operator's saved one
    window = MonitorWindow(hub, source, restore_layout=screenshot is None, foxglove=bridge)
    window.show()
    result: dict = {}

    def finish():
        if screenshot:
            if window.snapshot(screenshot) is None:
                print(f"groundstation: could not write the screenshot {screenshot}", file=sys.stderr)
        result.update(window.stats())
        window.close()
        app.quit()

    if quit_after:
        QtCore.QTimer.singleShot(int(quit_after * 1000), finish)
    app.aboutToQuit.connect(lambda: result or result.update(window.stats()))
    try:
        app.exec()
    finally:
        source.stop()
    window.deleteLater()
    return result


def run_replay(path) -> int:
    """The monitor on a recording (a file, or a split recording's folder or parts), with the
    timeline; 2 with one sentence if the file is unusable."""
    from groundstation.recording.replay import ReplayConfig
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    hub = DataHub()
    try:
        source = open_source(hub, ReplayConfig(path))
    except ValueError as exc:
        print(f"groundstation replay: {exc}", file=sys.stderr)
        return 2
    source.start()
    window = MonitorWindow(hub, source)
    window.show()
    try:
        app.exec()
    finally:
        source.stop()
    return 0
