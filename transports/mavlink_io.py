"""Reading MAVLink from a pymavlink connection, shared by the station's link and the simulated
autopilot: on UDP each datagram is parsed on its own.

pymavlink's parser is a byte-stream parser. On UDP a cut or forged frame at the end of one datagram
(a MAVLink 2 start byte, a length byte of up to 255) would otherwise swallow the next datagrams,
valid messages included, into one bad frame. A datagram holds whole messages; what is left over is
dropped and counted.

The message a MAVLink link delivers, `MavlinkMessage`, and the common dialect's look-ups by name
(`mavlink_message_id`, `mavlink_message_class`, `mavlink_schema`) live here too, apart from the link
and its thread: the station's topics (`groundstation.topics`) and the exporter read them.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from typing import Any, Mapping

# pymavlink chooses MAVLink 1 or 2 framing once per process, when mavutil is imported: MAVLink 2 here
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402


@dataclass(frozen=True, slots=True)
class MavlinkMessage:
    """One MAVLink message as pymavlink decodes it: `name` (e.g. "HIGHRES_IMU"), `fields` (pymavlink's
    field names and values, read-only), the sender's system and component ids, its sequence number."""

    name: str
    msg_id: int
    fields: Mapping[str, Any]
    system: int
    component: int
    seq: int

    @property
    def time_ns(self) -> int:
        """The message's own time in ns (time_usec or time_boot_ms), 0 when it has none or when it
        does not fit an MCAP time (a u64 of ns: a time_usec of a u64 can be 1000 times more)."""
        f = self.fields
        if "time_usec" in f:
            ns = int(f["time_usec"]) * 1000
        elif "time_boot_ms" in f:
            ns = int(f["time_boot_ms"]) * 1_000_000
        else:
            return 0
        return ns if 0 <= ns < 2**64 else 0



def mavlink_message_id(name: str) -> int:
    """The id of a message of the common dialect by its name (-1 if it has none)."""
    return int(getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", -1))


def mavlink_message_class(name: str):
    """pymavlink's class of a message of the common dialect by its name (None if there is none)."""
    return mavlink2.mavlink_map.get(mavlink_message_id(name))


def mavlink_schema(name: str) -> dict:
    """A JSON schema of a message as recorded (its pymavlink fields), from the dialect's definition."""
    cls = mavlink_message_class(name)
    properties: dict[str, dict] = {}
    if cls is not None:
        for fname, ftype, length in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths):
            scalar = {"type": "string"} if ftype == "char" else \
                {"type": ["number", "null"]} if ftype in ("float", "double") else {"type": "integer"}
            properties[fname] = scalar if not length or ftype == "char" else {"type": "array", "items": scalar}
    return {"type": "object", "title": f"mavlink.{name}", "properties": properties,
            "description": f"MAVLink 2 {name} (common dialect), field names as pymavlink decodes them"}


def is_datagram(conn) -> bool:
    """Whether the connection carries datagrams (UDP) rather than a byte stream (serial, TCP)."""
    return isinstance(conn, mavutil.mavudp)


def reset_parser(mav) -> None:
    """Forget a partial frame the parser has buffered."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def read_messages(conn) -> tuple[list | None, bool]:
    """(the messages of the next datagram on UDP, or the next message of a byte stream; None when
    nothing is waiting) and whether bytes were left over (a cut or forged frame, dropped)."""
    if not is_datagram(conn):
        message = conn.recv_msg()
        return (None if message is None else [message]), False
    data = conn.recv()
    if not data:
        return None, False
    messages = conn.mav.parse_buffer(data) or []
    leftover = bool(conn.mav.buf_len())
    if leftover:
        reset_parser(conn.mav)
    return messages, leftover


def open_connection(device: str, system: int, component: int, **options):
    """A pymavlink connection as (system, component) that speaks MAVLink 2 (common dialect) from the
    first byte; ValueError, one sentence, when it cannot be opened. `options` go to
    `mavutil.mavlink_connection` (baud, autoreconnect...)."""
    try:
        conn = mavutil.mavlink_connection(device, source_system=system, source_component=component, **options)
    except (ValueError, OSError, OverflowError, TypeError) as exc:
        raise ValueError(f"cannot open the MAVLink connection {device!r}: {exc}") from None
    if isinstance(conn, mavutil.mavudp) and not conn.udp_server:
        # pymavlink resolves the host at the first send and then swallows the error on every send
        host, port = conn.destination_addr
        try:
            if not 0 < port < 65536:
                raise ValueError(f"port {port} is not 1..65535")
            socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except (ValueError, OSError) as exc:
            conn.close()
            raise ValueError(f"cannot open the MAVLink connection {device!r}: {exc}") from None
    # mavutil picks MAVLink 1 unless MAVLINK20 was in the environment when it was first imported (a
    # process-wide switch, which it also sets by itself once it hears a MAVLink 2 byte): give this
    # connection its own MAVLink 2 codec
    conn.mav = mavlink2.MAVLink(conn, srcSystem=system, srcComponent=component)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = mavlink2.WIRE_PROTOCOL_VERSION
    conn.first_byte = False
    return conn
