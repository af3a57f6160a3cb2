"""The monitor's model, without Qt: it reads the `DataHub` and says what the views draw.

`MonitorModel` holds every decision of the monitor's window (`monitor.window`), which only lays the
views out and binds them to it (napari's `ViewerModel` beside thin Qt views):

- the layout's cameras: one, or two once the hub has seen camera 1 (its CELLS or its frames);
- each camera's new VS profile with its zero-crossing (`profiles`);
- the estimate of the dial and the strip charts (`estimate`): the ARM's fused one
  (`/serial/estimate`) when the sender has one, else camera 0's CELLS; beside it the other estimator,
  recomputed by the station (`/station/...`), the names of both, the dial's note ("no estimate:
  translation dominant", "no sums"), the simulator's truth, the gyro and the line on the visual
  estimate against the gyro (RMS). The sensor's own estimate is drawn whenever it has a new record,
  whether or not the station's recomputation made a row for it (a recomputation that raises leaves
  the other estimator's curve without new rows, never the sensor's);
- the camera frames (`frames`): the JPEG decoded and the block-mean flow field (`flowfield`)
  computed here, so the views' paint code only draws them; camera 0's v/D text. With
  `prepare_frames()` (the window) that work runs on a thread of its own (`FramePreparer`) as frames
  arrive, and `frames()` hands out what it prepared;
- the link panel's rows (per camera with two), the links' problems in words and which of them are
  new (for stderr), the link figures sampled as plottable fields, the field catalogue and the
  chosen fields' curves, the strip charts' time axis (receive time or the sensor's clock);
- the figures of `--stats` that come from the hub: the estimators, the bus check.

Everything else here runs on the caller's thread (the window's redraw timer); the hub's own
derivations run on the links' threads. The model imports no PySide6 or pyqtgraph (an import-linter contract).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field as dataclass_field

import cv2
import numpy as np

from sensor_core import flowfield
from sensor_core.egomotion import REASON_TRANSLATION
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_TRANSLATION, zero_crossing
from sensor_core.geometry import CELL_NAMES
from sensor_core.inertial import axis_difference_deg
from transports import icd
from transports.codecs import ImageJpeg, ImageRaw

from groundstation import topics
from groundstation.annotations import ArrowStyle, FieldArrows, field_arrows
from groundstation.monitor.camera_links import CameraLinkRows
from groundstation.recording.commands import link_label, link_trouble
from groundstation.streams.hub import HISTORY_S, KEPT_S, RingBuffer

CAMERA_NAMES = ("camera 0 · forward", "camera 1 · backward")
IMAGE_TOPICS = tuple(topics.camera_topic(i, "image") for i in range(icd.N_CAMERAS))
TIME_AXES = ("received", "sensor")   # the strip charts' x axis: seconds before now, or the sensor's clock
LINK_PANEL_PERIOD_S = 0.2            # the link panel (and the link figures' samples) this often
#: the station's newest estimate is the sensor's newest record's while it lags by at most this many
#: frames (the station's row is kept just after the record's, on the link's thread)
STATION_LAG_FRAMES = 64
NOT_RECOMPUTED_NOTE = "not recomputed"


# --- fields: any numeric column of any series topic, and the link figures ---------------------------
LINK_PREFIX = "/link/"
LINK_DTYPE = np.dtype([("t_rx", "f8"), ("messages_per_s", "f4"), ("kB_per_s", "f4"), ("loss_percent", "f4"),
                       ("last_seen_age_s", "f4")])
#: columns that are not a quantity to plot: the receive time is the x axis
NOT_PLOTTED = frozenset({"t_rx"})
#: the element names of the array columns (dendrites: VS1..VS10, HSN, HSE, HSS; axon: VS1..VS10)
ELEMENT_NAMES = {"dendrites": CELL_NAMES, "axon": CELL_NAMES[:10]}


@dataclass(frozen=True, slots=True)
class FieldRef:
    """A field: the topic, the key of its ring (the camera of `/serial/cells` and `/station/cells`,
    else None), the column of the topic's row dtype and, for an array column, the element. Its id,
    "topic|key|column|index", is what the layout keeps."""

    topic: str
    key: int | None
    column: str
    index: int | None = None

    @property
    def id(self) -> str:
        return f"{self.topic}|{'' if self.key is None else self.key}|{self.column}|{'' if self.index is None else self.index}"

    @classmethod
    def parse(cls, text: str) -> "FieldRef":
        """The field of an id (ValueError for one that is not: a layout written by hand)."""
        parts = str(text).split("|")
        if len(parts) != 4 or not parts[0].startswith("/") or not parts[2]:
            raise ValueError(f"not a field: {text!r}")
        key = int(parts[1]) if parts[1] else None
        index = int(parts[3]) if parts[3] else None
        return cls(parts[0], key, parts[2], index)

    @property
    def element(self) -> str:
        """The column, and the element of an array column by its name."""
        if self.index is None:
            return self.column
        names = ELEMENT_NAMES.get(self.column)
        return f"{self.column} {names[self.index] if names and self.index < len(names) else self.index}"

    @property
    def label(self) -> str:
        """How the legend and the chooser name it: '/serial/cells cam 0 · axon VS4'."""
        where = self.topic if self.key is None else f"{self.topic} cam {self.key}"
        return f"{where} · {self.element}"

    def values(self, rows: np.ndarray) -> np.ndarray:
        """This field's values in `rows` (the topic's rows), as float64."""
        column = rows[self.column]
        return (column if self.index is None else column[:, self.index]).astype(np.float64)


def numeric_fields(dtype: np.dtype) -> list[tuple[str, int | None]]:
    """(column, element index or None) of every numeric quantity of a row dtype, arrays expanded."""
    out = []
    for name in dtype.names or ():
        if name in NOT_PLOTTED:
            continue
        base, shape = dtype[name].base, dtype[name].shape
        if base.kind not in "iuf":
            continue
        if shape:
            out += [(name, i) for i in range(int(np.prod(shape)))]
        else:
            out.append((name, None))
    return out


# --- what the views draw ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ProfileShown:
    """One camera's new CELLS record for the VS profile: `ProfilePlot.show`'s arguments."""

    camera: int
    axon: np.ndarray
    dendrites: tuple
    crossing_deg: float                 # the zero-crossing of the ten axon values (NaN: none)
    axis_deg: float
    rate_dps: float
    reason: str                         # "" or "no valid estimate"


@dataclass(frozen=True, slots=True)
class DialShown:
    """`AxisDial.show`'s arguments; `camera_axes` the cameras' own axes (NaN: not valid), without colours."""

    axis_deg: float
    rate_dps: float
    valid: bool
    truth_axis_deg: float | None
    label: str
    camera_axes: tuple
    note: str
    other: tuple | None                 # (name, axis, rate, valid, note), None: no other estimate
    gyro_axis_deg: float | None


@dataclass(frozen=True, slots=True)
class StripsShown:
    """`StripCharts.show`'s arguments and the legends' names; `x_end` the live view's end on the
    sensor's clock (None: the receive-time axis, whose end stays where it is)."""

    t: np.ndarray
    axis: np.ndarray
    rate: np.ndarray
    truth: tuple | None                 # (t, axis, rate)
    other: tuple | None
    gyro: tuple | None
    estimate_name: str
    other_name: str | None              # None: leave the legend's name as it is (there is no other)
    x_end: float | None


