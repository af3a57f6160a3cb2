"""The topics: every stream's name, its schema, how its messages are recorded and read back, and
how the hub keeps it. One source of truth used by the hub, the recorder, `info`, `recover`, replay
and export (and later the Foxglove bridge): a second camera or a new source adds topics, not code
paths.

Recorded topics (MCAP): `/serial/cells` (every camera's CELLS records, with their `camera`),
`/serial/estimate` (the ARM's fused body-frame estimate), `/serial/status`, `/camera/<i>/image`,
`/camera/<i>/flow`, `/camera/<i>/cells`, `/camera/<i>/annotations` (the flow as Foxglove image
annotations, `groundstation.annotations`) (i = 0, 1), `/sim/truth`, `/link/stats`,
`/recorder/events`, `/mavlink/<MESSAGE_NAME>` (the flight controller's messages, their pymavlink
fields; publish_time is the message's own time_usec or time_boot_ms), `/can/<i>/cells` (each cell
set of camera i's FPGA as it crossed the CAN bus: seq, the 13 dendrites, the gradient sums; the bus
carries no time, so publish_time is 0 as for the station's own topics). The station's own recomputation of the ARM stage from those records,
`/station/cells` (each camera's, both estimators) and `/station/estimate` (the two cameras fused),
is kept by the hub and never recorded (`groundstation.streams.arm`). Recordings of the first
release name the camera topics `/camera/image` ...: `canonical()` reads them as camera 0's. JSON channels carry a jsonschema; NaN (no estimate) is
written as null. log_time is the ground station's receive time (wall clock, ns), publish_time the
sensor time (t_us * 1000). The serial records' u32 t_us wraps every 71.6 minutes: their
publish_time is their unwrapped time (`transports.sensor_time`), which their JSON carries as
`t_us_unwrapped` beside the wire's `t_us`, with the sensor's boot (`epoch`).
"""

from __future__ import annotations

import base64
import functools
import json
import math
import re
import struct
from dataclasses import dataclass
from importlib import resources
from types import MappingProxyType
from typing import Callable, ClassVar

import numpy as np

from sensor_core.config import ESTIMATORS
from sensor_core.geometry import N_CELLS, N_VS
from transports import icd
from transports.codecs import (Cells, CellsFromCan, CellsRecord, ControlAck, DaemonStatus, EstimateRecord, Flow, Frame,
                               ImageJpeg, ImageRaw, StatusRecord, Translation)
from transports.links.mavlink_link import MavlinkMessage, mavlink_message_id, mavlink_schema
from transports.sensor_time import SensorTime, sensor_t_us

from .annotations import SCHEMA_NAME as ANNOTATIONS_SCHEMA, flow_annotations, foxglove_time

SERIAL_CELLS = "/serial/cells"
SERIAL_ESTIMATE = "/serial/estimate"
SERIAL_STATUS = "/serial/status"
LINK_STATS = "/link/stats"
SIM_TRUTH = "/sim/truth"
SIM_TF = "/sim/tf"                           # the vehicle's pose as foxglove.FrameTransforms, from the truth
RECORDER_EVENTS = "/recorder/events"         # drops and sync markers (ULog's idea)
MAVLINK_PREFIX = "/mavlink/"                 # the flight controller: /mavlink/<MESSAGE_NAME>, every message received
CAMERA_PARTS = ("image", "flow", "cells")    # a camera frame is recorded as these three topics
# seen by the hub, not recorded
DAEMON_STATUS = "/camera/daemon/status"
CONTROL_ACK = "/camera/daemon/ack"
STATION_CELLS = "/station/cells"            # the station's ARM stage on each camera's CELLS record
STATION_ESTIMATE = "/station/estimate"      # ... on the ARM's ESTIMATE: both estimators of the cameras fused
STATION_GYRO = "/station/gyro"              # the flight controller's gyro in the sensor's axes (streams.inertial)
STATION_TOPICS = (STATION_CELLS, STATION_ESTIMATE, STATION_GYRO)
FUSION_ESTIMATE = "/fusion/estimate"        # recorded: the visual estimate aligned against the gyro
#: the serial records whose u32 t_us is unwrapped onto the session's time line (transports.sensor_time)
SENSOR_TIME_TOPICS = frozenset((SERIAL_CELLS, SERIAL_STATUS, SERIAL_ESTIMATE))


def has_sensor_time(topic: str, message) -> bool:
    """Whether a hub message is stamped with its sensor time on the session's time line: the serial
    records, the camera frames by their META (a u64 that never wraps, but the sensor may reboot), and
    the simulator's truth of this release by the same time (an earlier release's truth has none)."""
    return topic in SENSOR_TIME_TOPICS or type(message) is Frame or \
        (type(message) is TruthSample and message.has_state)

_CAMERA_TOPIC = re.compile(r"^/camera/(\d+)/(image|flow|cells)$")
_ANNOTATIONS_TOPIC = re.compile(r"^/camera/(\d+)/annotations$")
_CAN_CELLS_TOPIC = re.compile(r"^/can/(\d+)/cells$")
#: the first release's names of camera 0's topics
LEGACY_TOPICS = {f"/camera/{part}": f"/camera/0/{part}" for part in CAMERA_PARTS}


def camera_topic(camera: int, part: str) -> str:
    """`/camera/<camera>/<part>`, part one of image, flow, cells."""
    if part not in CAMERA_PARTS:
        raise ValueError(f"a camera topic is one of {', '.join(CAMERA_PARTS)}, got {part!r}")
    return f"/camera/{camera}/{part}"


def parse_camera_topic(topic: str) -> tuple[int, str] | None:
    """(camera, part) of a camera topic (the first release's names count as camera 0), else None."""
    m = _CAMERA_TOPIC.match(canonical(topic))
    return (int(m.group(1)), m.group(2)) if m else None


def annotations_topic(camera: int) -> str:
    """`/camera/<camera>/annotations`: the flow of its frames as foxglove.ImageAnnotations (recorded
    and bridged, derived from the frame's flow; not a part of the frame the hub keeps)."""
    return f"/camera/{camera}/annotations"


