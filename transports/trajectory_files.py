"""Trajectory files: a flight to replay, read into a `sensor_core.trajectory.SampledTrajectory`.

Two formats, chosen by the file's extension (`read_trajectory`):

- CSV (`.csv`, `read_csv_trajectory`, `write_csv_trajectory`): a header line naming the columns,
  then one sample a line. The columns needed are t_s, x_m, y_m, z_m (NED position, m) and qw, qx,
  qy, qz (the attitude, body FRD -> NED, scalar first), in any order; other columns are ignored, so
  a spreadsheet's extra columns or a logger's do no harm. Lines whose first non-blank character is
  '#' are comments, blank lines are skipped. The writer puts a comment line first and writes every
  number with repr (the shortest text that reads back to the same float), so a written file reads
  back to the same samples.
- PX4 ULog (`.ulg`, `read_ulog_trajectory`, with pyulog): the topics vehicle_local_position
  (timestamp in us, x, y, z NED) and vehicle_attitude (timestamp, q[0..3], w first, body FRD ->
  NED), instance 0 of each. The two topics are logged at their own times, so one is resampled onto
  the other's: the position onto the attitude's timestamps. The position is the smoother signal
  (twice integrated acceleration) and a cubic spline through it loses next to nothing between
  samples, while interpolating the attitude onto the (usually slower) position times would throw
  away the rotation's detail, which is what the sensor measures. Only attitude samples inside the
  position's time span are kept (no extrapolation); the times start at the first of them, and the
  log time of that sample (s since boot) is the trajectory's t_offset_s. Position samples PX4 marks
  invalid (xy_valid / z_valid false, where the log has those fields) or that are not finite are
  dropped first: before the estimator converges its position is not a flight.

A user's bad file is a `ValueError` with one sentence naming the file and what is wrong (a missing
file, one that is not CSV or ULog, missing columns or topics, a bad number, times that do not
increase), never a traceback: the command lines print it and exit 2.

I/O lives here and not in sensor_core, which is pure computation.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
from pathlib import Path

import numpy as np

from sensor_core.trajectory import CubicSpline, SampledTrajectory, Trajectory

#: the columns of a trajectory CSV, in the order the writer puts them
CSV_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz")
POSITION_TOPIC = "vehicle_local_position"
ATTITUDE_TOPIC = "vehicle_attitude"
POSITION_FIELDS = ("x", "y", "z")
ATTITUDE_FIELDS = ("q[0]", "q[1]", "q[2]", "q[3]")
#: PX4's validity flags of vehicle_local_position, used where the log has them
POSITION_VALID_FIELDS = ("xy_valid", "z_valid")
US_PER_S = 1e6
EXTENSIONS = {".csv": "CSV", ".ulg": "ULog"}


def read_trajectory(path) -> SampledTrajectory:
    """A trajectory file by its extension: .csv (`read_csv_trajectory`) or .ulg (`read_ulog_trajectory`)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return read_csv_trajectory(path)
    if suffix == ".ulg":
        return read_ulog_trajectory(path)
    raise ValueError(f"trajectory file {str(path)!r} has the extension {suffix or '(none)'!r}; "
                     f"a trajectory is read from {' or '.join(f'{e} ({k})' for e, k in EXTENSIONS.items())}")


def _checked_file(path: Path) -> None:
    if not path.exists():
        raise ValueError(f"trajectory file {str(path)!r} does not exist")
    if not path.is_file():
        raise ValueError(f"trajectory file {str(path)!r} is not a file")


def _trajectory(path: Path, t, position, quaternion, t_offset_s: float = 0.0) -> SampledTrajectory:
    """The SampledTrajectory of checked samples; what it still refuses is named with the file."""
    try:
        return SampledTrajectory(t, position, quaternion, source=str(path), t_offset_s=t_offset_s)
    except ValueError as exc:
        raise ValueError(f"trajectory file {str(path)!r}: {exc}") from None