@dataclass(frozen=True, slots=True)
class InertialSummary:
    """The status bar's line on the visual estimate against the gyro ("" without a gyro)."""

    text: str
    tooltip: str | None = None          # None: leave the tooltip as it is


@dataclass(frozen=True, slots=True)
class EstimateShown:
    """What the dial and the strip charts show of a new estimate, and the labels beside them."""

    strips: StripsShown
    dial: DialShown
    inertial: InertialSummary
    truth_text: str | None              # the simulator's translation; None: no truth (leave the label)
    newest_rx: float                    # receive time of the newest record drawn (for the latency)


@dataclass(frozen=True, slots=True)
class FrameShown:
    """A camera frame ready to draw: the image decoded (None: none), the rows that are the previous
    frame's, the flow, its block-mean field (for the block size asked) and that field's arrows,
    camera 0's v/D text."""

    camera: int
    image: np.ndarray | None
    missing_rows: np.ndarray | None
    flow: np.ndarray | None
    stride: int
    field: flowfield.ArrowField | None
    v_over_d_text: str | None           # camera 0's; None for the other cameras
    t_rx: float
    arrows: FieldArrows | None = None   # the field's arrows drawn with the model's arrow_style


def estimate_names(station: topics.StationEstimates, prefix: str = "") -> tuple[str, str]:
    """The names of the estimate the sensor sent and of the other one, as the dial and the legends
    give them: ("gradient (sensor)", "paper (recomputed)"), with `prefix` ("fused ") before both."""
    return f"{prefix}{station.primary} (sensor)", f"{prefix}{station.other} (recomputed)"


