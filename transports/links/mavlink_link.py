"""The flight controller's MAVLink 2 stream (docs/icd.md, MAVLink): a receive link that asks for the IMU
and attitude messages and keeps the clocks aligned, and sends nothing else to the vehicle, ever.

What it sends, and only this (a test records every byte): HEARTBEAT once a second (as a ground
station, MAV_TYPE_GCS), COMMAND_LONG with MAV_CMD_SET_MESSAGE_INTERVAL for the messages in
`rates` (repeated every REQUEST_RETRY_S until the message arrives, at most REQUEST_TRIES times), and
TIMESYNC requests once a second. No other command, no parameters, no mode changes: this is a
sensor's station, not a flight controller's.

Every message received is delivered as a `MavlinkMessage` (its pymavlink field names and values);
garbage is counted (`bad_data`, `crc_errors`), never fatal; loss comes from the MAVLink sequence
numbers per (system, component).
"""

from __future__ import annotations

import math
import select
import time
from collections import Counter
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

from ..mavlink_io import MavlinkMessage, is_datagram, open_connection, read_messages, reset_parser
from .base import Link

from pymavlink.dialects.v20 import common as mavlink2

GCS_SYSTEM_ID = 255                 # the usual ground-station system id
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER      # 190: a ground station's component
HEARTBEAT_PERIOD_S = 1.0
TIMESYNC_PERIOD_S = 1.0
REQUEST_RETRY_S = 2.0
REQUEST_TRIES = 5
POLL_S = 0.05
#: messages asked for and at what rate (Hz): the gyros as HIGHRES_IMU (SCALED_IMU / RAW_IMU are taken
#: when that is what the autopilot sends), the attitude estimate
DEFAULT_RATES = MappingProxyType({"HIGHRES_IMU": 250.0, "ATTITUDE": 50.0})
#: asked for when a message of DEFAULT_RATES never comes; the gyro messages the station reads
FALLBACK = MappingProxyType({"HIGHRES_IMU": "SCALED_IMU"})
IMU_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
#: what this link may ever send
SENT_MESSAGE_IDS = frozenset({mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_COMMAND_LONG,
                              mavlink2.MAVLINK_MSG_ID_TIMESYNC})
SENT_COMMANDS = frozenset({mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL})
TIMESYNC_FILTER = 0.2               # exponential filter of the clock offset (weight of a new exchange)
TIMESYNC_MAX_RTT_S = 0.5            # replies slower than this are not used


def parse_connection(text: str) -> tuple[str, dict]:
    """A pymavlink connection string, plus 'DEVICE,BAUD' for a serial port -> (device, keyword args);
    ValueError with a sentence for what cannot be one."""
    text = text.strip()
    if not text:
        raise ValueError("a MAVLink connection is e.g. udpin:0.0.0.0:14550, tcp:HOST:PORT or /dev/ttyACM1,921600")
    device, sep, baud = text.rpartition(",")
    if sep and not text.startswith(("udp", "tcp")):
        if not baud.isdigit() or int(baud) <= 0:
            raise ValueError(f"the baud rate of {text!r} must be a positive number")
        return device, {"baud": int(baud)}
    return text, {}


@dataclass
class _Request:
    msg_id: int
    interval_us: int
    tries: int = 0
    next_s: float = 0.0


@dataclass
class ClockOffset:
    """The vehicle's clock against ours from TIMESYNC: offset_ns = vehicle − local (filtered), the
    newest round trip."""

    offset_ns: float = math.nan
    rtt_ms: float = math.nan
    exchanges: int = 0
    pending: dict = field(default_factory=dict)        # ts1 sent -> local send time ns

    def reply(self, tc1: int, ts1: int, now_ns: int) -> bool:
        sent = self.pending.pop(ts1, None)
        if sent is None or tc1 == 0:
            return False
        rtt = now_ns - sent
        if rtt > TIMESYNC_MAX_RTT_S * 1e9:
            return False
        offset = tc1 - (sent + now_ns) / 2.0                 # the vehicle's time at the midpoint of the exchange
        self.offset_ns = offset if math.isnan(self.offset_ns) else \
            (1 - TIMESYNC_FILTER) * self.offset_ns + TIMESYNC_FILTER * offset
        self.rtt_ms = rtt / 1e6
        self.exchanges += 1
        if len(self.pending) > 16:
            self.pending.clear()
        return True


