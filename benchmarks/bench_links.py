#!/usr/bin/env python3
"""Links: UDP through a lossy link (versions 1 and 2), the error correction's precision and cost,
loopback, serial and the stand-in's own cost.

    python benchmarks/bench_links.py [--seconds 3] [--rates 12,50,100,200,350,500,700] [--frames 300]
                                     [--mc-frames 5000] [--only A,B,C,D,E,F,G]

A. Lossy link: the stand-in (raw and JPEG images, 12 and 30 frames/s, UDP v1 and v2) streams to a
   lossy relay (benchmarks/lossy_relay.py) that fans out to one UdpReceiver per loss model (none,
   independent 1/3/5 %, Gilbert–Elliott bursts of 3 datagrams at 1/3/5 %), until the relay has seen
   --frames frame ids. Per model: frames delivered complete and frames whose cells arrived, as % of
   the frames the relay saw; the v2 receivers' FEC counters; bandwidth at the relay and v2's overhead.
B. Precision: ~20 stand-in frames re-encoded as --mc-frames frames per loss model (new frame ids),
   fed in process through each model to a FrameAssembler: complete % and cells % with a 95 % Wilson
   interval, for v1 and v2 at FEC 10, 20 and 30; the goals at the default FEC 20.
C. CPU: encoder (frame_datagrams at FEC 20, fragment_frame) and decoder (FrameAssembler, no loss
   and 3 data fragments lost) per frame, for a raw stride-4 frame, a JPEG frame and a full frame.
D. UDP loopback ceiling: a sender streams full frames (240x240 raw image + full-resolution
   flow at stride 1 + cells, ~290 kB) at each rate to a UdpReceiver on 127.0.0.1, encoding each
   frame's datagrams as it goes (v1, and v2 with FEC 20); the highest rate with zero loss.
E. Recorded end to end: stand-in (raw, 30 frames/s, v2) -> relay (independent 1 %, then 3 %) ->
   `groundstation record --udp`; the images and cells in the MCAP file as % of the frames sent.
F. Serial: CELLS records written to a pty at full speed, read by a SerialReader: records/s.
G. The stand-in at 350 frames/s (sensor-standin --serial pty, UDP at 12 frames/s to a receiver in
   this process): CPU of the stand-in process as % of one core, late frames and pacing jitter.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lossy_relay import LossModel, Output, Relay, make_model  # noqa: E402
from transports import icd  # noqa: E402
from transports.codecs import (Cells, CellsRecord, Flow, Frame, ImageRaw, Meta, decode_frame, encode_cells,  # noqa: E402
    encode_frame)
from transports.links import SerialReader, UdpReceiver  # noqa: E402
from transports.udp_frames import FrameAssembler, fragment_frame, frame_datagrams, frame_layout, parse_header  # noqa: E402

SECTIONS = "ABCDEFG"
#: the loss models of sections A, B and E: (loss %, mean burst in datagrams or None for independent loss)
LOSS_SPECS: tuple[tuple[float, float | None], ...] = ((0, None), (1, None), (3, None), (5, None),
                                                      (1, 3), (3, 3), (5, 3))
STANDIN_FPS = (12.0, 30.0)
IMAGES = ("raw", "jpeg")
FEC_LEVELS = (10, 20, 30)
CAPTURED_FRAMES = 20            # stand-in frames kept for B and C
STRAGGLERS_S = 0.7              # after the stand-in exits, for the last datagrams and the receivers' timeouts
STARTUP_TIMEOUT_S = 60.0        # for the stand-in's first datagram (numba start-up, ~3-5 s)
GOALS = {"complete at 1 % independent": (1, None, 99.0), "complete at 3 % independent": (3, None, 95.0),
         "cells at 3 % independent": (3, None, 99.5)}
OVERHEAD_GOAL_PERCENT = 25.0


# ============================================================================ shared helpers

def loss_models(seed: int) -> list[LossModel]:
    """The models of LOSS_SPECS, each with a seed of its own."""
    return [make_model(p, burst, seed + i) for i, (p, burst) in enumerate(LOSS_SPECS)]


def head_of(frame_bytes: bytes) -> bytes:
    """A frame's v2 head: its META and CELLS sections on their own."""
    frame = decode_frame(frame_bytes)
    return encode_frame([s for s in frame.sections() if isinstance(s, (Meta, Cells))])


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion k / n, in %."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return 100 * max(0.0, centre - half), 100 * min(1.0, centre + half)