def _increasing(path: Path, t: np.ndarray, where: str) -> None:
    steps = np.diff(t)
    if not np.all(steps > 0):
        k = int(np.argmin(steps > 0)) + 1
        raise ValueError(f"trajectory file {str(path)!r}: the times of {where} do not increase: "
                         f"{float(t[k])!r} s follows {float(t[k - 1])!r} s")


# -- CSV -------------------------------------------------------------------------------------------

def read_csv_trajectory(path) -> SampledTrajectory:
    """The samples of a trajectory CSV (see the module's docstring); ValueError, one sentence, for a
    file that cannot be read as one."""
    path = Path(path)
    _checked_file(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"trajectory file {str(path)!r} is not a text (CSV) file") from None
    except OSError as exc:
        raise ValueError(f"trajectory file {str(path)!r} cannot be read: {exc.strerror or exc}") from None
    if "\x00" in text:
        raise ValueError(f"trajectory file {str(path)!r} is not a text (CSV) file")
    lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"trajectory file {str(path)!r} has no header line and no samples")
    try:
        rows = list(csv.reader([line for _, line in lines]))
    except csv.Error as exc:
        raise ValueError(f"trajectory file {str(path)!r} is not valid CSV: {exc}") from None
    header = [name.strip() for name in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"trajectory file {str(path)!r} lacks the column{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(missing)} (its header line {lines[0][0]} names "
                         f"{', '.join(header[:12]) or 'nothing'}{', ...' if len(header) > 12 else ''})")
    index = [header.index(c) for c in CSV_COLUMNS]
    values = np.empty((len(rows) - 1, len(CSV_COLUMNS)))
    for r, (row, (number, _)) in enumerate(zip(rows[1:], lines[1:])):
        if len(row) < len(header):
            raise ValueError(f"trajectory file {str(path)!r}, line {number}: {len(row)} values for the header's "
                             f"{len(header)} columns")
        for c, i in enumerate(index):
            try:
                v = float(row[i])
            except ValueError:
                raise ValueError(f"trajectory file {str(path)!r}, line {number}: {CSV_COLUMNS[c]} is "
                                 f"{row[i].strip()!r}, not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"trajectory file {str(path)!r}, line {number}: {CSV_COLUMNS[c]} is {v}, "
                                 f"not a finite number")
            values[r, c] = v
    if values.shape[0] < 2:
        raise ValueError(f"trajectory file {str(path)!r} has {values.shape[0]} sample{'' if values.shape[0] == 1 else 's'}; "
                         f"a trajectory needs at least 2")
    t = values[:, 0]
    steps = np.diff(t)
    if not np.all(steps > 0):
        k = int(np.argmin(steps > 0)) + 1
        raise ValueError(f"trajectory file {str(path)!r}, line {lines[k + 1][0]}: the time {float(t[k])!r} s does not "
                         f"follow {float(t[k - 1])!r} s (times must increase)")
    norms = np.linalg.norm(values[:, 4:], axis=1)
    if not np.all(norms > 0):
        k = int(np.argmin(norms > 0))
        raise ValueError(f"trajectory file {str(path)!r}, line {lines[k + 1][0]}: the quaternion is zero, no rotation")
    return _trajectory(path, t, values[:, 1:4], values[:, 4:], t_offset_s=0.0)


def write_csv_trajectory(path, trajectory: Trajectory, t_s) -> None:
    """Samples `trajectory` at the times t_s into a trajectory CSV: a comment line, the header
    (CSV_COLUMNS) and one line per time, every number as repr (reads back exactly)."""
    lines = [f"# trajectory {trajectory.describe().get('kind', type(trajectory).__name__)}: "
             f"t_s in s, x_m y_m z_m NED in m, qw qx qy qz body FRD -> NED",
             ",".join(CSV_COLUMNS)]
    for t in np.asarray(t_s, dtype=np.float64).ravel():
        s = trajectory.state(float(t))
        values = (float(t), *(float(v) for v in s.position_ned), *(float(v) for v in s.quaternion()))
        lines.append(",".join(repr(v) for v in values))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