class MavlinkLink(Link):
    """A flight controller over any pymavlink connection (`udpin:0.0.0.0:14550`, `udpout:HOST:PORT`,
    `tcp:HOST:PORT`, a serial port `/dev/ttyACM1,921600`). Counters: per message type `msg_<NAME>`
    (received) and `hz_<NAME>` (per second over the last second),
    `bad_data` (bytes pymavlink could not parse), `crc_errors`, `lost` from the sequence numbers of
    each (system, component), `sent_<NAME>` for what it sent; `clock` the TIMESYNC offset."""

    name = "mavlink"
    opens_in_worker = True

    def __init__(self, connection: str, rates: Mapping[str, float] = DEFAULT_RATES, name: str | None = None,
                 request_retry_s: float = REQUEST_RETRY_S, request_tries: int = REQUEST_TRIES):
        super().__init__(name)
        self.request_retry_s, self.request_tries = request_retry_s, request_tries
        self.connection_text = connection
        self.device, self.options = parse_connection(connection)
        for message, hz in rates.items():
            if not hasattr(mavlink2, f"MAVLINK_MSG_ID_{message}") or not hz > 0:
                raise ValueError(f"cannot ask for {message} at {hz} Hz: not a MAVLink message or not a rate")
        self._requests = {name_: _Request(getattr(mavlink2, f"MAVLINK_MSG_ID_{name_}"), int(round(1e6 / hz)))
                          for name_, hz in rates.items()}
        self.conn = None
        self.clock = ClockOffset()
        self.counts: Counter = Counter()              # messages received, by name
        self.rates_hz: dict[str, float] = {}          # ... and a second ago, by name: messages per second
        self._rate_base: tuple[float, Counter] = (time.monotonic(), Counter())
        self.events: Counter = Counter()              # bad_data, open_failures, timesync_replies
        self.sent: Counter = Counter()
        self._last_seq: dict[tuple[int, int], int] = {}
        self.lost = 0
        self.vehicle: tuple[int, int] | None = None       # (system, component) of the first autopilot heard
        self.stats.attach_codec(self)

    # --- counters the LinkStats merges into its snapshot -----------------------------------------
    def counters(self) -> dict[str, float]:
        # copies first: the worker adds a message type's key while another thread takes a snapshot
        out: dict[str, float] = {f"msg_{k}": v for k, v in self.counts.copy().items()}
        out.update({f"hz_{k}": v for k, v in self.rates_hz.items()})
        out.update({f"sent_{k}": v for k, v in self.sent.copy().items()})
        out.update(self.events.copy())
        mav = getattr(self.conn, "mav", None)
        out["crc_errors"] = int(getattr(mav, "total_receive_errors", 0) or 0)
        out["lost"] = self.lost
        if not math.isnan(self.clock.offset_ns):
            out["timesync_rtt_ms"] = round(self.clock.rtt_ms, 3)
        return out

    # --- the worker ------------------------------------------------------------------------------
    def _open(self) -> bool:
        try:
            self.conn = open_connection(self.device, GCS_SYSTEM_ID, GCS_COMPONENT_ID, autoreconnect=True,
                                        **self.options)
        except Exception as exc:                           # ValueError, or what pymavlink let through
            self.stats.status = f"{exc}; retrying every second"
            self.events["open_failures"] += 1
            return False
        self.stats.connected = True
        self.stats.status = f"MAVLink on {self.connection_text}"
        return True

    def _run(self) -> None:
        next_heartbeat = next_timesync = 0.0
        while not self._stop.is_set():
            if self.conn is None:
                if not self._open():
                    self._stop.wait(1.0)
                    continue
                self._set_ready()
            now = time.monotonic()
            since, base = self._rate_base
            if now - since >= 1.0:                       # each message type's rate over the last second
                self.rates_hz = {k: round((v - base.get(k, 0)) / (now - since), 1) for k, v in self.counts.items()}
                self._rate_base = (now, Counter(self.counts))
            try:
                if now >= next_heartbeat:
                    self._send("HEARTBEAT", self.conn.mav.heartbeat_encode(
                        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE))
                    next_heartbeat = now + HEARTBEAT_PERIOD_S
                if self.vehicle is not None:
                    self._ask_rates(now)
                    if now >= next_timesync:
                        ts1 = time.monotonic_ns()
                        self.clock.pending[ts1] = ts1
                        self._send("TIMESYNC", self.conn.mav.timesync_encode(0, ts1))
                        next_timesync = now + TIMESYNC_PERIOD_S
                messages = self._read()
            except OSError as exc:                          # a serial port that vanished, a socket error
                self.stats.status = f"{self.connection_text}: {exc}; reopening"
                self.stats.connected = False
                self._close()
                self._stop.wait(1.0)
                continue
            except Exception:                              # pymavlink's own errors on a broken stream
                self.events["bad_data"] += 1
                reset_parser(self.conn.mav)
                continue
            for message in messages or ():
                self._receive(message)

    def _read(self) -> list | None:
        """What arrived within POLL_S: the next datagram's messages, or a byte stream's next message."""
        port = getattr(self.conn, "port", None)
        if is_datagram(self.conn) and port is not None:
            if not select.select([port], [], [], POLL_S)[0]:
                return None
        elif not is_datagram(self.conn):
            message = self.conn.recv_match(blocking=True, timeout=POLL_S)
            return None if message is None else [message]
        messages, leftover = read_messages(self.conn)
        if leftover:
            self.events["bad_data"] += 1
        return messages

    def _send(self, name: str, message) -> None:
        if message.get_msgId() not in SENT_MESSAGE_IDS:               # never: a guard for later edits
            raise RuntimeError(f"the MAVLink link must not send {name}")
        self.conn.mav.send(message)
        self.sent[name] += 1

    def _ask_rates(self, now: float) -> None:
        system, component = self.vehicle
        for name, request in list(self._requests.items()):
            if self.counts.get(name, 0) or now < request.next_s:
                continue
            if request.tries >= self.request_tries:
                # an autopilot without HIGHRES_IMU (ArduPilot): ask for SCALED_IMU instead, unless an
                # IMU message of its own already comes
                fallback = FALLBACK.get(name)
                if fallback and fallback not in self._requests and not any(self.counts.get(m) for m in IMU_MESSAGES):
                    self._requests[fallback] = _Request(getattr(mavlink2, f"MAVLINK_MSG_ID_{fallback}"),
                                                        request.interval_us)
                continue
            request.tries += 1
            request.next_s = now + self.request_retry_s
            self._send("COMMAND_LONG", self.conn.mav.command_long_encode(
                system, component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, request.msg_id, request.interval_us,
                0, 0, 0, 0, 0))

    def _receive(self, message) -> None:
        name = message.get_type()
        if name == "BAD_DATA":
            self.events["bad_data"] += 1
            return
        system, component = message.get_srcSystem(), message.get_srcComponent()
        if system == GCS_SYSTEM_ID and component == GCS_COMPONENT_ID:
            return                                         # our own, looped back
        key = (system, component)
        seq = message.get_seq()
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap < 128:                                  # a large "gap" is a reordering or a restart
                self.lost += gap
        self._last_seq[key] = seq
        if name == "HEARTBEAT" and self.vehicle is None and message.type != mavlink2.MAV_TYPE_GCS:
            self.vehicle = key
        if name == "TIMESYNC":
            if message.tc1 != 0 and self.clock.reply(message.tc1, message.ts1, time.monotonic_ns()):
                self.events["timesync_replies"] += 1
                return
        self.counts[name] += 1
        fields = message.to_dict()
        fields.pop("mavpackettype", None)
        self.stats.record(len(message.get_msgbuf()))
        self._deliver(MavlinkMessage(name, message.get_msgId(), MappingProxyType(fields), system, component, seq))

    def _close(self) -> None:
        conn, self.conn = self.conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:
                pass