def parse_annotations_topic(topic: str) -> int | None:
    m = _ANNOTATIONS_TOPIC.match(topic)
    return int(m.group(1)) if m else None


def mavlink_topic(name: str) -> str:
    """`/mavlink/<MESSAGE_NAME>` (e.g. /mavlink/HIGHRES_IMU)."""
    return MAVLINK_PREFIX + name


def can_cells_topic(camera: int) -> str:
    """`/can/<camera>/cells`: the cell sets of a camera's FPGA as they crossed its CAN bus."""
    return f"/can/{camera}/cells"


def parse_can_cells_topic(topic: str) -> int | None:
    m = _CAN_CELLS_TOPIC.match(topic)
    return int(m.group(1)) if m else None


def canonical(topic: str) -> str:
    """The topic's name in this release (a first-release name becomes camera 0's)."""
    return LEGACY_TOPICS.get(topic, topic)


_NAN3 = (math.nan,) * 3


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The simulator's truth for one frame: what `/sim/truth` records. axis_deg and rate_dps are camera
    0's (the body's) equatorial rotation; the rest is the vehicle's state (docs/conventions.md
    section 14): position and velocity in NED (m, m/s), the attitude as a quaternion (w, x, y, z,
    body FRD -> NED), the body rates (p, q, r) in rad/s, and the median depth each camera saw (m, inf
    at infinity). t_us: the frame's sensor time (0 where unknown). Recordings of earlier releases
    carry only seq, axis and rate: the rest is NaN."""

    seq: int
    axis_deg: float
    rate_dps: float
    t_us: int = 0
    position_ned: tuple[float, float, float] = _NAN3
    velocity_ned: tuple[float, float, float] = _NAN3
    quaternion: tuple[float, float, float, float] = (math.nan,) * 4
    body_rates_frd: tuple[float, float, float] = _NAN3
    median_depth_m: tuple[float, ...] = ()
    sensor_time: SensorTime | None = None
    #: the truth's frame time is the sensor's META time (a u64 that the sensor's reboot resets), on a
    #: clock of its own (transports.sensor_time): its place on the session's line is the frames'
    sensor_clock: ClassVar[str] = "truth"
    t_modulus: ClassVar[int] = 2 ** 64

    @property
    def has_state(self) -> bool:
        """A truth with the vehicle's state (this release's), not only the axis and rate."""
        return all(math.isfinite(v) for v in (*self.position_ned, *self.quaternion))

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.velocity_ned)

    @property
    def v_over_d(self) -> float:
        """Camera 0's translation speed over its median depth, rad/s (0 at infinity, NaN unknown)."""
        if not self.median_depth_m:
            return math.nan
        depth = self.median_depth_m[0]
        return 0.0 if depth == math.inf else self.speed_mps / depth if depth > 0 else math.nan

    def velocity_body(self) -> tuple[float, float, float]:
        """The velocity in body (FRD) components, m/s (NaN unknown)."""
        w, x, y, z = self.quaternion
        if not all(math.isfinite(c) for c in (w, x, y, z)):
            return _NAN3
        c = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        return tuple(float(v) for v in c.T @ np.asarray(self.velocity_ned))

    def translation_text(self) -> str:
        """The translation for people: speed, its body components (forward, right, up) and camera 0's
        v/D; "" for a truth without a state (an earlier release's recording)."""
        if not all(math.isfinite(v) for v in (*self.velocity_ned, *self.quaternion)):
            return ""
        speed = self.speed_mps
        if speed < 1e-6:
            return "truth: no translation"
        forward, right, down = self.velocity_body()
        v_d = self.v_over_d
        ratio = f"  v/D {v_d:.2f} rad/s" if math.isfinite(v_d) and v_d > 0 else ""
        def signed(v: float) -> str:
            return f"{v:+.2f}".replace("-0.00", "+0.00")
        return f"truth: {speed:.2f} m/s  fwd {signed(forward)} right {signed(right)} up {signed(-down)}{ratio}"


@dataclass(frozen=True, slots=True)
class StationEstimates:
    """Both rotation estimators recomputed by the station from one serial record (`record`): a
    camera's CELLS record (`/station/cells`, `camera` its camera) or the ARM's fused ESTIMATE
    (`/station/estimate`, `camera` -1). `paper`: the VS zero-crossing estimate (an `Estimate`, or a
    `FusedEstimate` for the fused), `gradient`: the estimate of the gradient sums (a
    `GradientEstimate`, `egomotion.NO_ESTIMATE` without sums); both have axis_deg, rate_dps and
    flags. `primary`: the estimator whose estimate the record carries ("paper" or "gradient", see
    `groundstation.streams.arm`); `sums`: whether the record (for the fused: any camera's) had the
    ten gradient sums."""

    seq: int
    camera: int
    primary: str
    paper: object
    gradient: object
    sums: bool
    record: object

    def estimate(self, name: str):
        """The estimate of the estimator `name` ("paper" or "gradient")."""
        return self.gradient if name == "gradient" else self.paper

    @property
    def other(self) -> str:
        """The estimator the record does not carry."""
        return "paper" if self.primary == "gradient" else "gradient"


@dataclass(frozen=True, slots=True)
class GyroSample:
    """A flight controller's gyro sample in the sensor's axes (`streams.inertial`, /station/gyro)."""

    t_rx: float
    vector: tuple[float, float, float]  # project rotation vector, camera-0 axes, °/s
    axis_deg: float
    rate_dps: float


