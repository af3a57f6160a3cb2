"""The topic specs (`groundstation.topics`): each kind of topic is one spec, and what is derived from
them (names, look-ups by type, recording, export columns) holds for every spec."""

import pytest

from sensor_core.geometry import CELL_NAMES
from sensor_core.gradient import SUM_NAMES, SUM_UNITS
from transports import icd
from transports.codecs import CellsRecord

from groundstation import topics
from groundstation.topics import columns

FIELDS = {"camera": 3, "name": "HIGHRES_IMU"}


@pytest.mark.parametrize("spec", topics.SPECS, ids=lambda s: s.pattern)
def test_every_spec_is_found_by_its_names(spec):
    fields = {k: v for k, v in FIELDS.items() if "{" + k + "}" in spec.pattern}
    name = spec.name(**fields)
    assert topics.lookup(name) == (spec, fields)


def test_a_spec_that_a_link_delivers_is_found_by_its_type_and_a_subclass_by_its_base():
    assert all(topics._BY_TYPE[s.message] is s for s in topics.SPECS if s.by_type and s.message is not None)

    class Tagged(CellsRecord):
        pass
    record = Tagged(1, 2, 0, 0, (0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 0.0, 0.0)
    assert topics.topic_of(record) == topics.SERIAL_CELLS
    assert topics.topic_of(object()) is None


def test_every_written_channel_has_an_encoder_and_a_known_schema():
    written = {w for s in topics.SPECS if s.recorded for w in (s, *s.written_with)}
    assert topics.SPEC_SIM_TF in written and topics.SPEC_CAMERA_ANNOTATIONS in written
    for s in written:
        assert s.encode is not None, s.pattern
        if s.schema is not None:
            assert s.schema in topics.SCHEMAS and topics.schema_bytes(s.schema), s.pattern
        else:
            assert s.schema_of is not None or s.encoding != "json", s.pattern
    assert topics.TOPIC_SCHEMA[topics.SIM_TF] == "foxglove.FrameTransforms"


def test_the_csv_headers_name_each_unit_after_its_column():
    """The CSV headers are derived from the export columns: `name [unit]`, the times in seconds, no
    unit for the dimensionless ("1": seq, camera, flags), the flags' bits as named booleans at the end
    (issue 29: these pins changed from `log_time_s` and bare names on purpose)."""
    cells = tuple(f"{name} [cell unit]" for name in CELL_NAMES)
    axon = tuple(f"axon_{name} [cell unit]" for name in CELL_NAMES[:icd.N_AXON])
    flags = ("flag_axis_valid", "flag_rate_valid", "flag_rate_saturated", "flag_gain_at_limit", "flag_translation")
    times = ("log_time [s]", "publish_time [s]")
    assert columns.SERIAL_CELLS.csv_header() == (
        *times, "seq", "t_us [us]", "t_us_unwrapped [us]", "epoch", "camera", "flags", "axis_deg [deg]",
        "rate_dps [deg/s]", *cells, *axon, *flags)
    assert columns.CAMERA_CELLS.csv_header() == (
        *times, "frame_id", "seq", "t_us [us]", "axis_deg [deg]", "rate_dps [deg/s]", *cells, *axon)
    assert columns.CAN_CELLS.csv_header() == (
        *times, "seq", *cells, *(f"sum_{n} [{u}]" for n, u in zip(SUM_NAMES, SUM_UNITS)))
    assert columns.SERIAL_ESTIMATE.csv_header() == (
        *times, "seq", "t_us [us]", "t_us_unwrapped [us]", "epoch", "flags", "cameras", "n_cameras",
        "axis_deg [deg]", "rate_dps [deg/s]", *flags)
    imu = topics.export_of(topics.mavlink_topic("HIGHRES_IMU")).csv_header()
    assert imu[:3] == (*times, "time_usec [us]") and "xgyro [rad/s]" in imu


def test_where_the_camera_goes():
    assert topics.SPEC_CAMERA_IMAGE.camera_in == "name" and topics.SPEC_CAN_CELLS.camera_in == "name"
    assert topics.SPEC_SERIAL_CELLS.camera_in == "key" and topics.SPEC_STATION_CELLS.camera_in == "key"
    assert topics.SPEC_SERIAL_ESTIMATE.camera_in == ""
    assert topics.parse_camera_topic("/camera/image") == (0, "image")       # the first release's name
    assert topics.parse_camera_topic(topics.annotations_topic(1)) is None
    assert topics.parse_annotations_topic(topics.annotations_topic(1)) == 1
