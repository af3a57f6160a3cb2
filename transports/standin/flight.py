"""The simulated flight's options on a command line: the world, the trajectory and the camera.

One definition for `sensor-standin` and for the station's `--simulate` (the monitor and
`record --simulate`), so the options are spelled and checked the same everywhere:

    --world panorama|room|corridor|field      where the sensor flies (sensor_core.world)
    --trajectory NAME|FILE                     constant, steps, sine (the gimbal), hover, forward,
                                               climb, circle, figure8; or a .csv or PX4 .ulg file
    --speed M/S                                the flight's speed
    --noise fixed|sensor  --light X  --flicker HZ:DEPTH  --blur
    --focal-scale K  --lens-centre DU,DV  --mount-error RX,RY,RZ

`flight_from_args` turns them into what `StandInOptions` takes (a trajectory file is read here, so a
bad file ends the command with one sentence before anything starts), raising ValueError with one
sentence for a bad value.
"""

from __future__ import annotations

import argparse
import math

from sensor_core.camera import NOISE_MODELS
from sensor_core.optics import Lens
from sensor_core.simulator import MAINS_FLICKER_HZ, CameraOptions
from sensor_core.trajectory import TRAJECTORY_NAMES, Trajectory
from sensor_core.world import WORLD_NAMES

from ..trajectory_files import read_trajectory

TRAJECTORY_FILE_SUFFIXES = (".csv", ".ulg")


def add_flight_options(group, *, trajectory_default: str | None = None) -> None:
    """The world, trajectory and camera options, added to an argparse parser or group."""
    group.add_argument("--world", choices=WORLD_NAMES, default="panorama",
                       help="where the sensor flies: panorama (a scene at infinity, the gimbal's world; default), "
                            "room (5 x 4 x 2.8 m), corridor (30 x 2 m) or field (ground, sky, poles and trees); "
                            "--scene textures its surfaces")
    group.add_argument("--trajectory", metavar="NAME|FILE", default=trajectory_default,
                       help=f"how the vehicle moves: {', '.join(TRAJECTORY_NAMES[:3])} (turning in place, as on "
                            f"a gimbal; --axis, --rate) or {', '.join(TRAJECTORY_NAMES[3:])} (flights that fill "
                            "the world's flight volume; --speed), or a file: a CSV with columns t_s,x_m,y_m,z_m,"
                            "qw,qx,qy,qz (NED, body to NED) or a PX4 flight log (.ulg)")
    group.add_argument("--speed", type=float, default=None, metavar="M/S",
                       help="the flight's speed (default: forward, circle and figure8 1 m/s, climb 0.5 m/s)")
    cam = group
    cam.add_argument("--noise", choices=NOISE_MODELS, default="fixed",
                     help="camera noise: fixed (2.2 %% of full scale, the paper's; default) or sensor (shot and "
                          "read noise, amplified by the gain as a real camera's)")
    cam.add_argument("--light", type=float, default=1.0, metavar="X",
                     help="the scene's light level (default 1; 0.1 is dim: the gain rises, and with --noise "
                          "sensor the noise with it)")
    cam.add_argument("--flicker", default=None, metavar="HZ:DEPTH",
                     help=f"mains-powered light flickering at HZ ({' or '.join(f'{f:g}' for f in MAINS_FLICKER_HZ)} "
                          "for 50 or 60 Hz mains) with this depth, e.g. 100:0.2")
    cam.add_argument("--blur", action="store_true",
                     help="motion blur: each frame is the mean of the poses across its 2.85 ms exposure")
    cam.add_argument("--focal-scale", type=float, default=1.0, metavar="K",
                     help="the true lens sees K times the nominal angle per pixel (e.g. 1.02); the pipeline "
                          "keeps the nominal lens")
    cam.add_argument("--lens-centre", default=None, metavar="DU,DV",
                     help="the true lens's centre is DU, DV pixels off the nominal one (e.g. 1,0)")
    cam.add_argument("--mount-error", default=None, metavar="RX,RY,RZ",
                     help="the camera is turned on its mount by this rotation vector, deg, camera axes")


def _numbers(text: str | None, count: int, option: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{option} takes {count} numbers separated by commas, got {text!r}")
    return values


def camera_options_from_args(args) -> CameraOptions:
    """The CameraOptions the options name (ValueError, one sentence)."""
    flicker_hz, flicker_depth = MAINS_FLICKER_HZ[0], 0.0
    if args.flicker is not None:
        try:
            hz, depth = (float(v) for v in args.flicker.split(":"))
        except ValueError:
            raise ValueError(f"--flicker takes HZ:DEPTH, e.g. 100:0.2, got {args.flicker!r}") from None
        flicker_hz, flicker_depth = hz, depth
    centre = _numbers(args.lens_centre, 2, "--lens-centre") or (0.0, 0.0)
    mount = _numbers(args.mount_error, 3, "--mount-error") or (0.0, 0.0, 0.0)
    return CameraOptions(noise=args.noise, light=args.light, flicker_hz=flicker_hz, flicker_depth=flicker_depth,
                         blur=args.blur, lens=Lens(args.focal_scale, centre), mount_error_deg=mount)


def is_trajectory_file(text: str) -> bool:
    return text.lower().endswith(TRAJECTORY_FILE_SUFFIXES)


def trajectory_from_args(args) -> tuple[str | None, Trajectory | None]:
    """(a trajectory's name, or None) and (the trajectory read from a file, or None) of --trajectory;
    ValueError, one sentence, for an unknown name or a bad file."""
    text = args.trajectory
    if text is None:
        return None, None
    if is_trajectory_file(text):
        return None, read_trajectory(text)
    if text not in TRAJECTORY_NAMES:
        raise ValueError(f"unknown trajectory {text!r}; choose one of {', '.join(TRAJECTORY_NAMES)}, "
                         "or give a .csv or .ulg file")
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise ValueError(f"--speed must be a number > 0, got {args.speed}")
    return text, None


def flight_from_args(args) -> dict:
    """The StandInOptions fields of the flight options: world, trajectory (a name), motion (a file's
    trajectory), speed, camera."""
    name, from_file = trajectory_from_args(args)
    return {"world": args.world, "trajectory": name, "motion": from_file, "speed": args.speed,
            "camera": camera_options_from_args(args)}


def flight_parser_group(ap: argparse.ArgumentParser, title: str = "the simulated flight (world, trajectory, camera)"):
    group = ap.add_argument_group(title)
    add_flight_options(group)
    return group