@dataclass(frozen=True, slots=True)
class FusionEstimate:
    """The visual estimate aligned against the flight controller's gyro (`streams.inertial`,
    /fusion/estimate): its equatorial rotation through the 2 x 2 alignment A learnt online
    (`sensor_core.inertial.AlignmentCalibrator`); NaN where there is no estimate."""

    seq: int
    t_us: int                           # the visual estimate's sensor time on the session's time line
    axis_deg: float                     # the visual axis through the alignment against the gyro
    rate_dps: float                     # the visual rate through it
    visual_rate_dps: float
    gain: float                         # the alignment's scale of a rate about the visual axis
    gyro_rate_on_axis_dps: float
    gyro_axis_deg: float
    delay_ms: float                     # of the visual estimate behind the gyro (nan before a measurement)
    updates: int                        # samples the alignment has learnt from
    visual_axis_deg: float = math.nan
    axis_offset_deg: float = 0.0        # the angle the alignment turns an axis by
    residual_dps: float = math.nan      # RMS of the gyro minus the aligned visual rotation over its memory
    alignment: tuple = (1.0, 0.0, 0.0, 1.0)     # A: a_xx, a_xy, a_yx, a_yy (aligned = A · visual)


def frame_camera(frame: Frame) -> int:
    return frame.meta.camera if frame.meta is not None else 0


def topic_of(message) -> str | None:
    """The hub topic of a message a link delivers (None: not one the hub keeps)."""
    if isinstance(message, CellsRecord):
        return SERIAL_CELLS
    if isinstance(message, Frame):
        return camera_topic(frame_camera(message), "image")
    if isinstance(message, EstimateRecord):
        return SERIAL_ESTIMATE
    if isinstance(message, StatusRecord):
        return SERIAL_STATUS
    if isinstance(message, TruthSample):
        return SIM_TRUTH
    if isinstance(message, CellsFromCan):
        return can_cells_topic(message.camera)
    if isinstance(message, DaemonStatus):
        return DAEMON_STATUS
    if isinstance(message, ControlAck):
        return CONTROL_ACK
    if isinstance(message, MavlinkMessage):
        return mavlink_topic(message.name)
    return None


NUMBER_OR_NULL = {"type": ["number", "null"]}
#: the sensor time on the session's time line, beside the wire's u32 t_us (transports.sensor_time)
_UNWRAPPED = {"t_us_unwrapped": {"type": "integer", "description": "t_us unwrapped: the sensor's time in us on the "
                                 "session's time line, monotone across the u32 wrap (every 71.6 min) and across "
                                 "reboots of the sensor; publish_time is this x 1000"},
              "epoch": {"type": "integer", "description": "the sensor's boot this record belongs to: 0 for the first "
                        "boot the station heard, one more after each reboot (a jump of t_us backwards)"}}
_ARRAY = lambda n: {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}   # noqa: E731

SCHEMAS: dict[str, dict] = {
    "vs.SerialCells": {
        "type": "object", "title": "vs.SerialCells",
        "properties": {"seq": {"type": "integer"}, "t_us": {"type": "integer"}, "camera": {"type": "integer"},
                       "flags": {"type": "integer"}, "dendrites": _ARRAY(icd.N_DENDRITES),
                       "axon": _ARRAY(icd.N_AXON), "axis_deg": NUMBER_OR_NULL, "rate_dps": NUMBER_OR_NULL,
                       "extra": {"type": "array", "items": {"type": "number"}}, **_UNWRAPPED},
        "required": ["seq", "t_us", "camera", "flags", "dendrites", "axon", "axis_deg", "rate_dps"]},
    "vs.SerialEstimate": {
        "type": "object", "title": "vs.SerialEstimate",
        "description": "the ARM's fused body-frame estimate: axis azimuth in (-90, 90] deg of body X, signed "
                       "rate by the right-hand rule; cameras: bit i set if camera i contributed",
        "properties": {"seq": {"type": "integer"}, "t_us": {"type": "integer"}, "flags": {"type": "integer"},
                       "cameras": {"type": "integer"}, "n_cameras": {"type": "integer"},
                       "axis_deg": NUMBER_OR_NULL, "rate_dps": NUMBER_OR_NULL, **_UNWRAPPED},
        "required": ["seq", "t_us", "flags", "cameras", "n_cameras", "axis_deg", "rate_dps"]},
    "vs.SerialStatus": {
        "type": "object", "title": "vs.SerialStatus",
        "properties": {**{k: {"type": "number"} for k in ("seq", "t_us", "camera", "gain", "exposure_us", "mean_pixel",
                                                          "can_errors", "uptime_s")}, **_UNWRAPPED},
        "required": ["seq", "t_us", "gain", "exposure_us", "mean_pixel", "can_errors", "uptime_s"]},
    "vs.CameraCells": {
        "type": "object", "title": "vs.CameraCells",
        "properties": {"frame_id": {"type": "integer"}, "seq": {"type": "integer"}, "t_us": {"type": "integer"},
                       "camera": {"type": "integer"}, "dendrites": _ARRAY(icd.N_DENDRITES), "axon": _ARRAY(icd.N_AXON),
                       "axis_deg": NUMBER_OR_NULL, "rate_dps": NUMBER_OR_NULL,
                       "v_over_d": {"type": "array", "items": NUMBER_OR_NULL, "minItems": 3, "maxItems": 3,
                                    "description": "the sensor's translation over depth, v/D (camera frame: X "
                                                   "forward, Y right, Z up), rad/s, from the gradient estimator's "
                                                   "joint fit (docs/icd.md section 9.7); null: not known"},
                       **_UNWRAPPED},
        "required": ["frame_id", "seq", "t_us", "dendrites", "axon", "axis_deg", "rate_dps"]},
    "vs.CanCells": {
        "type": "object", "title": "vs.CanCells",
        "description": "one cell set of a camera's FPGA as it crossed the CAN bus (docs/icd.md sections 5 and 9): the "
                       "frame's seq, the 13 dendrites in cell units (Q10.7 raw / 128, exact), and the ten "
                       "gradient sums of ICD v2 (null when the set came without them)",
        "properties": {"seq": {"type": "integer"}, "camera": {"type": "integer"},
                       "dendrites": _ARRAY(icd.N_DENDRITES),
                       "sums": {"type": ["array", "null"], "items": {"type": "number"}, "minItems": icd.N_SUMS_WITHOUT_NOISE,
                                "maxItems": icd.N_SUMS}},
        "required": ["seq", "camera", "dendrites", "sums"]},
    "vs.LinkStats": {"type": "object", "title": "vs.LinkStats", "properties": {"links": {"type": "object"}},
                     "required": ["links"]},
    "vs.SimTruth": {"type": "object", "title": "vs.SimTruth",
                    "description": "the simulator's truth of one frame: camera 0's equatorial rotation (axis "
                                   "azimuth deg, signed rate deg/s) and the vehicle's state: position (m) and "
                                   "velocity (m/s) in NED, attitude quaternion [w, x, y, z] body FRD -> NED, body "
                                   "rates [p, q, r] rad/s FRD, each camera's median depth (m, null at infinity), "
                                   "the frame's sensor time t_us",
                    "properties": {"seq": {"type": "integer"}, "axis_deg": NUMBER_OR_NULL,
                                   "rate_dps": {"type": "number"}, "t_us": {"type": "integer"},
                                   "position_ned": _ARRAY(3), "velocity_ned": _ARRAY(3), "quaternion": _ARRAY(4),
                                   "body_rates_frd": _ARRAY(3),
                                   "median_depth_m": {"type": "array", "items": NUMBER_OR_NULL}},
                    "required": ["axis_deg", "rate_dps"]},
    "vs.FusionEstimate": {
        "type": "object", "title": "vs.FusionEstimate",
        "description": "the visual axis and rate (deg, deg/s, camera 0 or body) through a 2 x 2 alignment learnt "
                       "online against the flight controller's gyro (alignment: a_xx, a_xy, a_yx, a_yy; gain: its "
                       "scale about the visual axis; axis_offset_deg: the angle it turns an axis by; residual_dps: "
                       "the RMS of the gyro minus the aligned estimate over its memory); the visual estimate as it "
                       "came; the gyro's rate on the visual axis and its own axis; the delay of the visual estimate "
                       "behind the gyro (ms)",
        "properties": {"seq": {"type": "integer"}, "t_us": {"type": "integer"}, "axis_deg": NUMBER_OR_NULL,
                       "rate_dps": NUMBER_OR_NULL, "visual_axis_deg": NUMBER_OR_NULL,
                       "visual_rate_dps": NUMBER_OR_NULL, "gain": {"type": "number"},
                       "axis_offset_deg": {"type": "number"}, "residual_dps": NUMBER_OR_NULL,
                       "alignment": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
                       "gyro_rate_on_axis_dps": NUMBER_OR_NULL, "gyro_axis_deg": NUMBER_OR_NULL,
                       "delay_ms": NUMBER_OR_NULL, "updates": {"type": "integer"}},
        "required": ["seq", "t_us", "axis_deg", "rate_dps", "gain"]},
    "vs.RecorderEvent": {"type": "object", "title": "vs.RecorderEvent",
                         "description": "dropped: the recorder's drops so far; sensor_clock_wrap / sensor_reboot: "
                                        "the first record after the sensor's u32 t_us wrapped or after the sensor "
                                        "rebooted, of which clock (a camera's CELLS, 'status <camera>', 'estimate', "
                                        "'frames <camera>'), its boot (epoch), its wire and unwrapped t_us and seq",
                         "properties": {"event": {"type": "string"}, "dropped": {"type": "integer"},
                                        "clock": {"type": "string"}, "epoch": {"type": "integer"},
                                        "t_us": {"type": "integer"}, "t_us_unwrapped": {"type": "integer"},
                                        "seq": {"type": "integer"}},
                         "required": ["event"]},
}