def percent(k: int, n: int) -> float:
    return 100.0 * k / n if n else math.nan


@dataclass
class FrameTally:
    """Subscriber counting the distinct frame ids delivered complete and those delivered with cells
    (complete or not); other messages (daemon status) are ignored."""

    complete: set[int] = field(default_factory=set)
    cells: set[int] = field(default_factory=set)

    def __call__(self, message: object) -> None:
        if isinstance(message, Frame):
            if message.complete:
                self.complete.add(message.frame_id)
            if message.cells is not None:
                self.cells.add(message.frame_id)

    def feed_all(self, messages: Iterable[object]) -> None:
        for message in messages:
            self(message)


def median_us(timed: Callable[[int], float], repeats: int = 7, target_s: float = 0.05) -> float:
    """Median over `repeats` of the µs per item of `timed(batch)`, which handles `batch` items and
    returns the seconds its timed part took; the batch is sized for about `target_s` a repeat (after
    one warm-up call)."""
    batch = max(1, min(1000, int(target_s / max(timed(1), 1e-6))))
    return 1e6 * statistics.median(timed(batch) / batch for _ in range(repeats))


# ============================================================================ the stand-in as a subprocess

@dataclass
class StandinRun:
    """How a stand-in run went: seconds to its first datagram, the UDP frames it says it sent, and
    a note when something went wrong (it died, or the frames did not come in time)."""

    startup_s: float
    frames_sent: int | None
    note: str = ""


