#!/usr/bin/env python3
"""A lossy UDP relay: the camera daemon's datagrams through a link that loses some of them.

    python benchmarks/lossy_relay.py --listen 127.0.0.1:PORT --to 127.0.0.1:PORT [--to ...]
                                     --loss 3 [--burst 3] [--seed S] [--duration S]

Loss models (each with its own seeded numpy Generator; `lost()` decides one datagram):
- `Independent(p)`: each datagram is lost with probability p;
- `GilbertElliott(p, mean_burst)`: two states; in the bad state every datagram is lost, in the
  good state none. The link leaves the bad state with r = 1 / mean_burst per datagram and enters it
  with q = p r / (1 - p), so the stationary loss is p and a burst lasts mean_burst datagrams on
  average.

`Relay` is a thread owning a UDP socket bound to the listen address: every datagram it receives
goes to each output (a destination address and its own loss model) unless that output's model
loses it. It counts per output the datagrams in and forwarded, and per UDP version (from
`parse_header`) the datagrams and bytes; it keeps the set of frame ids seen (frame fragments and
heads, kinds 1 and 4) and, on request, the bytes of the first frames (`captured_frames`).

The command line forwards to every --to with the same model (a seed of its own each) until Ctrl-C,
SIGTERM or --duration, then prints the counters. Used by benchmarks/bench_links.py.
"""

from __future__ import annotations

import argparse
import signal
import socket
import sys
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from transports import icd  # noqa: E402
from transports.links.udp import bound_udp_socket, parse_host_port  # noqa: E402
from transports.udp_frames import parse_header  # noqa: E402

Address = tuple[str, int]

RCVBUF_BYTES = 8 * 1024 * 1024      # the stand-in sends a frame's datagrams back to back
FRAME_KINDS = (icd.UDP_KIND_FRAGMENT, icd.UDP_KIND_HEAD)


# ============================================================================ loss models

class LossModel:
    """Decides, datagram by datagram, whether the link loses it. Its uniform draws come from its own
    seeded numpy Generator, drawn in blocks (one draw per call to `lost()` costs ~0.1 µs)."""

    BLOCK = 4096

    def __init__(self, p: float, seed: int) -> None:
        if not 0.0 <= p < 1.0:
            raise ValueError(f"a loss probability must be in [0, 1), got {p}")
        self.p = p
        self._rng = np.random.default_rng(seed)
        self._draws: list[float] = []
        self._next = 0

    def _uniform(self) -> float:
        if self._next == len(self._draws):
            self._draws = self._rng.random(self.BLOCK).tolist()
            self._next = 0
        u = self._draws[self._next]
        self._next += 1
        return u

    def lost(self) -> bool:                      # pragma: no cover - abstract
        """Whether the next datagram is lost."""
        raise NotImplementedError

    @property
    def label(self) -> str:                      # pragma: no cover - abstract
        raise NotImplementedError


class Independent(LossModel):
    """Each datagram lost with probability p, independently of the others."""

    def lost(self) -> bool:
        return self.p > 0.0 and self._uniform() < self.p

    @property
    def label(self) -> str:
        return "none" if self.p == 0.0 else f"independent {100 * self.p:g} %"


class GilbertElliott(LossModel):
    """Bursts: in the bad state every datagram is lost, in the good state none. From bad to good with
    r = 1 / mean_burst per datagram, from good to bad with q = p r / (1 - p); the first state is
    drawn from the stationary distribution (bad with probability p)."""

    def __init__(self, p: float, mean_burst: float, seed: int) -> None:
        super().__init__(p, seed)
        if not mean_burst >= 1.0:
            raise ValueError(f"a mean burst is at least 1 datagram, got {mean_burst}")
        self.mean_burst = mean_burst
        self.r = 1.0 / mean_burst
        self.q = p * self.r / (1.0 - p)
        if self.q > 1.0:
            raise ValueError(f"a loss of {100 * p:g} % with bursts of {mean_burst:g} datagrams needs "
                             f"q = {self.q:.2f} > 1")
        self.bad = p > 0.0 and self._uniform() < p

    def lost(self) -> bool:
        if self.p == 0.0:
            return False
        lost = self.bad
        self.bad = self._uniform() >= self.r if lost else self._uniform() < self.q
        return lost

    @property
    def label(self) -> str:
        return "none" if self.p == 0.0 else f"GE burst {self.mean_burst:g}, {100 * self.p:g} %"


