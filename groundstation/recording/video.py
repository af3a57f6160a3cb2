"""Export a recording to an MP4 video (`export.export(path, "mp4")` calls `export_mp4`).

One video frame per image of the first camera (camera 0), upscaled by an integer factor
towards 720 px, the flow drawn as the Foxglove annotations draw it: one arrow per block of 24
pixels, the block mean of the local motion detectors inside the image circle
(`sensor_core.flowfield`), coloured by its length in blocks (`annotations.LENGTH_BIN_COLOURS`), at
one scale for the whole video (the 95th percentile of the block means of every frame spans one
block, so lengths compare from frame to frame; no motion, no arrows). The top line gives the sensor
time and the camera's own axis and rate. With two cameras camera 1's frame nearest in sensor time is
drawn beside it, with its own flow and line. When the file has /serial/estimate, the bottom line
gives the ARM's fused body-frame axis and rate of that sensor frame (by seq; else the newest
estimate received before the image). When it has /sim/truth, the simulator's true axis and rate (of
the sensor frame nearest by seq, within TRUTH_MAX_SEQ_GAP) follow the estimate to compare them with:
the fused one's, else camera 0's. A line too long for its frame is drawn smaller, then without the
words "axis" and "rate".

Time: each video frame is shown at its image's sensor time (publish_time, on the session's time line),
counted from the first image, in TIME_BASE ticks, and for the time to the next image (the last one for
the median image interval): the video lasts as long as the recording's images, at their own, variable,
rate. A file whose images carry no sensor time (all equal) is timed by their receive times.

Codec: H.264 (yuv420p, what browsers play) through PyAV's FFmpeg, the first of H264_ENCODERS that
opens; without one (or with GS_VIDEO_H264_ENCODERS naming none that opens) MPEG-4 Part 2, and the
export says so in one line on stderr. The MP4's `comment` tag says which, and which clock timed the
frames.
"""

from __future__ import annotations

import json
import math
import os
from collections import deque
from fractions import Fraction
from pathlib import Path

import numpy as np

from sensor_core.flowfield import ArrowField, arrow_scale, arrow_segments

from groundstation import topics
from groundstation.annotations import LENGTH_BIN_COLOURS, length_bins
from groundstation.recording.export import (_DECODE_ERRORS, Progress, _camera_part, _cannot_write, _decode_image,
                                            _flow_field, _nan, _nothing_to_export, _partial, _remove, _survey,
                                            _Ticker, say)
from groundstation.recording.mcap_io import scan

VIDEO_FALLBACK_FPS = 12.0       # the duration of a video of a single image: 1 / this
# each frame's presentation time is its sensor time in these ticks: 16.7 us against the sensor's 2857 us
# frame period, exact for a variable frame rate, and within MPEG-4 Part 2's time-base limit (65535) so
# that the fallback keeps the same times
TIME_BASE = Fraction(1, 60_000)
H264_ENCODERS = ("libx264", "libopenh264", "h264")     # tried in turn (PyAV's wheels bundle libx264)
FALLBACK_ENCODER = "mpeg4"      # MPEG-4 Part 2: every FFmpeg build has it; browsers do not play it
ENCODERS_ENV = "GS_VIDEO_H264_ENCODERS"   # the H.264 encoders to try instead, comma-separated ("" forces the fallback)
PIXEL_FORMAT = "yuv420p"        # what browsers play
ENCODER_OPTIONS = {"libx264": {"crf": "18", "preset": "superfast"}}   # 4x faster than "fast", as small
FALLBACK_BIT_RATE = 8_000_000
VIDEO_TARGET_PX = 720           # the camera image is upscaled by an integer factor (1..3) towards this
                                # (more for an image less than two text bands tall)
