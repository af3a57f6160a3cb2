"""The visual estimate beside the flight controller's gyros, on the station (issue 13's fusion).

A processor of the hub (`processors`), fed with every gyro message (`/mavlink/HIGHRES_IMU`, or
SCALED_IMU / RAW_IMU when that is what the autopilot sends, both in mrad/s) and every visual
estimate (the ARM's fused ESTIMATE when the sender has one, else camera 0's CELLS records). It
keeps:

- `/station/gyro`: each gyro sample as the project's rotation vector in camera-0 axes (°/s,
  `sensor_core.inertial.gyro_rotation_vector`), its axis and rate as the sensor would report them;
- `/fusion/estimate` (recorded), once a gyro has been heard: per visual estimate, its axis and rate
  through the camera's alignment learnt online against the gyro (`AlignmentCalibrator`: a 2 x 2
  map of the equatorial rotation by recursive least squares, 10 s memory, frozen while the visual
  estimate is invalid or the motion too slow; it takes out a lens or a mount off its nominal and
  the rate gain), the alignment itself and its residual, the visual estimate as it came, the
  gyro's rate on the visual axis, the gyro's axis, and the delay of the visual estimate behind the
  gyro, measured every DELAY_EVERY_S by cross-correlation over the last DELAY_WINDOW_S
  (`estimate_delay`), by which the gyro is shifted before the two are compared.

Times are the station's receive times of both streams, so the delay is the visual pipeline's
(the EMD low-pass, the estimator's low-pass) plus the serial link's latency less the MAVLink
link's. No Qt here.
"""

from __future__ import annotations

import math
import threading
from collections import deque

import numpy as np

from sensor_core.config import FPS
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_VALID
from sensor_core.inertial import (AlignmentCalibrator, estimate_delay, gyro_axis_rate, gyro_rotation_vector,
                                  rate_on_axis)

from transports.sensor_time import sensor_t_us

from groundstation import topics
from groundstation.topics import FusionEstimate, GyroSample

GYRO_MESSAGES = {"HIGHRES_IMU": 1.0, "SCALED_IMU": 1e-3, "RAW_IMU": 1e-3}     # name -> rad/s per unit
GYRO_HISTORY_S = 12.0
GYRO_HOLD_S = 0.05                  # a visual estimate newer than the newest gyro sample takes that sample
DELAY_WINDOW_S = 10.0
DELAY_EVERY_S = 2.0
DELAY_MAX_LAG_S = 0.2
DELAY_STEP_S = 0.001
MIN_DELAY_CORRELATION = 0.5         # a weaker peak is not a delay measurement (no motion, no gyro)
VALID = FLAG_AXIS_VALID | FLAG_RATE_VALID


