"""The topics: one `TopicSpec` per kind of topic, and everything the hub, the recorder, the Foxglove
bridge, `info`, `recover`, replay and export know of a topic is read from it. A second camera or a new
source adds topics, not code paths; a new stream is one spec (and its producer).

A spec holds:
- `pattern`: the name, or a family of names (`/camera/{camera}/image`, `/mavlink/{name}`), and where
  the camera goes (`camera_in`: in the name, or in the message as the hub's key of its rings);
- `message` and `params`: the type a link delivers under it (`topic_of`, a type -> spec table) and the
  pattern's fields of a message;
- `schema` (or `schema_of`, per message), `encoding`, `metadata`, `encode`: how a message is written
  into a recording and to Foxglove (`groundstation.topics.codec`), with its `publish_ns` and `seq`
  (MCAP publish_time and sequence); `written_with`: the further channels written from the same
  message (a frame's flow, annotations and cells; the truth's pose), `writes` whether a message has
  this channel; `stamped`: whether the hub puts it on the session's time line;
- `recorded`: whether the recorder and the bridge take this hub topic (`is_recorded`);
- `storage`: how the hub keeps it (`StreamSpec`: kind, dtype, row, key; `stream_spec`);
- `export`: its columns with units and its row (`groundstation.topics.columns.ExportSpec`);
- `replay`: how a replay plays it back (`ReplaySpec`: the link it counts on, the decoder, the wire
  size).

Derived from the specs: `topic_of`, `is_recorded`, `to_record`, `has_sensor_time` and
`SENSOR_TIME_TOPICS`, `stream_spec`, `channel_encoding`, `TOPIC_SCHEMA`, `parse_camera_topic` and
the other parsers, `export_of` (the exporters' tables and CSV files) and `REPLAYED` (the replay's
dispatch).

Recorded topics (MCAP): `/serial/cells` (every camera's CELLS records, with their `camera`),
`/serial/estimate` (the ARM's fused body-frame estimate), `/serial/status`, `/camera/<i>/image`,
`/camera/<i>/flow`, `/camera/<i>/cells`, `/camera/<i>/annotations` (the flow as Foxglove image
annotations, `groundstation.annotations`) (i = 0, 1), `/sim/truth`, `/sim/tf` (the vehicle's pose,
from the truth), `/fusion/estimate`, `/link/stats`, `/recorder/events`, `/mavlink/<MESSAGE_NAME>`
(the flight controller's messages, their pymavlink fields; publish_time is the message's own
time_usec or time_boot_ms), `/can/<i>/cells` (each cell set of camera i's FPGA as it crossed the CAN
bus: seq, the 13 dendrites, the gradient sums; the bus carries no time, so publish_time is 0 as for
the station's own topics). The station's own recomputation of the ARM stage from those records,
`/station/cells` (each camera's, both estimators) and `/station/estimate` (the two cameras fused),
is kept by the hub and never recorded (`groundstation.streams.station_arm`). Recordings of the first
release name the camera topics `/camera/image` ...: `canonical()` reads them as camera 0's. log_time
is the ground station's receive time (wall clock, ns), publish_time the sensor time (t_us * 1000).
The serial records' u32 t_us wraps every 71.6 minutes: their publish_time is their unwrapped time
(`transports.sensor_time`), which their JSON carries as `t_us_unwrapped` beside the wire's `t_us`,
with the sensor's boot (`epoch`).

Adding a recorded topic: its name in `names`, its message type in `messages` (or a link's), its
schema and encoder in `codec`, its export columns in `columns`, then one spec in SPECS below, and a
producer that publishes it. The vehicle's pose of issue 20, `/sim/tf`, is the worked example. Its
producer is the simulator's truth, so its spec rides on the truth's (`written_with`) and needs no hub
storage, replay or table of its own:

    SPEC_SIM_TF = TopicSpec(
        SIM_TF, TruthSample, by_type=False, schema="foxglove.FrameTransforms",
        encode=lambda t: encode_tf(t, _truth_publish_ns(t), max(1, len(t.median_depth_m))),
        publish_ns=_truth_publish_ns, seq=_seq, writes=lambda t: t.seq % TF_EVERY == 0 and t.has_state)
    SPEC_SIM_TRUTH = TopicSpec(SIM_TRUTH, TruthSample, ..., written_with=(SPEC_SIM_TF,), ...)

The recorder and the bridge then write it (`to_record`), `info` lists it with its schema, the
exporters give its JSON text (`columns.JSON_TEXT`). The truth itself is a topic with everything: a
message type a link delivers (`TruthSample`, by the simulated source), `recorded=True`, a strip
chart's rows (`storage=StreamSpec("series", TRUTH_DTYPE, row)`), a table (`export=columns.SIM_TRUTH`)
and a replay (`replay=ReplaySpec("serial", decode)`); a new stream of that kind (say a range finder's)
is the same four lines in one spec, added to SPECS: the hub, the recorder, the bridge, replay and
export read SPECS when they are imported and change nothing (a view that draws the new stream is the
monitor's).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sensor_core.config import ESTIMATORS
from sensor_core.geometry import N_CELLS, N_VS
from transports import icd
from transports.codecs import (CellsFromCan, CellsRecord, ControlAck, DaemonStatus, EstimateRecord, Frame, ImageRaw,
                               StatusRecord)
from transports.mavlink_io import MavlinkMessage
from transports.sensor_time import sensor_t_us

from ..annotations import SCHEMA_NAME as ANNOTATIONS_SCHEMA, flow_annotations
from . import columns
from .codec import (FLOW_ENCODING, FLOW_LAYOUT, FOXGLOVE_SCHEMAS, NUMBER_OR_NULL, SCHEMAS, TF_BODY, TF_EVERY,  # noqa: F401
                    TF_MAP, TF_WORLD, decode_camera_cells, decode_can_cells, decode_flow, decode_flow_message,
                    decode_image, decode_mavlink, decode_serial_cells, decode_serial_estimate, decode_serial_status,
                    decode_truth, dumps, encode_camera_cells, encode_can_cells, encode_flow, encode_fusion,
                    encode_image, encode_mavlink, encode_serial_cells, encode_serial_estimate, encode_serial_status,
                    encode_tf, encode_truth, image_frame_id, image_schema_of, link_stats, schema, schema_bytes,
                    v_over_d_text)
from .columns import ExportSpec
from .messages import FusionEstimate, GyroSample, StationEstimates, TruthSample  # noqa: F401
from .names import (CAMERA_PARTS, CONTROL_ACK, DAEMON_STATUS, FUSION_ESTIMATE, LEGACY_TOPICS, LINK_STATS,  # noqa: F401
                    MAVLINK_PREFIX, RECORDER_EVENTS, SERIAL_CELLS, SERIAL_ESTIMATE, SERIAL_STATUS, SIM_TF, SIM_TRUTH,
                    STATION_CELLS, STATION_ESTIMATE, STATION_GYRO, STATION_TOPICS, canonical, family, frame_camera)


# ============================================================================ how the hub keeps a topic

@dataclass(frozen=True, slots=True)
class StreamSpec:
    """How the hub keeps a topic: "series" (a ring of rows of `dtype`, one ring per `key` of the
    message, e.g. per camera), "mailbox" (latest-only, a newer item replaces one not yet taken:
    camera frames), or "latest" (only the newest message)."""

    kind: str
    dtype: np.dtype | None = None
    row: object = None                      # (message, t_rx) -> tuple matching dtype
    key: object = None                      # message -> key (None: one ring)


MAILBOX = StreamSpec("mailbox")
LATEST = StreamSpec("latest")

#: t_us in the hub's rows is the sensor time on the session's time line (unwrapped: u8)
CELLS_DTYPE = np.dtype([("t_rx", "f8"), ("seq", "u4"), ("t_us", "u8"), ("camera", "u1"), ("flags", "u1"),
                        ("axis", "f4"), ("rate", "f4"), ("dendrites", "f4", (N_CELLS,)), ("axon", "f4", (N_VS,))])
ESTIMATE_DTYPE = np.dtype([("t_rx", "f8"), ("seq", "u4"), ("t_us", "u8"), ("flags", "u1"), ("cameras", "u1"),
                           ("axis", "f4"), ("rate", "f4")])
TRUTH_DTYPE = np.dtype([("t_rx", "f8"), ("seq", "u4"), ("axis", "f4"), ("rate", "f4"), ("position", "f4", (3,)),
                        ("velocity", "f4", (3,)), ("v_over_d", "f4")])
GYRO_DTYPE = np.dtype([("t_rx", "f8"), ("x", "f4"), ("y", "f4"), ("z", "f4"), ("axis", "f4"), ("rate", "f4")])
CAN_CELLS_DTYPE = np.dtype([("t_rx", "f8"), ("seq", "u4"), ("dendrites", "f4", (N_CELLS,))])
FUSION_DTYPE = np.dtype([("t_rx", "f8"), ("seq", "u4"), ("axis", "f4"), ("rate", "f4"), ("gain", "f4"),
                         ("gyro_rate", "f4"), ("gyro_axis", "f4"), ("delay_ms", "f4"), ("visual_axis", "f4"),
                         ("axis_offset", "f4"), ("residual", "f4")])
#: both estimators of a station row: `primary` indexes sensor_core.config.ESTIMATORS
STATION_DTYPE = np.dtype([("t_rx", "f8"), ("seq", "u4"), ("primary", "u1"),
                          ("paper_flags", "u1"), ("paper_axis", "f4"), ("paper_rate", "f4"),
                          ("gradient_flags", "u1"), ("gradient_axis", "f4"), ("gradient_rate", "f4")])


def _by_camera(m) -> int:
    """The hub's key of a topic whose messages carry their camera (one ring per camera)."""
    return m.camera


