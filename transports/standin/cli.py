"""`sensor-standin`: the simulated sensor on real links (CAN -> ARM -> serial, camera daemon -> UDP)."""

from __future__ import annotations

import argparse
import signal
import sys
import time

from sensor_core.config import ESTIMATORS
from sensor_core.scenes import SCENE_NAMES
from sensor_core.trajectory import STEP_AXES_DEG, AxisSteps, ConstantRotation, SinusoidalRate

from .. import icd
from ..links.can_link import parse_can
from ..sensor_time import add_clock_options
from ..links.udp import parse_host_port
from .daemon import StreamSettings
from .faults import Faults
from .flight import add_flight_options, flight_from_args
from .runner import StandIn, StandInOptions


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sensor-standin", description=__doc__)
    ap.add_argument("--serial", default="pty", help="'pty' (create a pair and print the path to open), "
                    "a port path or pyserial URL to write to, or 'none' (default pty)")
    ap.add_argument("--udp-target", action="append", default=[], metavar="HOST:PORT",
                    help="stream frames to this address (repeatable); subscribers are served as well")
    ap.add_argument("--control-port", type=int, default=icd.DAEMON_PORT, help="daemon control port (default 5006)")
    ap.add_argument("--stream-fps", type=float, default=icd.DEFAULT_STREAM_FPS, help="UDP frames per second, 0.1..350 (default 12)")
    ap.add_argument("--image", choices=("raw", "jpeg"), default="raw")
    ap.add_argument("--flow-stride", type=int, default=icd.DEFAULT_FLOW_STRIDE, help="flow sample stride in pixels (default 4)")
    ap.add_argument("--scene", default="A", help=f"one of {', '.join(SCENE_NAMES)}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--axis", type=float, default=20.0, help="rotation axis azimuth, deg, in (-90, 90)")
    ap.add_argument("--rate", type=float, default=60.0, help="rotation rate, deg/s (signed)")
    ap.add_argument("--profile", choices=("constant", "steps", "sine"), default="constant",
                    help="constant rotation; steps through -60..60 deg every --dwell s; sinusoidal rate "
                    "(the gimbal; --trajectory names these and the flights)")
    ap.add_argument("--dwell", type=float, default=2.0, help="seconds per axis for --profile steps")
    ap.add_argument("--period", type=float, default=4.0, help="period of the rate for --profile sine, s")
    ap.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    ap.add_argument("--can", default=None, metavar="IF:CH", help="python-can interface:channel (default: in-process virtual)")
    ap.add_argument("--can-tap", default=None, metavar="PORT", help="'pty' or a port: an slcan (Lawicel) adapter on "
                    "the bus there, for another process (groundstation --can slcan-stream:PATH, or python-can's "
                    "slcan): it answers the adapter's commands and sends the bus's frames as slcan text after "
                    "the host's O (open)")
    ap.add_argument("--cameras", type=int, choices=(1, 2), default=1,
                    help="1, or 2: a second camera looking backward, its own CAN bus (default 1)")
    ap.add_argument("--serial-icd", type=int, choices=(1, 2), default=2,
                    help="ICD version of the serial records: 2 (default), or 1 for a receiver of the first release")
    ap.add_argument("--udp-icd", type=int, choices=(1, 2), default=2,
                    help="ICD version of the camera daemon's datagrams: 2 (default: error correction, a head "
                    "datagram per frame), or 1 for a receiver of the first release")
    ap.add_argument("--fec", type=int, default=icd.DEFAULT_FEC_PERCENT, metavar="PERCENT",
                    help=f"UDP v2 parity: this many parity fragments per 100 data fragments, "
                    f"{icd.FEC_PERCENT_RANGE[0]}..{icd.FEC_PERCENT_RANGE[1]} (default {icd.DEFAULT_FEC_PERCENT}; "
                    "the ground station can change it)")
    ap.add_argument("--arithmetic", choices=("float", "fixed"), default="float")
    ap.add_argument("--estimator", choices=ESTIMATORS, default="gradient",
                    help="the ARM's estimate in CELLS and ESTIMATE: gradient (this project's, from the gradient "
                    "sums; default) or paper (the VS profile's zero-crossing)")
    ap.add_argument("--udp-loss", type=float, default=0.0, help="drop this %% of datagrams")
    ap.add_argument("--udp-corrupt", type=float, default=0.0, help="flip a bit in this %% of datagrams")
    ap.add_argument("--udp-reorder", type=float, default=0.0, help="swap this %% of datagrams with the next")
    ap.add_argument("--serial-noise", type=float, default=0.0, help="replace this %% of serial bytes")
    ap.add_argument("--mavlink", default=None, metavar="CONNECTION",
                    help="simulated flight controller: MAVLink 2 to this pymavlink connection, e.g. "
                    "udpout:127.0.0.1:14550 (HEARTBEAT 1 Hz, HIGHRES_IMU 250 Hz, ATTITUDE 50 Hz)")
    add_clock_options(ap)
    add_flight_options(ap.add_argument_group("the simulated flight (world, trajectory, camera)"))
    ap.add_argument("--quiet", action="store_true", help="no status line")
    return ap