class StationInertial:
    """Gyro samples and the fused estimate (see the module); a hub processor
    (`processors.Processor`, "inertial")."""

    GYRO_TOPICS = tuple(topics.mavlink_topic(name) for name in GYRO_MESSAGES)
    name = "inertial"
    replaces = False

    def __init__(self) -> None:
        self.alignment = AlignmentCalibrator(FPS)
        self.gyro: deque = deque()
        self.visual: deque = deque()                 # (t_rx, rate) of valid visual estimates, for the delay
        self.delay_s = math.nan
        self.errors = 0
        self._gain = 1.0                             # the alignment's scale about the newest valid axis
        self._next_delay = 0.0
        self._fused_source: str | None = None        # SERIAL_ESTIMATE once one came, else SERIAL_CELLS
        self._lock = threading.Lock()                # the gyro and the visual estimates come on two links' threads

    def consumes(self, topic: str) -> bool:
        return topic in self.GYRO_TOPICS or topic in (topics.SERIAL_ESTIMATE, topics.SERIAL_CELLS)

    def process(self, topic: str, message, t_rx: float):
        """The hub's call: `feed`'s derived message to publish back, or None."""
        derived = self.feed(topic, message, t_rx)
        return None if derived is None else (derived,)

    def feed(self, topic: str, message, t_rx: float):
        """(topic, derived message) or None."""
        with self._lock:
            return self._feed(topic, message, t_rx)

    def _feed(self, topic: str, message, t_rx: float):
        if topic in self.GYRO_TOPICS:
            return self._gyro(message, t_rx)
        if topic == topics.SERIAL_ESTIMATE:
            self._fused_source = topic
        elif topic != topics.SERIAL_CELLS or self._fused_source is not None or message.camera != 0:
            return None
        if not self.gyro:
            return None                          # no flight controller (yet): nothing to fuse with
        return self._visual(message, t_rx)

    def _gyro(self, message, t_rx: float):
        scale = GYRO_MESSAGES[message.name]
        f = message.fields
        try:
            p, q, r = (float(f["xgyro"]) * scale, float(f["ygyro"]) * scale, float(f["zgyro"]) * scale)
        except (KeyError, TypeError, ValueError):
            return None
        vector = gyro_rotation_vector(p, q, r)
        if not np.all(np.isfinite(vector)):
            return None
        axis, rate = gyro_axis_rate(vector)
        sample = GyroSample(t_rx, tuple(float(v) for v in vector), float(axis), float(rate))
        self.gyro.append(sample)
        while self.gyro and self.gyro[0].t_rx < t_rx - GYRO_HISTORY_S:
            self.gyro.popleft()
        return topics.STATION_GYRO, sample

    def _gyro_at(self, t: float) -> np.ndarray | None:
        """The gyro vector at station time t (linear between samples), None outside the history."""
        g = self.gyro
        if g and g[-1].t_rx < t <= g[-1].t_rx + GYRO_HOLD_S:
            return np.asarray(g[-1].vector)             # newer than the newest sample: hold it
        if len(g) < 2 or not g[0].t_rx <= t <= g[-1].t_rx:
            return None
        # the newest samples are the ones wanted: walk back from the end
        i = len(g) - 1
        while i > 0 and g[i - 1].t_rx > t:
            i -= 1
        a, b = g[i - 1], g[i]
        w = 0.0 if b.t_rx == a.t_rx else (t - a.t_rx) / (b.t_rx - a.t_rx)
        return (1 - w) * np.asarray(a.vector) + w * np.asarray(b.vector)

    def _visual(self, record, t_rx: float):
        valid = (record.flags & VALID) == VALID and math.isfinite(record.axis_deg) and math.isfinite(record.rate_dps)
        if valid:
            self.visual.append((t_rx, record.rate_dps, record.axis_deg))
            while self.visual and self.visual[0][0] < t_rx - DELAY_WINDOW_S:
                self.visual.popleft()
        if t_rx >= self._next_delay:
            self._next_delay = t_rx + DELAY_EVERY_S
            self._measure_delay()
        delay = self.delay_s if math.isfinite(self.delay_s) else 0.0
        vector = self._gyro_at(t_rx - delay)
        gyro_on_axis = gyro_axis = math.nan
        if vector is not None:
            gyro_axis = float(gyro_axis_rate(vector)[0])
            if valid:
                gyro_on_axis = float(rate_on_axis(vector, record.axis_deg))
        cal = self.alignment
        axis = rate = visual_axis = visual_rate = math.nan
        if valid:
            visual_axis, visual_rate = float(record.axis_deg), float(record.rate_dps)
            t = math.radians(visual_axis)
            cal.update((visual_rate * math.cos(t), visual_rate * math.sin(t)),
                       (vector[0], vector[1]) if vector is not None else (math.nan, math.nan), vector is not None)
            axis, rate = cal.aligned(visual_axis, visual_rate)
            self._gain = cal.scale_on_axis(visual_axis)
        return topics.FUSION_ESTIMATE, FusionEstimate(
            record.seq, sensor_t_us(record), axis, rate, visual_rate, self._gain, gyro_on_axis, gyro_axis,
            1000.0 * self.delay_s, cal.updates, visual_axis, cal.axis_offset_deg, cal.residual_dps,
            cal.elements)

    def _measure_delay(self) -> None:
        if len(self.visual) < 64 or len(self.gyro) < 64:
            return
        t_g = np.array([s.t_rx for s in self.gyro])
        gyro_xy = np.array([s.vector for s in self.gyro])[:, :2]
        t_v, rate_v, axis_v = (np.array(c) for c in zip(*self.visual))
        visual_xy = rate_v[:, None] * np.stack([np.cos(np.radians(axis_v)), np.sin(np.radians(axis_v))], axis=1)
        # both equatorial rotations on one fixed line, the gyro's direction of most motion (the visual
        # rate is signed about its own axis, which may step: on a line of its own it would not follow
        # the gyro's rate on a fixed one)
        _, vectors = np.linalg.eigh(gyro_xy.T @ gyro_xy)
        line = vectors[:, -1]
        delay, peak = estimate_delay(t_g, gyro_xy @ line, t_v, visual_xy @ line, DELAY_MAX_LAG_S, DELAY_STEP_S)
        if math.isfinite(delay) and peak >= MIN_DELAY_CORRELATION:
            self.delay_s = float(delay)