ARROW_THICKNESS_PX = 2          # video pixels (the image is upscaled 3x: a block is 72 of them)
ARROW_SHIFT = 4                 # fractional bits of the arrows' video coordinates (OpenCV's `shift`)
TEXT_ORIGIN = (8, 22)           # baseline start of a line of text in its band (OpenCV Hershey simplex)
TEXT_SCALE = 0.6
TEXT_SCALES = (TEXT_SCALE, 0.5, 0.4)    # tried in turn until a line fits its frame (smaller is hard to read)
BAND_PX = 32                    # the darkened band behind a line of text (top: the camera's, bottom: fused)
TRUTH_MAX_SEQ_GAP = 8           # sensor frames: the truth shown beside an estimate is at most this far by seq
_RECENT_BY_SEQ = 4096           # estimates and truths kept by seq for the frames not yet written
_OUTLINE_KERNEL = np.ones((3, 3), np.uint8)    # the text's dark outline: its ink grown a pixel each way
_ARROW_BGR = tuple(tuple(reversed(rgb)) for rgb in LENGTH_BIN_COLOURS)   # the annotations' colours, for OpenCV


def _frame_interval_ns(times: list[tuple[int, int]], column: int) -> int:
    """The median interval of the images' times (column 0: sensor time, 1: receive time), in ns:
    the last frame's duration; 1 / VIDEO_FALLBACK_FPS for a single image."""
    dt = np.diff(np.array([row[column] for row in times], dtype=np.int64))
    dt = dt[dt > 0]
    return int(np.median(dt)) if dt.size else round(1e9 / VIDEO_FALLBACK_FPS)


def _time_column(times: list[tuple[int, int]]) -> int:
    """0 (the sensor time, publish_time) when the images' sensor times advance, else 1 (the receive
    time: a file whose frames carry no sensor time)."""
    t = np.array([row[0] for row in times], dtype=np.int64)
    return 0 if t.size < 2 or bool(np.any(np.diff(t) > 0)) else 1


def _h264_encoders() -> tuple[str, ...]:
    names = os.environ.get(ENCODERS_ENV)
    return H264_ENCODERS if names is None else tuple(n.strip() for n in names.split(",") if n.strip())


def _opens(name: str, width: int, height: int) -> bool:
    """Whether this FFmpeg build has the encoder `name` and it opens for this size (a hardware
    encoder is listed without its hardware)."""
    import av
    if name not in av.codec.codecs_available:
        return False
    try:
        ctx = av.CodecContext.create(name, "w")
        if ctx.type != "video":
            return False
        ctx.width, ctx.height, ctx.pix_fmt, ctx.time_base = width, height, PIXEL_FORMAT, TIME_BASE
        ctx.open()
        return True
    except (av.FFmpegError, ValueError, TypeError):
        return False


def choose_encoder(width: int, height: int) -> tuple[str, str]:
    """(encoder, what the file says of its video): the first H.264 encoder of ENCODERS_ENV's list
    (default H264_ENCODERS) that opens, else FALLBACK_ENCODER with the sentence that says why."""
    tried = _h264_encoders()
    for name in tried:
        if _opens(name, width, height):
            return name, f"H.264 ({name})"
    return FALLBACK_ENCODER, (f"MPEG-4 Part 2 ({FALLBACK_ENCODER}), which browsers do not play: this FFmpeg has no "
                              f"H.264 encoder that opens (tried {', '.join(tried) or 'none'})")


