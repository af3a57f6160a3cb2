"""Foxglove live: the station's topics served over Foxglove's WebSocket protocol, without Qt.

`FoxgloveBridge(hub, host, port)` starts a `foxglove-sdk` WebSocket server (subprotocol
`foxglove.sdk.v1`; in the Foxglove app: Open connection -> Foxglove WebSocket -> ws://HOST:PORT).
The SDK (0.30) accepts no other subprotocol and has no option for one: a client that offers only
the legacy `foxglove.websocket.v1` (a WebSocket opened with @foxglove/ws-protocol's
`FoxgloveClient.SUPPORTED_SUBPROTOCOL`, Lichtblick before 1.22.0) is refused with HTTP 400;
`SUBPROTOCOL_NOTE` says who connects. The bridge is a sink of the hub, like the recorder: it
serves what the recorder records, under the same topic names, with the same JSON schemas and
bytes (`topics.to_record`): /serial/cells,
/serial/estimate, /serial/status, /sim/truth, /fusion/estimate, /mavlink/<NAME>, and per camera
/camera/<i>/image (foxglove.RawImage or CompressedImage), /camera/<i>/annotations (the flow as
foxglove.ImageAnnotations, stamped like its image), /camera/<i>/cells and /camera/<i>/flow (the raw
`vscd.flow` bytes, for tools that know them), plus /link/stats once a second.

Cost: the link workers only queue (a bounded queue; a message that finds it full is dropped and
counted, `dropped`); the bridge's thread encodes a message only if a client subscribed to its
channel (`Channel.has_sinks()`), so with nobody watching the images are never base64-encoded and
the annotations never computed. A channel is advertised when its topic first carries a message.

A channel advertised while a client is connected can lose that client's subscription: the SDK
(0.30) sends the advertisement before it records the channel as advertised to the client, so a
client that answers at once is told "Unknown channel ID" and the channel stays silent for it. A
channel that nobody has subscribed to a second after its advertisement is therefore advertised
again (closed and made anew), at most `READVERTISE_MAX` times; a client that does not want the
topic sees it come and go that many times at the start.
The server's own threads are native (the SDK's); subscription callbacks arrive on them and only
update counters here.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
import time

import foxglove
from foxglove.websocket import ServerListener

from transports.links.udp import parse_host_port

from groundstation import topics
from groundstation.streams.sink import ENCODE_ERRORS, QueuedSink

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
QUEUE_CAPACITY = 4096               # > 10 s of 350 Hz records; frames are fewer than 1 in 10
READVERTISE_AFTER_S = 1.0           # a new channel still without a subscriber after this is advertised again
READVERTISE_MAX = 3
SERVER_NAME = "vs-groundstation"
SUBPROTOCOL_NOTE = "subprotocol foxglove.sdk.v1: Foxglove, Lichtblick 1.22 or later"


def parse_address(text: str) -> tuple[str, int]:
    """`--foxglove [HOST:]PORT` -> (host, port); the host defaults to loopback (ValueError with a sentence)."""
    try:
        return parse_host_port(text, default_host=DEFAULT_HOST)
    except ValueError as exc:
        raise ValueError(f"--foxglove takes [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765: {exc}") from None


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Subscriptions(ServerListener):
    """Counts the clients' subscriptions (called on the SDK's threads)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.active: set[tuple[int, int]] = set()
        self.total = 0

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self.active.add((client.id, channel.id))
            self.total += 1

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self.active.discard((client.id, channel.id))

    def clients(self) -> int:
        with self._lock:
            return len({c for c, _ in self.active})