def make_model(loss_percent: float, burst: float | None = None, seed: int = 0) -> LossModel:
    """Independent loss of `loss_percent` %, or Gilbert–Elliott bursts of mean `burst` datagrams at
    that stationary loss; ValueError with a sentence for values out of range."""
    if burst is None:
        return Independent(loss_percent / 100.0, seed)
    return GilbertElliott(loss_percent / 100.0, burst, seed)


# ============================================================================ the relay

@dataclass
class Output:
    """One destination of the relay and what it got."""

    address: Address
    model: LossModel
    datagrams_in: int = 0
    forwarded: int = 0
    send_errors: int = 0


@dataclass
class Traffic:
    """Datagrams and bytes of one UDP version at the relay's input, and when the first and last came."""

    datagrams: int = 0
    bytes: int = 0
    first: float = float("nan")
    last: float = float("nan")

    @property
    def bytes_per_s(self) -> float:
        span = self.last - self.first
        return self.bytes / span if span > 0 else float("nan")


@dataclass
class _Capture:
    """The data fragments of the first `frames` frame ids, kept to rebuild the frames' bytes."""

    frames: int
    fragments: dict[int, dict[int, bytes]] = field(default_factory=dict)     # frame_id -> index -> payload
    layout: dict[int, tuple[int, int]] = field(default_factory=dict)         # frame_id -> (n_data, crc)