def _station_row(m: StationEstimates, t: float) -> tuple:
    p, g = m.paper, m.gradient
    return (t, m.seq, ESTIMATORS.index(m.primary), p.flags, p.axis_deg, p.rate_dps, g.flags, g.axis_deg, g.rate_dps)


# ============================================================================ how a replay plays a topic

#: bytes on the serial wire, for the link panel's kB/s: version 2 when the file has estimates (a
#: version-2 ARM sends one per frame), else version 1
_STATUS_WIRE = {1: icd.serial_wire_size(icd.SERIAL_STATUS_PAYLOAD_SIZE),
                2: icd.serial_wire_size(icd.SERIAL_STATUS_V2_PAYLOAD_SIZE)}
_ESTIMATE_WIRE = icd.serial_wire_size(icd.SERIAL_ESTIMATE_PAYLOAD_SIZE)


def _cells_wire(record, version: int) -> int:
    if version == 1:
        return icd.serial_wire_size(icd.SERIAL_CELLS_PAYLOAD_SIZE)
    return icd.serial_wire_size(icd.SERIAL_CELLS_V2_PAYLOAD_SIZE + icd.SERIAL_EXTRA_SIZE * len(record.extra))


def _can_wire(m: CellsFromCan) -> int:
    from transports.links.can_link import can_set_bytes     # the bus's arithmetic; not the link at import
    return can_set_bytes(m.sums is not None)