class _VideoFile:
    """An MP4 whose frames are placed at their own times: each frame's PTS is its time since the
    first frame in TIME_BASE ticks, its duration the time to the next frame (the last one's:
    `last_ns`), so the video lasts from the first frame's time to the end of the last one's, at a
    variable frame rate. A frame is encoded when the next one gives its duration."""

    def __init__(self, path: Path, size: tuple[int, int], encoder: str, comment: str, last_ns: int):
        import av
        self.width, self.height = size[0] + size[0] % 2, size[1] + size[1] % 2    # 4:2:0 wants even sides
        self.container = av.open(str(path), "w", format="mp4", options={"movflags": "+faststart"})
        self.container.metadata["comment"] = comment
        self.stream = self.container.add_stream(encoder)
        self.stream.width, self.stream.height, self.stream.pix_fmt = self.width, self.height, PIXEL_FORMAT
        self.stream.time_base = self.stream.codec_context.time_base = TIME_BASE
        self.stream.options = ENCODER_OPTIONS.get(encoder, {})
        if encoder == FALLBACK_ENCODER:
            self.stream.bit_rate = FALLBACK_BIT_RATE
        self.last_ticks = max(1, _ticks(last_ns))
        self.t0: int | None = None
        self.pending = None                 # (frame, pts) waiting for the next frame's time
        self.durations: dict[int, int] = {}
        self.frames = 0

    def add(self, image: np.ndarray, t_ns: int) -> None:
        import av
        if self.t0 is None:
            self.t0 = t_ns
        pts = _ticks(t_ns - self.t0)
        if self.pending is not None:
            pts = max(pts, self.pending[1] + 1)        # times that repeat or go back still advance a tick
            self._encode(*self.pending, pts - self.pending[1])
        if image.shape[:2] != (self.height, self.width):
            padded = np.zeros((self.height, self.width, 3), np.uint8)
            padded[:image.shape[0], :image.shape[1]] = image
            image = padded
        frame = av.VideoFrame.from_ndarray(image, format="bgr24").reformat(format=PIXEL_FORMAT)
        self.pending = (frame, pts)

    def _encode(self, frame, pts: int, duration: int) -> None:
        frame.pts, frame.time_base = pts, TIME_BASE
        self.durations[pts] = duration
        self._mux(self.stream.encode(frame))
        self.frames += 1

    def _mux(self, packets) -> None:
        for packet in packets:
            packet.duration = self.durations.pop(packet.pts, 0)
            self.container.mux(packet)

    def finish(self) -> None:
        if self.pending is not None:
            self._encode(*self.pending, self.last_ticks)
            self.pending = None
        self._mux(self.stream.encode())
        self.container.close()

    def close(self) -> None:
        import av
        try:
            self.container.close()
        except (av.FFmpegError, OSError, ValueError):     # closing after a failure: the partial file goes anyway
            pass


def _ticks(ns: int) -> int:
    """ns in TIME_BASE ticks (1 / its denominator s), rounded to the nearest."""
    return (ns * TIME_BASE.denominator * 2 + 1_000_000_000) // 2_000_000_000


def _video_arrow_scale(magnitudes: list[np.ndarray], block_px: list[int]) -> float:
    """Image pixels per flow unit for the whole video, so that an arrow's length means the same
    motion in every frame: flowfield.arrow_scale's rule (the SCALE_PERCENTILE of the magnitudes
    spans one block) over the block means of every surveyed frame pooled; 0 (no arrows) when the
    recording has no motion."""
    if not magnitudes:
        return 0.0
    m = np.concatenate(magnitudes).astype(np.float64)
    zeros = np.zeros_like(m)
    pooled = ArrowField(zeros, zeros, m, zeros, np.ones(m.size, np.int64), int(np.median(block_px)))
    scale = arrow_scale(pooled)
    return scale if math.isfinite(scale) else 0.0


