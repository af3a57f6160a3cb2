"""Links by name: the registry's specs, the live source, the command line and the simulated sensor
as a device (its links are the ones it reports, opened as a live sensor's)."""

from __future__ import annotations

import pytest

from transports import icd
from transports.links import SerialReader, UdpControlClient, UdpReceiver
from transports.links.registry import LINK_KINDS, LinkSpec, link_spec, parse_link

from groundstation import cli
from groundstation.streams.hub import DataHub
from groundstation.streams.live import LiveConfig, LiveSource


@pytest.mark.parametrize("text, kind, target, options", [
    ("udp:0.0.0.0:5005", "udp", "0.0.0.0:5005", ()),
    ("udp://:6000", "udp", "0.0.0.0:6000", ()),
    ("udp:127.0.0.1:0?daemon=192.168.1.10&allow=10.0.0.2, 10.0.0.3",
     "udp", "127.0.0.1:0", (("daemon", f"192.168.1.10:{icd.DAEMON_PORT}"), ("allow", "10.0.0.2,10.0.0.3"))),
    ("serial:/dev/ttyUSB0", "serial", "/dev/ttyUSB0", ()),
    ("serial:rfc2217://host:7000?ign_set_control", "serial", "rfc2217://host:7000?ign_set_control", ()),
    ("can:socketcan:can0", "can", "socketcan:can0", ()),
    ("slcan:/dev/pts/4", "slcan", "/dev/pts/4", ()),
    ("mavlink:udpin:0.0.0.0:14550", "mavlink", "udpin:0.0.0.0:14550", ()),
    ("mavlink:/dev/ttyACM1,921600", "mavlink", "/dev/ttyACM1,921600", ()),
])
def test_a_spec_reads_as_its_kind_target_and_options_and_prints_back_the_same(text, kind, target, options):
    spec = parse_link(text)
    assert (spec.kind, spec.target, spec.options) == (kind, target, options)
    assert parse_link(str(spec)) == spec                 # a spec's text is a spec
    assert spec.describe().startswith(LINK_KINDS[kind].title + " " + target)


@pytest.mark.parametrize("text, sentence", [
    ("ftp:somewhere", "unknown kind of link 'ftp'; the kinds are udp, serial, can, slcan, mavlink"),
    ("udp", "a link is KIND:TARGET"),
    ("udp:notaport", "expected HOST:PORT, got 'notaport'"),
    ("udp:0.0.0.0:5005?rate=3", "a udp link has no option 'rate' (its options: daemon, allow)"),
    ("udp:0.0.0.0:5005?daemon", "is NAME=VALUE"),
    ("can:can0", "expected INTERFACE:CHANNEL"),
    ("mavlink:/dev/ttyACM1,fast", "the baud rate of '/dev/ttyACM1,fast' must be a positive number"),
    ("serial:", "a link is KIND:TARGET"),
])
def test_a_bad_spec_is_one_sentence(text, sentence):
    with pytest.raises(ValueError, match=None) as raised:
        parse_link(text)
    assert sentence in str(raised.value)


def test_a_live_source_opens_the_links_its_specs_name_and_closes_them_if_one_cannot_open():
    hub = DataHub()
    source = LiveSource(hub, LiveConfig.of("udp:127.0.0.1:0?daemon=127.0.0.1:9", "serial:loop://"))
    try:
        kinds = [type(link) for link in source.links]
        assert kinds == [UdpReceiver, UdpControlClient, SerialReader]
        assert source.control is source.links[1] and set(hub.links) == {"udp", "control", "serial"}
        assert source.describe() == "live: UDP 127.0.0.1:0, daemon 127.0.0.1:9, serial loop://"
    finally:
        source.stop()
    # two links of one name: one sentence, and nothing left open or registered
    hub = DataHub()
    with pytest.raises(ValueError, match="two can links"):
        LiveSource(hub, LiveConfig.of("udp:127.0.0.1:0", "can:virtual:a", "slcan:loop://"))
    assert hub.links == {}


def test_the_command_line_has_an_option_per_kind_and_option_and_builds_the_specs(capsys):
    ap = cli.build_parser()
    flags = {flag for action in ap._actions for flag in action.option_strings}
    for kind in LINK_KINDS.values():
        assert f"--{kind.name}" in flags and all(f"--{o.name}" in flags for o in kind.options)
    args = ap.parse_args(["--udp", ":6000", "--daemon", "10.0.0.9", "--link", "mavlink:udpin:0.0.0.0:14550"])
    config = cli._source_config(args, ap)
    assert config == LiveConfig((link_spec("udp", "0.0.0.0:6000", daemon=f"10.0.0.9:{icd.DAEMON_PORT}"),
                                 LinkSpec("mavlink", "udpin:0.0.0.0:14550")))
    with pytest.raises(SystemExit):
        cli._source_config(ap.parse_args(["--serial", "loop://", "--allow", "10.0.0.1"]), ap)
    assert "--allow belongs to --udp: give --udp too" in capsys.readouterr().err


@pytest.mark.process
def test_the_simulated_sensor_is_a_device_whose_reported_ports_get_a_live_sensors_links():
    from groundstation.streams.simulated import SimulatedConfig, SimulatedSource
    hub = DataHub()
    source = SimulatedSource(hub, SimulatedConfig(scene="B", flight_controller=True))
    try:
        reported = source.standin.station_links()
        assert [spec.kind for spec in reported] == ["udp", "serial", "slcan", "mavlink"]
        assert reported[1].target == source.standin.serial_path and reported[2].target == source.standin.can_tap_path
        assert reported[0].get("daemon") == "%s:%d" % source.standin.control_address
        # the links are those of a live source given those specs, by kind and by name
        assert [link.name for link in source.links] == ["udp", "control", "serial", "can", "mavlink"]
    finally:
        source.stop()