@dataclass(frozen=True, eq=False)
class ReplaySpec:
    """How a replay plays a recorded topic back into the hub: `link`, the replay link whose statistics
    it counts on ("serial", "udp", "mavlink", "can"); `decode(recorded, t_rx)`, the message as the
    live link delivered it (a `groundstation.recording.mcap_io.RecordedMessage`, the receive time on
    the replay clock); `wire(message, recorded, version)` -> (the sizes it had on the wire, its
    sequence number or None, the stream the sequence is followed in), for the link panel (None:
    not the link's traffic, neither counted nor, when it does not decode, a malformed message of the
    link: the simulator's truth); `version` is the serial ICD version of the file (1 or 2). A
    camera's frame (`frame`) is recombined from its image, flow and cells by the replay itself."""

    link: str
    decode: Callable | None = None
    wire: Callable | None = None
    frame: bool = False


# ============================================================================ the spec

def _zero(m) -> int:
    return 0


def _seq(m) -> int:
    return m.seq


def _sensor_ns(m) -> int:
    """publish_time of a stamped message: its sensor time on the session's time line (0 without one)."""
    return sensor_t_us(m) * 1000


def _truth_publish_ns(t: TruthSample) -> int:
    """The truth and its pose are stamped with the frame's sensor time, as its image (0 for a truth
    without a state: an earlier release's)."""
    return sensor_t_us(t) * 1000 if t.has_state else 0