def decode_image(image) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A frame's image as pixels (None: no image, or a JPEG that does not decode) and its missing rows."""
    if isinstance(image, ImageRaw):
        return image.pixels, image.missing_rows
    if isinstance(image, ImageJpeg):
        decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        return (decoded if decoded is not None else None), None
    return None, None


def flow_field(flow: np.ndarray | None, stride: int, block_px: int) -> flowfield.ArrowField | None:
    """The block-mean field of a flow (2, h, w) or (h, w, 2), as `CameraView` draws it; None without flow."""
    if flow is None:
        return None
    flow = np.asarray(flow)
    if flow.ndim == 3 and flow.shape[0] != 2 and flow.shape[2] == 2:
        flow = np.moveaxis(flow, 2, 0)
    if flow.ndim != 3 or flow.shape[0] != 2:
        return None                                 # the view says what is wrong with it
    return flowfield.block_mean_field(flow, max(1, int(stride)), max(1, int(block_px)))


def skipped_text(n: int) -> str:
    """The status bar's words for the camera frames the monitor did not draw: a newer frame of the
    same camera arrived before the window drew it (the window draws at most one a redraw)."""
    if n == 0:
        return "every camera frame drawn"
    return f"{n:,} camera frame{'s' if n != 1 else ''} skipped (a newer one came before drawing)"


def inertial_summary(fusion: np.ndarray) -> InertialSummary:
    """The line on the visual estimate against the gyro over these /fusion/estimate rows: the axis
    RMS difference (aligned and raw), the rate's, the alignment's turn, its residual and the delay."""
    if not fusion.size or not np.isfinite(fusion["gyro_axis"]).any():
        return InertialSummary("")
    ok = np.isfinite(fusion["axis"]) & np.isfinite(fusion["gyro_axis"]) & np.isfinite(fusion["gyro_rate"])
    axis_rms = visual_rms = rate_rms = math.nan
    if ok.any():
        def rms_axis(axes):
            return float(np.sqrt(np.mean(axis_difference_deg(axes[ok], fusion["gyro_axis"][ok]) ** 2)))
        axis_rms, visual_rms = rms_axis(fusion["axis"]), rms_axis(fusion["visual_axis"])
        rate_rms = float(np.sqrt(np.mean((fusion["rate"][ok] - fusion["gyro_rate"][ok]) ** 2)))
    last = fusion[-1]
    delay = f"{last['delay_ms']:.0f} ms" if math.isfinite(last["delay_ms"]) else "—"
    fused = f"{last['rate']:+.1f} °/s" if math.isfinite(last["rate"]) else "—"
    residual = f"{last['residual']:.1f} °/s" if math.isfinite(last["residual"]) else "—"
    # short enough for the status bar at 1280 px; the gain in the tooltip
    text = (f"aligned {fused} · vs gyro: axis {axis_rms:.2f}° rms (raw {visual_rms:.2f}°), "
            f"rate {rate_rms:.1f} °/s · turn {last['axis_offset']:+.2f}°, residual {residual}, delay {delay}")
    tooltip = (f"the visual estimate through its alignment learnt against the gyro; the alignment turns an "
               f"axis by {last['axis_offset']:+.2f}° and scales the rate about this axis by {last['gain']:.3f}")
    return InertialSummary(text, tooltip)