def _arrow_lines(blocks: ArrowField, px_per_flow_unit: float,
                 zoom: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The arrows of `blocks` drawn at `px_per_flow_unit` image pixels per flow unit in a video frame
    of `zoom` (x, y) video pixels per image pixel: (segments (n, 3, 2, 2) as flowfield.arrow_segments
    gives them, in OpenCV's pixel coordinates of the video frame; colour bin of each arrow, its length
    in blocks against the annotations' LENGTH_BIN_EDGES).

    flowfield's coordinates are Foxglove's, continuous with pixel (r, c) covering [c, c + 1) x
    [r, r + 1); scaling the image multiplies them, so image point (x, y) is video point (x * zx,
    y * zy) in the same convention. OpenCV puts integer coordinates at pixel centres, half a pixel in
    from those corners: subtract 0.5. (Image pixel centre c + 0.5 becomes c*k + (k - 1)/2, the centre
    of its k video pixels.)"""
    seg = arrow_segments(blocks, px_per_flow_unit)
    return seg * np.asarray(zoom, np.float64) - 0.5, length_bins(seg, blocks.block_px)


def _fmt(x: float, spec: str) -> str:
    return "--" if x is None or not math.isfinite(x) else format(x, spec)


def _truth_text(truth: tuple[float, float] | None, short: bool) -> str:
    """The truth beside an estimate ('' when the recording has none; NaN: none near this frame)."""
    if truth is None:
        return ""
    axis, rate = _fmt(truth[0], '+.1f'), _fmt(truth[1], '+.1f')
    return f"  truth {axis} deg {rate} deg/s" if short else f"   truth axis {axis} deg   rate {rate} deg/s"


def camera_text(cells: dict | None, truth: tuple[float, float] | None = None, label: str = "",
                short: bool = False) -> str:
    """A camera panel's top line: `label` (e.g. "cam 1"), the sensor time, axis and rate of its cells
    (a dict with t_us, axis_deg, rate_dps; None: none for this frame), and the truth when given.
    `short`: the form without the words "axis" and "rate", for frames too narrow for the long one."""
    if cells is None:
        text = "no camera cells for this frame"
    else:
        t, axis, rate = cells.get("t_us"), _fmt(cells["axis_deg"], '+.1f'), _fmt(cells["rate_dps"], '+.1f')
        t = _fmt(None if t is None else t / 1e6, '.3f')
        text = f"t {t} s  {axis} deg {rate} deg/s" if short else f"t {t} s   axis {axis} deg   rate {rate} deg/s"
    if label:
        text = f"{label}  {text}" if short else f"{label}   {text}"
    return text + _truth_text(truth, short)


def fused_text(estimate: tuple[float, float] | None, truth: tuple[float, float] | None = None,
               short: bool = False) -> str:
    """The MP4's bottom line: the ARM's fused body-frame estimate (axis, rate) of the frame (None:
    none recorded), and the truth when given; `short` as for camera_text."""
    if estimate is None:
        text = "fused  no estimate" if short else "fused (body)   no estimate for this frame"
    else:
        axis, rate = _fmt(estimate[0], '+.1f'), _fmt(estimate[1], '+.1f')
        text = f"fused {axis} deg {rate} deg/s" if short else f"fused (body)   axis {axis} deg   rate {rate} deg/s"
    return text + _truth_text(truth, short)


def _keep_recent(by_seq: dict, seq: int, value) -> None:
    """Add a value by seq, dropping the oldest beyond _RECENT_BY_SEQ (frames wait a few dozen seqs)."""
    by_seq[seq] = value
    if len(by_seq) > _RECENT_BY_SEQ:
        del by_seq[next(iter(by_seq))]


def _nearest_truth(truths: dict[int, tuple[float, float]], seq: int | None) -> tuple[float, float]:
    """The truth (axis, rate) of the sensor frame nearest `seq`, at most TRUTH_MAX_SEQ_GAP frames away;
    NaNs (shown as "--") when there is none that near."""
    if seq is not None:
        for gap in range(TRUTH_MAX_SEQ_GAP + 1):
            for k in (seq - gap, seq + gap):
                if k in truths:
                    return truths[k]
    return math.nan, math.nan


class _Renderer:
    def __init__(self, height: int, width: int, px_per_flow_unit: float):
        self.height, self.width = height, width
        # at least two bands tall, so the top and the bottom line never overlap
        self.up = max(1, min(3, VIDEO_TARGET_PX // max(height, width)), math.ceil(2 * BAND_PX / height))
        self.size = (width * self.up, height * self.up)     # (w, h) as OpenCV wants
        self.px_per_flow_unit = px_per_flow_unit            # image pixels per flow unit (0: no arrows)

    def render(self, pixels: np.ndarray | None, flow: ArrowField | None, lines: tuple[str, ...]) -> np.ndarray:
        """One camera's panel: the image upscaled (grey when None: no image yet), the flow's block-mean
        arrows and the first of `lines` (longest first) that fits on top."""
        import cv2
        if pixels is None:
            frame = np.full((self.size[1], self.size[0], 3), 64, np.uint8)
            flow = None
        else:
            sy, sx = self.height / pixels.shape[0], self.width / pixels.shape[1]
            if (sy, sx) != (1.0, 1.0):      # an image of another size than the first: fit it to the video
                pixels = cv2.resize(pixels, (self.width, self.height), interpolation=cv2.INTER_AREA)
            frame = cv2.resize(cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR), self.size, interpolation=cv2.INTER_NEAREST)
        if flow is not None and len(flow) and self.px_per_flow_unit > 0:
            self._arrows(frame, flow, (sx * self.up, sy * self.up))
        _text_line(frame, lines, top=True)
        return frame

    def _arrows(self, frame: np.ndarray, blocks: ArrowField, zoom: tuple[float, float]) -> None:
        """Every arrow's three strokes, a polyline call per colour (not a call per arrow)."""
        import cv2
        seg, colour = _arrow_lines(blocks, self.px_per_flow_unit, zoom)
        points = np.round(seg * (1 << ARROW_SHIFT)).astype(np.int32).reshape(-1, 2, 2)
        colour = np.repeat(colour, 3)
        for c in np.unique(colour).tolist():
            cv2.polylines(frame, points[colour == c], False, _ARROW_BGR[c], ARROW_THICKNESS_PX, cv2.LINE_AA,
                          ARROW_SHIFT)


def _fit_text(lines: tuple[str, ...], width: int) -> tuple[str, float]:
    """(text, scale): the first of `lines` (longest first) at the largest of TEXT_SCALES whose width,
    outline included, leaves the margin TEXT_ORIGIN[0] on both sides of a `width` pixels frame; the
    last line at the smallest scale (cut off at the edge) when none does."""
    import cv2
    room = width - 2 * TEXT_ORIGIN[0]
    for text in lines:
        for scale in TEXT_SCALES:
            if cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] + 2 <= room:   # + the outline
                return text, scale
    return lines[-1], TEXT_SCALES[-1]


def _text_line(frame: np.ndarray, lines: tuple[str, ...], top: bool) -> None:
    """The first of `lines` that fits the frame's width (`_fit_text`), in white with a dark outline
    on a darkened band at the top (or the bottom) of `frame`."""
    import cv2
    text, scale = _fit_text(lines, frame.shape[1])
    band = frame[:BAND_PX] if top else frame[-BAND_PX:]
    ink = np.zeros(band.shape[:2], np.uint8)
    cv2.putText(ink, text, TEXT_ORIGIN, cv2.FONT_HERSHEY_SIMPLEX, scale, 255, 1, cv2.LINE_AA)
    # the outline is the thin text's ink grown a pixel each way, drawn once (eight shifted copies of
    # the text cost eight putText calls a line). Not thicker text: OpenCV draws that in a bolder face
    # whose glyphs advance further, so a thickness-3 outline ran ahead of the white text and its
    # last "s" stood beside the white one: "deg/ss"
    band //= 2                                          # darken behind the text line
    shade = cv2.cvtColor(255 - cv2.dilate(ink, _OUTLINE_KERNEL), cv2.COLOR_GRAY2BGR)
    cv2.multiply(band, shade, band, scale=1 / 255)      # black under the outline ...
    np.maximum(band, ink[..., None], out=band)          # ... the white text on it


class _Assembler:
    """One camera's frames from its image, flow and cells messages, which share the sensor time; with
    equal times (no META) the newest frame still lacking a part takes it. A frame is handed on when
    8 newer ones are pending (or at the end)."""

    def __init__(self):
        self.pending: list[dict] = []

    def add(self, publish_time: int, parts: dict) -> list[dict]:
        for entry in reversed(self.pending):
            if entry["t"] == publish_time and not parts.keys() & entry.keys():
                entry.update(parts)
                return []
        self.pending.append({"t": publish_time, **parts})
        done = []
        while len(self.pending) > 8:
            done.append(self.pending.pop(0))
        return done

    def finish(self) -> list[dict]:
        done, self.pending = self.pending, []
        return done


class _SideBySide:
    """Pairs the first camera's frames with the nearest in sensor time of every other camera: a
    frame of the first waits until each other camera has one at or after its time (at most 16
    frames, for a camera that stopped sending), then `write(entries)` gets it with the others'."""

    WAIT_FRAMES = 16
    KEEP_FRAMES = 64

    def __init__(self, cameras: list[int], write):
        self.primary, self.others = cameras[0], cameras[1:]
        self.queues = {c: deque() for c in cameras}
        self.shown = {c: None for c in self.others}
        self.write = write

    def add(self, camera: int, entry: dict) -> None:
        if "image" not in entry or camera not in self.queues:
            return
        self.queues[camera].append(entry)
        if camera != self.primary and len(self.queues[camera]) > self.KEEP_FRAMES:
            self.queues[camera].popleft()
        self.drain(final=False)

    def drain(self, final: bool) -> None:
        primary = self.queues[self.primary]
        while primary:
            t = primary[0]["t"]
            waiting = any(not self.queues[c] or self.queues[c][-1]["t"] < t for c in self.others)
            if waiting and not final and len(primary) <= self.WAIT_FRAMES:
                return
            entries = [primary.popleft()]
            for c in self.others:
                q = self.queues[c]
                while len(q) >= 2 and abs(q[1]["t"] - t) <= abs(q[0]["t"] - t):
                    q.popleft()
                if q:
                    self.shown[c] = q[0]
                entries.append(self.shown[c])
            self.write(entries)


def export_mp4(path: Path, out: Path, progress: Progress | None) -> Path:
    """The MP4 of the recording at `path` (see the module), written to `out`."""
    import av
    s = _survey(path, sizes=True, magnitudes=True)
    cameras = sorted(s.first_image_hw)
    if not cameras:
        raise _nothing_to_export(path, s, "camera image (/camera/<i>/image)")
    column = _time_column(s.image_times[cameras[0]])          # the frames' times: sensor (0), else receive
    last_ns = _frame_interval_ns(s.image_times[cameras[0]], column)
    px_per_flow_unit = _video_arrow_scale(s.flow_magnitudes, s.flow_block_px)   # one for every camera
    s.flow_magnitudes.clear()
    renderer = _Renderer(*s.first_image_hw[cameras[0]], px_per_flow_unit)    # every panel this size
    with_estimate = bool(s.counts.get(topics.SERIAL_ESTIMATE))
    with_truth = bool(s.counts.get(topics.SIM_TRUTH))
    size = (renderer.size[0] * len(cameras), renderer.size[1])
    encoder, video = choose_encoder(size[0] + size[0] % 2, size[1] + size[1] % 2)
    if encoder == FALLBACK_ENCODER:
        say(progress, f"export mp4: the video is {video}.")
    clock = "sensor time" if column == 0 else "receive time (the frames carry no sensor time)"
    comment = f"{video}; frame times: each camera-{cameras[0]} image's {clock}, from the first image"
    tmp = _partial(out)
    writer = None
    try:
        try:
            writer = _VideoFile(tmp, size, encoder, comment, last_ns)
        except (av.FFmpegError, ValueError) as exc:
            raise ValueError(f"cannot write {out}: FFmpeg could not open an MP4 for it ({exc}).") from None
        estimates: dict[int, tuple[float, float]] = {}      # seq -> (axis, rate) of the recent estimates
        truths: dict[int, tuple[float, float]] = {}         # seq -> (axis, rate) of the recent truths
        newest_estimate: list = [None]                      # (seq, axis, rate)

        def write(entries: list[dict | None]) -> None:
            first = entries[0]
            seq = (first.get("cells") or {}).get("seq")
            shown = (seq, *estimates[seq]) if seq in estimates else first.get("estimate")
            # the truth goes on the line of the estimate to compare it with: the fused one's, by its
            # seq (else the frame's), or without fused estimates the first camera's, by its cells' seq
            truth_seq = shown[0] if with_estimate and shown is not None else seq
            truth = _nearest_truth(truths, truth_seq) if with_truth else None
            panels = []
            for k, (camera, entry) in enumerate(zip(cameras, entries)):
                label = f"cam {camera}" if len(cameras) > 1 else ""
                if entry is None:
                    lines = (f"{label}   no image yet" if label else "no image yet",)
                    panels.append(renderer.render(None, None, lines))
                    continue
                line_truth = truth if k == 0 and not with_estimate else None
                lines = tuple(camera_text(entry.get("cells"), line_truth, label, short) for short in (False, True))
                panels.append(renderer.render(entry["image"], entry.get("flow"), lines))
            frame = np.hstack(panels) if len(panels) > 1 else panels[0]
            for k in range(1, len(panels)):                  # a dark line between the panels
                frame[:, k * renderer.size[0] - 1:k * renderer.size[0] + 1] = 0
            if with_estimate:
                estimate = None if shown is None else shown[1:]
                _text_line(frame, tuple(fused_text(estimate, truth, short) for short in (False, True)), top=False)
            writer.add(frame, first["t"] if column == 0 else first["log"])

        mixer = _SideBySide(cameras, write)
        assemblers = {c: _Assembler() for c in cameras}
        parts: dict[str, tuple[int, str] | None] = {}
        ticker = _Ticker(progress, s.total)
        for msg in scan(path, canonical=True):
            ticker.tick()
            try:
                if msg.topic == topics.SERIAL_ESTIMATE:
                    r = topics.decode_serial_estimate(msg.data)
                    newest_estimate[0] = (r.seq, r.axis_deg, r.rate_dps)
                    _keep_recent(estimates, r.seq, (r.axis_deg, r.rate_dps))
                    continue
                if msg.topic == topics.SIM_TRUTH:
                    r = topics.decode_truth(msg.data)
                    _keep_recent(truths, r.seq, (r.axis_deg, r.rate_dps))
                    continue
                if msg.topic not in parts:
                    parts[msg.topic] = _camera_part(msg.topic)
                camera_part = parts[msg.topic]
                if camera_part is None or camera_part[0] not in assemblers:
                    continue
                camera, part = camera_part
                if part == "image":
                    new = {"image": _decode_image(msg)[0], "estimate": newest_estimate[0], "log": msg.log_time}
                elif part == "flow":
                    stride, _, values = topics.decode_flow(msg.data)
                    new = {"flow": _flow_field(values, stride)}
                else:
                    d = json.loads(msg.data)
                    new = {"cells": {"t_us": d.get("t_us"), "seq": d.get("seq"), "axis_deg": _nan(d.get("axis_deg")),
                                     "rate_dps": _nan(d.get("rate_dps"))}}
                for entry in assemblers[camera].add(msg.publish_time, new):
                    mixer.add(camera, entry)
            except _DECODE_ERRORS:
                continue
        for camera, assembler in assemblers.items():
            for entry in assembler.finish():
                mixer.add(camera, entry)
        mixer.drain(final=True)
        writer.finish()
        if not writer.frames or not tmp.is_file() or tmp.stat().st_size == 0:
            raise ValueError(f"cannot write {out}: no camera image decoded, so FFmpeg wrote no video.")
        os.replace(tmp, out)
        ticker.finish()
    except (OSError, av.FFmpegError) as exc:
        raise _cannot_write(out, exc) from None
    finally:
        if writer is not None:
            writer.close()
        _remove(tmp)
    return out
