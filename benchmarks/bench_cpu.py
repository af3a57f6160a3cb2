#!/usr/bin/env python3
"""Benchmark: where the CPU goes per sensor frame, the simulated sensor and the station reading it.

    python benchmarks/bench_cpu.py [--cameras 2,1] [--scene E] [--seconds 10] [--frames 700] [--part ab]

(a) Per stage, in isolation, in this process, over real data: each camera's simulated sensor steps
    `--frames` frames (its render, exposure and pipeline timed apart by wrapping SimulatedSensor's
    parts), and what it made goes through the real functions of every later stage: the FPGA's CAN
    frames onto real virtual buses, the ARM stage (CAN in, coupling, estimation, fusion, serial
    encoding) writing to a real pty, the camera daemon's encoding and error correction at the stream
    rate onto a real loopback UDP socket, the CAN tap onto a pty; the station's side reads the same
    bytes back: pyserial and the serial decoder, the UDP receive and reassembly, the slcan parse and
    CAN decoder, the hub (publish, rings, the sensor-time stamp) and its recomputation (station_arm,
    inertial, buscheck). CPU time of this thread (time.thread_time), in us per sensor frame (the
    camera stages per camera frame) and % of a core at 350 frames/s.
(b) Whole processes and their threads from /proc, while `SimulatedSource` runs the cameras into a
    DataHub without a window (as the monitor does, offscreen, less its GUI thread) for `--seconds`:
    % of a core per process and per named thread, and the CELLS records/s per camera the hub got.

The machine is shared: compare figures of one run, or runs taken one after the other.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from sensor_core.config import FPS  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
WARM_FRAMES = 100               # part a: the first frames of the later stages are not counted
WARM_S = 3.0                    # after the first record: the kernels' cache loaded, the links settled


# ============================================================================ (b) /proc

def _children(pid: int) -> set[int]:
    """`pid` and every process below it."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            parents[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, grew = {pid}, True
    while grew:
        grew = False
        for child, parent in parents.items():
            if parent in tree and child not in tree:
                tree.add(child)
                grew = True
    return tree