class FoxgloveBridge(QueuedSink):
    """Serves the hub's recorded topics to Foxglove clients (see the module's docstring); a queued
    sink (`streams.sink`) that drops what is queued when stopped. Raises ValueError with a sentence
    if the server cannot listen on (host, port)."""

    DROP_KEY = "bridge_dropped"

    def __init__(self, hub, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, queue_capacity: int = QUEUE_CAPACITY):
        super().__init__(hub, queue_capacity, "foxglove-bridge")
        self.host = host
        self.sent = 0                   # messages logged to subscribed channels
        self.skipped = 0                # messages nobody had subscribed to (not encoded)
        self._context = foxglove.Context()
        self._subscriptions = _Subscriptions()
        try:
            self.server = foxglove.start_server(name=SERVER_NAME, host=host, port=port, context=self._context,
                                                server_listener=self._subscriptions)
        except Exception as exc:            # the SDK raises its own error types (address in use, bad host)
            raise ValueError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.port = self.server.port
        self._channels: dict[tuple[str, str | None], foxglove.Channel] = {}
        self._unsubscribed: dict[tuple[str, str | None], tuple[float, int]] = {}   # key -> (advertised, tries)
        self.readvertised = 0
        self._start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def clients(self) -> int:
        """Clients subscribed to at least one channel."""
        return self._subscriptions.clients()

    @property
    def channels(self) -> list[str]:
        return sorted({topic for topic, _ in list(self._channels)})

    # --- the bridge's thread ----------------------------------------------------------------------
    def _channel(self, topic: str, schema: str | None) -> foxglove.Channel:
        key = (topic, schema)
        channel = self._channels.get(key)
        if channel is None:
            channel = self._advertise(key, tries=0)
        return channel

    def _advertise(self, key: tuple[str, str | None], tries: int) -> foxglove.Channel:
        topic, schema = key
        encoding, metadata = topics.channel_encoding(topic, schema)
        fg_schema = (foxglove.Schema(name="", encoding="", data=b"") if schema is None else   # schemaless
                     foxglove.Schema(name=schema, encoding="jsonschema", data=topics.schema_bytes(schema)))
        channel = self._channels[key] = foxglove.Channel(topic, schema=fg_schema, message_encoding=encoding,
                                                         context=self._context, metadata=metadata)
        self._unsubscribed[key] = (time.monotonic(), tries)
        return channel

    def _readvertise_unsubscribed(self, now: float) -> None:
        """The SDK's race (see the module's docstring): advertise again a channel still without a
        subscriber a while after its advertisement."""
        for key, (advertised, tries) in list(self._unsubscribed.items()):
            channel = self._channels[key]
            if channel.has_sinks() or tries >= READVERTISE_MAX:
                del self._unsubscribed[key]
            elif now - advertised >= READVERTISE_AFTER_S:
                channel.close()
                self._advertise(key, tries + 1)
                self.readvertised += 1

    def _wanted(self, topic: str, schema: str | None) -> bool:
        if self._channel(topic, schema).has_sinks():
            return True
        self.skipped += 1
        return False

    def _handle(self, topic: str, message, t_rx: float) -> None:
        try:
            self._log(message, t_rx)
        except ENCODE_ERRORS:
            raise                                 # dropped and counted by the loop
        except Exception:                         # the SDK's own errors must not end the bridge
            self.dropped += 1
            log.exception("foxglove bridge: a message failed")

    def _log(self, message, t_rx: float) -> None:
        log_ns = self.log_ns(t_rx)            # wall clock, as in a recording
        for r in topics.to_record(message, self._wanted):
            self._channels[(r.topic, r.schema)].log(r.data, log_time=log_ns)
            self.sent += 1

    def _link_stats(self) -> None:
        channel = self._channel(topics.LINK_STATS, "vs.LinkStats")
        if channel.has_sinks():
            channel.log(self.link_stats_document(), log_time=time.time_ns())
            self.sent += 1

    def _each_second(self, now: float) -> None:
        try:
            self._link_stats()
        except Exception:
            log.exception("foxglove bridge: /link/stats failed")
        try:
            self._readvertise_unsubscribed(now)
        except Exception:
            log.exception("foxglove bridge: advertising a channel again failed")

    # --- control ----------------------------------------------------------------------------------
    def attach(self, hub) -> None:
        """Serve another hub's topics (the monitor's new source); the clients stay connected."""
        self.hub.remove_sink(self.offer)
        self.hub = hub
        hub.add_sink(self.offer)

    def announcement(self) -> str:
        """What a command says as the server starts: where, and that the network can watch if so."""
        text = (f"serving Foxglove on {self.url} (in Foxglove: Open connection, Foxglove WebSocket, {self.url}; "
                f"{SUBPROTOCOL_NOTE})")
        if not is_loopback(self.host):
            text += (f"\nthe Foxglove server listens on {self.host}:{self.port}, not on loopback: anyone who can "
                     f"reach this machine can watch the stream")
        return text

    def describe(self) -> str:
        clients = self.clients
        return f"Foxglove {self.url}: {clients} client{'' if clients == 1 else 's'}"

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving: leave the hub, end the thread, close the channels and the server."""
        self._leave(timeout)
        for channel in self._channels.values():
            channel.close()
        self.server.stop()
