"""A Foxglove WebSocket client written from the protocol, not from the SDK: what the Foxglove app
does when it connects to the bridge (subprotocol `foxglove.sdk.v1`).

The server sends `serverInfo` and `advertise` (JSON text frames); the client sends `subscribe`
with one subscription id per channel; data arrives as binary frames: opcode 0x01, u32 subscription
id, u64 log time (ns), then the message's bytes. Used by the tests and by benchmarks/bench_bridge.py.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from dataclasses import dataclass, field

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_DATA_HEAD = struct.Struct("<BIQ")


@dataclass
class ChannelData:
    channel: dict                           # as advertised: id, topic, encoding, schemaName, schema
    count: int = 0
    bytes: int = 0
    first: float = 0.0                      # receive times (monotonic)
    last: float = 0.0
    log_times: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)

    def rate(self) -> float:
        return (self.count - 1) / (self.last - self.first) if self.count > 1 and self.last > self.first else 0.0


class FoxgloveClient:
    """Connects, subscribes to the advertised channels whose topic `want(topic)` accepts (all by
    default, also those advertised later) and counts what arrives, per topic, on its own thread.
    `keep`: the payloads kept per topic (for validation)."""

    def __init__(self, url: str, want=lambda topic: True, keep: int = 10_000, subprotocol: str = SUBPROTOCOL,
                 open_timeout: float = 10.0):
        self._connection = connect(url, subprotocols=[subprotocol], open_timeout=open_timeout, max_size=2**26)
        self.ws = self._connection.__enter__()
        self.subprotocol = self.ws.subprotocol
        self.want = want
        self.keep = keep
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}     # channel id -> advertisement
        self.data: dict[str, ChannelData] = {}  # topic -> what arrived
        self.errors: list[str] = []
        self.statuses: list[dict] = []          # the server's status messages (its warnings and errors)
        self._subs: dict[int, str] = {}         # subscription id -> topic
        self._next_sub = 1
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-client", daemon=True)
        self._thread.start()

    def _subscribe(self, channels: list[dict]) -> None:
        subs = []
        for c in channels:
            if not self.want(c["topic"]):
                continue
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = c["topic"]
            with self._lock:
                self.data.setdefault(c["topic"], ChannelData(c))
            subs.append({"id": sid, "channelId": c["id"]})
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                message = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception as exc:            # the connection closed
                if not self._stop.is_set():
                    self.errors.append(f"{type(exc).__name__}: {exc}")
                return
            now = time.monotonic()
            if isinstance(message, str):
                op = json.loads(message)
                if op.get("op") == "serverInfo":
                    self.server_info = op
                elif op.get("op") == "advertise":
                    for c in op["channels"]:
                        self.channels[c["id"]] = c
                    self._subscribe(op["channels"])
                elif op.get("op") == "unadvertise":
                    for cid in op["channelIds"]:
                        self.channels.pop(cid, None)
                elif op.get("op") == "status":
                    self.statuses.append(op)
                continue
            if len(message) < _DATA_HEAD.size or message[0] != MESSAGE_DATA:
                continue
            _, sid, log_time = _DATA_HEAD.unpack_from(message)
            topic = self._subs.get(sid)
            if topic is None:
                self.errors.append(f"data for an unknown subscription {sid}")
                continue
            with self._lock:
                d = self.data[topic]
                if not d.count:
                    d.first = now
                d.count += 1
                d.last = now
                d.bytes += len(message) - _DATA_HEAD.size
                if len(d.payloads) < self.keep:
                    d.payloads.append(bytes(message[_DATA_HEAD.size:]))
                    d.log_times.append(log_time)

    def reset_counts(self) -> None:
        """Forget what arrived so far (to measure rates after a warm-up)."""
        with self._lock:
            for topic, d in self.data.items():
                self.data[topic] = ChannelData(d.channel)

    def topics(self) -> list[str]:
        return sorted(c["topic"] for c in self.channels.values())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._connection.__exit__(None, None, None)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