def _thread_ticks(pid: int) -> dict[tuple[int, str], int]:
    """(tid, name) -> utime + stime in clock ticks, for every thread of `pid`."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            stat = open(f"/proc/{pid}/task/{tid}/stat").read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat.rsplit(")", 1)[1].split()
        out[(int(tid), name)] = int(fields[11]) + int(fields[12])
    return out


def _process_name(pid: int) -> str:
    try:
        argv = open(f"/proc/{pid}/cmdline").read().split("\0")
    except OSError:
        return "?"
    text = " ".join(argv)
    if pid == os.getpid():
        return "station (links, hub; this process)"
    if "transports.standin.process" in text:
        return "stand-in frame loop (ARM, daemon, CAN tap)"
    if "camera_process" in text:
        return "camera process (render, exposure, pipeline)"
    return text[:60]


def proc_split(cameras: int, scene: str, seconds: float) -> dict:
    """Part (b): % of a core per process and thread, records/s per camera."""
    from groundstation import topics
    from groundstation.streams.hub import DataHub
    from groundstation.streams.simulated import SimulatedConfig, SimulatedSource

    hub = DataHub()
    source = SimulatedSource(hub, SimulatedConfig(scene=scene, cameras=cameras)).start()
    try:
        deadline = time.monotonic() + 120
        while hub.count(topics.SERIAL_CELLS) == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(WARM_S)
        pids = _children(os.getpid())
        names = {pid: _process_name(pid) for pid in pids}
        before = {pid: _thread_ticks(pid) for pid in pids}
        counts0 = [hub.count(topics.SERIAL_CELLS, camera) for camera in range(cameras)]
        frames0 = source.frames_made
        t0 = time.monotonic()
        time.sleep(seconds)
        dt = time.monotonic() - t0
        after = {pid: _thread_ticks(pid) for pid in pids}
        counts1 = [hub.count(topics.SERIAL_CELLS, camera) for camera in range(cameras)]
        frames1 = source.frames_made
    finally:
        source.stop()
    processes = []
    for pid in sorted(pids):
        threads = []
        for key, ticks in after[pid].items():
            share = 100.0 * (ticks - before[pid].get(key, 0)) / TICK / dt
            threads.append((share, key[1]))
        threads.sort(reverse=True)
        processes.append((names[pid], sum(s for s, _ in threads), threads))
    return {"seconds": dt, "processes": processes,
            "records_per_s": [(b - a) / dt for a, b in zip(counts0, counts1)],
            "frames_per_s": (frames1 - frames0) / dt}


def print_proc_split(cameras: int, result: dict) -> None:
    total = sum(p[1] for p in result["processes"])
    rates = ", ".join(f"camera {i} {r:.0f}" for i, r in enumerate(result["records_per_s"]))
    print(f"\n(b) {cameras} camera{'s' * (cameras > 1)}, /proc over {result['seconds']:.1f} s: "
          f"{total:.0f} % of one core in all; CELLS records/s the hub got: {rates} "
          f"(the sensor made {result['frames_per_s']:.0f} frames/s)")
    print(f"  {'process / thread':<48} {'% core':>7} {'us/frame':>9}")
    rate = max(result["frames_per_s"], 1e-9)
    for name, share, threads in result["processes"]:
        print(f"  {name:<48} {share:7.1f} {1e4 * share / rate:9.0f}")
        for s, thread in threads:
            if s >= 0.5:
                print(f"    {thread:<46} {s:7.1f} {1e4 * s / rate:9.0f}")


# ============================================================================ (a) per stage

class Clock:
    """CPU time of this thread, summed by stage name."""

    def __init__(self):
        self.us = defaultdict(float)
        self.now = time.thread_time

    def wrap(self, obj, attr: str, stage: str) -> None:
        """Times every call of obj.attr under `stage` (an instance's method, or a module's function)."""
        inner = getattr(obj, attr)
        now, us = self.now, self.us

        def timed(*args, **kwargs):
            t = now()
            try:
                return inner(*args, **kwargs)
            finally:
                us[stage] += (now() - t) * 1e6
        setattr(obj, attr, timed)

    def time(self, stage: str, fn, *args):
        t = self.now()
        out = fn(*args)
        self.us[stage] += (self.now() - t) * 1e6
        return out


def _camera_frames(cameras: int, scene: str, frames: int, clock: Clock, every: int, stride: int) -> list[list]:
    """Every camera's CameraFrames of `frames` frames (after a warm-up), its parts timed."""
    import cv2

    from sensor_core import PipelineConfig
    from transports.standin import StandInOptions
    from transports.standin.camera_process import build_sensor, camera_frame
    from transports.standin.runner import resolve_motion

    cv2.setNumThreads(1)                        # as a camera process does
    o = StandInOptions(scene=scene, cameras=cameras)
    config = PipelineConfig(arithmetic=o.arithmetic, estimator=o.estimator)
    motion = resolve_motion(o)
    out = []
    for camera in range(cameras):
        sensor = build_sensor((o.world, o.scene, o.seed), motion, o.seed, config, camera, o.camera)
        for _ in range(50):
            sensor.step()                       # the kernels loaded, the gain settled
        probe = Clock()
        probe.wrap(sensor, "_radiance", "render")
        probe.wrap(sensor.camera, "expose", "exposure (camera model)")
        probe.wrap(sensor.pipeline, "step", "pipeline (FPGA stages)")
        mine = []
        for i in range(frames):
            images = sensor.frame_index % every == 0
            t = clock.now()
            result, truth = sensor.step()
            mine.append(camera_frame(result, sensor.last_frame, images, stride, truth.median_depth_m))
            clock.us["camera process, whole step"] += (clock.now() - t) * 1e6
        for stage, us in probe.us.items():
            clock.us[stage] += us
        out.append(mine)
    return out


