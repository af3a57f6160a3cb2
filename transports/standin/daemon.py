"""The camera daemon stand-in: streams image + flow + cells frames over UDP at the stream rate to
a fixed target and/or to subscribers, and obeys the control commands of docs/icd.md."""

from __future__ import annotations

import select
import socket
import threading
import time
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .. import icd
from ..codecs import (Cells, ControlAck, ControlError, DaemonStatus, Flow, ImageJpeg, ImageRaw, Meta, Translation,
    SetStream, StatusRequest, Subscribe, decode_command, encode_frame)
from ..threads import NamedThread
from ..udp_frames import encode_control_ack, encode_daemon_status, fragment_frame, frame_datagrams
from .faults import FaultInjector

STATUS_PERIOD_S = 1.0               # a kind-2 status datagram to every destination once a second


@dataclass(frozen=True)
class StreamSettings:
    stream_fps: float = icd.DEFAULT_STREAM_FPS
    image: str = icd.DEFAULT_IMAGE_ENCODING
    jpeg_quality: int = icd.DEFAULT_JPEG_QUALITY
    flow_stride: int = icd.DEFAULT_FLOW_STRIDE
    fec: int = icd.DEFAULT_FEC_PERCENT      # ICD v2: parity shards per 100 data shards (0: none)


@dataclass(frozen=True, eq=False)
class Snapshot:
    """What the FPGA loop hands to the daemon for the newest frame."""
    seq: int
    t_us: int
    gain: float
    exposure_us: float
    image: np.ndarray
    flow: np.ndarray
    dendrites: tuple
    axon: tuple
    axis_deg: float
    rate_dps: float
    camera: int = 0
    flow_stride: int = 1            # > 1: `flow` was already taken at this stride (a camera process's)
    v_over_d: tuple = (float("nan"),) * 3     # the gradient estimator's v/D (camera frame, rad/s)