#: Foxglove's well-known schemas (resources/foxglove/README.md)
FOXGLOVE_SCHEMAS = ("foxglove.RawImage", "foxglove.CompressedImage", "foxglove.ImageAnnotations",
                    "foxglove.FrameTransforms")
for _name in FOXGLOVE_SCHEMAS:
    SCHEMAS[_name] = json.loads(resources.files("resources").joinpath(
        f"foxglove/{_name.split('.', 1)[1]}.json").read_text())

#: schema of each JSON topic (camera images: foxglove.RawImage or foxglove.CompressedImage by encoding)
TOPIC_SCHEMA = {SERIAL_CELLS: "vs.SerialCells", SERIAL_ESTIMATE: "vs.SerialEstimate", SERIAL_STATUS: "vs.SerialStatus",
                LINK_STATS: "vs.LinkStats", SIM_TRUTH: "vs.SimTruth", SIM_TF: "foxglove.FrameTransforms",
                RECORDER_EVENTS: "vs.RecorderEvent", FUSION_ESTIMATE: "vs.FusionEstimate"}


def topic_schema(topic: str) -> str | None:
    """The schema name of a JSON topic with a fixed schema (camera cells and MAVLink messages included)."""
    camera = parse_camera_topic(topic)
    if camera is not None:
        return "vs.CameraCells" if camera[1] == "cells" else None
    if topic.startswith(MAVLINK_PREFIX):
        return "mavlink." + topic[len(MAVLINK_PREFIX):]
    if parse_can_cells_topic(topic) is not None:
        return "vs.CanCells"
    return TOPIC_SCHEMA.get(topic)


def schema(name: str) -> dict:
    """The JSON schema of a schema name: the project's, or a MAVLink message's from the dialect."""
    if name.startswith("mavlink."):
        return mavlink_schema(name[len("mavlink."):])
    return SCHEMAS[name]


@functools.lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """The schema's JSON as written into a recording and advertised to Foxglove clients."""
    return json.dumps(schema(name)).encode()


def channel_encoding(topic: str, schema_name: str | None) -> tuple[str, dict | None]:
    """(message encoding, channel metadata) of a recorded channel: JSON for a schema, the FLOW
    bytes (with their layout) for a camera's schemaless flow."""
    if schema_name is None and parse_camera_topic(topic) is not None:
        return FLOW_ENCODING, {"layout": FLOW_LAYOUT}
    return "json", None