def _frame_id(m: Frame) -> int:
    return m.frame_id


def _whole_image_schema(frame: Frame) -> str | None:
    """The image's schema, None when there is no image or it arrived incomplete (UDP v2): such an
    image is shown, never recorded, so a recording's images are whole."""
    if isinstance(frame.image, ImageRaw) and frame.image.missing_rows is not None:
        return None
    return image_schema_of(frame.image)


_FIELD = {"camera": r"(?P<camera>\d+)", "name": r"(?P<name>.*)"}


@dataclass(frozen=True, eq=False)
class TopicSpec:
    """One kind of topic (see the module docstring). `pattern`: its name, or with `{camera}` /
    `{name}` a family of names whose fields `params(message)` gives. `message`: the type topic_of
    maps to it (`by_type=False`: never looked up by type, because the type is shared (the station's
    estimates) or the message is another topic's (a frame's parts, the truth's pose): published or
    written by name)."""

    pattern: str
    message: type | None = None
    params: Callable | None = None
    by_type: bool = True
    # writing a message (recorder, bridge)
    schema: str | None = None
    schema_of: Callable | None = None
    encoding: str = "json"
    metadata: dict | None = None
    encode: Callable | None = None
    publish_ns: Callable = _zero
    seq: Callable = _zero
    writes: Callable | None = None
    written_with: tuple = ()
    recorded: bool = False
    stamped: Callable | bool = False
    # keeping, exporting and replaying it
    storage: StreamSpec = LATEST
    export: ExportSpec | Callable | None = None
    replay: ReplaySpec | None = None

    @functools.cached_property
    def regex(self) -> re.Pattern | None:
        """The names of a family (None: a single name)."""
        if "{" not in self.pattern:
            return None
        return re.compile("^" + re.sub(r"\\\{(\w+)\\\}", lambda m: _FIELD[m.group(1)], re.escape(self.pattern)) + "$")

    @property
    def camera_in(self) -> str:
        """Where the camera goes: "name" (`/camera/<i>/...`), "key" (in the message: the hub keeps a
        ring per camera) or "" (not a camera's topic)."""
        return "name" if "{camera}" in self.pattern else "key" if self.storage.key is _by_camera else ""

    def name(self, **fields) -> str:
        return self.pattern.format(**fields)

    def topic_of(self, message) -> str:
        return self.pattern.format(**self.params(message)) if self.params is not None else self.pattern

    def schema_name(self, message) -> str | None:
        return self.schema_of(message) if self.schema_of is not None else self.schema


def _camera_params(m: Frame) -> dict:
    return {"camera": frame_camera(m)}


_FRAME = dict(params=_camera_params, publish_ns=_sensor_ns, seq=_frame_id)

SPEC_SERIAL_CELLS = TopicSpec(
    SERIAL_CELLS, CellsRecord, schema="vs.SerialCells", encode=encode_serial_cells, publish_ns=_sensor_ns, seq=_seq,
    recorded=True, stamped=True,
    storage=StreamSpec("series", CELLS_DTYPE, lambda m, t: (t, m.seq, sensor_t_us(m), m.camera, m.flags, m.axis_deg,
                                                            m.rate_dps, m.dendrites, m.axon), _by_camera),
    export=columns.SERIAL_CELLS,
    replay=ReplaySpec("serial", lambda r, t: decode_serial_cells(r.data),
                      lambda m, r, version: ((_cells_wire(m, version),), m.seq, m.camera)))