def stage_split(cameras: int, scene: str, frames: int) -> dict:
    """Part (a): us of CPU per sensor frame by stage (camera stages: per camera frame)."""
    import can
    import serial

    from groundstation import topics
    from groundstation.streams import hub as hub_module
    from groundstation.streams.buscheck import BusCheck
    from groundstation.streams.inertial import StationInertial
    from groundstation.streams.processors import SensorTimeStamp
    from groundstation.streams.station_arm import StationArm
    from sensor_core import PipelineConfig
    from transports.codecs import CanCellFrame, CanDecoder, SerialDecoder
    from transports.links.slcan_stream import SlcanStreamBus
    from transports.standin import arm_board
    from transports.standin.arm_board import ArmStage
    from transports.standin.can_tap import SlcanTap
    from transports.standin.daemon import CameraDaemon, Snapshot, StreamSettings
    from transports.standin.faults import FaultInjector, Faults
    from transports.standin.runner import EXPOSURE_US, SerialOut, _can_message
    from transports.stats import LinkStats
    from transports.udp_frames import FrameAssembler, frame_datagrams

    clock = Clock()
    stream = StreamSettings(30.0)               # SimulatedConfig's stream rate
    every = max(1, int(FPS // (2.0 * stream.stream_fps)))
    per_camera = _camera_frames(cameras, scene, frames, clock, every, stream.flow_stride)

    # --- the stand-in's frame loop: CAN out, the ARM, the CAN tap, the daemon --------------------
    config = PipelineConfig()
    channels = [f"bench-cpu-{os.getpid()}-{c}" for c in range(cameras)]
    fpga = [can.Bus(interface="virtual", channel=ch) for ch in channels]
    arm_buses = [can.Bus(interface="virtual", channel=ch) for ch in channels]
    serial_out = SerialOut("pty", 0.5)
    state = [{"gain": 1.0, "mean_pixel": 0.0, "exposure_us": EXPOSURE_US, "gain_at_limit": False}] * cameras
    arm = ArmStage(arm_buses, serial_out.write, config, lambda: state, cameras=cameras)
    for decoder in arm.decoders:
        clock.wrap(decoder, "feed", "ARM: CAN in (decoder)")
    clock.wrap(arm.network, "couple", "ARM: coupling (VS network)")
    clock.wrap(arm.estimator, "estimate", "ARM: estimation (paper's)")
    for g in arm.gradient[:cameras]:
        clock.wrap(g, "estimate", "ARM: estimation (gradient)")
    clock.wrap(arm_board, "fuse_sums", "ARM: fusion")
    clock.wrap(arm_board, "fuse", "ARM: fusion")
    for name in ("encode_cells", "encode_estimate", "encode_status"):
        clock.wrap(arm_board, name, "ARM: serial encoding")
    clock.wrap(arm, "write", "ARM: serial write (pty)")
    tap_out = SerialOut("pty")
    tap = SlcanTap(tap_out)
    daemon = CameraDaemon(stream, [], 0, FaultInjector(Faults()))
    daemon.sock.close()
    send_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    send_sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 * 1024 * 1024)

    # --- the station's ends ----------------------------------------------------------------------
    serial_in = serial.serial_for_url(serial_out.path, timeout=0)
    slcan = SlcanStreamBus(tap_out.path)
    time.sleep(0.1)
    tap.unread()                                # the tap answers the bus's O: it passes frames now
    can_decoder = CanDecoder()
    serial_decoder = SerialDecoder()
    udp_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    udp_sock.bind(("127.0.0.1", 0))
    udp_sock.setblocking(False)
    udp_dest = udp_sock.getsockname()
    assembler = FrameAssembler()
    stats = {name: LinkStats(name) for name in ("serial", "udp", "can")}
    hub = hub_module.DataHub(processors=[SensorTimeStamp()])
    station_arm, inertial, bus_check = StationArm(), StationInertial(), BusCheck()
    recompute = (("station: recomputation (station_arm)", station_arm), ("station: recomputation (inertial)", inertial),
                 ("station: recomputation (buscheck)", bus_check))
    buf = bytearray(65536)

    def station_publish(message) -> None:
        topic = topics.topic_of(message)
        clock.time("station: hub (publish, rings)", hub.publish, topic, message, 0.0)
        for stage, processor in recompute:
            if processor.consumes(topic):
                clock.time(stage, processor.process, topic, message, 0.0)

    stream_every = FPS / stream.stream_fps
    next_stream = 0.0
    frame_id = 0
    n_frames = frames
    warm = min(WARM_FRAMES, n_frames // 4)
    for index in range(n_frames):
        if index == warm:                           # the first frames compile and fill caches: not counted
            for stage in list(clock.us):
                if stage not in CAMERA_STAGES:
                    del clock.us[stage]
        seq = index
        t_us = int(round(index * 1e6 / FPS))
        frames_now = [per_camera[c][index] for c in range(cameras)]
        for camera, frame in enumerate(frames_now):
            t = clock.now()
            messages = [_can_message(i, d) for i, d in
                        CanCellFrame(camera, seq, frame.dendrites, frame.sums, frame.translation).encode()]
            for m in messages:
                fpga[camera].send(m)
            clock.us["frame loop: CAN out (encode, bus send)"] += (clock.now() - t) * 1e6
            clock.time("frame loop: CAN tap", tap.send, messages)
        clock.time("ARM stage, whole poll", arm.poll)
        if index >= next_stream:                    # the daemon's tick: each camera's newest frame
            next_stream += stream_every
            for camera in range(cameras):
                snap = next(f for f in reversed(per_camera[camera][:index + 1]) if f.image is not None)
                s = Snapshot(seq, t_us, snap.gain, EXPOSURE_US, snap.image, snap.flow, snap.dendrites, snap.axon,
                             snap.axis_deg, snap.rate_dps, camera, snap.flow_stride, snap.v_over_d)
                frame_bytes, head = clock.time("daemon: encoding (sections, image, flow)", daemon.encode, s)
                datagrams = clock.time("daemon: fragments and FEC", frame_datagrams, frame_id, frame_bytes, head,
                                       stream.fec)
                frame_id += 1
                t = clock.now()
                for d in datagrams:
                    send_sock.sendto(d, udp_dest)
                clock.us["daemon: sendto"] += (clock.now() - t) * 1e6
        # --- the station reads what arrived ---
        t = clock.now()
        data = serial_in.read(serial_in.in_waiting or 1)
        clock.us["station: serial read (pyserial)"] += (clock.now() - t) * 1e6
        records = clock.time("station: serial decode", serial_decoder.feed, data)
        now = time.monotonic()
        for record in records:
            clock.time("station: link stats", stats["serial"].record, len(data) // max(len(records), 1), now)
            station_publish(record)
        while True:
            t = clock.now()
            try:
                n, sender = udp_sock.recvfrom_into(buf)
            except BlockingIOError:
                break
            clock.us["station: UDP recv"] += (clock.now() - t) * 1e6
            out = clock.time("station: UDP reassembly and FEC", assembler.feed, bytes(memoryview(buf)[:n]), now, sender)
            for message in out:
                clock.time("station: link stats", stats["udp"].record, n, now)
                station_publish(message)
        for arbitration_id, data in _slcan_frames(slcan, clock):
            for cells in clock.time("station: CAN decode", can_decoder.feed, arbitration_id, data, now):
                clock.time("station: link stats", stats["can"].record, 96, now)
                station_publish(cells)
    got = {"serial records": serial_decoder.messages, "UDP frames": assembler.frames, "CAN sets": can_decoder.messages,
           "ARM records": arm.records, "tap frames": tap.frames, "tap dropped": tap.dropped}
    tap.close()
    slcan.shutdown()
    serial_in.close()
    serial_out.close()
    for bus in fpga + arm_buses:
        bus.shutdown()
    send_sock.close()
    udp_sock.close()
    return {"us": dict(clock.us), "frames": n_frames, "counted": n_frames - warm, "cameras": cameras, "got": got}


def _slcan_frames(bus, clock: Clock) -> list[tuple[int, bytes]]:
    """What the CAN link takes off its slcan stream now, as the link does: in one batch where the
    bus gives one (`recv_frames`), else message by message."""
    if hasattr(bus, "recv_frames"):
        return clock.time("station: slcan read and parse", bus.recv_frames, 0)[0]
    out = []
    while (msg := clock.time("station: slcan read and parse", bus.recv, 0)) is not None:
        out.append((msg.arbitration_id, bytes(msg.data)))
    return out


GROUPS = (
    ("camera process (per camera frame)", ("camera process, whole step", "render", "exposure (camera model)",
                                           "pipeline (FPGA stages)")),
    ("stand-in frame loop", ("frame loop: CAN out (encode, bus send)", "ARM stage, whole poll",
                             "ARM: CAN in (decoder)", "ARM: coupling (VS network)", "ARM: estimation (paper's)",
                             "ARM: estimation (gradient)", "ARM: fusion", "ARM: serial encoding",
                             "ARM: serial write (pty)", "frame loop: CAN tap", "daemon: encoding (sections, image, flow)",
                             "daemon: fragments and FEC", "daemon: sendto")),
    ("station's link threads", ("station: serial read (pyserial)", "station: serial decode", "station: UDP recv",
                                "station: UDP reassembly and FEC", "station: slcan read and parse",
                                "station: CAN decode", "station: link stats", "station: hub (publish, rings)",
                                "station: recomputation (station_arm)", "station: recomputation (inertial)",
                                "station: recomputation (buscheck)")),
)
CAMERA_STAGES = GROUPS[0][1]


def _is_part(stage: str) -> bool:
    """A part of a stage measured as a whole (printed below it, not summed again)."""
    return stage.startswith("ARM:") or stage in CAMERA_STAGES[1:]


def print_stage_split(result: dict) -> None:
    us, cameras = result["us"], result["cameras"]
    print(f"\n(a) {cameras} camera{'s' * (cameras > 1)}, per stage over {result['counted']} frames in this process "
          f"(CPU of this thread; 100 % = one core at {FPS:.0f} frames/s)")
    print(f"  {'stage':<50} {'us/frame':>9} {'% core':>7}")
    for title, stages in GROUPS:
        per = [(s, us.get(s, 0.0) / (result["frames"] * cameras if s in CAMERA_STAGES else result["counted"]))
               for s in stages]
        total = sum(v for s, v in per if not _is_part(s))
        print(f"  {title:<50} {total:9.1f} {total * FPS / 1e4:7.1f}")
        for s, v in per:
            indent = "      " if _is_part(s) else "    "
            print(f"{indent}{s:<{52 - len(indent)}} {v:9.1f} {v * FPS / 1e4:7.1f}")
    print(f"  delivered: {', '.join(f'{k} {v}' for k, v in result['got'].items())}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", default="2,1", help="camera counts to measure, e.g. 2 or 2,1 (default 2,1)")
    parser.add_argument("--scene", default="E")
    parser.add_argument("--seconds", type=float, default=10.0, help="the /proc window of part b (default 10)")
    parser.add_argument("--frames", type=int, default=700, help="frames of part a (default 700, 2 s)")
    parser.add_argument("--part", default="ab", help="a, b or ab (default)")
    args = parser.parse_args(argv)
    try:
        counts = [int(c) for c in args.cameras.split(",")]
    except ValueError:
        counts = []
    if not counts or any(c not in (1, 2) for c in counts) or set(args.part) - set("ab") or not args.part:
        print("bench_cpu: --cameras takes 1, 2 or 2,1 and --part a, b or ab", file=sys.stderr)
        return 2
    for cameras in counts:
        if "a" in args.part:
            print_stage_split(stage_split(cameras, args.scene, args.frames))
        if "b" in args.part:
            print_proc_split(cameras, proc_split(cameras, args.scene, args.seconds))
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
