"""Reading MAVLink from a pymavlink connection, shared by the station's link and the simulated
autopilot: on UDP each datagram is parsed on its own.

pymavlink's parser is a byte-stream parser. On UDP a cut or forged frame at the end of one datagram
(a MAVLink 2 start byte, a length byte of up to 255) would otherwise swallow the next datagrams,
valid messages included, into one bad frame. A datagram holds whole messages; what is left over is
dropped and counted.
"""

from __future__ import annotations

import os

# pymavlink chooses MAVLink 1 or 2 framing once per process, when mavutil is imported: MAVLink 2 here
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402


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