def camera_settings_text(settings: dict) -> str:
    """What the camera daemon says it streams, for the stream controls' label."""
    parity = f", parity {settings['fec']} %" if "fec" in settings else ""
    return (f"camera streams {float(settings.get('stream_fps', math.nan)):g} frames/s "
            f"{settings.get('image', '?')}, stride {settings.get('flow_stride', '?')}{parity}")


def _seq_lag(newer: int, older: int) -> int:
    return (int(newer) - int(older)) % icd.SEQ_MODULUS


@dataclass
class _Drawn:
    """What the model last handed out, per source (reset on a new source or a new layout)."""

    cells: list = dataclass_field(default_factory=lambda: [None] * icd.N_CAMERAS)
    record: object = None               # the sensor's newest record drawn in the strips and the dial
    station: object = None              # ... and the station's newest estimate drawn with it


class FramePreparer:
    """Each camera's newest frame prepared to draw (`MonitorModel.prepare_frame`: the JPEG decoded, the
    flow field) on a thread of its own as frames arrive, so the window's redraw only hands the views
    what is ready: measured with two cameras, decoding and the field took 0.5 ms of the GUI thread a
    redraw. A frame prepared and then replaced by a newer one before the window took it is counted
    in `skipped`, with the hub's mailbox's own (frames replaced before they were prepared)."""

    def __init__(self, model: "MonitorModel"):
        self.model = model
        self._ready: list[FrameShown | None] = [None] * icd.N_CAMERAS
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.skipped = 0                                # prepared, then replaced before it was taken
        self._hub = None
        self._thread = threading.Thread(target=self._run, name="monitor frames", daemon=True)

    def start(self) -> "FramePreparer":
        self.follow(self.model.hub)
        self._thread.start()
        return self

    def follow(self, hub) -> None:
        """Prepare the frames of `hub` (a new source's) from now on."""
        if self._hub is not None:
            self._hub.remove_sink(self._sink)
        self._hub = hub
        with self._lock:
            self._ready = [None] * icd.N_CAMERAS
        hub.add_sink(self._sink)
        self._wake.set()

    def _sink(self, topic: str, message, t_rx: float) -> None:
        if topic in _IMAGE_TOPIC_SET:
            self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.25)
            self._wake.clear()
            hub = self._hub
            for camera in range(icd.N_CAMERAS):
                try:
                    shown = self.model.prepare_frame(hub, camera)
                except Exception:                       # a frame that cannot be drawn is left out
                    continue
                if shown is None:
                    continue
                with self._lock:
                    if self._ready[camera] is not None:
                        self.skipped += 1
                    self._ready[camera] = shown

    def take(self, cameras: int) -> list[FrameShown]:
        with self._lock:
            out = [f for f in self._ready[:cameras] if f is not None]
            for f in out:
                self._ready[f.camera] = None
        return out

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._hub is not None:
            self._hub.remove_sink(self._sink)
        if self._thread.is_alive():
            self._thread.join(1.0)


_IMAGE_TOPIC_SET = frozenset(IMAGE_TOPICS)