def stop_process(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
    """SIGTERM (if it still runs), then its output; killed if it takes longer than `timeout` s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def stream_standin(relay: Relay, frames: int, image: str = "raw", fps: float = 30.0, udp_icd: int = 2) -> StandinRun:
    """Start `relay`, run the stand-in streaming to it until the relay has seen `frames` frame ids,
    SIGTERM it, wait for it to exit, then STRAGGLERS_S for the last datagrams, and stop the relay."""
    budget = STARTUP_TIMEOUT_S + 3 * frames / fps
    relay.start()
    cmd = [sys.executable, "-m", "transports.standin.cli", "--serial", "none", "--control-port", "0", "--quiet",
           "--udp-target", f"{relay.address[0]}:{relay.address[1]}", "--stream-fps", f"{fps:g}",
           "--image", image, "--udp-icd", str(udp_icd), "--duration", f"{budget:.0f}"]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    note = ""

    def alive() -> bool:
        return proc.poll() is None

    try:
        if not relay.wait_frames(1, STARTUP_TIMEOUT_S, alive):
            note = "no datagram from the stand-in"
        startup = min((t.first for t in list(relay.traffic.values())), default=math.nan) - t0
        if not note and not relay.wait_frames(frames, budget, alive):
            note = f"only {len(relay.frame_ids)} frames came"
    finally:
        out, err = stop_process(proc, 15)
        time.sleep(STRAGGLERS_S)
        relay.stop()
    if proc.returncode != 0:
        note = (note + "; " if note else "") + f"stand-in exit status {proc.returncode}: {err.strip()[-300:]}"
    sent = re.search(r"(\d+) UDP frames", out)
    return StandinRun(startup, int(sent.group(1)) if sent else None, note)


def capture_frames(image: str) -> list[bytes]:
    """CAPTURED_FRAMES consecutive frames of the stand-in (30 frames/s, v1), as frame bytes."""
    relay = Relay(capture=CAPTURED_FRAMES)
    run = stream_standin(relay, CAPTURED_FRAMES, image, 30.0, 1)
    frames = relay.captured_frames()
    if not frames:
        raise RuntimeError(f"no {image} frame captured from the stand-in: {run.note}")
    return frames


class FrameCache:
    """The stand-in's frames per image kind: those captured by section A, else captured on demand."""

    def __init__(self) -> None:
        self.frames: dict[str, list[bytes]] = {}

    def offer(self, image: str, frames: list[bytes]) -> None:
        if len(frames) > len(self.frames.get(image, [])):
            self.frames[image] = frames

    def get(self, image: str) -> list[bytes]:
        if image not in self.frames:
            self.frames[image] = capture_frames(image)
        return self.frames[image]


# ============================================================================ A. lossy link, real sockets

@dataclass
class LinkResult:
    """One stand-in configuration through the relay: per loss model what its receiver delivered."""

    run: StandinRun
    seen: int
    complete: list[int]
    cells: list[int]
    counters: list[dict[str, float]]
    undelivered: list[int]              # datagrams the relay forwarded that the receiver never read
    bytes_per_s: float
    bytes_per_frame: float


def lossy_run(image: str, fps: float, udp_icd: int, frames: int, seed: int, cache: FrameCache) -> LinkResult:
    """The stand-in streaming to a relay that fans out to a UdpReceiver per loss model."""
    receivers = [UdpReceiver(("127.0.0.1", 0), name=f"rx{i}") for i in range(len(LOSS_SPECS))]
    tallies = [FrameTally() for _ in receivers]
    for rx, tally in zip(receivers, tallies):
        rx.subscribe(tally)
        rx.start()
    relay = Relay(outputs=[(rx.address, model) for rx, model in zip(receivers, loss_models(seed))],
                  capture=CAPTURED_FRAMES)
    run = stream_standin(relay, frames, image, fps, udp_icd)
    read = [rx.assembler.datagrams for rx in receivers]         # the relay has stopped: nothing more comes
    for rx in receivers:
        rx.stop()
    cache.offer(image, relay.captured_frames())
    seen = relay.frame_ids
    traffic = relay.traffic.get(udp_icd)
    return LinkResult(run, len(seen), [len(t.complete & seen) for t in tallies], [len(t.cells & seen) for t in tallies],
                      [rx.assembler.counters() for rx in receivers],
                      [out.forwarded - n for out, n in zip(relay.outputs, read)],
                      traffic.bytes_per_s if traffic else math.nan,
                      traffic.bytes / len(seen) if traffic and seen else math.nan)


def lossy_links(frames: int, cache: FrameCache) -> None:
    print(f"A. Lossy link through real sockets: stand-in -> relay -> one UdpReceiver per loss model, until the relay "
          f"has seen {frames} frame ids; frames delivered complete / with cells, as % of the frames the relay saw")
    labels = [m.label for m in loss_models(0)]
    seed = 1000
    for image in IMAGES:
        for fps in STANDIN_FPS:
            results: dict[int, LinkResult] = {}
            for udp_icd in (1, 2):
                seed += 100
                results[udp_icd] = lossy_run(image, fps, udp_icd, frames, seed, cache)
            v1, v2 = results[1], results[2]
            print(f"  {image}, {fps:g} frames/s: v1 {v1.seen} frames seen (stand-in sent {v1.run.frames_sent}, "
                  f"start-up {v1.run.startup_s:.1f} s), v2 {v2.seen} (sent {v2.run.frames_sent}, "
                  f"start-up {v2.run.startup_s:.1f} s)")
            for version, r in results.items():
                if r.run.note:
                    print(f"    v{version}: {r.run.note}")
            print(f"    {'loss model':<20} {'v1 complete %':>15} {'v2 complete %':>15} {'v2 cells %':>12} "
                  f"{'v2 recovered fragments':>24} {'v2 frames partial':>19}")
            for i, label in enumerate(labels):
                c = v2.counters[i]
                print(f"    {label:<20} {percent(v1.complete[i], v1.seen):15.2f} "
                      f"{percent(v2.complete[i], v2.seen):15.2f} {percent(v2.cells[i], v2.seen):12.2f} "
                      f"{c['recovered_fragments']:24.0f} {c['frames_partial']:19.0f}")
            print(f"    bandwidth at the relay: v1 {v1.bytes_per_s / 1e3:.1f} kB/s "
                  f"({v1.bytes_per_frame / 1e3:.2f} kB/frame), v2 {v2.bytes_per_s / 1e3:.1f} kB/s "
                  f"({v2.bytes_per_frame / 1e3:.2f} kB/frame); "
                  f"v2 overhead {100 * (v2.bytes_per_frame / v1.bytes_per_frame - 1):+.1f} %")
            for version, r in results.items():
                if any(r.undelivered):
                    print(f"    v{version} receivers did not read datagrams the relay forwarded: "
                          + ", ".join(f"{label} {n}" for label, n in zip(labels, r.undelivered) if n))


# ============================================================================ B. precision, in process

def replay(encode: Callable[[int], list[bytes]], models: Sequence[LossModel], n: int,
           fps: float = icd.DEFAULT_STREAM_FPS) -> list[FrameTally]:
    """Frames 0..n-1 (the datagrams of frame k are `encode(k)`), each datagram through each model
    into that model's own FrameAssembler, `fps` frames a second; what each delivered."""
    assemblers = [FrameAssembler() for _ in models]
    tallies = [FrameTally() for _ in models]
    lanes = list(zip(models, assemblers, tallies))
    for k in range(n):
        now = k / fps
        datagrams = encode(k)
        for model, assembler, tally in lanes:
            for d in datagrams:
                if not model.lost():
                    tally.feed_all(assembler.feed(d, now))
    for _, assembler, tally in lanes:
        tally.feed_all(assembler.expire(n / fps + 10 * assembler.timeout_s))
    return tallies


def encoder(frames: list[bytes], fec: int | None) -> Callable[[int], list[bytes]]:
    """The datagrams of frame id k, with the bytes of frames[k % len(frames)]: v1 (`fec` None), or
    v2 at `fec` % with the frame's head."""
    heads = [head_of(f) for f in frames]
    if fec is None:
        return lambda k: fragment_frame(k, frames[k % len(frames)])
    return lambda k: frame_datagrams(k, frames[k % len(frames)], heads[k % len(frames)], fec)


def interval_cell(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{percent(k, n):6.2f} ({lo:6.2f}-{hi:6.2f})"


def precision(n: int, cache: FrameCache) -> None:
    print(f"B. Precision in process: {CAPTURED_FRAMES} stand-in frames re-encoded as {n} frames (new frame ids) per "
          f"loss model, each through the model into a FrameAssembler; % of frames, 95 % Wilson interval")
    configs: list[tuple[str, int | None]] = [("v1", None)] + [(f"fec {f}", f) for f in FEC_LEVELS]
    labels = [m.label for m in loss_models(0)]
    for j, image in enumerate(IMAGES):
        frames = cache.get(image)
        encoders = {name: encoder(frames, fec) for name, fec in configs}
        wire = {name: sum(len(d) for k in range(len(frames)) for d in encode(k)) for name, encode in encoders.items()}
        overhead = {fec: 100 * (wire[f"fec {fec}"] / wire["v1"] - 1) for fec in FEC_LEVELS}
        size = statistics.median(len(f) for f in frames)
        n_data = frame_layout(int(size))[0]
        print(f"  {image}: {len(frames)} frames of {size / 1e3:.1f} kB, {n_data} data fragments; v2 parity fragments "
              + ", ".join(f"{frame_layout(int(size), fec)[1]} at fec {fec} (overhead {overhead[fec]:+.1f} %)"
                          for fec in FEC_LEVELS))
        t0 = time.perf_counter()
        tallies = {name: replay(encoders[name], loss_models(7000 + 100 * j + i), n)
                   for i, (name, _) in enumerate(configs)}
        elapsed = time.perf_counter() - t0
        width = len(interval_cell(0, 1))
        for what, names in (("complete", [name for name, _ in configs]), ("cells", [name for name, _ in configs[1:]])):
            print(f"    {what + ' %':<20} " + " ".join(f"{name:>{width}}" for name in names))
            for i, label in enumerate(labels):
                print(f"    {label:<20} " + " ".join(interval_cell(len(getattr(tallies[name][i], what)), n)
                                                  for name in names))
        goals = []
        for what, (p, burst, goal) in GOALS.items():
            i = LOSS_SPECS.index((p, burst))
            t = tallies[f"fec {icd.DEFAULT_FEC_PERCENT}"][i]
            k = len(t.cells if what.startswith("cells") else t.complete)
            lo, _ = wilson(k, n)
            goals.append(f"{what}: {percent(k, n):.2f} % (95 % interval from {lo:.2f}; goal >= {goal:g} %) "
                         f"{'met' if percent(k, n) >= goal else 'MISSED'}")
        over = overhead[icd.DEFAULT_FEC_PERCENT]
        goals.append(f"overhead: {over:.1f} % (goal <= {OVERHEAD_GOAL_PERCENT:g} %) "
                     f"{'met' if over <= OVERHEAD_GOAL_PERCENT else 'MISSED'}")
        print(f"    goals at fec {icd.DEFAULT_FEC_PERCENT} ({elapsed:.0f} s for this image):")
        for goal in goals:
            print(f"      {goal}")


# ============================================================================ C. encoder and decoder CPU

def full_frame(seq: int) -> bytes:
    rng = np.random.default_rng(seq)
    image = rng.integers(0, 256, (240, 240), dtype=np.uint8)
    flow = rng.standard_normal((2, 240, 240)).astype(np.float32)
    return encode_frame([Meta(seq, seq * 2857, 1.0, 2850.0, 240, 240, 0), ImageRaw(240, 240, image),
                         Flow.from_values(flow, 1), Cells(tuple([1.0] * 13), tuple([0.5] * 10), 3.0, 40.0)])


def drop_data_fragments(datagrams: list[bytes], count: int) -> list[bytes]:
    """The datagrams of a frame without `count` of its data fragments, spread over the frame."""
    n_data = parse_header(datagrams[-1]).frag_count
    dropped = {round(i * (n_data - 1) / max(count - 1, 1)) for i in range(count)}
    out = []
    for d in datagrams:
        h = parse_header(d)
        if not (h.kind == icd.UDP_KIND_FRAGMENT and h.frag_index in dropped):
            out.append(d)
    return out


def encode_timer(encode: Callable[[int], list[bytes]]) -> Callable[[int], float]:
    """For `median_us`: the seconds to encode frames 0..batch-1."""
    def timed(batch: int) -> float:
        t0 = time.perf_counter()
        for k in range(batch):
            encode(k)
        return time.perf_counter() - t0
    return timed


class DecodeTimer:
    """For `median_us`: the seconds a fresh FrameAssembler takes to be fed the datagrams of frames
    0..batch-1 (encoded beforehand); `all_complete` says whether every frame came out complete."""

    def __init__(self, encode: Callable[[int], list[bytes]]) -> None:
        self.encode = encode
        self.all_complete = True

    def __call__(self, batch: int) -> float:
        encoded = [self.encode(k) for k in range(batch)]
        assembler = FrameAssembler()
        complete = 0
        t0 = time.perf_counter()
        for k, datagrams in enumerate(encoded):
            for d in datagrams:
                for m in assembler.feed(d, k * 0.01):
                    complete += isinstance(m, Frame) and m.complete
        elapsed = time.perf_counter() - t0
        self.all_complete &= complete == batch
        return elapsed


def frame_costs(frame: bytes, fec: int) -> list[tuple[str, float, bool]]:
    """(what, µs per frame, every frame came out complete) of encoding and decoding `frame`."""
    head = head_of(frame)

    def v1(k: int) -> list[bytes]:
        return fragment_frame(k, frame)

    def v2(k: int) -> list[bytes]:
        return frame_datagrams(k, frame, head, fec)

    rows = [("encode v1", median_us(encode_timer(v1)), True),
            (f"encode v2 fec {fec}", median_us(encode_timer(v2)), True)]
    for what, timer in (("decode v1", DecodeTimer(v1)), (f"decode v2 fec {fec}", DecodeTimer(v2)),
                        (f"decode v2 fec {fec}, 3 lost", DecodeTimer(lambda k: drop_data_fragments(v2(k), 3)))):
        rows.append((what, median_us(timer), timer.all_complete))
    return rows


def codec_cpu(cache: FrameCache) -> None:
    fec = icd.DEFAULT_FEC_PERCENT
    print(f"C. CPU per frame (median of 7 repeats): encoder frame_datagrams (fec {fec}) vs fragment_frame; "
          f"decoder FrameAssembler, no loss and 3 data fragments lost (rebuilt from parity)")
    kinds = {"raw, flow stride 4": cache.get("raw")[0], "jpeg, flow stride 4": cache.get("jpeg")[0],
             "full, flow stride 1": full_frame(1)}
    print(f"    {'frame':<20} {'kB':>6} {'what':<28} {'µs/frame':>9} {'MB/s':>7}")
    for name, frame in kinds.items():
        for what, us, complete in frame_costs(frame, fec):
            print(f"    {name:<20} {len(frame) / 1e3:6.1f} {what:<28} {us:9.0f} {len(frame) / us:7.0f}"
                  + ("" if complete else "  (not every frame came out complete)"))


# ============================================================================ D. loopback ceiling

def _encoder(version: int):
    frame = full_frame(1)
    head = head_of(frame)
    if version == 1:
        return lambda k: fragment_frame(k, frame)
    return lambda k: frame_datagrams(k, frame, head, icd.DEFAULT_FEC_PERCENT)


def _send_loop(address: tuple[str, int], rate: float, seconds: float, version: int) -> tuple[int, float]:
    """Encode and send full frames at `rate` for at most `seconds`; (frames sent, elapsed s).
    Sending stops at the deadline even when the sender cannot keep up."""
    encode = _encoder(version)
    n = int(rate * seconds)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 * 1024 * 1024)
    t0 = time.perf_counter()
    sent = 0
    while sent < n and time.perf_counter() - t0 < seconds:
        for d in encode(sent):
            sock.sendto(d, address)
        sent += 1
        pause = t0 + sent / rate - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
    sock.close()
    return sent, time.perf_counter() - t0


def _send_process(conn, address, rate, seconds, version) -> None:
    conn.send(_send_loop(address, rate, seconds, version))
    conn.close()


def udp_rate(rate: float, seconds: float, version: int, own_process: bool = False) -> tuple[float, int, int]:
    """Stream full frames at `rate` for `seconds` to a UdpReceiver, encoding each frame's datagrams
    (v1, or v2 at the default FEC) as it is sent: from a thread of this process (sender and receiver
    share one interpreter lock) or, with `own_process`, from a process of its own, as the camera
    daemon is on the vehicle. Returns (rate sent, frames received complete, frames sent)."""
    udp = UdpReceiver(("127.0.0.1", 0))
    tally = FrameTally()
    udp.subscribe(tally)
    udp.start()
    if own_process:
        import multiprocessing
        ctx = multiprocessing.get_context("fork")
        here, there = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_send_process, args=(there, udp.address, rate, seconds, version), daemon=True)
        proc.start()
        sent, elapsed = here.recv()
        proc.join(5.0)
    else:
        sent, elapsed = _send_loop(udp.address, rate, seconds, version)
    time.sleep(STRAGGLERS_S)
    udp.stop()
    return sent / elapsed, len(tally.complete), sent


