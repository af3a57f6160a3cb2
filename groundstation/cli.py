"""Command line of the ground station (entry point `groundstation`).

    groundstation [monitor] --simulate | --udp HOST:PORT | --serial PORT | --can IF:CH  [options]
    groundstation console [--serial PORT] | [--scene A] [--axis 20] [--rate 60]   # terminal monitor, no Qt
    groundstation record [--simulate | --udp .. | --serial .. | --can .. | --mavlink ..] -o FILE
                         [--duration S] [--split SIZE|DURATION] [--require-data]
    groundstation bridge [same sources] [--foxglove [HOST:]PORT] [-o FILE [--split ..]] [--duration S]
                         [--require-data]
    groundstation info FILE|FOLDER|PARTS... [--json]
    groundstation recover FILE|FOLDER|PARTS... -o OUT
    groundstation export FILE --to csv|hdf5|npz|parquet|mp4|rosbag2
    groundstation replay FILE|FOLDER|PARTS... [--start S] [--speed X] [--play]
                         [--quit-after S] [--screenshot FILE] [--stats FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path


def _number(text: str, what: str = "a number") -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def _positive(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _replay_start(text: str) -> float:
    value = _number(text, "a number of seconds")
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 s from the recording's start, got {text}")
    return value


def _replay_speed(text: str) -> float:
    from groundstation.recording.replay import SPEED_MAX, SPEED_MIN
    value = _number(text)
    if not SPEED_MIN <= value <= SPEED_MAX:
        raise argparse.ArgumentTypeError(f"the replay speed lies in {SPEED_MIN:g}..{SPEED_MAX:g}, got {text}")
    return value


#: every command in one line (`groundstation --help` lists them; a file command's --help starts with it)
COMMANDS = {
    "monitor": "the desktop monitor of a source (the default command; the options above)",
    "console": "the terminal monitor: the estimates read on --serial PORT, or the built-in simulator's",
    "record": "record a source into an MCAP file (-o FILE), or into parts of one (--split)",
    "bridge": "serve a source to Foxglove live (--foxglove [HOST:]PORT), recording it too with -o FILE",
    "info": "what a recording holds: its topics, rates, sequence gaps and whether it is complete",
    "recover": "copy what a cut-short recording holds into a complete file",
    "export": "convert a recording to csv, hdf5, npz, parquet (a folder), mp4 or a ROS 2 bag (rosbag2: a folder)",
    "replay": "replay a recording in the monitor, with a timeline",
}
FILE_COMMANDS = ("record", "bridge", "info", "recover", "export", "replay")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="groundstation", description="Ground station of the VS ego-rotation sensor.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n" + "".join(f"  groundstation {name:8} {what}\n" for name, what in COMMANDS.items()) +
               f"{', '.join(FILE_COMMANDS)} have their own --help (groundstation record --help).")
    ap.add_argument("command", nargs="?", default="monitor", choices=("monitor", "console"),
                    help="monitor: the desktop window (default); console: the terminal monitor")
    _, sim = _add_source_options(ap, console=True)
    sim.add_argument("--steps", action="store_true", help="console: step the axis through -60..60 deg every 2 s")
    ap.add_argument("--foxglove", metavar="[HOST:]PORT", type=_foxglove, default=None,
                    help="also serve the live topics to Foxglove over its WebSocket protocol (e.g. 8765)")
    out = _add_window_options(ap)
    out.add_argument("--duration", type=_positive, default=None, help="console: stop after this many seconds")
    return ap


CONSOLE_AXIS = 20.0                 # deg: the simulated console's rotation axis without --axis


def _add_window_options(ap: argparse.ArgumentParser):
    """The monitor's and the replay's --screenshot, --quit-after and --stats; their argument group."""
    out = ap.add_argument_group("tests and documentation")
    out.add_argument("--screenshot", metavar="FILE", help="save a PNG of the whole window before quitting "
                     "(in the default 1280x800 layout)")
    out.add_argument("--quit-after", type=_positive, metavar="SECONDS",
                     help="quit after this many seconds (with --simulate, of the simulated sensor's time, as "
                          "record --duration: a first run's compiling and a busy machine do not shorten it)")
    out.add_argument("--stats", metavar="FILE", help="write redraw, link and latency figures as JSON on exit")
    return out


def _write_stats(path: str | None, stats: dict, prog: str = "groundstation") -> int:
    """--stats: the figures as JSON in `path` (none: nothing); 0, or 1 with a sentence if it cannot be written."""
    if path:
        try:
            with open(path, "w") as fh:
                json.dump(_json_safe(stats), fh, indent=1)
        except OSError as exc:
            print(f"{prog}: cannot write --stats {path}: {exc.strerror or exc}", file=sys.stderr)
            return 1
    return 0


def _no_display() -> bool:
    platform = os.environ.get("QT_QPA_PLATFORM", "")
    if platform and platform != "xcb" and platform != "wayland":
        return False                                   # offscreen, minimal, vnc...: the user chose
    return not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _add_source_options(ap: argparse.ArgumentParser, console: bool = False):
    """The source options of the monitor (and console), record and bridge, in two argument groups
    (the live sensor's links, one option per kind of link in `transports.links.registry`, and the
    simulated sensor); the groups."""
    from transports.links.registry import LINK_KINDS

    from groundstation.streams.simulated import add_simulated_options
    kinds = "/".join(f"--{name}" for name in LINK_KINDS)
    src = ap.add_argument_group(f"source: --simulate, or the live sensor on any of {kinds} (or --link KIND:TARGET)")
    src.add_argument("--simulate", action="store_true", help="run the built-in simulated sensor on loopback links")
    for kind in LINK_KINDS.values():
        extra = CONSOLE_LINK_HELP.get(kind.name, "") if console else ""
        src.add_argument(f"--{kind.name}", metavar=kind.metavar, help=kind.help + extra)
    for kind in LINK_KINDS.values():
        for option in kind.options:
            src.add_argument(f"--{option.name}", metavar=option.metavar, help=f"{option.help} (with --{kind.name})")
    src.add_argument("--link", metavar="KIND:TARGET", action="append", default=[],
                     help="any link by its spec, e.g. udp:0.0.0.0:5005?daemon=192.168.1.10:5006 or serial:loop:// "
                          f"(kinds: {', '.join(LINK_KINDS)}); may be given more than once")
    sim = ap.add_argument_group("simulated sensor")
    add_simulated_options(sim, console=console, console_axis=CONSOLE_AXIS)
    return src, sim


CONSOLE_LINK_HELP = {"serial": "; console: show the estimates read there"}


def file_command(command: str, argv: list[str]) -> int:
    from groundstation.recording import commands
    what = COMMANDS[command]
    ap = argparse.ArgumentParser(prog=f"groundstation {command}", description=what[0].upper() + what[1:] + ".")
    if command in ("record", "bridge"):
        from groundstation.bridge import DEFAULT_HOST, DEFAULT_PORT
        _add_source_options(ap)
        ap.add_argument("-o", "--output", required=command == "record", metavar="FILE",
                        help="the MCAP file to write" + (" as well" if command == "bridge" else ""))
        ap.add_argument("--split", metavar="SIZE|DURATION", type=_split,
                        help="rotate the recording into parts of this size or length (500MB, 10min): the parts "
                             "go into the folder FILE without .mcap; info and replay take the folder")
        ap.add_argument("--duration", type=_positive, default=None,
                        help="stop after this many seconds (with --simulate, of the simulated sensor's time: "
                             "a busy machine takes longer to make them, and the file holds them all)")
        ap.add_argument("--require-data", action="store_true",
                        help=f"stop with exit status {commands.EXIT_NO_DATA} if nothing is received in the first "
                             f"{commands.NO_DATA_S:g} s (default: say so and go on)")
        if command == "bridge":
            ap.add_argument("--foxglove", metavar="[HOST:]PORT", type=_foxglove, default=(DEFAULT_HOST, DEFAULT_PORT),
                            help=f"serve Foxglove's WebSocket protocol here (default {DEFAULT_HOST}:{DEFAULT_PORT}; "
                                 "a host other than loopback lets the network watch)")
        args = ap.parse_args(argv)
        config = _source_config(args, ap)
        if args.split and not args.output:
            ap.error("--split splits a recording: name it with -o FILE")
        if args.output:
            folder = Path(args.output).resolve().parent
            if not folder.is_dir():
                ap.error(f"cannot record to {args.output}: the folder {folder} does not exist")
        from groundstation.sources import announce_start, open_source
        from groundstation.streams.hub import DataHub
        hub = DataHub()
        announce_start(config, f"groundstation {command}")
        try:
            source = open_source(hub, config)
        except ValueError as exc:
            print(f"groundstation {command}: {exc}", file=sys.stderr)
            return 2
        return commands.record(hub, source, args.output, args.duration, settings={"config": repr(config)},
                               split=args.split, foxglove=args.foxglove if command == "bridge" else None,
                               command=command, require_data=args.require_data)
    if command == "export":
        ap.add_argument("file", help="an MCAP recording (a split one: join its parts with recover first)")
    else:
        ap.add_argument("file", nargs="+", help="an MCAP recording, or a split recording: its folder or its parts")
    if command == "info":
        ap.add_argument("--json", action="store_true", help="machine-readable output")
        args = ap.parse_args(argv)
        return commands.info(_session(args.file), args.json)
    if command == "recover":
        ap.add_argument("-o", "--output", required=True, metavar="OUT", help="the complete MCAP file to write")
        args = ap.parse_args(argv)
        return commands.recover(_session(args.file), args.output)
    if command == "export":
        from groundstation.recording.export import FORMATS, export, text_progress
        ap.add_argument("--to", required=True, choices=FORMATS, help="the format to write")
        ap.add_argument("--out", default=None, metavar="PATH",
                        help="where to write (default: beside FILE, its name with the format's suffix; "
                             "parquet: a folder, FILE's name + _parquet; rosbag2: a new folder)")
        args = ap.parse_args(argv)
        try:
            path = export(args.file, args.to, args.out, progress=text_progress())
        except ValueError as exc:
            print(f"groundstation export: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {path}")
        return 0
    if command == "replay":
        from groundstation.recording.replay import SPEED_MAX, SPEED_MIN
        ap.description = ("Replay a recording in the monitor, with the timeline (play/pause, speed, steps, "
                          "scrubbing). It opens paused at --start (default: its beginning); --stats adds a "
                          '"replay" object: position_s, duration_s, speed, playing, at_end.')
        ap.add_argument("--start", type=_replay_start, default=None, metavar="SECONDS",
                        help="open at this many seconds from the recording's start (at most its duration)")
        ap.add_argument("--speed", type=_replay_speed, default=None, metavar="X",
                        help=f"the replay speed ({SPEED_MIN:g}..{SPEED_MAX:g}, default 1)")
        ap.add_argument("--play", action="store_true", help="start playing at once (default: open paused)")
        _add_window_options(ap)
        args = ap.parse_args(argv)
        missing = [f for f in args.file if not Path(f).exists()]
        if missing:
            print(f"groundstation replay: {missing[0]}: no such file or folder", file=sys.stderr)
            return 2
        if _no_display():
            print("groundstation: no display here; replay under a virtual screen (xvfb-run -a .venv/bin/groundstation "
                  "replay FILE) or inspect the file with .venv/bin/groundstation info / export.", file=sys.stderr)
            return 1
        from groundstation.monitor.run import run_replay
        stats = run_replay(_session(args.file), screenshot=args.screenshot, quit_after=args.quit_after,
                           speed=args.speed, start=args.start, play=args.play)
        if stats is None:
            return 2                                # unusable, or --start beyond its end: said on stderr
        return _write_stats(args.stats, stats, "groundstation replay")
    raise AssertionError(command)


def main(argv: list[str] | None = None) -> int:
    """Every command; Ctrl-C where a command has no stop of its own (while it imports, opens a
    file or starts its source) ends it with one line and exit 130, never a traceback."""
    from groundstation.interrupts import install
    interrupts = install()                      # before the imports: a Ctrl-C they swallow is kept
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("groundstation: stopped", file=sys.stderr)
        return 130
    except ImportError:
        if not interrupts.seen:
            raise
        # the interrupt reached an extension module's import (PySide6's shiboken), which reports it
        # as its own ImportError: it is the same Ctrl-C
        print("groundstation: stopped", file=sys.stderr)
        return 130
    finally:
        interrupts.restore()


def _main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in FILE_COMMANDS:
        try:
            return file_command(argv[0], argv[1:])
        except BrokenPipeError:                 # `groundstation info F | head`: the reader has had enough
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no second error at exit
            return 0
    ap = build_parser()
    args = ap.parse_args(argv)
    from sensor_core.scenes import SCENE_NAMES
    if args.scene not in SCENE_NAMES:
        ap.error(f"unknown scene {args.scene!r}; choose one of {', '.join(SCENE_NAMES)}")
    if args.command == "console":
        from groundstation.console import run_console, run_live_console
        if args.udp or args.can or args.mavlink:
            ap.error("console shows the estimates the serial link carries: --udp, --can and --mavlink carry none "
                     "(the desktop monitor shows them); use --serial PORT")
        if args.serial:
            return run_live_console(_source_config(args, ap), args.duration)
        return run_console(args.scene, args.seed, CONSOLE_AXIS if args.axis is None else args.axis, args.rate,
                           args.steps, args.duration)
    source_args = _source_config(args, ap)          # a bad option is named before anything else is said
    if _no_display():
        print("groundstation: no display here; run it under a virtual screen (xvfb-run -a .venv/bin/groundstation "
              "--simulate), or offscreen with QT_QPA_PLATFORM=offscreen and --screenshot, or use the terminal "
              "monitor (.venv/bin/groundstation console) or the headless recorder (.venv/bin/groundstation record "
              "--simulate -o F.mcap).", file=sys.stderr)
        return 1
    from groundstation.monitor.run import run_monitor
    stats = run_monitor(source_args, screenshot=args.screenshot, quit_after=args.quit_after, foxglove=args.foxglove)
    if stats is None:
        return 2                                    # the source could not be opened: said on stderr
    return _write_stats(args.stats, stats)


def _session(files: list[str]):
    """One path, or the list of a split recording's parts."""
    return files[0] if len(files) == 1 else files