class Relay(threading.Thread):
    """Forwards every datagram received on `listen` to each output whose loss model keeps it.

    `outputs`: (destination, loss model) pairs. `capture`: keep the data fragments of the first that
    many frame ids, for `captured_frames()`. Start with start(), end with stop(); the counters
    (`outputs`, `traffic`, `frame_ids`, `datagrams`, `unknown`) may be read at any time."""

    def __init__(self, listen: Address = ("127.0.0.1", 0), outputs: Sequence[tuple[Address, LossModel]] = (),
                 capture: int = 0, rcvbuf: int = RCVBUF_BYTES) -> None:
        super().__init__(name="lossy-relay", daemon=True)
        self.outputs = [Output(address, model) for address, model in outputs]
        self.traffic: dict[int, Traffic] = {}           # by UDP version
        self.frame_ids: set[int] = set()
        self.datagrams = 0
        self.unknown = 0                                # datagrams parse_header does not know
        self._capture = _Capture(capture)
        self._halt = threading.Event()
        self.sock = bound_udp_socket(listen, rcvbuf, sndbuf=rcvbuf)
        self.address: Address = self.sock.getsockname()

    def run(self) -> None:
        buf = bytearray(65536)
        view = memoryview(buf)
        while not self._halt.is_set():
            try:
                n = self.sock.recv_into(buf)
            except socket.timeout:
                continue
            except OSError:
                if self._halt.is_set():
                    break
                raise
            datagram = bytes(view[:n])
            self._account(datagram, time.monotonic())
            for out in self.outputs:
                out.datagrams_in += 1
                if out.model.lost():
                    continue
                try:
                    self.sock.sendto(datagram, out.address)
                    out.forwarded += 1
                except OSError:
                    out.send_errors += 1

    def _account(self, datagram: bytes, now: float) -> None:
        self.datagrams += 1
        header = parse_header(datagram)
        if header is None:
            self.unknown += 1
            return
        traffic = self.traffic.get(header.version)
        if traffic is None:
            traffic = self.traffic[header.version] = Traffic(first=now)
        traffic.datagrams += 1
        traffic.bytes += len(datagram)
        traffic.last = now
        if header.kind not in FRAME_KINDS:
            return
        self.frame_ids.add(header.frame_id)
        capture = self._capture
        if header.kind == icd.UDP_KIND_FRAGMENT and header.frag_index < header.frag_count and (
                header.frame_id in capture.fragments or len(capture.fragments) < capture.frames):
            size = icd.UDP_HEADER_SIZE if header.version == icd.UDP_VERSION else icd.UDP_V2_HEADER_SIZE
            capture.fragments.setdefault(header.frame_id, {})[header.frag_index] = datagram[size:]
            capture.layout[header.frame_id] = (header.frag_count, header.frame_crc32)

    def wait_frames(self, n: int, timeout: float, alive: Callable[[], bool] = lambda: True) -> bool:
        """Wait until the relay has seen `n` frame ids (True), `timeout` s passed or `alive()` turned
        False (False)."""
        deadline = time.monotonic() + timeout
        while len(self.frame_ids) < n:
            if time.monotonic() > deadline or not alive():
                return False
            time.sleep(0.02)
        return True

    def captured_frames(self) -> list[bytes]:
        """The bytes of the captured frames whose data fragments all came (CRC checked), by frame id."""
        out = []
        capture = self._capture
        for frame_id in sorted(capture.fragments):
            parts = capture.fragments[frame_id]
            n_data, crc = capture.layout[frame_id]
            if len(parts) == n_data:
                frame = b"".join(parts[i] for i in range(n_data))
                if zlib.crc32(frame) == crc:
                    out.append(frame)
        return out

    def stop(self, timeout: float = 2.0) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout)
        self.sock.close()

    def summary(self) -> str:
        """One line per output and per UDP version."""
        lines = [f"{out.address[0]}:{out.address[1]} ({out.model.label}): {out.forwarded}/{out.datagrams_in} "
                 f"forwarded ({100 * (1 - out.forwarded / out.datagrams_in) if out.datagrams_in else 0:.2f} % lost)"
                 + (f", {out.send_errors} send errors" if out.send_errors else "") for out in self.outputs]
        lines += [f"UDP v{version}: {t.datagrams} datagrams, {t.bytes} bytes, {t.bytes_per_s / 1e3:.1f} kB/s"
                  for version, t in sorted(self.traffic.items())]
        lines.append(f"frame ids seen: {len(self.frame_ids)}"
                     + (f"; {self.unknown} datagrams not ours" if self.unknown else ""))
        return "\n".join(lines)


# ============================================================================ the command line

def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, metavar="HOST:PORT")
    ap.add_argument("--to", action="append", required=True, metavar="HOST:PORT", help="a destination (repeatable)")
    ap.add_argument("--loss", type=float, default=0.0, help="loss in %% of datagrams (default 0)")
    ap.add_argument("--burst", type=float, default=None, help="Gilbert–Elliott bursts of this mean length, datagrams")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = ap.parse_args(argv)
    try:
        if not 0.0 <= args.loss < 100.0:
            raise ValueError(f"--loss must be in [0, 100) %, got {args.loss:g}")
        if args.duration is not None and not args.duration > 0:
            raise ValueError(f"--duration must be > 0, got {args.duration:g}")
        listen = parse_host_port(args.listen)
        outputs = [(parse_host_port(to), make_model(args.loss, args.burst, args.seed + i))
                   for i, to in enumerate(args.to)]
        relay = Relay(listen, outputs)
    except ValueError as exc:
        print(f"lossy_relay: {exc}", file=sys.stderr)
        return 2
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *a: stopping.append(1))
    relay.start()
    print(f"relaying {relay.address[0]}:{relay.address[1]} -> "
          + ", ".join(f"{h}:{p}" for (h, p), _ in outputs) + f" ({outputs[0][1].label})", flush=True)
    t0 = time.monotonic()
    try:
        while not stopping and (args.duration is None or time.monotonic() - t0 < args.duration):
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        relay.stop()
    print(relay.summary(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
