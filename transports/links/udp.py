"""UDP links: the frame receiver (camera daemon -> ground station) and the control client."""

from __future__ import annotations

import select
import socket
import time

from .. import icd
from ..codecs import ControlAck, ControlCommand, SetStream, StatusRequest, Subscribe, encode_command
from ..udp_frames import FrameAssembler
from .base import Link

RCVBUF_BYTES = 8 * 1024 * 1024      # room for ~30 full frames while the worker is descheduled
POLL_S = 0.1


def parse_host_port(text: str, default_host: str = "127.0.0.1", default_port: int | None = None) -> tuple[str, int]:
    """'HOST:PORT', ':PORT', 'PORT' or 'HOST' (with a default port) -> (host, port); ValueError with a
    sentence otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep:
        if text.isdigit():
            host, port = default_host, text
        elif default_port is not None:
            host, port = text, str(default_port)
        else:
            raise ValueError(f"expected HOST:PORT, got {text!r}")
    host = host.strip("[]") or default_host
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"port must be a number, got {port!r} in {text!r}") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"port must be in 0..65535, got {number} in {text!r}")
    return host, number


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody has bound on `host` just now (for a peer that must be told it before it binds)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


def bound_udp_socket(bind: tuple[str, int], rcvbuf: int = RCVBUF_BYTES, sndbuf: int | None = None) -> socket.socket:
    """A UDP socket bound to `bind` with a receive buffer of `rcvbuf` bytes (and a send buffer of
    `sndbuf`), polling every POLL_S; ValueError with a sentence if the address cannot be had."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    if sndbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, sndbuf)
    try:
        sock.bind(bind)
    except OSError as exc:
        sock.close()
        raise ValueError(f"cannot listen for UDP on {bind[0]}:{bind[1]}: {exc.strerror or exc}") from None
    sock.settimeout(POLL_S)
    return sock


class UdpReceiver(Link):
    """Receives frame fragments, status and acks; delivers complete frames once each.

    bind: (host, port); 0.0.0.0 for a live sensor, 127.0.0.1 for the simulator. allow: optional set
    of sender IP addresses; datagrams from any other sender are dropped and counted (`not_allowed`).
    """

    name = "udp"

    def __init__(self, bind: tuple[str, int] = ("0.0.0.0", icd.GS_PORT), allow: set[str] | None = None,
                 rcvbuf: int = RCVBUF_BYTES, name: str | None = None):
        super().__init__(name)
        self.allow = set(allow) if allow else None
        self.refused_from: str | None = None
        self.assembler = FrameAssembler()
        self.stats.attach_codec(self.assembler)
        self.sock = bound_udp_socket(bind, rcvbuf)
        self.address = self.sock.getsockname()
        self.rcvbuf = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def _run(self) -> None:
        self.stats.connected = True
        self.stats.status = f"listening on {self.address[0]}:{self.address[1]}"
        buf = bytearray(65536)
        view = memoryview(buf)
        # the socket is read without blocking and waited on only when it is empty: a socket with a
        # timeout polls before every read, two system calls for each of a frame's 65 datagrams
        self.sock.setblocking(False)
        recv, sock = self.sock.recvfrom_into, [self.sock]
        while not self._stop.is_set():
            try:
                n, sender = recv(buf)
            except BlockingIOError:
                try:
                    ready = select.select(sock, [], [], POLL_S)[0]
                except (OSError, ValueError):           # closed under us by stop()
                    if self._stop.is_set():
                        break
                    raise
                if not ready:
                    for message in self.assembler.expire(time.monotonic()):     # incomplete v2 frames given up
                        self._deliver(message)
                continue
            except OSError:
                if self._stop.is_set():
                    break
                raise
            if self.allow is not None and sender[0] not in self.allow:
                self.stats.count("not_allowed")
                self.refused_from = sender[0]          # the newest refused sender, for the operator
                continue
            now = time.monotonic()
            for message in self.assembler.feed(bytes(view[:n]), now, sender):
                self.stats.record(n, now)
                self._deliver(message)

    def _close(self) -> None:
        self.sock.close()


class UdpControlClient(Link):
    """Talks to the camera daemon's control port: subscribe heartbeat, stream settings, status.

    Acks (kind 3 datagrams) come back to this client's socket and go to the subscribers as
    ControlAck messages; `last_ack` keeps the newest.
    """

    name = "control"

    def __init__(self, daemon: tuple[str, int] = ("127.0.0.1", icd.DAEMON_PORT), subscribe_port: int | None = None,
                 name: str | None = None):
        super().__init__(name)
        self.daemon = daemon
        self.subscribe_port = subscribe_port
        self.assembler = FrameAssembler()
        self.stats.attach_codec(self.assembler)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(POLL_S)
        self.last_ack: ControlAck | None = None

    def send(self, command: ControlCommand) -> None:
        """Send one control command (ControlError, a ValueError, if it is not valid)."""
        self.sock.sendto(encode_command(command), self.daemon)
        self.stats.count("commands_sent")

    def set_stream(self, **settings) -> None:
        self.send(SetStream(**settings))

    def request_status(self) -> None:
        self.send(StatusRequest())

    def _run(self) -> None:
        self.stats.connected = True
        next_subscribe = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.subscribe_port is not None and now >= next_subscribe:
                try:
                    self.send(Subscribe(self.subscribe_port))
                except OSError as exc:
                    self.stats.status = f"cannot reach the daemon: {exc.strerror or exc}"
                next_subscribe = now + icd.SUBSCRIBE_INTERVAL_S
            try:
                data, sender = self.sock.recvfrom(65536)
            except (socket.timeout, ConnectionRefusedError):
                continue
            except OSError:
                if self._stop.is_set():
                    break
                raise
            for message in self.assembler.feed(data, time.monotonic(), sender):
                self.stats.record(len(data))
                if isinstance(message, ControlAck):
                    self.last_ack = message
                self._deliver(message)

    def _close(self) -> None:
        self.sock.close()
