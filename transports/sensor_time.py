"""The sensor's clock as a session's time line: u32 wire values unwrapped into a monotone 64-bit time.

The serial records carry `t_us` and `seq` as u32 counters (docs/icd.md section 1): t_us wraps every
2³² µs = 71.6 minutes, seq after 142 days at 350 Hz. `SensorClock` turns a stream of one sensor
clock's wire values (a camera's CELLS, its STATUS, the ARM's ESTIMATE, a camera's UDP META) into `SensorTime`: the
unwrapped t_us and seq and the boot (`epoch`) the record belongs to. It is the one unwrapping of the
project: the hub stamps every serial record it is given, and the recorder, replay, export, `info`
and the Foxglove bridge read that stamp, or stamp a record that has none (a file of an older release)
the same way from its receive time.

The rules, with p the newest wire t_us, v the record's, d = (v − p) mod 2³² its advance and e the
receive time elapsed since the newest record (the station's clock):

- d ≤ e + SLACK_US: the clock moved forward by d (a wrap when v < p). A wrap during a burst of lost
  records is still found: the advance across the wrap matches the time the station waited.
- otherwise, if the record is at most LATE_US older than the newest (2³² − d ≤ LATE_US): a late
  record (STATUS carries a frame's time, not a newer one); it gets its own earlier time, the newest
  stays.
- otherwise the sensor rebooted: its clock jumped back (or ahead) by more than the station's clock
  allows. A new epoch starts: counted, marked on its first record (`event`), and placed on the time
  line e after the newest record of the previous boot, so two boots never share a time and the
  time line never runs backwards.

Without a receive time (None) a forward advance of less than half the modulus counts as forward.
"""

from __future__ import annotations

import argparse
import dataclasses
import operator
import threading
from dataclasses import dataclass, replace

from . import icd
from .codecs import Frame, StatusRecord

MODULUS = icd.SEQ_MODULUS           # t_us and seq on serial are u32
FRAME_T_MODULUS = 2**64             # UDP META's t_us is a u64: it never wraps, but the sensor may reboot
LATE_US = 250_000                   # a record this much older than the newest is late, not a new boot
SLACK_US = 2_000_000                # what the sensor clock may advance beyond the station's clock
WRAP, REBOOT = "wrap", "reboot"
# a simulated sensor (transports.standin) reboots no sooner: a boot shorter than LATE_US could not
# be told from a late record by its clock's jump back
MIN_REBOOT_AFTER_S = 1.0


@dataclass(frozen=True, slots=True)
class SensorTime:
    """A record's place on the session's time line: `t_us` the unwrapped sensor time (µs, monotone
    across wraps and boots), `seq` the unwrapped seq, `epoch` the boot (0: the first the station
    heard), `event` WRAP or REBOOT on the first record after one, else ""."""

    t_us: int
    seq: int
    epoch: int = 0
    event: str = ""


class SensorClock:
    """One sensor clock's wire values to SensorTime (see the module docstring); counts `wraps` and
    `reboots`. `modulus`: of t_us; seq is a u32 everywhere."""

    def __init__(self, modulus: int = MODULUS, seq_modulus: int = MODULUS):
        self.modulus = modulus
        self.seq_modulus = seq_modulus
        self.wraps = 0
        self.reboots = 0
        self._wire: int | None = None       # the newest record's wire t_us and seq, and their unwrapped
        self._seq_wire = 0
        self._t = 0
        self._seq = 0
        self._rx: float | None = None
        self._epoch = 0

    def stamp(self, t_us: int, seq: int, t_rx: float | None = None) -> SensorTime:
        m = self.modulus
        t_us, seq = int(t_us) % m, int(seq) % self.seq_modulus
        if self._wire is None:
            self._take(t_us, seq, t_us, seq, t_rx)
            return SensorTime(t_us, seq, 0)
        d = (t_us - self._wire) % m
        elapsed = None if t_rx is None or self._rx is None else max(0.0, (t_rx - self._rx) * 1e6)
        forward = d < m // 2 if elapsed is None else d <= elapsed + SLACK_US
        if d == 0 or forward:
            event = WRAP if t_us < self._wire else ""
            self.wraps += event == WRAP
            self._take(t_us, seq, self._t + d, self._seq + self._seq_advance(seq), t_rx)
            return SensorTime(self._t, self._seq, self._epoch, event)
        back = m - d
        if back <= LATE_US:                 # late: its own time, the newest stays the newest
            return SensorTime(self._t - back, self._seq + self._seq_advance(seq), self._epoch)
        self.reboots += 1
        self._epoch += 1
        self._take(t_us, seq, self._t + max(1, round(elapsed or 0)), self._seq + 1, t_rx)
        return SensorTime(self._t, self._seq, self._epoch, REBOOT)

    def _seq_advance(self, seq: int) -> int:
        """seq's step within one boot: forward up to half the modulus, else a late record's step back."""
        m = self.seq_modulus
        d = (seq - self._seq_wire) % m
        return d if d < m // 2 else d - m

    def _take(self, t_us: int, seq: int, t: int, unwrapped_seq: int, t_rx: float | None) -> None:
        self._wire, self._seq_wire, self._t, self._seq = t_us, seq, t, unwrapped_seq
        if t_rx is not None:
            self._rx = t_rx


