"""Starts a source and the monitor window in one QApplication; used by the command line."""

from __future__ import annotations

import sys
import time

from PySide6 import QtCore, QtWidgets

from groundstation.bridge import FoxgloveBridge
from groundstation.interrupts import Interrupts
from groundstation.interrupts import install as install_interrupts
from groundstation.monitor.window import MonitorWindow
from groundstation.streams.hub import DataHub
from groundstation.streams.live import LiveConfig
from groundstation.streams.simulated import SimulatedConfig
from groundstation.sources import announce_start, open_source

SIGNAL_POLL_MS = 100                    # how soon a Ctrl-C is seen while the window's loop runs
QUIT_POLL_MS = 50                       # --quit-after looks at the session's time this often


def _open(hub: DataHub, config, interrupts: Interrupts, prog: str = "groundstation"):
    """The source of `config`, with Ctrl-C while it starts (or before: a signal an import
    swallowed) ending the command (exit 130)."""
    try:
        if interrupts.seen:
            raise KeyboardInterrupt
        announce_start(config, prog)
        return open_source(hub, config)
    except KeyboardInterrupt:
        interrupts.restore()
        print(f"{prog}: stopped while the source was starting", file=sys.stderr)
        raise SystemExit(130) from None
    finally:
        interrupts.raising = False


def run_monitor(config: LiveConfig | SimulatedConfig, screenshot: str | None = None,
                quit_after: float | None = None, foxglove: tuple[str, int] | None = None) -> dict | None:
    """The monitor on a live or simulated source; with `foxglove` (host, port) it also serves the
    live topics to Foxglove. None (said on stderr) if the source or the server cannot be opened."""
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    hub = DataHub()
    interrupts = install_interrupts()
    bridge = None
    try:
        if foxglove is not None:
            bridge = FoxgloveBridge(hub, *foxglove)
        source = _open(hub, config, interrupts)
    except (ValueError, SystemExit) as exc:
        if bridge is not None:
            bridge.stop()
        interrupts.restore()
        if isinstance(exc, SystemExit):
            raise
        print(f"groundstation: {exc}", file=sys.stderr)
        return None
    if bridge is not None:
        print(bridge.announcement(), file=sys.stderr)
    source.start()
    # a screenshot for documentation uses the default 1280x800 layout, not the operator's saved one
    window = MonitorWindow(hub, source, restore_layout=screenshot is None, foxglove=bridge)
    return _run_window(app, window, screenshot, quit_after, interrupts)


def _run_window(app: QtWidgets.QApplication, window: MonitorWindow, screenshot: str | None,
                quit_after: float | None, interrupts: Interrupts, before=None, extra_stats=None) -> dict:
    """Shows the window and runs the event loop until it is closed, a signal comes (`interrupts`)
    or, with `quit_after`, for that many seconds (then saves `screenshot` first); `before()` runs
    once the window is shown. Returns window.stats() with `extra_stats()`'s entries, as they were
    before the window closed, and stops the window's source (the one it shows at the end: Ctrl+O
    may have switched it)."""
    window.show()
    if before is not None:
        before()
    result: dict = {}

    def collect():
        if not result:
            result.update(window.stats())
            if extra_stats is not None:
                result.update(extra_stats())

    def finish():
        if screenshot:
            if window.snapshot(screenshot) is None:
                print(f"groundstation: could not write the screenshot {screenshot}", file=sys.stderr)
        close()

    def close():
        collect()
        window.close()
        app.quit()

    shown = time.monotonic()
    ending = QtCore.QTimer()

    def maybe_finish():
        # the source's own time: a simulated sensor's frames (a busy machine makes them more slowly,
        # and a first run compiles first), a live sensor's or a replay's wall time
        source = window.source
        done = source.session_time_s(time.monotonic() - shown) if source is not None else time.monotonic() - shown
        if done >= quit_after:
            ending.stop()
            finish()

    if quit_after:
        ending.timeout.connect(maybe_finish)
        ending.start(QUIT_POLL_MS)
    app.aboutToQuit.connect(collect)
    interrupts.on_first = lambda: QtCore.QTimer.singleShot(0, close)
    if interrupts.seen:                             # a signal while the window was being built
        QtCore.QTimer.singleShot(0, close)
    poll = QtCore.QTimer()
    poll.timeout.connect(lambda: None)
    poll.start(SIGNAL_POLL_MS)
    try:
        app.exec()
    finally:
        poll.stop()
        ending.stop()
        try:
            if window.source is not None:
                window.source.stop()
        finally:
            interrupts.restore()
    window.deleteLater()
    return result


def run_replay(path, screenshot: str | None = None, quit_after: float | None = None, speed: float | None = None,
               start: float | None = None, play: bool = False) -> dict | None:
    """The monitor on a recording (a file, or a split recording's folder or parts), with the
    timeline: paused at `start` seconds from the recording's start (default: its start), at
    `speed`, playing at once with `play`. Returns the window's stats with a "replay" entry
    (position_s, duration_s, speed, playing, at_end as it quit); None, with one sentence on stderr,
    if the file is unusable or `start` lies beyond its end."""
    from groundstation.recording.replay import ReplayConfig
    hub = DataHub()
    interrupts = install_interrupts()                      # loading a long recording takes seconds
    try:
        source = _open(hub, ReplayConfig(path), interrupts, "groundstation replay")
        if speed is not None:
            source.speed = speed                    # ValueError with a sentence outside SPEED_MIN..SPEED_MAX
    except ValueError as exc:
        interrupts.restore()
        print(f"groundstation replay: {exc}", file=sys.stderr)
        return None
    duration = source.recording.duration_s
    if start is not None and start > duration:
        interrupts.restore()
        print(f"groundstation replay: --start {start:g} s lies beyond the end of {source.recording.path.name}, "
              f"which lasts {duration:.2f} s", file=sys.stderr)
        return None
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    source.start()
    if start is not None:
        source.seek(start)
    # as the monitor's: a screenshot shows the default 1280x800 layout
    window = MonitorWindow(hub, source, restore_layout=screenshot is None)

    def state() -> dict:
        current = window.source                     # Ctrl+O may have opened another source
        if getattr(current, "kind", "") != "replay":
            return {}
        return {"replay": {"position_s": current.position_s, "duration_s": current.recording.duration_s,
                           "speed": current.speed, "playing": current.playing, "at_end": current.at_end}}

    return _run_window(app, window, screenshot, quit_after, interrupts, before=source.play if play else None,
                       extra_stats=state)