def loopback(rates: list[float], seconds: float) -> None:
    frame = full_frame(1)
    n1 = len(fragment_frame(0, frame))
    n2 = len(frame_datagrams(0, frame, head_of(frame), icd.DEFAULT_FEC_PERCENT))
    print(f"D. UDP loopback ceiling: full frames ({len(frame)} bytes; v1 {n1} datagrams, v2 fec "
          f"{icd.DEFAULT_FEC_PERCENT} {n2}), encoded in the sending loop, {seconds:g} s per rate; "
          f"a frame counts if complete. Sender in a thread of the receiver's process (one interpreter "
          f"lock, as the first release measured it), then in a process of its own (as on the vehicle)")
    for own_process in (False, True):
        for version in (1, 2):
            best = 0.0
            where = "own process" if own_process else "same process"
            for rate in rates:
                sent_rate, got, n = udp_rate(rate, seconds, version, own_process)
                print(f"  v{version} {where:12s} target {rate:5.0f} frames/s: sent {sent_rate:6.1f}/s, "
                      f"received {got}/{n}, lost {n - got}")
                if got == n and sent_rate >= 0.95 * rate:
                    best = max(best, rate)
            print(f"  v{version} {where}: highest rate with zero loss: {best:.0f} frames/s")


# ============================================================================ E. recorded end to end