class MonitorModel:
    """What the monitor shows of `hub` (see the module docstring). `source`: the running source
    (its kind, its recorded link rows for a replay), or None."""

    def __init__(self, hub, source=None):
        self.hub, self.source = hub, source
        self.n_cameras = 1                              # the layout: 1, or 2 once camera 1 is seen
        self.time_axis = TIME_AXES[0]
        self.block_px = flowfield.DEFAULT_BLOCK_PX      # the block of the flow field computed for the views ...
        self.flow_field = True                          # ... if they draw it (not the raw detectors)
        self.arrow_style = ArrowStyle()                 # ... and its arrows, as the views draw them
        self.camera_rows = CameraLinkRows()
        self.link_history: dict[str, RingBuffer] = {}   # the link panel's figures, sampled, as plottable fields
        self._drawn = _Drawn()
        self._time_reference = None                     # the newest serial rows: seq and t_rx to sensor time
        self._reported: dict[str, str] = {}             # what stderr was told of each link
        self._shown_ack = None                          # the camera daemon's newest ack handed out
        self.preparer: FramePreparer | None = None      # frames prepared on a thread of their own

    # --- the source and the layout ----------------------------------------------------------------
    def attach(self, hub, source) -> None:
        """A new source on a fresh hub: one camera until it shows a second, everything drawn afresh."""
        self.hub, self.source = hub, source
        if self.preparer is not None:
            self.preparer.follow(hub)
        self.set_cameras(1)
        self.invalidate()

    def set_cameras(self, n: int) -> bool:
        """The layout for `n` cameras (1 or 2); True if it changed (then everything is drawn afresh)."""
        n = max(1, min(int(n), icd.N_CAMERAS))
        if n == self.n_cameras:
            return False
        self.n_cameras = n
        self.invalidate()
        return True

    def invalidate(self) -> None:
        """Draw everything afresh at the next call (a new layout or source, a pause, a new time axis)."""
        self._drawn = _Drawn()
        self.camera_rows.reset()

    def redraw_estimate(self) -> None:
        """The estimate is drawn again at the next `estimate` call, even without a new record."""
        self._drawn.record = self._drawn.station = None

    def cameras_seen(self) -> int:
        """How many cameras the hub has seen (1 + the highest camera index of a CELLS record or a
        frame); a few dict lookups, no iteration over the hub's topics."""
        hub = self.hub
        highest = max(hub.keys(topics.SERIAL_CELLS), default=0)
        for i in range(icd.N_CAMERAS - 1, highest, -1):
            if hub.count(IMAGE_TOPICS[i]):
                return i + 1
        return highest + 1

    def follow_cameras(self) -> bool:
        """Switch to two cameras once the hub has seen camera 1; True if the layout changed."""
        seen = self.cameras_seen()
        changed = seen > self.n_cameras and self.set_cameras(seen)
        if self.n_cameras > 1:
            self.camera_rows.watch(self.hub, range(self.n_cameras))
        return changed

    @property
    def is_replay(self) -> bool:
        return getattr(self.source, "kind", "") == "replay"

    # --- the camera frames --------------------------------------------------------------------------
    def frames(self) -> list[FrameShown]:
        """Each camera's frame not taken yet, decoded, with its flow field; a frame whose image did
        not arrive is left out (the view keeps the previous picture). With `prepare_frames()` these
        are the frames its thread prepared; without, they are prepared here."""
        if self.preparer is not None:
            return self.preparer.take(self.n_cameras)
        out = []
        for camera in range(self.n_cameras):
            shown = self.prepare_frame(self.hub, camera)
            if shown is not None:
                out.append(shown)
        return out

    def prepare_frames(self) -> FramePreparer:
        """Prepare the frames on a thread of their own from now on (`FramePreparer`); `stop()` ends it."""
        if self.preparer is None:
            self.preparer = FramePreparer(self).start()
        return self.preparer

    def stop(self) -> None:
        if self.preparer is not None:
            self.preparer.stop()
            self.preparer = None

    def skipped_frames(self) -> int:
        """Camera frames that were not drawn because a newer one of the same camera arrived first."""
        return self.hub.dropped() + (self.preparer.skipped if self.preparer is not None else 0)

    def prepare_frame(self, hub, camera: int) -> FrameShown | None:
        """Camera `camera`'s frame not taken yet from `hub`, decoded, with its flow field (None: no
        new frame, or one whose image did not arrive)."""
        received = hub.take(IMAGE_TOPICS[camera])
        if received is None:
            return None
        frame = received.frame
        image, missing = decode_image(frame.image)
        if image is None and not frame.complete:
            return None
        flow = frame.flow.values if frame.flow is not None else None
        stride = frame.flow.stride if frame.flow is not None else 1
        v_over_d = None
        if camera == 0:
            translation = frame.translation
            v_over_d = topics.v_over_d_text(translation.v_over_d) if translation is not None else ""
        field = flow_field(flow, stride, self.block_px) if self.flow_field else None
        arrows = field_arrows(field, self.arrow_style) if field is not None else None
        return FrameShown(camera, image, missing, flow, stride, field, v_over_d, received.t_rx, arrows)

    # --- the profiles ----------------------------------------------------------------------------
    def profiles(self) -> list[ProfileShown]:
        """Each camera's newest CELLS record not drawn yet, with its zero-crossing."""
        out = []
        for camera in range(self.n_cameras):
            record = self.hub.newest(topics.SERIAL_CELLS, key=camera)
            if record is None or record is self._drawn.cells[camera]:
                continue                                # nothing new from this camera since the last redraw
            self._drawn.cells[camera] = record
            axon = np.asarray(record.axon, dtype=np.float64)
            valid = bool(record.flags & FLAG_AXIS_VALID)
            out.append(ProfileShown(camera, axon, record.dendrites, zero_crossing(axon).azimuth_deg,
                                    record.axis_deg, record.rate_dps, "" if valid else "no valid estimate"))
        return out

    # --- the estimate of the dial and the strip charts ----------------------------------------------
    def estimate_topics(self) -> tuple[str, str, int | None]:
        """(the sensor's topic, the station's, the key): the ARM's fused estimate when the sender
        has one, else camera 0's."""
        if self.hub.count(topics.SERIAL_ESTIMATE) > 0:
            return topics.SERIAL_ESTIMATE, topics.STATION_ESTIMATE, None
        return topics.SERIAL_CELLS, topics.STATION_CELLS, 0

    def estimate(self, now: float, seconds: float = HISTORY_S) -> EstimateShown | None:
        """What the dial and the strips show, over the last `seconds`; None when nothing is new
        since the last call (neither the sensor's newest record nor the station's estimate)."""
        hub, two = self.hub, self.n_cameras > 1
        topic, station_topic, key = self.estimate_topics()
        record = hub.newest(topic, key=key)
        station = hub.newest(station_topic, key=key)
        if record is None or (record is self._drawn.record and station is self._drawn.station):
            return None
        rows = hub.history(topic, seconds, key=key)
        if not rows.size:
            return None
        self._drawn.record, self._drawn.station = record, station
        self._time_reference = rows
        t = self.x_of(rows, now)
        prefix = "fused " if topic == topics.SERIAL_ESTIMATE and two else "camera 0 " if two else ""
        sent_name, other_curve, other_name, dial_other = self._other(record, station, station_topic, key, prefix,
                                                                    now, seconds)
        truth = hub.history(topics.SIM_TRUTH, seconds)
        if truth.size:
            truth_curve = (self.x_of(truth, now), truth["axis"], truth["rate"])
            sample = hub.newest(topics.SIM_TRUTH)
            truth_axis, truth_text = float(truth["axis"][-1]), sample.translation_text() if sample is not None else ""
        else:
            truth_curve = truth_axis = truth_text = None
        fusion = hub.history(topics.FUSION_ESTIMATE, seconds)
        gyro = (self.x_of(fusion, now), fusion["gyro_axis"], fusion["gyro_rate"]) if fusion.size else None
        # paused, the charts hold the whole kept history; the inertial line stays the last 10 s
        inertial = inertial_summary(fusion[fusion["t_rx"] >= now - HISTORY_S] if seconds > HISTORY_S else fusion)
        strips = StripsShown(t, rows["axis"], rows["rate"], truth_curve, other_curve, gyro, sent_name, other_name,
                             float(t[-1]) if self.sensor_axis else None)
        camera_axes = tuple(r.axis_deg if r is not None and r.flags & FLAG_AXIS_VALID else math.nan
                            for r in self._drawn.cells[:self.n_cameras]) if two else ()
        dial = DialShown(record.axis_deg, record.rate_dps, bool(record.flags & FLAG_AXIS_VALID), truth_axis,
                         f"{sent_name}  axis", camera_axes,
                         REASON_TRANSLATION if record.flags & FLAG_TRANSLATION else "", dial_other,
                         float(fusion["gyro_axis"][-1]) if fusion.size else None)
        return EstimateShown(strips, dial, inertial, truth_text, float(rows["t_rx"][-1]))

    def _other(self, record, station, station_topic: str, key, prefix: str, now: float, seconds: float):
        """(the sensor's estimate's name, the other estimator's curve, its name in the legends, its
        reading on the dial) from the station's recomputation of these records. Without any station
        row (its recomputation raised from the start) there is no other estimate and the sensor's is
        "estimate (sensor)"; a station lagging more than STATION_LAG_FRAMES behind the record has
        stopped: its curve stays (what it made), the dial says "not recomputed"."""
        if station is None:
            return f"{prefix}estimate (sensor)", None, None, None
        other = station.other
        derived = self.hub.history(station_topic, seconds, key=key)
        curve = (self.x_of(derived, now), derived[f"{other}_axis"], derived[f"{other}_rate"])
        sent_name, other_name = estimate_names(station, prefix)
        no_sums = other == "gradient" and not station.sums
        if _seq_lag(record.seq, station.seq) > STATION_LAG_FRAMES:
            dial = (other_name, math.nan, math.nan, False, NOT_RECOMPUTED_NOTE)
        else:
            estimate = station.estimate(other)
            note = "no sums" if no_sums else getattr(estimate, "reason", "")
            dial = (other_name, estimate.axis_deg, estimate.rate_dps, bool(estimate.flags & FLAG_AXIS_VALID), note)
        return sent_name, curve, f"{other_name}: no sums" if no_sums else other_name, dial

    # --- the strip charts' time axis --------------------------------------------------------------
    @property
    def sensor_axis(self) -> bool:
        return self.time_axis == "sensor"

    def x_of(self, rows: np.ndarray, now: float) -> np.ndarray:
        """The strip charts' x of these rows: receive time before now, or the sensor's clock (t_us of
        the row, or of the serial record with its seq; the receive time mapped through the newest
        records for rows with neither, e.g. the links')."""
        if not self.sensor_axis:
            return rows["t_rx"] - now
        names = rows.dtype.names
        if "t_us" in names:
            return rows["t_us"] / 1e6
        ref = self._time_reference
        if ref is None or not ref.size:
            return np.full(rows.size, np.nan)
        if "seq" in names:
            return np.interp(rows["seq"].astype(np.float64), ref["seq"].astype(np.float64), ref["t_us"] / 1e6,
                             left=np.nan, right=np.nan)
        return np.interp(rows["t_rx"], ref["t_rx"], ref["t_us"] / 1e6, left=np.nan, right=np.nan)

    # --- the links -------------------------------------------------------------------------------------
    def link_rows(self) -> list:
        """The link panel's rows: every link, and with two cameras each camera's rows after its link's.
        A replay shows the link rows the recording wrote at its position (the health the operator
        saw then; a file without them: the rates of what the replay delivers)."""
        recorded = getattr(self.source, "recorded_links", None)
        snapshots = (recorded() if recorded is not None else None) or self.hub.link_snapshots()
        if self.n_cameras > 1:
            return self.camera_rows.rows(self.hub, range(self.n_cameras), snapshots)
        return self.camera_rows.with_bus_check(self.hub, snapshots)

    def link_problems(self) -> list[str]:
        """One sentence per link that cannot do its job now: not open (with its own reason and that
        it retries), or refusing senders not in --allow. A replay's links have none."""
        out = []
        if self.is_replay:
            return out
        for link in self.hub.links.values():
            stats = getattr(link, "stats", None)
            if stats is None:
                continue
            status = stats.status or ""
            if not stats.connected and ("cannot open" in status or "vanished" in status):
                out.append(f"{link_label(link)}: {link_trouble(link, status, 'vanished' in status)}")
            refused = getattr(link, "refused_from", None)
            if refused is not None:
                n = stats.snapshot().counters.get("not_allowed", 0)
                out.append(f"{link_label(link)}: {n:,} datagrams refused from {refused} (not in --allow)")
        return out

    def new_problems(self, problems: list[str]) -> list[str]:
        """The problems stderr has not been told yet: each link's trouble once, and again when its
        kind changes (a count of refused datagrams growing is not a new trouble)."""
        out = []
        for line in problems:
            name, what = line.split(": ", 1)
            kind = what.split(" (")[0] if "refused" not in what else "refused"
            if self._reported.get(name) != kind:
                self._reported[name] = kind
                out.append(line)
        return out

    def sample_links(self, snapshots) -> None:
        """The link rows' figures, kept (as `/link/<name>` fields) over the kept history."""
        now = self.hub.clock()
        for s in snapshots:
            ring = self.link_history.get(s.name)
            if ring is None:
                ring = self.link_history[s.name] = RingBuffer(LINK_DTYPE, int(KEPT_S / LINK_PANEL_PERIOD_S) + 64)
            age = s.last_seen_age_s if math.isfinite(s.last_seen_age_s) else math.nan
            ring.push((now, s.messages_per_s, s.bytes_per_s / 1000.0, s.loss_percent, age))

    def new_camera_ack(self):
        """The camera daemon's newest ack with its settings, if not handed out yet; else None."""
        ack = getattr(getattr(self.source, "control", None), "last_ack", None)
        if ack is None or ack is self._shown_ack or not ack.settings:
            return None
        self._shown_ack = ack
        return ack

    def forget_camera_ack(self) -> None:
        """Hand out the newest ack again (the controls were reset)."""
        self._shown_ack = None

    # --- any numeric field --------------------------------------------------------------------------
    def field_catalogue(self) -> list:
        """Every series topic the hub has (per camera where keyed) with its numeric fields, and the links'."""
        out = []
        for topic in self.hub.topics():
            spec = topics.stream_spec(topic)
            if spec.kind != "series":
                continue
            names = numeric_fields(spec.dtype)
            for key in self.hub.keys(topic):
                out.append((topic, key, [FieldRef(topic, key, c, i) for c, i in names]))
        for name in self.link_history:
            topic = LINK_PREFIX + name
            out.append((topic, None, [FieldRef(topic, None, c, i) for c, i in numeric_fields(LINK_DTYPE)]))
        return out

    def field_rows(self, ref: FieldRef, seconds: float) -> np.ndarray:
        if ref.topic.startswith(LINK_PREFIX):
            ring = self.link_history.get(ref.topic[len(LINK_PREFIX):])
            return ring.since(self.hub.clock() - seconds) if ring is not None else np.zeros(0, LINK_DTYPE)
        return self.hub.history(ref.topic, seconds, key=ref.key)

    def field_series(self, refs, now: float, seconds: float) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(label, x, y) of each field over the last `seconds` (a field its topic lacks: left out)."""
        series, rows_of = [], {}
        for ref in refs:
            where = (ref.topic, ref.key)
            if where not in rows_of:                    # one copy per topic and camera, however many fields
                rows_of[where] = self.field_rows(ref, seconds)
            rows = rows_of[where]
            try:
                y = ref.values(rows) if rows.size else np.zeros(0)
            except (ValueError, IndexError):            # a layout's field this topic does not have
                continue
            t = self.x_of(rows, now) if rows.size else np.zeros(0)
            series.append((ref.label, t, y))
        return series

    # --- figures for --stats ------------------------------------------------------------------------
    def link_stats(self) -> dict:
        """Every link's snapshot, by name."""
        return {s.name: {"messages": s.messages, "messages_per_s": s.messages_per_s, "bytes_per_s": s.bytes_per_s,
                         "loss_percent": s.loss_percent, "last_seen_age_s": s.last_seen_age_s,
                         "counters": s.counters} for s in self.hub.link_snapshots()}

    def camera_row_stats(self) -> dict:
        """With two cameras each camera's share of its link (its link panel rows); {} with one."""
        if self.n_cameras < 2:
            return {}
        return {row.name: {"messages_per_s": row.messages_per_s, "loss_percent": row.loss_percent,
                           "last_seen_age_s": row.last_seen_age_s} for row in self.link_rows() if " cam" in row.name}

    def estimators(self) -> dict:
        """Which estimator the sensor's records carry, whether they had the gradient sums, and how many
        records the station could not recompute."""
        station = self.hub.newest(topics.STATION_CELLS, key=0)
        arm = self.hub.arm                             # None in a hub made without the station's stage
        return {"sent": station.primary if station is not None else None,
                "sums": bool(station.sums) if station is not None else None,
                "station_errors": getattr(arm, "errors", None)}

    def bus_check(self) -> dict:
        """Per camera heard on both links: the CAN bus's dendrites against the serial ones."""
        now, out = self.hub.clock(), {}
        for camera in self.hub.bus_check.cameras():
            a = self.hub.bus_check.summary(camera, now)
            out[str(camera)] = {"compared": a.compared_total, "disagreed": a.disagreed_total,
                                "compared_last_10_s": a.compared, "worst": a.worst, "allowed": a.worst_tolerance}
        return out
