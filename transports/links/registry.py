"""Links by name: every kind of link the station can open, and the text that names one.

A link spec is ``KIND:TARGET`` (``KIND://TARGET`` too), like a URL; a kind with options takes
them after ``?`` as ``NAME=VALUE`` pairs joined by ``&``:

    udp:0.0.0.0:5005                   the camera daemon's frames, received on this address
    udp:0.0.0.0:5005?daemon=192.168.1.10:5006&allow=192.168.1.10
                                       ... subscribed on the daemon's control port, from that sender only
    serial:/dev/ttyUSB0                the ARM board's records (any pyserial URL: serial:socket://host:7000)
    can:socketcan:can0                 the FPGA's CAN frames through python-can (INTERFACE:CHANNEL)
    slcan:/dev/pts/4                   ... read from a stream of slcan text (an adapter tap, a pty)
    mavlink:udpin:0.0.0.0:14550        the flight controller (a pymavlink connection, or PORT,BAUD)

`LINK_KINDS` is the registry, in the order the station lists them. The command line's source
options (``--udp``, ``--serial``, ..., and ``--link SPEC`` for any kind), the Source dialog's
fields and a live source's links are all made from it: a new kind of link is one entry here.
Nothing is imported for a kind until a link of it is opened.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from .. import icd

RECEIVE_BIND = "0.0.0.0"                # a live sensor's datagrams arrive on every interface


@dataclass(frozen=True)
class LinkOption:
    """An option of a kind of link: its name, what the command line shows, and its check."""

    name: str
    metavar: str
    help: str
    check: Callable[[str], str]         # the value, normalised; ValueError with a sentence


@dataclass(frozen=True)
class LinkKind:
    """A kind of link: how its target is written and checked, and how its links are opened."""

    name: str                           # the spec's KIND, the command line's --NAME
    title: str                          # how a description names it ("UDP 0.0.0.0:5005")
    metavar: str
    help: str
    example: str
    check: Callable[[str], str]         # the target, normalised; ValueError with a sentence
    opener: Callable[["LinkSpec"], list]
    options: tuple[LinkOption, ...] = ()
    suggestions: Callable[[], list[str]] = field(default=lambda: [])   # e.g. the serial ports present

    def option(self, name: str) -> LinkOption:
        for option in self.options:
            if option.name == name:
                return option
        known = ", ".join(o.name for o in self.options) or "none"
        raise ValueError(f"a {self.name} link has no option {name!r} (its options: {known})")


@dataclass(frozen=True)
class LinkSpec:
    """One link to open: its kind, its target and its options, all checked (`link_spec`)."""

    kind: str
    target: str
    options: tuple[tuple[str, str], ...] = ()

    def get(self, name: str, default: str | None = None) -> str | None:
        return dict(self.options).get(name, default)

    def __str__(self) -> str:
        query = "&".join(f"{k}={v}" for k, v in self.options)
        return f"{self.kind}:{self.target}" + (f"?{query}" if query else "")

    def describe(self) -> str:
        extra = "".join(f", {name} {value}" for name, value in self.options)
        return f"{LINK_KINDS[self.kind].title} {self.target}{extra}"


def kind_of(name: str) -> LinkKind:
    try:
        return LINK_KINDS[name]
    except KeyError:
        raise ValueError(f"unknown kind of link {name!r}; the kinds are {', '.join(LINK_KINDS)}") from None


def link_spec(kind: str, target: str, **options: str | None) -> LinkSpec:
    """A checked spec (ValueError with a sentence); options given as None are left out."""
    k = kind_of(kind)
    target = k.check(target.strip())
    checked = tuple((name, k.option(name).check(str(value).strip()))
                    for name, value in options.items() if value is not None and str(value).strip())
    order = [o.name for o in k.options]
    return LinkSpec(k.name, target, tuple(sorted(checked, key=lambda item: order.index(item[0]))))


def parse_link(text: str) -> LinkSpec:
    """``KIND:TARGET[?NAME=VALUE&...]`` -> a checked LinkSpec (ValueError with a sentence)."""
    kind, sep, rest = text.strip().partition(":")
    if not sep or not rest:
        raise ValueError(f"a link is KIND:TARGET such as udp:0.0.0.0:5005 or serial:/dev/ttyUSB0, got {text!r}")
    k = kind_of(kind)
    if rest.startswith("//"):
        rest = rest[2:]
    options: dict[str, str] = {}
    if k.options and "?" in rest:                       # only a kind with options reads a query
        rest, _, query = rest.partition("?")
        for pair in filter(None, query.split("&")):
            name, eq, value = pair.partition("=")
            if not eq:
                raise ValueError(f"an option of {text!r} is NAME=VALUE, got {pair!r}")
            options[name] = value
    return link_spec(k.name, rest, **options)


def as_spec(link: LinkSpec | str) -> LinkSpec:
    return link if isinstance(link, LinkSpec) else parse_link(link)


def links_from_fields(values: dict[str, str | None], flag: str = "") -> list[LinkSpec]:
    """The specs of a form with a field per kind and per option (the command line's options, the
    Source dialog's fields): `values` by kind or option name, empty or None for not given, in the
    registry's order; ValueError with a sentence for a bad value or an option without its kind
    (`flag` before the names: "--" on a command line)."""
    links = []
    for kind in LINK_KINDS.values():
        options = {o.name: values.get(o.name) or None for o in kind.options}
        if values.get(kind.name):
            links.append(link_spec(kind.name, values[kind.name], **options))
        else:
            for name, value in options.items():
                if value:
                    raise ValueError(f"{flag}{name} belongs to {flag}{kind.name}: give {flag}{kind.name} too")
    return links


def open_link(spec: LinkSpec) -> list:
    """The links of one spec, not started (a UDP spec with a daemon: the receiver and the daemon's
    control client); ValueError with a sentence if they cannot be set up."""
    return LINK_KINDS[spec.kind].opener(spec)


# --- the kinds ------------------------------------------------------------------------------------------
def _udp_target(text: str) -> str:
    from .udp import parse_host_port
    host, port = parse_host_port(text, default_host=RECEIVE_BIND)
    return f"{host}:{port}"


def _daemon(text: str) -> str:
    from .udp import parse_host_port
    host, port = parse_host_port(text, default_port=icd.DAEMON_PORT)
    return f"{host}:{port}"


def _senders(text: str) -> str:
    senders = [s.strip() for s in text.split(",") if s.strip()]
    if not senders:
        raise ValueError("allow names the senders to accept: IP[,IP]")
    return ",".join(senders)


def _open_udp(spec: LinkSpec) -> list:
    from .udp import UdpControlClient, UdpReceiver, parse_host_port
    allow = spec.get("allow")
    udp = UdpReceiver(parse_host_port(spec.target), allow=set(allow.split(",")) if allow else None)
    links = [udp]
    daemon = spec.get("daemon")
    if daemon:
        links.append(UdpControlClient(parse_host_port(daemon), subscribe_port=udp.address[1]))
    return links


def _nonempty(what: str) -> Callable[[str], str]:
    def check(text: str) -> str:
        if not text:
            raise ValueError(f"give {what}")
        return text
    return check


def _open_serial(spec: LinkSpec) -> list:
    from .serial_link import SerialReader
    return [SerialReader(spec.target)]


def _serial_ports() -> list[str]:
    from serial.tools import list_ports
    return sorted(p.device for p in list_ports.comports())


def _can_target(text: str) -> str:
    from .can_link import parse_can
    return ":".join(parse_can(text))


def _open_can(spec: LinkSpec) -> list:
    from .can_link import CanReader, parse_can
    interface, channel = parse_can(spec.target)
    return [CanReader(interface=interface, channel=channel)]


def _open_slcan(spec: LinkSpec) -> list:
    from .can_link import CanReader
    return [CanReader(interface="slcan-stream", channel=spec.target)]


def _mavlink_target(text: str) -> str:
    from .mavlink_link import parse_connection
    parse_connection(text)
    return text


def _open_mavlink(spec: LinkSpec) -> list:
    from .mavlink_link import MavlinkLink
    return [MavlinkLink(spec.target)]


LINK_KINDS: dict[str, LinkKind] = {k.name: k for k in (
    LinkKind("udp", "UDP", "HOST:PORT", f"receive camera frames (live: {RECEIVE_BIND}:{icd.GS_PORT})",
             f"{RECEIVE_BIND}:{icd.GS_PORT}", _udp_target, _open_udp, options=(
                 LinkOption("daemon", "HOST:PORT", "camera daemon control port to subscribe to "
                            f"(e.g. 192.168.1.10:{icd.DAEMON_PORT})", _daemon),
                 LinkOption("allow", "IP[,IP]", "accept UDP only from these senders (the others are counted)",
                            _senders))),
    LinkKind("serial", "serial", "PORT", "read CELLS from a serial port or pyserial URL",
             "a present port, or any pyserial URL (socket://host:port, loop://)",
             _nonempty("a serial port or pyserial URL"), _open_serial, suggestions=_serial_ports),
    LinkKind("can", "CAN", "IF:CH", "listen to the FPGA's CAN frames (python-can interface:channel)",
             "e.g. socketcan:can0", _can_target, _open_can),
    LinkKind("slcan", "slcan", "PORT", "listen to the FPGA's CAN frames as slcan text from a port or pyserial URL "
             "(an adapter's tap, a pty)", "e.g. /dev/pts/4", _nonempty("the port of the slcan text"), _open_slcan),
    LinkKind("mavlink", "MAVLink", "CONNECTION", "the flight controller over MAVLink 2: a pymavlink connection "
             "(udpin:0.0.0.0:14550, tcp:HOST:PORT) or a serial port PORT,BAUD", "e.g. udpin:0.0.0.0:14550",
             _mavlink_target, _open_mavlink),
)}
