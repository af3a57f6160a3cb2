"""Links: each owns one worker thread that reads its transport, feeds a pure codec and hands the
decoded messages to its subscribers (called on the worker thread: they must be quick, e.g. put
into a queue or a latest-only mailbox). Every link has `start()`, `stop()` and `stats`."""

from .base import Link
from .can_link import CanReader
from .serial_link import SerialReader
from .udp import UdpControlClient, UdpReceiver, parse_host_port

__all__ = ["CanReader", "Link", "SerialReader", "UdpControlClient", "UdpReceiver", "parse_host_port"]