SPEC_SERIAL_ESTIMATE = TopicSpec(
    SERIAL_ESTIMATE, EstimateRecord, schema="vs.SerialEstimate", encode=encode_serial_estimate,
    publish_ns=_sensor_ns, seq=_seq, recorded=True, stamped=True,
    storage=StreamSpec("series", ESTIMATE_DTYPE, lambda m, t: (t, m.seq, sensor_t_us(m), m.flags, m.cameras,
                                                               m.axis_deg, m.rate_dps)),
    export=columns.SERIAL_ESTIMATE,
    replay=ReplaySpec("serial", lambda r, t: decode_serial_estimate(r.data),
                      lambda m, r, version: ((_ESTIMATE_WIRE,), m.seq, "estimate")))
SPEC_SERIAL_STATUS = TopicSpec(
    SERIAL_STATUS, StatusRecord, schema="vs.SerialStatus", encode=encode_serial_status, publish_ns=_sensor_ns,
    seq=_seq, recorded=True, stamped=True, export=columns.SERIAL_STATUS,
    replay=ReplaySpec("serial", lambda r, t: decode_serial_status(r.data),
                      lambda m, r, version: ((_STATUS_WIRE[version],), None, 0)))
SPEC_CAMERA_FLOW = TopicSpec(
    "/camera/{camera}/flow", Frame, by_type=False, encoding=FLOW_ENCODING, metadata={"layout": FLOW_LAYOUT},
    encode=lambda m: encode_flow(m.flow), writes=lambda m: m.flow is not None, export=columns.CAMERA_FLOW, **_FRAME)
SPEC_CAMERA_ANNOTATIONS = TopicSpec(   # they draw on an image: only with a whole one
    "/camera/{camera}/annotations", Frame, by_type=False, schema=ANNOTATIONS_SCHEMA,
    encode=lambda m: flow_annotations(m.flow.values, m.flow.stride, _sensor_ns(m)),
    writes=lambda m: m.flow is not None and _whole_image_schema(m) is not None, **_FRAME)
SPEC_CAMERA_CELLS = TopicSpec(
    "/camera/{camera}/cells", Frame, by_type=False, schema="vs.CameraCells", encode=encode_camera_cells,
    writes=lambda m: m.cells is not None, export=columns.CAMERA_CELLS, **_FRAME)
#: a camera frame: its image, flow, annotations and cells share publish_time (META's time on the
#: session's line, 0 without META) and sequence (frame_id); a frame that arrived incomplete (UDP v2)
#: is written as far as it is whole: the cells, the flow if it came (no annotations)
SPEC_CAMERA_IMAGE = TopicSpec(
    "/camera/{camera}/image", Frame, schema_of=_whole_image_schema,
    encode=lambda m: encode_image(m, _sensor_ns(m))[1], writes=lambda m: _whole_image_schema(m) is not None,
    written_with=(SPEC_CAMERA_FLOW, SPEC_CAMERA_ANNOTATIONS, SPEC_CAMERA_CELLS), recorded=True,
    stamped=lambda m: type(m) is Frame, storage=MAILBOX, export=columns.CAMERA_IMAGE,
    replay=ReplaySpec("udp", frame=True), **_FRAME)
#: the vehicle's pose, every TF_EVERY frames of a truth with the vehicle's state (issue 20)
SPEC_SIM_TF = TopicSpec(
    SIM_TF, TruthSample, by_type=False, schema="foxglove.FrameTransforms",
    encode=lambda t: encode_tf(t, _truth_publish_ns(t), max(1, len(t.median_depth_m))),
    publish_ns=_truth_publish_ns, seq=_seq, writes=lambda t: t.seq % TF_EVERY == 0 and t.has_state)