def options_from_args(args, ap) -> StandInOptions:
    if args.scene not in SCENE_NAMES:
        ap.error(f"unknown scene {args.scene!r}; choose one of {', '.join(SCENE_NAMES)}")
    if not -90 < args.axis < 90:
        ap.error(f"--axis must lie in (-90, 90) deg, got {args.axis}")
    if not 0.1 <= args.stream_fps <= icd.STREAM_FPS_MAX:
        ap.error(f"--stream-fps must be 0.1..{icd.STREAM_FPS_MAX:g}, got {args.stream_fps}")
    if not 1 <= args.flow_stride <= 240:
        ap.error(f"--flow-stride must be 1..240, got {args.flow_stride}")
    lo, hi = icd.FEC_PERCENT_RANGE
    if not lo <= args.fec <= hi:
        ap.error(f"--fec must be {lo}..{hi} (parity fragments per 100 data fragments), got {args.fec}")
    if args.duration is not None and args.duration <= 0:
        ap.error("--duration must be > 0")
    try:
        targets = [parse_host_port(t) for t in args.udp_target]
        can_if, can_ch = parse_can(args.can) if args.can else ("virtual", None)
        faults = Faults(args.udp_loss, args.udp_corrupt, args.udp_reorder, args.serial_noise, args.seed)
        if args.profile == "steps":
            motion = AxisSteps(STEP_AXES_DEG, args.dwell, args.rate)
        elif args.profile == "sine":
            motion = SinusoidalRate(args.axis, args.rate, args.period)
        else:
            motion = ConstantRotation(args.axis, args.rate)
        flight = flight_from_args(args)
    except ValueError as exc:
        ap.error(str(exc))
    if flight["trajectory"] is not None or flight["motion"] is not None:
        motion = flight.pop("motion")           # --trajectory NAME|FILE in place of --profile
    else:
        flight.pop("motion")
    return StandInOptions(scene=args.scene, seed=args.seed, motion=motion, **flight,
                          axis_deg=args.axis, rate_dps=args.rate, dwell_s=args.dwell, period_s=args.period,
                          serial=None if args.serial == "none" else args.serial, udp_targets=targets,
                          control_port=args.control_port,
                          stream=StreamSettings(args.stream_fps, args.image, icd.DEFAULT_JPEG_QUALITY, args.flow_stride,
                                                args.fec),
                          can_interface=can_if, can_channel=can_ch, can_tap=args.can_tap, faults=faults,
                          arithmetic=args.arithmetic, cameras=args.cameras, serial_version=args.serial_icd,
                          udp_version=args.udp_icd,
                          estimator=args.estimator, mavlink=args.mavlink, start_t_us=args.start_t_us,
                          reboot_after_s=args.reboot_after)


def tap_status(standin: StandIn, separator: str = "  ") -> str:
    """The CAN tap's figures for a status line ("" without a tap): frames lost to a slow reader
    would otherwise go unseen."""
    return f"{separator}{standin.can_tap.status()}" if standin.can_tap else ""


def main(argv=None) -> int:
    """The stand-in; Ctrl-C while it starts (a second camera's process, the scene) ends it with one
    line and exit 130, as it ends a running one with exit 0."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("sensor-standin: stopped", file=sys.stderr)
        return 130


def _main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    options = options_from_args(args, ap)
    try:
        standin = StandIn(options)
    except ValueError as exc:
        print(f"sensor-standin: {exc}", file=sys.stderr)
        return 2
    if standin.serial_path:
        print(f"serial: {standin.serial_path}", flush=True)
    if standin.can_tap_path:
        print(f"can: slcan-stream:{standin.can_tap_path}", flush=True)
    print(f"control: {standin.daemon.control_address[0]}:{standin.daemon.control_address[1]}"
          f"{'; streaming to ' + ', '.join(f'{h}:{p}' for h, p in options.udp_targets) if options.udp_targets else ''}",
          flush=True)
    if options.mavlink:
        print(f"mavlink: {options.mavlink}", flush=True)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *a: stopping.append(1))
    standin.start()
    t0 = time.monotonic()
    try:
        while not stopping and (args.duration is None or time.monotonic() - t0 < args.duration):
            time.sleep(1.0)
            if not args.quiet:
                p = standin.pacing
                print(f"{time.monotonic() - t0:6.0f} s  frames {p.frames}  late {p.late_frames}  "
                      f"jitter {p.jitter_ms():.2f} ms  CELLS {standin.arm.records}  estimates {standin.arm.estimates}  "
                      f"UDP frames {standin.daemon.frames_sent} ({standin.daemon.frames_late} late){tap_status(standin)}"
                      f"{f'  reboots {standin.reboots}' if standin.reboots else ''}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        standin.stop()
    p = standin.pacing
    print(f"stopped: {p.frames} frames, {p.late_frames} late (max {p.max_lateness_ms:.1f} ms), "
          f"{standin.arm.records} CELLS, {standin.daemon.frames_sent} UDP frames ({standin.daemon.frames_late} stream "
          f"ticks without a new frame){tap_status(standin, ', ')}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