def wait_port_taken(port: int, timeout: float, alive: Callable[[], bool]) -> bool:
    """Wait until some process listens on UDP 127.0.0.1:`port` (True), or timeout / not alive()."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and alive():
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return True
        finally:
            probe.close()
        time.sleep(0.05)
    return False


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def recorded_run(loss_percent: float, frames: int, seed: int, directory: Path) -> str:
    """One stand-in -> relay -> `groundstation record` run; a line of figures."""
    from groundstation.recording.mcap_io import scan

    port = free_udp_port()
    path = directory / f"lossy_{loss_percent:g}.mcap"
    limit = STARTUP_TIMEOUT_S + 3 * frames / 30.0 + 30
    recorder = subprocess.Popen([str(Path(sys.executable).with_name("groundstation")), "record", "--udp",
                                 f"127.0.0.1:{port}", "-o", str(path), "--duration", f"{limit:.0f}"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if not wait_port_taken(port, 30.0, lambda: recorder.poll() is None):
            return f"the recorder did not start: {recorder.communicate()[1].strip()[-300:]}"
        relay = Relay(outputs=[(("127.0.0.1", port), make_model(loss_percent, None, seed))])
        run = stream_standin(relay, frames, "raw", 30.0, 2)
    finally:
        _, err = stop_process(recorder, 20)
    seen = relay.frame_ids
    if not seen:
        return f"  independent {loss_percent:g} %: no frame came ({run.note})"
    lo, hi = min(seen), max(seen)
    images: set[int] = set()
    cells: set[int] = set()
    recording = scan(path)
    for m in recording:
        if lo <= m.sequence <= hi:
            if m.topic == "/camera/0/image":
                images.add(m.sequence)
            elif m.topic == "/camera/0/cells":
                cells.add(m.sequence)
    out: Output = relay.outputs[0]
    wrote = next((line.split(": ", 1)[-1].strip() for line in err.splitlines() if line.startswith("wrote ")),
                 f"no summary ({err.strip()[-200:]})")
    line = (f"  independent {loss_percent:g} % (relay lost {100 * (1 - out.forwarded / out.datagrams_in):.2f} % of "
            f"{out.datagrams_in} datagrams): frames sent {len(seen)} (ids {lo}..{hi}), "
            f"images recorded {percent(len(images & seen), len(seen)):.2f} %, "
            f"cells recorded {percent(len(cells & seen), len(seen)):.2f} %"
            f"{'' if recording.complete else '; file ' + recording.stopped_by}\n    recorder: {wrote}")
    return line + (f"\n    {run.note}" if run.note else "")


def recorded(frames: int) -> None:
    print(f"E. Recorded end to end: stand-in (raw, 30 frames/s, v2) -> relay -> groundstation record --udp, "
          f"{frames} frames; distinct frame ids in the MCAP file's /camera/0/image and /camera/0/cells")
    with tempfile.TemporaryDirectory(prefix="bench_links_") as directory:
        for i, loss in enumerate((1.0, 3.0)):
            print(recorded_run(loss, frames, 9000 + i, Path(directory)))


# ============================================================================ F. serial, G. stand-in CPU

def serial_rate(n: int) -> float:
    m, s = os.openpty()
    import tty
    tty.setraw(s)
    tty.setraw(m)
    reader = SerialReader(os.ttyname(s))
    got = []
    reader.subscribe(lambda r: got.append(1))
    reader.start()
    time.sleep(0.3)
    packet = encode_cells(CellsRecord(0, 0, 0, 3, tuple([1.5] * 13), tuple([0.5] * 10), 10.0, 50.0))
    t0 = time.perf_counter()
    chunk = packet * 64
    for _ in range(n // 64):
        os.write(m, chunk)
    while len(got) < (n // 64) * 64 and time.perf_counter() - t0 < 30:
        time.sleep(0.01)
    elapsed = time.perf_counter() - t0
    reader.stop()
    os.close(m)
    os.close(s)
    return len(got) / elapsed


def standin_cpu(seconds: float) -> None:
    udp = UdpReceiver(("127.0.0.1", 0))
    udp.start()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "transports.standin.cli", "--duration", str(seconds), "--quiet",
                          "--serial", "pty", "--control-port", "0", "--udp-target", f"127.0.0.1:{udp.address[1]}"],
                         capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    udp.stop()
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    last = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else out.stderr.strip()
    print(f"G. stand-in at 350 frames/s for {seconds:.0f} s: {100 * cpu / wall:.0f} % of one core "
          f"(start-up included); {last}; UDP frames received {udp.stats.snapshot().messages}")


# ============================================================================ main

def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[float], set[str]]:
    """The options; ValueError with a sentence for a bad value."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds per rate in D (G runs max(3x, 10) s)")
    ap.add_argument("--rates", default="12,50,100,200,350,500,700", help="frames/s for D, comma separated")
    ap.add_argument("--frames", type=int, default=300, help="frame ids per stand-in run in A and E (default 300)")
    ap.add_argument("--mc-frames", type=int, default=5000, help="frames per loss model in B (default 5000)")
    ap.add_argument("--only", default=",".join(SECTIONS), help="sections to run, e.g. A,C (default all: A..G)")
    args = ap.parse_args(argv)
    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        raise ValueError("--rates must be numbers separated by commas") from None
    if not all(r > 0 and math.isfinite(r) for r in rates):
        raise ValueError("--rates must be positive frames/s")
    if not (args.seconds > 0 and math.isfinite(args.seconds)):
        raise ValueError(f"--seconds must be > 0, got {args.seconds:g}")
    if args.frames < 10:
        raise ValueError(f"--frames must be at least 10, got {args.frames}")
    if args.mc_frames < 100:
        raise ValueError(f"--mc-frames must be at least 100, got {args.mc_frames}")
    only = {name.strip().upper() for name in args.only.split(",") if name.strip()}
    if not only or not only <= set(SECTIONS):
        raise ValueError(f"--only takes sections among {', '.join(SECTIONS)}, got {args.only!r}")
    return args, rates, only


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args, rates, only = parse_args(argv)
    except ValueError as exc:
        print(f"bench_links: {exc}", file=sys.stderr)
        return 2
    cache = FrameCache()
    t0 = time.monotonic()
    sections: dict[str, Callable[[], None]] = {
        "A": lambda: lossy_links(args.frames, cache),
        "B": lambda: precision(args.mc_frames, cache),
        "C": lambda: codec_cpu(cache),
        "D": lambda: loopback(rates, args.seconds),
        "E": lambda: recorded(args.frames),
        "F": lambda: print(f"F. serial (pty): {serial_rate(50_000):.0f} CELLS records/s read and decoded"),
        "G": lambda: standin_cpu(max(args.seconds * 3, 10.0)),
    }
    for name in SECTIONS:
        if name in only:
            start = time.monotonic()
            sections[name]()
            print(f"  [{name}: {time.monotonic() - start:.0f} s]", flush=True)
    print(f"total {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
