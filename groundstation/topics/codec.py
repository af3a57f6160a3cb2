"""How each topic's messages are written into a recording (and to Foxglove) and read back: the JSON
schemas (the project's `vs.*`, Foxglove's well-known ones, a MAVLink message's from the dialect),
the encoders and the decoders. JSON channels carry a jsonschema; NaN (no estimate) is written as
null. A camera's flow is schemaless: the FLOW section's bytes as received (FLOW_ENCODING,
FLOW_LAYOUT). Which topic uses which of these is its `groundstation.topics.TopicSpec`.
"""

from __future__ import annotations

import base64
import functools
import json
import math
import struct
from importlib import resources
from types import MappingProxyType

import numpy as np

from transports import icd
from transports.codecs import (Cells, CellsFromCan, CellsRecord, EstimateRecord, Flow, Frame, ImageJpeg, ImageRaw,
                               StatusRecord, Translation)
from transports.mavlink_io import MavlinkMessage, mavlink_message_id, mavlink_schema
from transports.sensor_time import SensorTime

from ..annotations import foxglove_time
from .messages import FusionEstimate, TruthSample
from .names import MAVLINK_PREFIX, frame_camera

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


def schema(name: str) -> dict:
    """The JSON schema of a schema name: the project's, or a MAVLink message's from the dialect."""
    if name.startswith("mavlink."):
        return mavlink_schema(name[len("mavlink."):])
    return SCHEMAS[name]


@functools.lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """The schema's JSON as written into a recording and advertised to Foxglove clients."""
    return json.dumps(schema(name)).encode()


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


def encode_fusion(m: FusionEstimate) -> bytes:
    return dumps({"seq": m.seq, "t_us": m.t_us, "axis_deg": _num(m.axis_deg), "rate_dps": _num(m.rate_dps),
                  "visual_axis_deg": _num(m.visual_axis_deg), "visual_rate_dps": _num(m.visual_rate_dps),
                  "gain": float(m.gain), "axis_offset_deg": float(m.axis_offset_deg),
                  "residual_dps": _num(m.residual_dps), "alignment": [float(a) for a in m.alignment],
                  "gyro_rate_on_axis_dps": _num(m.gyro_rate_on_axis_dps), "gyro_axis_deg": _num(m.gyro_axis_deg),
                  "delay_ms": _num(m.delay_ms), "updates": int(m.updates)})


def link_stats(snapshots, counts: dict) -> bytes:
    """The /link/stats message (vs.LinkStats) of the links' `LinkStats.snapshot()`s, with the
    writer's own counts (the recorder's `recorder_dropped`, the bridge's `bridge_dropped`)."""
    links = {s.name: {"messages_per_s": s.messages_per_s, "bytes_per_s": s.bytes_per_s, "lost": s.lost,
                      "loss_percent": s.loss_percent, "last_seen_age_s": _num(s.last_seen_age_s),
                      "jitter_ms": _num(s.jitter_ms), "counters": s.counters}
             for s in snapshots}
    return dumps({"links": links, **counts})