SPEC_SIM_TRUTH = TopicSpec(
    SIM_TRUTH, TruthSample, schema="vs.SimTruth", encode=encode_truth, publish_ns=_truth_publish_ns, seq=_seq,
    written_with=(SPEC_SIM_TF,), recorded=True,
    # stamped by the frame's META time (an earlier release's truth has none)
    stamped=lambda m: type(m) is TruthSample and m.has_state,
    storage=StreamSpec("series", TRUTH_DTYPE, lambda m, t: (t, m.seq, m.axis_deg, m.rate_dps, m.position_ned,
                                                            m.velocity_ned, m.v_over_d)),
    export=columns.SIM_TRUTH,
    replay=ReplaySpec("serial", lambda r, t: decode_truth(r.data)))   # the simulator's: not the link's traffic
SPEC_CAN_CELLS = TopicSpec(
    "/can/{camera}/cells", CellsFromCan, params=lambda m: {"camera": m.camera}, schema="vs.CanCells",
    encode=encode_can_cells, seq=_seq, recorded=True,        # the bus carries no time: publish_time 0
    storage=StreamSpec("series", CAN_CELLS_DTYPE, lambda m, t: (t, m.seq, m.dendrites)), export=columns.CAN_CELLS,
    replay=ReplaySpec("can", lambda r, t: decode_can_cells(r.data, t),
                      lambda m, r, version: ((_can_wire(m),), m.seq, m.camera)))
SPEC_MAVLINK = TopicSpec(
    MAVLINK_PREFIX + "{name}", MavlinkMessage, params=lambda m: {"name": m.name},
    schema_of=lambda m: f"mavlink.{m.name}", encode=encode_mavlink, publish_ns=lambda m: m.time_ns, seq=_seq,
    recorded=True, export=columns.mavlink,
    replay=ReplaySpec("mavlink", lambda r, t: decode_mavlink(r.topic, r.data, r.sequence),
                      lambda m, r, version: ((len(r.data),), None, 0)))
SPEC_FUSION_ESTIMATE = TopicSpec(
    FUSION_ESTIMATE, FusionEstimate, schema="vs.FusionEstimate", encode=encode_fusion,
    publish_ns=lambda m: m.t_us * 1000, seq=_seq, recorded=True,
    storage=StreamSpec("series", FUSION_DTYPE, lambda m, t: (t, m.seq, m.axis_deg, m.rate_dps, m.gain,
                                                             m.gyro_rate_on_axis_dps, m.gyro_axis_deg, m.delay_ms,
                                                             m.visual_axis_deg, m.axis_offset_deg, m.residual_dps)))
#: written by the recorder and the bridge themselves, not taken from the hub
SPEC_LINK_STATS = TopicSpec(LINK_STATS, schema="vs.LinkStats")
SPEC_RECORDER_EVENTS = TopicSpec(RECORDER_EVENTS, schema="vs.RecorderEvent")
# seen by the hub, not recorded
SPEC_DAEMON_STATUS = TopicSpec(DAEMON_STATUS, DaemonStatus)
SPEC_CONTROL_ACK = TopicSpec(CONTROL_ACK, ControlAck)
SPEC_STATION_CELLS = TopicSpec(STATION_CELLS, StationEstimates, by_type=False,
                               storage=StreamSpec("series", STATION_DTYPE, _station_row, _by_camera))
SPEC_STATION_ESTIMATE = TopicSpec(STATION_ESTIMATE, StationEstimates, by_type=False,
                                  storage=StreamSpec("series", STATION_DTYPE, _station_row))
SPEC_STATION_GYRO = TopicSpec(STATION_GYRO, GyroSample,
                              storage=StreamSpec("series", GYRO_DTYPE, lambda m, t: (t, *m.vector, m.axis_deg,
                                                                                     m.rate_dps)))