def _json_value(value):
    """A MAVLink field as JSON: non-finite floats as null, byte strings as lists of numbers."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    return value


def encode_mavlink(message: MavlinkMessage) -> bytes:
    return dumps({k: _json_value(v) for k, v in message.fields.items()})


def decode_mavlink(topic: str, data: bytes, sequence: int = 0) -> MavlinkMessage:
    """A recorded /mavlink/<NAME> message back as the link delivered it (its sender's ids are not
    recorded: 0). ValueError for a topic or payload that is not one."""
    if not topic.startswith(MAVLINK_PREFIX):
        raise ValueError(f"not a MAVLink topic: {topic!r}")
    name = topic[len(MAVLINK_PREFIX):]
    fields = json.loads(data)
    if not isinstance(fields, dict):
        raise ValueError(f"{topic}: not a JSON object")
    return MavlinkMessage(name, mavlink_message_id(name), MappingProxyType(fields), 0, 0, sequence % 256)

FLOW_ENCODING = "vscd.flow"                  # the FLOW section's bytes exactly as received
FLOW_LAYOUT = ("stride u8, 3 pad bytes, scale f32, h u16, w u16, then i16[2][h][w] little-endian "
               "(component 0 rightward, 1 downward), value = raw * scale; sample (i, j) is pixel "
               "(i*stride, j*stride)  (docs/icd.md, FLOW section, id 4)")
_FLOW_HEAD = struct.Struct("<B3xfHH")


def _num(x: float):
    return None if x is None or not math.isfinite(x) else float(x)


def _nan(x) -> float:
    return math.nan if x is None else float(x)


def dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _with_time(d: dict, r) -> dict:
    """A serial record's JSON with its place on the session's time line, when it has one."""
    st = r.sensor_time
    if st is not None:
        d["t_us_unwrapped"], d["epoch"] = int(st.t_us), int(st.epoch)
    return d


def _time_of(d: dict) -> SensorTime | None:
    """The stamp a recorded serial record carries (None: a file of an earlier release; the reader
    stamps it, `transports.sensor_time`). The recording keeps no unwrapped seq: seq is the wire's."""
    if "t_us_unwrapped" not in d:
        return None
    return SensorTime(int(d["t_us_unwrapped"]), int(d["seq"]), int(d.get("epoch", 0)))


def encode_serial_cells(r: CellsRecord) -> bytes:
    d = {"seq": r.seq, "t_us": r.t_us, "camera": r.camera, "flags": r.flags,
         "dendrites": [float(v) for v in r.dendrites], "axon": [float(v) for v in r.axon],
         "axis_deg": _num(r.axis_deg), "rate_dps": _num(r.rate_dps)}
    if r.extra:
        d["extra"] = [float(v) for v in r.extra]
    return dumps(_with_time(d, r))


def decode_serial_cells(data: bytes) -> CellsRecord:
    d = json.loads(data)
    return CellsRecord(d["seq"], d["t_us"], d["camera"], d["flags"], tuple(d["dendrites"]), tuple(d["axon"]),
                       _nan(d["axis_deg"]), _nan(d["rate_dps"]), tuple(d.get("extra", ())), _time_of(d))


def encode_serial_estimate(r: EstimateRecord) -> bytes:
    return dumps(_with_time({"seq": r.seq, "t_us": r.t_us, "flags": r.flags, "cameras": r.cameras,
                             "n_cameras": r.n_cameras, "axis_deg": _num(r.axis_deg), "rate_dps": _num(r.rate_dps)}, r))


def decode_serial_estimate(data: bytes) -> EstimateRecord:
    d = json.loads(data)
    return EstimateRecord(int(d["seq"]), int(d["t_us"]), int(d["flags"]), int(d["cameras"]), int(d["n_cameras"]),
                          _nan(d["axis_deg"]), _nan(d["rate_dps"]), _time_of(d))


def encode_serial_status(r: StatusRecord) -> bytes:
    return dumps(_with_time({"seq": r.seq, "t_us": r.t_us, "camera": r.camera, "gain": r.gain,
                             "exposure_us": r.exposure_us, "mean_pixel": r.mean_pixel, "can_errors": r.can_errors,
                             "uptime_s": r.uptime_s}, r))


def _numbers(values) -> list:
    return [_num(v) for v in values]


def encode_truth(t: TruthSample) -> bytes:
    d = {"seq": t.seq, "axis_deg": _num(t.axis_deg), "rate_dps": t.rate_dps}
    if t.has_state:
        d.update({"t_us": int(t.t_us), "position_ned": _numbers(t.position_ned), "velocity_ned": _numbers(t.velocity_ned),
                  "quaternion": _numbers(t.quaternion), "body_rates_frd": _numbers(t.body_rates_frd),
                  "median_depth_m": _numbers(t.median_depth_m)})
    return dumps(d)


#: Foxglove's 3-D panel draws with z up: "map" is (north, west, up), and the NED frame sits in it
#: turned 180 deg about north (x), so a vehicle flying north at 1.5 m height is drawn 1.5 m above the
#: grid. Each camera's frame is the optical frame Foxglove's images use (x right, y down, z along the
#: optical axis): camera 0 looks forward, camera 1 backward (docs/conventions.md section 9).
TF_MAP, TF_WORLD, TF_BODY = "map", "ned", "body"
_MAP_FROM_NED = {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}
_BODY_FROM_CAMERA = ({"x": 0.5, "y": 0.5, "z": 0.5, "w": 0.5}, {"x": -0.5, "y": 0.5, "z": -0.5, "w": 0.5})
#: the pose is sent every TF_EVERY frames (50 Hz at 350 frames/s): Foxglove interpolates between
TF_EVERY = 7


