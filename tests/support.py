"""Helpers shared by the tests.

On a busy machine a test waits for a condition with a generous deadline, never for a fixed time
followed by a count: `wait_until` (a bool) and `wait_for` (asserts, naming what it waited for).
`colour_name` says what a user would call a colour on screen, judged from the pixels themselves."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from typing import Callable

DEADLINE_S = 30.0                   # for conditions that take a fraction of a second on an idle machine
DEADLINE_MS = int(1000 * DEADLINE_S)     # ... as qtbot.waitUntil takes it: a deadline, never what a test measures


def wait_until(condition: Callable[[], bool], timeout: float = DEADLINE_S, interval: float = 0.005) -> bool:
    """True as soon as `condition()` holds; False if it still does not after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        if condition():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(interval)


def wait_for(condition: Callable[[], bool], timeout: float = DEADLINE_S, what: str = "the condition") -> None:
    """Like `wait_until`, but fails the test (naming `what`) when the deadline passes."""
    assert wait_until(condition, timeout), f"timed out after {timeout:.0f} s waiting for {what}"


def udp_port_bound(port: int) -> bool:
    """Whether something (a recorder's MAVLink link) has bound the UDP port on loopback."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", port))
        return False
    except OSError:
        return True
    finally:
        probe.close()


def start_mavlink_recorder(out, duration_s: float = 30) -> tuple[subprocess.Popen, int]:
    """(`groundstation record --mavlink udpin:127.0.0.1:PORT -o OUT` running, PORT) once it listens on PORT."""
    from transports.links.udp import free_udp_port
    port = free_udp_port()
    recorder = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "record", "--mavlink",
                                 f"udpin:127.0.0.1:{port}", "-o", str(out), "--duration", str(duration_s)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert wait_until(lambda: udp_port_bound(port) or recorder.poll() is not None, 30) and recorder.poll() is None
    return recorder, port


def colour_name(rgb) -> str:
    """"green", "amber", "red" or "other": red dominant with green and blue alike; amber = red and
    green both high, blue clearly lower; green dominant."""
    r, g, b = (int(v) for v in rgb)
    if g > r + 20 and g > b + 20:
        return "green"
    if r > 200 and g > 160 and b < g - 50 and r >= g:
        return "amber"
    if r > g + 50 and r > b + 50 and abs(g - b) < 40:
        return "red"
    return "other"


def can_frames(cell_sets: int, cameras: int = 1) -> int:
    """The CAN frames a sensor sends for `cell_sets` cell sets from its start: 12 a camera frame (cells,
    sums and a translation group), 10 for each camera's first three (no translation group until three
    frame pairs have been summed; docs/icd.md section 9.7)."""
    from transports import icd
    return (icd.CAN_FRAMES_WITH_TRANSLATION * cell_sets
            - icd.CAN_TRANSLATION_FRAMES * icd.TRANSLATION_GROUPS * cameras)
