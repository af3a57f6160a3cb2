"""Command line of the ground station (entry point `groundstation`).

Until the desktop monitor lands, `groundstation --simulate` runs the terminal monitor of the
simulated sensor.
"""

from __future__ import annotations

import argparse
import sys


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _axis(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of degrees, got {text!r}") from None
    if not -90 < value < 90:
        raise argparse.ArgumentTypeError(f"the axis lies in (-90, 90) deg, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from sensor_core.scenes import SCENE_NAMES
    ap = argparse.ArgumentParser(prog="groundstation", description="Ground station of the VS ego-rotation sensor.")
    ap.add_argument("--simulate", action="store_true", help="run the built-in simulated sensor (terminal monitor)")
    ap.add_argument("--scene", default="A", help=f"simulated scene, one of {', '.join(SCENE_NAMES)} (default A)")
    ap.add_argument("--seed", type=int, default=0, help="scene and noise seed (default 0)")
    ap.add_argument("--axis", type=_axis, default=20.0, help="rotation axis azimuth, deg (default 20)")
    ap.add_argument("--rate", type=float, default=60.0, help="rotation rate, deg/s, signed (default 60)")
    ap.add_argument("--steps", action="store_true", help="step the axis through -60..60 deg every 2 s")
    ap.add_argument("--duration", type=_positive, default=None, help="stop after this many seconds")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from sensor_core.scenes import SCENE_NAMES
    if args.scene not in SCENE_NAMES:
        ap.error(f"unknown scene {args.scene!r}; choose one of {', '.join(SCENE_NAMES)}")
    if not args.simulate:
        ap.error("only --simulate is available so far (the live monitor comes with the GUI)")
    from .console import run_console
    return run_console(args.scene, args.seed, args.axis, args.rate, args.steps, args.duration)


if __name__ == "__main__":
    sys.exit(main())