def encode_tf(t: TruthSample, publish_ns: int, cameras: int) -> bytes:
    """The vehicle's pose of a truth sample as foxglove.FrameTransforms: map -> ned, ned -> body (the
    position and attitude), body -> camera<i>."""
    sec, nsec = foxglove_time(publish_ns)
    stamp = {"sec": sec, "nsec": nsec}
    w, x, y, z = t.quaternion
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    px, py, pz = t.position_ned
    transforms = [{"timestamp": stamp, "parent_frame_id": TF_MAP, "child_frame_id": TF_WORLD, "translation": zero,
                   "rotation": _MAP_FROM_NED},
                  {"timestamp": stamp, "parent_frame_id": TF_WORLD, "child_frame_id": TF_BODY,
                   "translation": {"x": px, "y": py, "z": pz}, "rotation": {"x": x, "y": y, "z": z, "w": w}}]
    transforms += [{"timestamp": stamp, "parent_frame_id": TF_BODY, "child_frame_id": image_frame_id(i),
                    "translation": zero, "rotation": _BODY_FROM_CAMERA[i]} for i in range(cameras)]
    return dumps({"transforms": transforms})


def encode_camera_cells(frame: Frame) -> bytes | None:
    if frame.cells is None:
        return None
    c: Cells = frame.cells
    seq = frame.meta.seq if frame.meta else 0
    t_us = frame.meta.t_us if frame.meta else 0
    d = {"frame_id": frame.frame_id, "seq": seq, "t_us": t_us, "camera": frame_camera(frame),
         "dendrites": [float(v) for v in c.dendrites], "axon": [float(v) for v in c.axon],
         "axis_deg": _num(c.axis_deg), "rate_dps": _num(c.rate_dps)}
    if frame.translation is not None:
        d["v_over_d"] = [_num(v) for v in frame.translation.v_over_d]
    return dumps(_with_time(d, frame))


def encode_can_cells(m: CellsFromCan) -> bytes:
    return dumps({"seq": m.seq, "camera": m.camera, "dendrites": [float(v) for v in m.dendrites],
                  "sums": None if m.sums is None else [float(v) for v in m.sums]})


def decode_can_cells(data: bytes, t_rx: float = math.nan) -> CellsFromCan:
    """A /can/<i>/cells message (`received_at` = t_rx: the recording's receive time on the caller's clock)."""
    d = json.loads(data)
    dendrites = tuple(float(v) for v in d["dendrites"])
    sums = d.get("sums")
    if len(dendrites) != icd.N_DENDRITES or (sums is not None and len(sums) not in icd.SUM_COUNTS):
        raise ValueError("CAN cells of the wrong length")
    return CellsFromCan(int(d["camera"]), int(d["seq"]), dendrites, t_rx,
                        None if sums is None else tuple(float(v) for v in sums))


def v_over_d_text(v_over_d) -> str:
    """The sensor's v/D for people (camera 0's frame: forward, right, up); "" where it is not known."""
    if v_over_d is None or not all(math.isfinite(v) for v in v_over_d):
        return ""
    x, y, z = (float(v) for v in v_over_d)

    def signed(v: float) -> str:
        return f"{v:+.2f}".replace("-0.00", "+0.00")
    return f"sensor: v/D {math.sqrt(x * x + y * y + z * z):.2f} rad/s  fwd {signed(x)} right {signed(y)} up {signed(z)}"


def image_frame_id(camera: int) -> str:
    """The coordinate frame of a camera's images (Foxglove's `frame_id`)."""
    return f"camera{camera}"


def image_schema_of(image) -> str | None:
    """The Foxglove schema a camera image is recorded with (None: a frame without an image)."""
    if isinstance(image, ImageRaw):
        return "foxglove.RawImage"
    if isinstance(image, ImageJpeg):
        return "foxglove.CompressedImage"
    return None


def encode_image(frame: Frame, publish_ns: int) -> tuple[str, bytes] | None:
    """(schema name, JSON) of the frame's image as a Foxglove well-known schema."""
    sec, nsec = foxglove_time(publish_ns)
    stamp = {"sec": sec, "nsec": nsec}
    frame_id = image_frame_id(frame_camera(frame))
    if isinstance(frame.image, ImageRaw):
        img = frame.image
        return "foxglove.RawImage", dumps({"timestamp": stamp, "frame_id": frame_id, "width": img.width,
                                           "height": img.height, "encoding": "mono8", "step": img.width,
                                           "data": base64.b64encode(img.pixels.tobytes()).decode()})
    if isinstance(frame.image, ImageJpeg):
        return "foxglove.CompressedImage", dumps({"timestamp": stamp, "frame_id": frame_id, "format": "jpeg",
                                                  "data": base64.b64encode(frame.image.data).decode()})
    return None


def encode_flow(flow: Flow) -> bytes:
    """The FLOW section data as on the wire (re-encoded bit for bit from the decoded values)."""
    return _FLOW_HEAD.pack(flow.stride, flow.scale, flow.h, flow.w) + flow.raw().astype("<i2").tobytes()


def decode_flow(data: bytes):
    """(stride, scale, values float32 (2, h, w)) from a /camera/flow message."""
    stride, scale, h, w = _FLOW_HEAD.unpack_from(data)
    raw = np.frombuffer(data, "<i2", count=2 * h * w, offset=_FLOW_HEAD.size).reshape(2, h, w)
    return stride, scale, raw.astype(np.float32) * np.float32(scale)


def decode_serial_status(data: bytes) -> StatusRecord:
    d = json.loads(data)
    return StatusRecord(int(d["seq"]), int(d["t_us"]), float(d["gain"]), int(d["exposure_us"]),
                        int(d["mean_pixel"]), int(d["can_errors"]), int(d["uptime_s"]), int(d.get("camera", 0)),
                        _time_of(d))


def decode_truth(data: bytes) -> TruthSample:
    """A /sim/truth message (of any release: the state is NaN where the file has none)."""
    d = json.loads(data)
    sample = TruthSample(int(d.get("seq") or 0), _nan(d["axis_deg"]), _nan(d["rate_dps"]))
    if "position_ned" not in d:
        return sample

    def vector(key: str, n: int) -> tuple:
        values = tuple(_nan(v) for v in d.get(key) or ())
        if len(values) != n:
            raise ValueError(f"/sim/truth: {key} has {len(values)} values, not {n}")
        return values

    return TruthSample(sample.seq, sample.axis_deg, sample.rate_dps, int(d.get("t_us") or 0), vector("position_ned", 3),
                       vector("velocity_ned", 3), vector("quaternion", 4), vector("body_rates_frd", 3),
                       tuple(math.inf if v is None else float(v) for v in d.get("median_depth_m") or ()))