SPECS: tuple[TopicSpec, ...] = (
    SPEC_SERIAL_CELLS, SPEC_SERIAL_ESTIMATE, SPEC_SERIAL_STATUS, SPEC_CAMERA_IMAGE, SPEC_CAMERA_FLOW,
    SPEC_CAMERA_ANNOTATIONS, SPEC_CAMERA_CELLS, SPEC_SIM_TRUTH, SPEC_SIM_TF, SPEC_CAN_CELLS, SPEC_MAVLINK,
    SPEC_FUSION_ESTIMATE, SPEC_LINK_STATS, SPEC_RECORDER_EVENTS, SPEC_DAEMON_STATUS, SPEC_CONTROL_ACK,
    SPEC_STATION_CELLS, SPEC_STATION_ESTIMATE, SPEC_STATION_GYRO)
#: the parts a camera frame is recorded as, by part name (`/camera/<i>/<part>`)
CAMERA_SPECS = {"image": SPEC_CAMERA_IMAGE, "flow": SPEC_CAMERA_FLOW, "cells": SPEC_CAMERA_CELLS}
_CAMERA_PART = {spec: part for part, spec in CAMERA_SPECS.items()}
assert tuple(CAMERA_SPECS) == CAMERA_PARTS

_BY_NAME = {s.pattern: s for s in SPECS if s.regex is None}
_FAMILIES = tuple(s for s in SPECS if s.regex is not None)
_BY_TYPE = {s.message: s for s in SPECS if s.message is not None and s.by_type}
assert len(_BY_TYPE) == sum(1 for s in SPECS if s.message is not None and s.by_type), "one spec per message type"


# ============================================================================ derived: looking a topic up

@functools.lru_cache(maxsize=4096)
def lookup(topic: str) -> tuple[TopicSpec | None, dict]:
    """(the spec of a topic name, the fields of its pattern); (None, {}) for a name no spec has. The
    first release's names are camera 0's (`canonical`)."""
    topic = canonical(topic)
    spec = _BY_NAME.get(topic)
    if spec is not None:
        return spec, {}
    for spec in _FAMILIES:
        m = spec.regex.match(topic)
        if m is not None:
            return spec, {k: int(v) if k == "camera" else v for k, v in m.groupdict().items()}
    return None, {}


def spec_of(topic: str) -> TopicSpec | None:
    return lookup(topic)[0]


@functools.lru_cache(maxsize=None)
def _spec_of_type(cls: type) -> TopicSpec | None:
    """The spec of a message type (its base classes' for a subclass)."""
    for base in cls.__mro__:
        spec = _BY_TYPE.get(base)
        if spec is not None:
            return spec
    return None


def topic_of(message) -> str | None:
    """The hub topic of a message a link delivers (None: not one the hub keeps)."""
    spec = _spec_of_type(type(message))
    return None if spec is None else spec.topic_of(message)


def camera_topic(camera: int, part: str) -> str:
    """`/camera/<camera>/<part>`, part one of image, flow, cells."""
    if part not in CAMERA_SPECS:
        raise ValueError(f"a camera topic is one of {', '.join(CAMERA_PARTS)}, got {part!r}")
    return CAMERA_SPECS[part].name(camera=camera)


def annotations_topic(camera: int) -> str:
    """`/camera/<camera>/annotations`: the flow of its frames as foxglove.ImageAnnotations (recorded
    and bridged, derived from the frame's flow; not a part of the frame the hub keeps)."""
    return SPEC_CAMERA_ANNOTATIONS.name(camera=camera)


def mavlink_topic(name: str) -> str:
    """`/mavlink/<MESSAGE_NAME>` (e.g. /mavlink/HIGHRES_IMU)."""
    return SPEC_MAVLINK.name(name=name)


def can_cells_topic(camera: int) -> str:
    """`/can/<camera>/cells`: the cell sets of a camera's FPGA as they crossed its CAN bus."""
    return SPEC_CAN_CELLS.name(camera=camera)


def parse_camera_topic(topic: str) -> tuple[int, str] | None:
    """(camera, part) of a camera topic (the first release's names count as camera 0), else None."""
    spec, fields = lookup(topic)
    part = _CAMERA_PART.get(spec)
    return None if part is None else (fields["camera"], part)


