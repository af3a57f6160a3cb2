"""The recording format: MCAP topics, their schemas and the message encoders and decoders.

One source of truth for topic names and schemas, used by the recorder, `info`, `recover`, replay
and export. JSON channels carry a jsonschema; NaN (no estimate) is written as null. log_time is
the ground station's receive time (wall clock, ns), publish_time the sensor time (t_us * 1000).
"""

from __future__ import annotations

import base64
import json
import math
import struct

from transports import icd
import numpy as np

from transports.codecs import Cells, CellsRecord, Flow, Frame, ImageJpeg, ImageRaw, StatusRecord

SERIAL_CELLS = "/serial/cells"
SERIAL_STATUS = "/serial/status"
CAMERA_CELLS = "/camera/cells"
CAMERA_IMAGE = "/camera/image"
CAMERA_FLOW = "/camera/flow"
LINK_STATS = "/link/stats"
SIM_TRUTH = "/sim/truth"
RECORDER_EVENTS = "/recorder/events"         # drops and sync markers (ULog's idea)

NUMBER_OR_NULL = {"type": ["number", "null"]}
_ARRAY = lambda n: {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}   # noqa: E731

SCHEMAS: dict[str, dict] = {
    "vs.SerialCells": {
        "type": "object", "title": "vs.SerialCells",
        "properties": {"seq": {"type": "integer"}, "t_us": {"type": "integer"}, "camera": {"type": "integer"},
                       "flags": {"type": "integer"}, "dendrites": _ARRAY(icd.N_DENDRITES),
                       "axon": _ARRAY(icd.N_AXON), "axis_deg": NUMBER_OR_NULL, "rate_dps": NUMBER_OR_NULL},
        "required": ["seq", "t_us", "camera", "flags", "dendrites", "axon", "axis_deg", "rate_dps"]},
    "vs.SerialStatus": {
        "type": "object", "title": "vs.SerialStatus",
        "properties": {k: {"type": "number"} for k in ("seq", "t_us", "gain", "exposure_us", "mean_pixel",
                                                       "can_errors", "uptime_s")},
        "required": ["seq", "t_us", "gain", "exposure_us", "mean_pixel", "can_errors", "uptime_s"]},
    "vs.CameraCells": {
        "type": "object", "title": "vs.CameraCells",
        "properties": {"frame_id": {"type": "integer"}, "seq": {"type": "integer"}, "t_us": {"type": "integer"},
                       "dendrites": _ARRAY(icd.N_DENDRITES), "axon": _ARRAY(icd.N_AXON),
                       "axis_deg": NUMBER_OR_NULL, "rate_dps": NUMBER_OR_NULL},
        "required": ["frame_id", "seq", "t_us", "dendrites", "axon", "axis_deg", "rate_dps"]},
    "foxglove.RawImage": {
        "type": "object", "title": "foxglove.RawImage",
        "properties": {"timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                                     "nsec": {"type": "integer"}}},
                       "frame_id": {"type": "string"}, "width": {"type": "integer"}, "height": {"type": "integer"},
                       "encoding": {"type": "string"}, "step": {"type": "integer"},
                       "data": {"type": "string", "contentEncoding": "base64"}},
        "required": ["timestamp", "frame_id", "width", "height", "encoding", "step", "data"]},
    "foxglove.CompressedImage": {
        "type": "object", "title": "foxglove.CompressedImage",
        "properties": {"timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                                     "nsec": {"type": "integer"}}},
                       "frame_id": {"type": "string"}, "format": {"type": "string"},
                       "data": {"type": "string", "contentEncoding": "base64"}},
        "required": ["timestamp", "frame_id", "format", "data"]},
    "vs.LinkStats": {"type": "object", "title": "vs.LinkStats", "properties": {"links": {"type": "object"}},
                     "required": ["links"]},
    "vs.SimTruth": {"type": "object", "title": "vs.SimTruth",
                    "properties": {"seq": {"type": "integer"}, "axis_deg": {"type": "number"},
                                   "rate_dps": {"type": "number"}},
                    "required": ["axis_deg", "rate_dps"]},
    "vs.RecorderEvent": {"type": "object", "title": "vs.RecorderEvent",
                         "properties": {"event": {"type": "string"}, "dropped": {"type": "integer"}},
                         "required": ["event"]},
}