def decode_camera_cells(data: bytes) -> tuple[int, int, int, Cells, SensorTime | None, Translation | None]:
    """(frame_id, seq, t_us, Cells, the frame's stamp or None, its Translation or None) of a
    /camera/<i>/cells message (the camera is in the topic)."""
    d = json.loads(data)
    dendrites, axon = tuple(float(v) for v in d["dendrites"]), tuple(float(v) for v in d["axon"])
    if len(dendrites) != icd.N_DENDRITES or len(axon) != icd.N_AXON:
        raise ValueError("camera cells of the wrong length")
    v_over_d = d.get("v_over_d")
    if v_over_d is not None and len(v_over_d) != 3:
        raise ValueError("v_over_d of the wrong length")
    return (int(d["frame_id"]), int(d["seq"]), int(d["t_us"]),
            Cells(dendrites, axon, _nan(d["axis_deg"]), _nan(d["rate_dps"])), _time_of(d),
            None if v_over_d is None else Translation(tuple(_nan(v) for v in v_over_d)))


def decode_image(data: bytes, schema: str = "") -> ImageRaw | ImageJpeg:
    """A /camera/image message (foxglove.RawImage mono8 or foxglove.CompressedImage jpeg)."""
    d = json.loads(data)
    pixels = base64.b64decode(d["data"], validate=True)
    if schema == "foxglove.CompressedImage" or "format" in d:
        return ImageJpeg(pixels)
    if d["encoding"] != "mono8":
        raise ValueError(f"unsupported image encoding {d['encoding']!r}")
    width, height, step = int(d["width"]), int(d["height"]), int(d["step"])
    if width <= 0 or height <= 0 or step < width or len(pixels) < step * height:
        raise ValueError("image data shorter than width x height")
    a = np.frombuffer(pixels, np.uint8, count=step * height).reshape(height, step)
    if step != width:
        a = np.ascontiguousarray(a[:, :width])
        a.setflags(write=False)
    return ImageRaw(width, height, a)


def decode_flow_message(data: bytes) -> Flow:
    stride, scale, values = decode_flow(data)     # raises ValueError / struct.error when short
    values.setflags(write=False)
    return Flow(int(stride), float(scale), values.shape[1], values.shape[2], values)


# ============================================================================ recording a message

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
    if topic in (SERIAL_CELLS, SERIAL_ESTIMATE, SERIAL_STATUS, SIM_TRUTH, FUSION_ESTIMATE) or \
            topic.startswith(MAVLINK_PREFIX) or parse_can_cells_topic(topic) is not None:
        return True
    camera = parse_camera_topic(topic)
    return camera is not None and camera[1] == "image"


def to_record(message, wanted: Callable[[str, str | None], bool] | None = None) -> list[Recorded]:
    """What the recorder writes for a message the hub received: a camera frame is four messages of
    its camera's topics (image, flow, cells and the flow's annotations), sharing publish_time and
    sequence (frame_id). Of a frame that arrived incomplete (UDP v2) it writes what is whole: the
    cells, the flow if it came (no annotations: they draw on an image). `wanted(topic, schema)`, if
    given, is asked before a message is encoded (the Foxglove bridge encodes only what a client
    subscribed to)."""
    def want(topic: str, schema: str | None) -> bool:
        return wanted is None or wanted(topic, schema)

    if isinstance(message, Frame):
        return _frame_records(message, want)
    if isinstance(message, TruthSample):
        return _truth_records(message, want)
    record = _RECORDS.get(type(message))
    if record is None:
        return []                               # daemon status, acks: shown, not recorded
    topic, schema, encode, publish_ns, seq = record(message)
    return [Recorded(topic, schema, "json", encode(message), publish_ns, seq)] if want(topic, schema) else []


def _frame_records(message: Frame, want) -> list[Recorded]:
    camera, out = frame_camera(message), []
    publish = sensor_t_us(message) * 1000           # META's time on the session's line (0 without META)
    # an image that arrived incomplete (UDP v2) is shown, never recorded: a recording's images are whole
    partial = isinstance(message.image, ImageRaw) and message.image.missing_rows is not None
    image_schema = None if partial else image_schema_of(message.image)
    topic = camera_topic(camera, "image")
    if image_schema is not None and want(topic, image_schema):
        out.append(Recorded(topic, image_schema, "json", encode_image(message, publish)[1], publish, message.frame_id))
    if message.flow is not None:
        topic = camera_topic(camera, "flow")
        if want(topic, None):
            out.append(Recorded(topic, None, FLOW_ENCODING, encode_flow(message.flow), publish, message.frame_id,
                                {"layout": FLOW_LAYOUT}))
        topic = annotations_topic(camera)
        if image_schema is not None and want(topic, ANNOTATIONS_SCHEMA):
            out.append(Recorded(topic, ANNOTATIONS_SCHEMA, "json",
                                flow_annotations(message.flow.values, message.flow.stride, publish), publish,
                                message.frame_id))
    topic = camera_topic(camera, "cells")
    if message.cells is not None and want(topic, "vs.CameraCells"):
        out.append(Recorded(topic, "vs.CameraCells", "json", encode_camera_cells(message), publish, message.frame_id))
    return out