def _split(text: str):
    from groundstation.recording.recorder import parse_split
    try:
        return parse_split(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _foxglove(text: str) -> tuple[str, int]:
    from groundstation.bridge import parse_address
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _source_config(args, ap):
    """The source the options name; ends the command (exit 2, one sentence) if they name none or a bad one."""
    from transports.links.registry import LINK_KINDS, links_from_fields, parse_link

    from groundstation.streams.live import LiveConfig
    from groundstation.streams.simulated import simulated_config
    given = [kind for kind in LINK_KINDS.values() if getattr(args, kind.name)]
    named = ", ".join(f"--{k.name}" for k in given) + (", --link" if args.link else "")
    if not (args.simulate or given or args.link):
        ap.error("choose a source: --simulate, or " + " / ".join(f"--{k.name} {k.metavar}" for k in LINK_KINDS.values())
                 + " / --link KIND:TARGET for the live sensor")
    if args.simulate and named:
        ap.error(f"--simulate runs its own links; do not combine it with {named}")
    try:
        if args.simulate:
            return simulated_config(args, default_axis=CONSOLE_AXIS)
        fields = [name for kind in LINK_KINDS.values() for name in (kind.name, *(o.name for o in kind.options))]
        links = links_from_fields({name: getattr(args, name) for name in fields}, flag="--")
        links += [parse_link(text) for text in args.link]
        return LiveConfig.of(*links)
    except ValueError as exc:
        ap.error(str(exc))


if __name__ == "__main__":
    sys.exit(main())
