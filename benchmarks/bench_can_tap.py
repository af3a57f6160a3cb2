"""Benchmark: python-can's own slcan client reading the simulated sensor's CAN tap.

The simulated sensor runs in its own process with its CAN tap on a pty (3,500 frames/s per camera);
python-can's ``slcan`` interface opens it as it would a USB adapter (C, S8, O) and reads it with
``recv`` for `--seconds`. python-can reads one byte per call, so it cannot keep up: the tap drops
whole frames for it (its counters say how many) and what it does get must be whole, well-formed
lines that decode with resources/vs_sensor.dbc. Before issue 18 it died on a cut line after ~860.

    python benchmarks/bench_can_tap.py [--seconds 8] [--channel /dev/pts/N]

With --channel it reads an already running ``sensor-standin --can-tap pty`` instead (whose status
line then tells the drops).
"""

from __future__ import annotations

import argparse
import sys
import time
from importlib import resources
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
import cantools  # noqa: E402

from transports import icd  # noqa: E402
from transports.standin import StandInOptions  # noqa: E402
from transports.standin.process import StandInProcess  # noqa: E402


def read_tap(channel: str, seconds: float) -> dict:
    """Reads `channel` with python-can's slcan for `seconds`: frames, errors, DBC failures, version."""
    db = cantools.database.load_file(str(resources.files("resources") / "vs_sensor.dbc"))
    bus = can.Bus(interface="slcan", channel=channel, sleep_after_open=0, bitrate=icd.CAN_BITRATE)
    figures = {"frames": 0, "errors": 0, "undecoded": 0, "first_error": None}
    try:
        figures["version"] = bus.get_version(2)
        figures["serial"] = bus.get_serial_number(2)
        start = time.monotonic()
        while (now := time.monotonic()) < start + seconds:
            try:
                msg = bus.recv(0.1)
            except (ValueError, can.CanError) as exc:         # a cut or garbled line
                figures["errors"] += 1
                figures["first_error"] = figures["first_error"] or f"{type(exc).__name__}: {exc}"
                continue
            if msg is None:
                continue
            figures["frames"] += 1
            try:
                db.decode_message(msg.arbitration_id, msg.data)
            except (KeyError, ValueError, cantools.database.errors.DecodeError):
                figures["undecoded"] += 1
        figures["seconds"] = now - start
    finally:
        bus.shutdown()
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="how long python-can reads (default 8)")
    parser.add_argument("--channel", default=None, help="a running stand-in's tap (default: start one)")
    parser.add_argument("--scene", default="A")
    args = parser.parse_args(argv)
    standin = None
    if args.channel is None:
        standin = StandInProcess(StandInOptions(scene=args.scene, serial=None, control_port=0, can_tap="pty")).start()
    try:
        figures = read_tap(args.channel or standin.can_tap_path, args.seconds)
        counters = standin.halt() if standin else {}
    finally:
        if standin:
            standin.stop()
    print(f"python-can slcan on the tap for {figures['seconds']:.1f} s: version {figures['version']}, "
          f"serial number {figures['serial']!r}")
    print(f"  frames received:     {figures['frames']} ({figures['frames'] / figures['seconds']:.0f} frames/s)")
    if counters:
        closed = counters['can_frames_sent'] - counters['can_tap_frames'] - counters['can_tap_dropped']
        print(f"  the bus carried:     {counters['can_frames_sent']} frames: the tap wrote {counters['can_tap_frames']} "
              f"whole, dropped {counters['can_tap_dropped']} for the slow reader, {closed} came before the host's O")
    else:
        print("  frames the tap dropped: see the stand-in's status line")
    print(f"  malformed/exceptions: {figures['errors']}{' (first: ' + figures['first_error'] + ')' if figures['errors'] else ''}")
    print(f"  frames failing the DBC: {figures['undecoded']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