def _truth_records(t: TruthSample, want) -> list[Recorded]:
    """/sim/truth, and with the vehicle's state every TF_EVERY frames its pose on /sim/tf. Both are
    stamped with the frame's sensor time on the session's time line, as its image (0 for a truth
    without one: an earlier release's)."""
    publish = sensor_t_us(t) * 1000 if t.has_state else 0
    out = [Recorded(SIM_TRUTH, "vs.SimTruth", "json", encode_truth(t), publish, t.seq)] \
        if want(SIM_TRUTH, "vs.SimTruth") else []
    if t.seq % TF_EVERY == 0 and t.has_state and want(SIM_TF, "foxglove.FrameTransforms"):
        out.append(Recorded(SIM_TF, "foxglove.FrameTransforms", "json",
                            encode_tf(t, publish, max(1, len(t.median_depth_m))), publish, t.seq))
    return out


def _encode_fusion(m: FusionEstimate) -> bytes:
    return dumps({"seq": m.seq, "t_us": m.t_us, "axis_deg": _num(m.axis_deg), "rate_dps": _num(m.rate_dps),
                  "visual_axis_deg": _num(m.visual_axis_deg), "visual_rate_dps": _num(m.visual_rate_dps),
                  "gain": float(m.gain), "axis_offset_deg": float(m.axis_offset_deg),
                  "residual_dps": _num(m.residual_dps), "alignment": [float(a) for a in m.alignment],
                  "gyro_rate_on_axis_dps": _num(m.gyro_rate_on_axis_dps), "gyro_axis_deg": _num(m.gyro_axis_deg),
                  "delay_ms": _num(m.delay_ms), "updates": int(m.updates)})


#: type -> (message -> (topic, schema, encoder, publish_time ns, sequence)) of the single-message types
_RECORDS = {
    # the serial records' publish_time: their sensor time on the session's time line (unwrapped)
    CellsRecord: lambda m: (SERIAL_CELLS, "vs.SerialCells", encode_serial_cells, sensor_t_us(m) * 1000, m.seq),
    EstimateRecord: lambda m: (SERIAL_ESTIMATE, "vs.SerialEstimate", encode_serial_estimate, sensor_t_us(m) * 1000,
                               m.seq),
    StatusRecord: lambda m: (SERIAL_STATUS, "vs.SerialStatus", encode_serial_status, sensor_t_us(m) * 1000, m.seq),
    MavlinkMessage: lambda m: (mavlink_topic(m.name), f"mavlink.{m.name}", encode_mavlink, m.time_ns, m.seq),
    FusionEstimate: lambda m: (FUSION_ESTIMATE, "vs.FusionEstimate", _encode_fusion, m.t_us * 1000, m.seq),
    CellsFromCan: lambda m: (can_cells_topic(m.camera), "vs.CanCells", encode_can_cells, 0, m.seq),
}


def link_stats(snapshots, counts: dict) -> bytes:
    """The /link/stats message (vs.LinkStats) of the links' `LinkStats.snapshot()`s, with the
    writer's own counts (the recorder's `recorder_dropped`, the bridge's `bridge_dropped`)."""
    links = {s.name: {"messages_per_s": s.messages_per_s, "bytes_per_s": s.bytes_per_s, "lost": s.lost,
                      "loss_percent": s.loss_percent, "last_seen_age_s": _num(s.last_seen_age_s),
                      "jitter_ms": _num(s.jitter_ms), "counters": s.counters}
             for s in snapshots}
    return dumps({"links": links, **counts})


# ============================================================================ how the hub keeps a topic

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


def _station_row(m: StationEstimates, t: float) -> tuple:
    p, g = m.paper, m.gradient
    return (t, m.seq, ESTIMATORS.index(m.primary), p.flags, p.axis_deg, p.rate_dps, g.flags, g.axis_deg, g.rate_dps)


@dataclass(frozen=True, slots=True)
class StreamSpec:
    """How the hub keeps a topic: "series" (a ring of rows of `dtype`, one ring per `key` of the
    message, e.g. per camera), "mailbox" (latest-only, a newer item replaces one not yet taken:
    camera frames), or "latest" (only the newest message)."""

    kind: str
    dtype: np.dtype | None = None
    row: object = None                      # (message, t_rx) -> tuple matching dtype
    key: object = None                      # message -> key (None: one ring)


STREAMS = {
    SERIAL_CELLS: StreamSpec("series", CELLS_DTYPE,
                             lambda m, t: (t, m.seq, sensor_t_us(m), m.camera, m.flags, m.axis_deg, m.rate_dps,
                                           m.dendrites, m.axon),
                             lambda m: m.camera),
    SERIAL_ESTIMATE: StreamSpec("series", ESTIMATE_DTYPE,
                                lambda m, t: (t, m.seq, sensor_t_us(m), m.flags, m.cameras, m.axis_deg, m.rate_dps)),
    SIM_TRUTH: StreamSpec("series", TRUTH_DTYPE, lambda m, t: (t, m.seq, m.axis_deg, m.rate_dps, m.position_ned,
                                                               m.velocity_ned, m.v_over_d)),
    STATION_CELLS: StreamSpec("series", STATION_DTYPE, _station_row, lambda m: m.camera),
    STATION_ESTIMATE: StreamSpec("series", STATION_DTYPE, _station_row),
    STATION_GYRO: StreamSpec("series", GYRO_DTYPE, lambda m, t: (t, *m.vector, m.axis_deg, m.rate_dps)),
    FUSION_ESTIMATE: StreamSpec("series", FUSION_DTYPE, lambda m, t: (t, m.seq, m.axis_deg, m.rate_dps, m.gain,
                                                                      m.gyro_rate_on_axis_dps, m.gyro_axis_deg,
                                                                      m.delay_ms, m.visual_axis_deg,
                                                                      m.axis_offset_deg, m.residual_dps)),
}
MAILBOX = StreamSpec("mailbox")
LATEST = StreamSpec("latest")
CAN_CELLS = StreamSpec("series", CAN_CELLS_DTYPE, lambda m, t: (t, m.seq, m.dendrites))


def stream_spec(topic: str) -> StreamSpec:
    spec = STREAMS.get(topic)
    if spec is not None:
        return spec
    if parse_can_cells_topic(topic) is not None:
        return CAN_CELLS
    camera = parse_camera_topic(topic)
    return MAILBOX if camera is not None and camera[1] == "image" else LATEST