class CameraDaemon:
    def __init__(self, settings: StreamSettings, targets: list[tuple[str, int]], control_port: int | None,
                 faults: FaultInjector, bind_host: str = "127.0.0.1", udp_version: int = icd.UDP_VERSION_V2):
        if udp_version not in (icd.UDP_VERSION, icd.UDP_VERSION_V2):
            raise ValueError(f"the UDP ICD version is 1 or 2, got {udp_version!r}")
        self.settings = settings
        self.udp_version = udp_version
        self.targets = list(targets)
        self.faults = faults
        self.subscribers: dict[tuple[str, int], float] = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 * 1024 * 1024)
        try:
            self.sock.bind((bind_host, control_port or 0))
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"cannot open the control port {bind_host}:{control_port}: {exc.strerror or exc}") from None
        self.control_address = self.sock.getsockname()
        self._latest: dict[int, Snapshot] = {}        # the newest frame of each camera
        self._sent: dict[int, Snapshot] = {}          # ... and the last one sent
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = NamedThread(target=self._run, name="standin-daemon", daemon=True)
        self.frame_id = 0
        self.frames_sent = 0
        # stream ticks at which a camera had no frame newer than the one sent (it is late: a loaded
        # machine): nothing is sent for it then, never the old frame again
        self.frames_late = 0
        self.datagrams_sent = 0              # every datagram to a destination: fragments and status (not acks)
        self.send_errors = 0
        self.commands = 0
        self.bad_commands = 0

    def start(self) -> "CameraDaemon":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.sock.close()

    def offer(self, snapshot: Snapshot) -> None:
        """Latest-only mailbox per camera: the FPGA loop never waits for the daemon."""
        with self._lock:
            self._latest[snapshot.camera] = snapshot

    def destinations(self, now: float) -> list[tuple[str, int]]:
        self.subscribers = {a: t for a, t in self.subscribers.items() if now - t <= icd.SUBSCRIPTION_TIMEOUT_S}
        return self.targets + [a for a in self.subscribers if a not in self.targets]

    def _run(self) -> None:
        next_send = time.monotonic()
        next_status = next_send + STATUS_PERIOD_S
        started = next_send
        while not self._stop.is_set():
            timeout = max(0.0, next_send - time.monotonic())
            ready, _, _ = select.select([self.sock], [], [], min(timeout, 0.1))
            if ready:
                self._handle_control()
                continue
            now = time.monotonic()
            if now < next_send:
                continue
            next_send = max(next_send + 1.0 / self.settings.stream_fps, now - 0.5)
            with self._lock:
                snapshots = [self._latest[c] for c in sorted(self._latest)]
            dests = self.destinations(now)
            if now >= next_status:
                next_status += STATUS_PERIOD_S
                if next_status <= now:                  # after a stall: one status, not a burst
                    next_status = now + STATUS_PERIOD_S
                status = encode_daemon_status(DaemonStatus({**self._settings_dict(), "frames_sent": self.frames_sent,
                                                            "frames_late": self.frames_late,
                                                            "subscribers": len(self.subscribers),
                                                            "uptime_s": round(now - started, 1)}), self.udp_version)
                for dest in dests:
                    try:
                        self.sock.sendto(status, dest)
                        self.datagrams_sent += 1
                    except OSError:
                        self.send_errors += 1
            if not dests:
                continue
            for snapshot in snapshots:                  # each camera's newest frame, as a frame of its own
                # once: a camera slower than the stream rate (a loaded machine) has no new frame
                # every tick, and a recording or a video must not hold one frame several times
                if snapshot is self._sent.get(snapshot.camera):
                    self.frames_late += 1
                elif self.sendable(snapshot):
                    self._send_frame(snapshot, dests)
                    self._sent[snapshot.camera] = snapshot

    def sendable(self, s: Snapshot) -> bool:
        """Whether the flow the snapshot holds gives the stride streamed now: a camera process runs
        a few frames ahead, so just after a change of stride its frames may hold the old one (a
        finer one is subsampled; a coarser one waits for the camera's next frame)."""
        return self.settings.flow_stride % max(1, s.flow_stride) == 0

    def encode(self, s: Snapshot) -> tuple[bytes, bytes]:
        """The frame's bytes (META, image, FLOW, CELLS, TRANSLATION) and its head (META, CELLS,
        TRANSLATION: version 2's head datagram)."""
        st = self.settings
        h, w = s.image.shape
        if st.image == "jpeg":
            ok, buf = cv2.imencode(".jpg", s.image, [cv2.IMWRITE_JPEG_QUALITY, st.jpeg_quality])
            image = ImageJpeg(buf.tobytes())
        else:
            image = ImageRaw(w, h, s.image)
        k = st.flow_stride // max(1, s.flow_stride)          # the snapshot's flow is at its own stride
        flow = Flow.from_values(s.flow if k == 1 else np.ascontiguousarray(s.flow[:, ::k, ::k]), st.flow_stride)
        meta = Meta(s.seq, s.t_us, s.gain, s.exposure_us, w, h, s.camera)
        cells = Cells(s.dendrites, s.axon, s.axis_deg, s.rate_dps)
        translation = Translation(tuple(s.v_over_d))
        return encode_frame([meta, image, flow, cells, translation]), encode_frame([meta, cells, translation])

    def datagrams(self, snapshot: Snapshot) -> list[bytes]:
        """One frame's datagrams in the daemon's UDP version (before any fault injection)."""
        frame, head = self.encode(snapshot)
        if self.udp_version == icd.UDP_VERSION:
            return fragment_frame(self.frame_id, frame)
        return frame_datagrams(self.frame_id, frame, head, self.settings.fec)

    def _send_frame(self, snapshot: Snapshot, dests) -> None:
        datagrams = self.faults.datagrams(self.datagrams(snapshot))
        self.frame_id = (self.frame_id + 1) % icd.SEQ_MODULUS
        for dest in dests:
            for d in datagrams:
                try:
                    self.sock.sendto(d, dest)
                    self.datagrams_sent += 1
                except OSError:
                    self.send_errors += 1
        self.frames_sent += 1

    def _handle_control(self) -> None:
        try:
            data, sender = self.sock.recvfrom(65536)
        except OSError:
            return
        self.commands += 1
        try:
            command = decode_command(data)
        except ControlError as exc:
            self.bad_commands += 1
            self._ack(sender, ControlAck("?", False, str(exc), self._settings_dict()))
            return
        if isinstance(command, Subscribe):
            self.subscribers[(sender[0], command.port)] = time.monotonic()
            self._ack(sender, ControlAck(icd.CMD_SUBSCRIBE, True, None, self._settings_dict()))
        elif isinstance(command, SetStream):
            changes = {k: getattr(command, k) for k in icd.SET_STREAM_KEYS if getattr(command, k) is not None}
            self.settings = replace(self.settings, **changes)
            self._ack(sender, ControlAck(icd.CMD_SET, True, None, self._settings_dict()))
        elif isinstance(command, StatusRequest):
            self._ack(sender, ControlAck(icd.CMD_STATUS, True, None, {**self._settings_dict(),
                      "frames_sent": self.frames_sent, "subscribers": len(self.subscribers)}))

    def _settings_dict(self) -> dict:
        s = self.settings
        return {key: getattr(s, key) for key in icd.SET_STREAM_KEYS}

    def _ack(self, dest, ack: ControlAck) -> None:
        try:
            self.sock.sendto(encode_control_ack(ack, self.udp_version), dest)
        except OSError:
            self.send_errors += 1