def clock_key(record) -> int | str:
    """Which sensor clock a record reads: its camera's CELLS (the camera), its STATUS ("status
    <camera>"), the ARM's fused estimates ("estimate"), or its UDP frames ("frames <camera>": META's
    u64 t_us). Each stream is followed apart: one odd record of a 1 Hz stream (a STATUS stamped with
    another camera's newer frame) must not make a camera's CELLS look rebooted."""
    if isinstance(record, Frame):
        return stream_key("frames", record.meta.camera if record.meta is not None else 0)
    if isinstance(record, StatusRecord):
        return stream_key("status", record.camera)
    camera = getattr(record, "camera", None)
    return stream_key("estimate") if camera is None else stream_key("cells", camera)


def stream_key(stream: str, camera: int = 0) -> int | str:
    """The clock key of a stream ("cells", "status", "estimate", "frames") of a camera (`clock_key`)."""
    if stream == "cells":
        return int(camera)
    return "estimate" if stream == "estimate" else f"{stream} {int(camera)}"


_REBUILD: dict[type, tuple | None] = {}     # a record type -> (sensor_time's place, its fields' getter)


def _with_sensor_time(record, sensor_time):
    """`dataclasses.replace(record, sensor_time=...)` without its per-call look at the fields (a
    serial record is stamped 700 times a second with two cameras): the type's positional fields are
    read once and kept. A type with a field that is not a plain positional one goes through replace."""
    cls = type(record)
    rebuild = _REBUILD.get(cls, False)
    if rebuild is False:
        fields = dataclasses.fields(cls)
        plain = len(fields) > 1 and all(f.init and not f.kw_only for f in fields)
        names = [f.name for f in fields]
        rebuild = _REBUILD[cls] = (names.index("sensor_time"), operator.attrgetter(*names)) if plain else None
    if rebuild is None:
        return replace(record, sensor_time=sensor_time)
    at, values = rebuild
    row = list(values(record))
    row[at] = sensor_time
    return cls(*row)


class SensorClocks:
    """A SensorClock per clock key (`clock_key`); `stamp(record, t_rx)` returns the record (a serial
    record, or a Frame by its META) with its `sensor_time` set (a record that has one, or a frame
    without META, is returned as it is)."""

    def __init__(self):
        self.clocks: dict = {}
        self._lock = threading.Lock()       # links stamp on their own threads (a recorder's offer)

    def stamp(self, record, t_rx: float | None = None):
        if record.sensor_time is not None:
            return record
        with self._lock:
            return self._stamp(record, t_rx)

    def _stamp(self, record, t_rx: float | None):
        if isinstance(record, Frame):
            if record.meta is None:
                return record
            t_us, seq, modulus = record.meta.t_us, record.meta.seq, FRAME_T_MODULUS
        else:
            # a record of a clock of its own names it (the simulator's truth: "truth", META's u64 time)
            t_us, seq, modulus = record.t_us, record.seq, getattr(record, "t_modulus", MODULUS)
        key = getattr(record, "sensor_clock", None) or clock_key(record)
        clock = self.clocks.get(key)
        if clock is None:
            clock = self.clocks[key] = SensorClock(modulus)
        return _with_sensor_time(record, clock.stamp(t_us, seq, t_rx))

    def counts(self) -> dict:
        """key -> {"wraps": n, "reboots": n}."""
        return {key: {"wraps": c.wraps, "reboots": c.reboots}
                for key, c in sorted(self.clocks.items(), key=lambda kc: str(kc[0]))}


# --- the simulated sensor's clock options (sensor-standin, groundstation --simulate) --------------

def check_clock_options(start_t_us: int = 0, reboot_after_s: float | None = None) -> None:
    """ValueError with one sentence for a simulated clock that cannot be (the stand-in's options)."""
    if not 0 <= start_t_us < MODULUS:
        raise ValueError(f"the sensor clock is a u32: 0..{MODULUS - 1} us, got {start_t_us!r}")
    if reboot_after_s is not None and not reboot_after_s >= MIN_REBOOT_AFTER_S:
        raise ValueError(f"a simulated reboot comes at least {MIN_REBOOT_AFTER_S:g} s after the start, "
                         f"got {reboot_after_s!r}")


def _start_t_us(text: str) -> int:
    value = int(text)                                  # ValueError: argparse says "invalid value"
    try:
        check_clock_options(start_t_us=value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def _reboot_after(text: str) -> float:
    value = float(text)
    try:
        check_clock_options(reboot_after_s=value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def add_clock_options(group) -> None:
    """`--start-t-us N` and `--reboot-after S` on an argparse parser or group (args.start_t_us,
    args.reboot_after): a wrap of the u32 t_us, or a reboot, in seconds."""
    group.add_argument("--start-t-us", type=_start_t_us, default=0, metavar="N",
                       help="the sensor clock's t_us at its first frame, 0..4294967295 (default 0): 4294000000 "
                            "wraps the serial link's u32 t_us after 0.97 s")
    group.add_argument("--reboot-after", type=_reboot_after, default=None, metavar="S",
                       help=f"the simulated sensor reboots after S seconds (at least {MIN_REBOOT_AFTER_S:g}): its seq "
                            "and t_us start again from 0")


def sensor_t_us(record) -> int:
    """A record's sensor time on the session's time line: its stamp's, else its wire t_us (a frame's
    META's; 0 for a frame without META)."""
    st = record.sensor_time
    if st is not None:
        return st.t_us
    if isinstance(record, Frame):
        return record.meta.t_us if record.meta is not None else 0
    return record.t_us