# -- ULog ------------------------------------------------------------------------------------------

def _topic(path: Path, ulog, name: str, needed: tuple[str, ...]):
    try:
        data = ulog.get_dataset(name, 0).data
    except (KeyError, IndexError, ValueError):
        present = sorted({d.name for d in ulog.data_list})
        raise ValueError(f"ULog file {str(path)!r} has no {name} topic (it logs "
                         f"{', '.join(present[:8]) or 'no topics'}{', ...' if len(present) > 8 else ''})") from None
    missing = [f for f in ("timestamp", *needed) if f not in data]
    if missing:
        raise ValueError(f"ULog file {str(path)!r}: its {name} topic lacks the field{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(missing)}")
    return data


def read_ulog_trajectory(path) -> SampledTrajectory:
    """The flight of a PX4 ULog file (see the module's docstring); ValueError, one sentence, for a
    file that cannot be read as one."""
    path = Path(path)
    _checked_file(path)
    from pyulog import ULog                    # imported here: only ULog files need it
    from pyulog.exceptions import ULogException
    try:
        # pyulog prints its warnings about corrupt files; they are not for the user of this program
        with contextlib.redirect_stdout(io.StringIO()):
            ulog = ULog(str(path), [POSITION_TOPIC, ATTITUDE_TOPIC])
    except ULogException as exc:
        raise ValueError(f"ULog file {str(path)!r} is not a ULog file ({str(exc).rstrip('.')})") from None
    except OSError as exc:
        raise ValueError(f"ULog file {str(path)!r} cannot be read: {exc.strerror or exc}") from None
    except Exception as exc:  # noqa: BLE001  pyulog on a damaged file: any error is the file's
        raise ValueError(f"ULog file {str(path)!r} is damaged and cannot be parsed ({type(exc).__name__}: {exc})") from None
    pos = _topic(path, ulog, POSITION_TOPIC, POSITION_FIELDS)
    att = _topic(path, ulog, ATTITUDE_TOPIC, ATTITUDE_FIELDS)

    t_pos = pos["timestamp"].astype(np.float64) / US_PER_S
    xyz = np.stack([pos[f].astype(np.float64) for f in POSITION_FIELDS], axis=1)
    keep = np.all(np.isfinite(xyz), axis=1)
    for flag in POSITION_VALID_FIELDS:
        if flag in pos:
            keep &= pos[flag].astype(bool)
    t_pos, xyz = t_pos[keep], xyz[keep]
    if t_pos.size < 2:
        raise ValueError(f"ULog file {str(path)!r} has {t_pos.size} valid {POSITION_TOPIC} sample"
                         f"{'' if t_pos.size == 1 else 's'}; a trajectory needs at least 2")
    _increasing(path, t_pos, POSITION_TOPIC)

    t_att = att["timestamp"].astype(np.float64) / US_PER_S
    q = np.stack([att[f].astype(np.float64) for f in ATTITUDE_FIELDS], axis=1)
    good = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0)
    t_att, q = t_att[good], q[good]
    _increasing(path, t_att, ATTITUDE_TOPIC)
    inside = (t_att >= t_pos[0]) & (t_att <= t_pos[-1])
    if np.count_nonzero(inside) < 2:
        raise ValueError(f"ULog file {str(path)!r}: fewer than 2 {ATTITUDE_TOPIC} samples fall within the "
                         f"{POSITION_TOPIC} samples' time span ({t_pos[0]:.3f} s to {t_pos[-1]:.3f} s)")
    t_att, q = t_att[inside], q[inside]
    position = CubicSpline(t_pos, xyz)(t_att)
    return _trajectory(path, t_att - t_att[0], position, q, t_offset_s=float(t_att[0]))