TOPIC_SCHEMA = {SERIAL_CELLS: "vs.SerialCells", SERIAL_STATUS: "vs.SerialStatus", CAMERA_CELLS: "vs.CameraCells",
                LINK_STATS: "vs.LinkStats", SIM_TRUTH: "vs.SimTruth", RECORDER_EVENTS: "vs.RecorderEvent"}

FLOW_ENCODING = "vscd.flow"                  # the FLOW section's bytes exactly as received
FLOW_LAYOUT = ("stride u8, 3 pad bytes, scale f32, h u16, w u16, then i16[2][h][w] little-endian "
               "(component 0 rightward, 1 downward), value = raw * scale; sample (i, j) is pixel "
               "(i*stride, j*stride)  (SPEC 4.2 section id 4)")
_FLOW_HEAD = struct.Struct("<B3xfHH")


def _num(x: float):
    return None if x is None or not math.isfinite(x) else float(x)


def _nan(x) -> float:
    return math.nan if x is None else float(x)


def dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def encode_serial_cells(r: CellsRecord) -> bytes:
    return dumps({"seq": r.seq, "t_us": r.t_us, "camera": r.camera, "flags": r.flags,
                  "dendrites": [float(v) for v in r.dendrites], "axon": [float(v) for v in r.axon],
                  "axis_deg": _num(r.axis_deg), "rate_dps": _num(r.rate_dps)})


def decode_serial_cells(data: bytes) -> CellsRecord:
    d = json.loads(data)
    return CellsRecord(d["seq"], d["t_us"], d["camera"], d["flags"], tuple(d["dendrites"]), tuple(d["axon"]),
                       _nan(d["axis_deg"]), _nan(d["rate_dps"]))


def encode_serial_status(r: StatusRecord) -> bytes:
    return dumps({"seq": r.seq, "t_us": r.t_us, "gain": r.gain, "exposure_us": r.exposure_us,
                  "mean_pixel": r.mean_pixel, "can_errors": r.can_errors, "uptime_s": r.uptime_s})


def encode_camera_cells(frame: Frame) -> bytes | None:
    if frame.cells is None:
        return None
    c: Cells = frame.cells
    seq = frame.meta.seq if frame.meta else 0
    t_us = frame.meta.t_us if frame.meta else 0
    return dumps({"frame_id": frame.frame_id, "seq": seq, "t_us": t_us, "dendrites": [float(v) for v in c.dendrites],
                  "axon": [float(v) for v in c.axon], "axis_deg": _num(c.axis_deg), "rate_dps": _num(c.rate_dps)})


def encode_image(frame: Frame, publish_ns: int) -> tuple[str, bytes] | None:
    """(schema name, JSON) of the frame's image as a Foxglove well-known schema."""
    stamp = {"sec": publish_ns // 1_000_000_000, "nsec": publish_ns % 1_000_000_000}
    if isinstance(frame.image, ImageRaw):
        img = frame.image
        return "foxglove.RawImage", dumps({"timestamp": stamp, "frame_id": "fisheye", "width": img.width,
                                           "height": img.height, "encoding": "mono8", "step": img.width,
                                           "data": base64.b64encode(img.pixels.tobytes()).decode()})
    if isinstance(frame.image, ImageJpeg):
        return "foxglove.CompressedImage", dumps({"timestamp": stamp, "frame_id": "fisheye", "format": "jpeg",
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
                        int(d["mean_pixel"]), int(d["can_errors"]), int(d["uptime_s"]))


def decode_truth(data: bytes) -> tuple[int, float, float]:
    """(seq, axis_deg, rate_dps) of a /sim/truth message."""
    d = json.loads(data)
    return int(d.get("seq") or 0), _nan(d["axis_deg"]), _nan(d["rate_dps"])


def decode_camera_cells(data: bytes) -> tuple[int, int, int, Cells]:
    """(frame_id, seq, t_us, Cells) of a /camera/cells message."""
    d = json.loads(data)
    dendrites, axon = tuple(float(v) for v in d["dendrites"]), tuple(float(v) for v in d["axon"])
    if len(dendrites) != icd.N_DENDRITES or len(axon) != icd.N_AXON:
        raise ValueError("camera cells of the wrong length")
    return (int(d["frame_id"]), int(d["seq"]), int(d["t_us"]),
            Cells(dendrites, axon, _nan(d["axis_deg"]), _nan(d["rate_dps"])))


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