def parse_annotations_topic(topic: str) -> int | None:
    spec, fields = lookup(topic)
    return fields["camera"] if spec is SPEC_CAMERA_ANNOTATIONS else None


def parse_can_cells_topic(topic: str) -> int | None:
    spec, fields = lookup(topic)
    return fields["camera"] if spec is SPEC_CAN_CELLS else None


#: the serial records whose u32 t_us is unwrapped onto the session's time line (transports.sensor_time)
SENSOR_TIME_TOPICS = frozenset(s.pattern for s in SPECS if s.stamped is True)
#: schema of each JSON topic of one name (camera images: foxglove.RawImage or foxglove.CompressedImage by encoding)
TOPIC_SCHEMA = {s.pattern: s.schema for s in SPECS if s.regex is None and s.schema is not None}


def has_sensor_time(topic: str, message) -> bool:
    """Whether a hub message is stamped with its sensor time on the session's time line: the serial
    records, the camera frames by their META (a u64 that never wraps, but the sensor may reboot), and
    the simulator's truth of this release by the same time (an earlier release's truth has none)."""
    spec = lookup(topic)[0]
    stamped = False if spec is None else spec.stamped
    return stamped(message) if callable(stamped) else stamped


def channel_encoding(topic: str, schema_name: str | None) -> tuple[str, dict | None]:
    """(message encoding, channel metadata) of a recorded channel: JSON for a schema, the FLOW
    bytes (with their layout) for a camera's schemaless flow."""
    spec = lookup(topic)[0]
    if schema_name is None and spec is not None and spec.encoding != "json":
        return spec.encoding, spec.metadata
    return "json", None


def stream_spec(topic: str) -> StreamSpec:
    """How the hub keeps a topic (only its newest message, for a name no spec has)."""
    spec = lookup(topic)[0]
    return LATEST if spec is None else spec.storage


def export_of(topic: str) -> ExportSpec | None:
    """The table a topic (a canonical name) is exported as (None: its JSON text, or nothing)."""
    spec, fields = lookup(topic)
    if spec is None or spec.export is None:
        return None
    return spec.export(**fields) if callable(spec.export) else spec.export


#: the specs a replay plays back, in the order of their event kinds
REPLAYED = tuple(s for s in SPECS if s.replay is not None)


# ============================================================================ derived: recording a message

@dataclass(frozen=True, slots=True)
class Recorded:
    """One MCAP message to write: its topic, schema (None: schemaless), encoding, bytes,
    publish_time (ns, the sensor's time; 0 where the message has none), sequence and the channel's
    metadata."""

    topic: str
    schema: str | None
    encoding: str
    data: bytes
    publish_ns: int
    sequence: int
    metadata: dict | None = None


def is_recorded(topic: str) -> bool:
    """Whether the recorder keeps a hub topic (a camera frame comes under its image topic)."""
    spec = lookup(topic)[0]
    return spec is not None and spec.recorded


def to_record(message, wanted: Callable[[str, str | None], bool] | None = None) -> list[Recorded]:
    """What the recorder writes for a message the hub received: its spec's channel and those written
    with it (`TopicSpec.written_with`: a camera frame is four messages of its camera's topics, image,
    flow, cells and the flow's annotations; a truth with the vehicle's state its pose too), each if
    the message has it (`TopicSpec.writes`). `wanted(topic, schema)`, if given, is asked before a
    message is encoded (the Foxglove bridge encodes only what a client subscribed to)."""
    spec = _spec_of_type(type(message))
    if spec is None or not spec.recorded:
        return []                               # daemon status, acks: shown, not recorded
    out = []
    for s in (spec, *spec.written_with):
        if s.writes is not None and not s.writes(message):
            continue
        topic, schema_name = s.topic_of(message), s.schema_name(message)
        if wanted is None or wanted(topic, schema_name):
            out.append(Recorded(topic, schema_name, s.encoding, s.encode(message), s.publish_ns(message),
                                s.seq(message), s.metadata))
    return out
