"""Export a recording to a ROS 2 bag (`export.export(path, "rosbag2")` calls `export_rosbag2`), with
the `rosbags` package: no ROS install is needed to write it, and `ros2 bag play`, rviz, rqt and
Foxglove take it.

The bag is a folder (`<out>/metadata.yaml` and `<out>/<name>.mcap`) in rosbag2's MCAP storage: the
default storage since ROS 2 Iron, a single indexed file that Foxglove and `mcap` read as they are,
written in zstd-compressed chunks (rosbag2's sqlite3 storage has no compression and one row per
message). ROS 2 Humble reads it with its MCAP storage plugin (`ros-humble-rosbag2-storage-mcap`).

Messages (CDR, the ROS 2 Jazzy definitions; the types have not changed since Humble):
  /camera<i>/image           sensor_msgs/msg/Image  mono8, each camera image decoded (JPEG or raw as
                                                    recorded); frame_id camera<i> (the tf frame of the
                                                    recording's /sim/tf, the image's optical frame)
  /imu                       sensor_msgs/msg/Imu    the flight controller's gyro, the first of
                                                    MAVLink HIGHRES_IMU, SCALED_IMU, RAW_IMU that the
                                                    recording holds (the ones the station reads,
                                                    `streams.inertial.GYRO_MESSAGES`): angular_velocity
                                                    in rad/s as the autopilot sends it, FRD axes
                                                    (frame_id body, /sim/tf's body frame);
                                                    linear_acceleration (m/s²) from HIGHRES_IMU; no
                                                    orientation (orientation_covariance[0] = -1, REP 145),
                                                    nor acceleration from the others (its covariance[0] = -1)
  /serial/camera<i>/rotation geometry_msgs/msg/Vector3Stamped  camera i's CELLS records (/serial/cells)
  /camera<i>/rotation        geometry_msgs/msg/Vector3Stamped  camera i's UDP cells (/camera/<i>/cells)
  /serial/estimate/rotation  geometry_msgs/msg/Vector3Stamped  the ARM's fused estimate (body = camera 0)
  /fusion/estimate/rotation  geometry_msgs/msg/Vector3Stamped  the estimate aligned against the gyro
                                                               (camera 0's axes)

A rotation is the estimate's rotation vector in rad/s: rate × (cos axis, sin axis, 0), in the
camera's own frame of docs/conventions.md (sections 1 and 4: X forward, Y right, Z up; the axis in the
equatorial X-Y plane at its azimuth; the project's sign, a left-handed frame, so no tf frame), named
vs_camera<i> in header.frame_id (the body estimates: vs_camera0). NaN components: no estimate for
that record. The physical angular velocity in the right-handed FRD body axes is (-x, -y, z) of it.

Time: every header stamp, and the bag's own timestamp of the message, is the sensor time on the
session's time line (publish_time: the serial records' unwrapped t_us, a frame's META time), so
`ros2 bag play --clock` replays the sensor's clock. The gyro has its own clock (the autopilot's
time_usec or time_boot_ms); it is placed on the sensor's time line by the offset between the two
clocks that the station's receive times give: each clock's smallest (receive time − own time) over
the recording, that is, its least delayed message (a recording without the sensor's clock keeps the
autopilot's own time). Gyro messages from before the sensor's first record, whose time on that line
would be negative, are left out, and the export says how many. The simulated sensor's clock is its
frame count: on a machine too busy to make its frames in real time it runs slower than the
autopilot's, and the gyro then spans more of the time line than the frames do.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from groundstation import topics
from groundstation.recording.export import (_DECODE_ERRORS, Progress, _camera_part, _cannot_write, _decode_image,
                                            _nothing_to_export, _Survey, _Ticker, say)
from groundstation.recording.mcap_io import scan
from groundstation.streams.inertial import GYRO_MESSAGES

IMU_TOPIC = "/imu"
IMU_FRAME = topics.TF_BODY                  # FRD, as the autopilot reports it (the /sim/tf body frame)
ACCEL_MPS2 = {"HIGHRES_IMU": 1.0}           # m/s² per unit of xacc, ...; the others' units are not SI
#: rosbag2's metadata.yaml version: 8 (Iron's) is read by Iron and Jazzy and writes the QoS profiles
#: as the YAML string Humble's reader expects; 9 (Jazzy's) writes them as a list, which Humble cannot parse
METADATA_VERSION = 8
UNKNOWN = -1.0                              # a covariance's first element: no such data (REP 145)
#: the sensor's own time, the session's time line: the topics whose publish_time it is
_SENSOR_CLOCK = (topics.SERIAL_CELLS, topics.SERIAL_ESTIMATE, topics.SERIAL_STATUS)


def rotation_frame(camera: int) -> str:
    """header.frame_id of a rotation vector in camera i's frame (docs/conventions.md section 1)."""
    return f"vs_{topics.image_frame_id(camera)}"


def rotation_vector(axis_deg: float, rate_dps: float) -> tuple[float, float, float]:
    """The rotation vector (rad/s) of an axis azimuth in the camera's X-Y plane and a signed rate."""
    rate, axis = math.radians(rate_dps), math.radians(axis_deg)
    return rate * math.cos(axis), rate * math.sin(axis), 0.0 * rate      # z: 0, NaN without an estimate


def _image_topic(camera: int) -> str:
    return f"/{topics.image_frame_id(camera)}/image"


def check_output(path: Path, out: Path) -> None:
    """A bag is a new folder: refuse one that exists (it is never replaced) or a missing parent."""
    if out.exists():
        raise ValueError(f"cannot write {out}: it exists, and a ROS 2 bag is written as a new folder "
                         f"(remove it or choose another --out).")
    if not out.parent.is_dir():
        raise ValueError(f"cannot write {out}: the folder {out.parent} does not exist.")


class _Clocks:
    """Survey: the messages per topic, and each clock's smallest receive time − own time (ns)."""

    def __init__(self, path: Path):
        self.survey = _Survey()
        self.sensor_offset: int | None = None
        self.gyro_offset: dict[str, int] = {}
        gyro_topics = {topics.mavlink_topic(name): name for name in GYRO_MESSAGES}
        recording = scan(path, canonical=True)
        for msg in recording:
            s = self.survey
            s.total += 1
            s.counts[msg.topic] = s.counts.get(msg.topic, 0) + 1
            offset = msg.log_time - msg.publish_time
            if msg.topic in _SENSOR_CLOCK:
                self.sensor_offset = offset if self.sensor_offset is None else min(self.sensor_offset, offset)
            elif msg.topic in gyro_topics:
                name = gyro_topics[msg.topic]
                self.gyro_offset[name] = min(self.gyro_offset.get(name, offset), offset)
        s.complete, s.stopped_by = recording.complete, recording.stopped_by
        self.gyro = next((name for name in GYRO_MESSAGES if name in self.gyro_offset), None)

    def gyro_shift(self) -> int:
        """What to add to the gyro's own time (ns) to put it on the sensor's time line."""
        if self.gyro is None or self.sensor_offset is None:
            return 0
        return self.gyro_offset[self.gyro] - self.sensor_offset


class _Bag:
    """The rosbags writer with a connection per topic, made when its first message comes."""

    def __init__(self, folder: Path):
        self.store = get_typestore(Stores.ROS2_JAZZY)
        self.t = self.store.types
        self.writer = Writer(folder, version=METADATA_VERSION, storage_plugin=StoragePlugin.MCAP)
        self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.writer.open()
        self.connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def header(self, stamp_ns: int, frame_id: str):
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return self.t["std_msgs/msg/Header"](stamp=self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                            frame_id=frame_id)

    def write(self, topic: str, msgtype: str, stamp_ns: int, message) -> None:
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)
        self.writer.write(self.connections[topic], max(0, int(stamp_ns)), self.store.serialize_cdr(message, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def image(self, topic: str, stamp_ns: int, frame_id: str, pixels: np.ndarray) -> None:
        pixels = np.ascontiguousarray(pixels, np.uint8)
        msg = self.t["sensor_msgs/msg/Image"](header=self.header(stamp_ns, frame_id), height=pixels.shape[0],
                                              width=pixels.shape[1], encoding="mono8", is_bigendian=0,
                                              step=pixels.shape[1], data=pixels.reshape(-1))
        self.write(topic, "sensor_msgs/msg/Image", stamp_ns, msg)

    def rotation(self, topic: str, stamp_ns: int, camera: int, axis_deg: float, rate_dps: float) -> None:
        x, y, z = rotation_vector(axis_deg, rate_dps)
        msg = self.t["geometry_msgs/msg/Vector3Stamped"](header=self.header(stamp_ns, rotation_frame(camera)),
                                                         vector=self.t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z))
        self.write(topic, "geometry_msgs/msg/Vector3Stamped", stamp_ns, msg)

    def imu(self, stamp_ns: int, name: str, fields) -> None:
        t = self.t
        scale = GYRO_MESSAGES[name]
        gyro = t["geometry_msgs/msg/Vector3"](*(float(fields[k]) * scale for k in ("xgyro", "ygyro", "zgyro")))
        accel_cov = np.zeros(9)
        acc = [fields.get(k) for k in ("xacc", "yacc", "zacc")]
        if name in ACCEL_MPS2 and None not in acc:
            accel = t["geometry_msgs/msg/Vector3"](*(float(a) * ACCEL_MPS2[name] for a in acc))
        else:                                   # not in SI units, or not sent
            accel, accel_cov[0] = t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0), UNKNOWN
        no_orientation = np.zeros(9)
        no_orientation[0] = UNKNOWN
        msg = t["sensor_msgs/msg/Imu"](header=self.header(stamp_ns, IMU_FRAME),
                                       orientation=t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
                                       orientation_covariance=no_orientation, angular_velocity=gyro,
                                       angular_velocity_covariance=np.zeros(9), linear_acceleration=accel,
                                       linear_acceleration_covariance=accel_cov)
        self.write(IMU_TOPIC, "sensor_msgs/msg/Imu", stamp_ns, msg)

    def close(self) -> None:
        self.writer.close()


def _nan(x) -> float:
    return math.nan if x is None else float(x)


def export_rosbag2(path: Path, out: Path, progress: Progress | None) -> Path:
    """The ROS 2 bag of the recording at `path` (see the module), written to the new folder `out`."""
    clocks = _Clocks(path)
    s = clocks.survey
    wanted = [t for t in s.counts if (_camera_part(t) or (0, ""))[1] in ("image", "cells")]
    wanted += [t for t in (topics.SERIAL_CELLS, topics.SERIAL_ESTIMATE, topics.FUSION_ESTIMATE) if s.counts.get(t)]
    if not wanted and clocks.gyro is None:
        raise _nothing_to_export(path, s, "camera image, gyro (MAVLink " + ", ".join(GYRO_MESSAGES) +
                                 ") or rotation estimate")
    gyro_topic = None if clocks.gyro is None else topics.mavlink_topic(clocks.gyro)
    shift = clocks.gyro_shift()
    staging = out.with_name(f".{out.name}.partial")       # the bag is made inside, then moved to `out`
    shutil.rmtree(staging, ignore_errors=True)
    early = 0
    try:
        staging.mkdir()
        bag = _Bag(staging / out.name)
        ticker = _Ticker(progress, s.total)
        for msg in scan(path, canonical=True):
            ticker.tick()
            t = msg.publish_time
            try:
                if msg.topic == gyro_topic:
                    if t + shift < 0:
                        early += 1          # before the sensor's clock began: no place on its time line
                        continue
                    bag.imu(t + shift, clocks.gyro, json.loads(msg.data))
                elif msg.topic == topics.SERIAL_CELLS:
                    r = topics.decode_serial_cells(msg.data)
                    bag.rotation(f"/serial/{topics.image_frame_id(r.camera)}/rotation", t, r.camera,
                                 r.axis_deg, r.rate_dps)
                elif msg.topic == topics.SERIAL_ESTIMATE:
                    r = topics.decode_serial_estimate(msg.data)
                    bag.rotation("/serial/estimate/rotation", t, 0, r.axis_deg, r.rate_dps)
                elif msg.topic == topics.FUSION_ESTIMATE:
                    d = json.loads(msg.data)
                    bag.rotation("/fusion/estimate/rotation", t, 0, _nan(d.get("axis_deg")), _nan(d.get("rate_dps")))
                else:
                    camera_part = _camera_part(msg.topic)
                    if camera_part is None:
                        continue
                    camera, part = camera_part
                    if part == "image":
                        bag.image(_image_topic(camera), t, topics.image_frame_id(camera), _decode_image(msg)[0])
                    elif part == "cells":
                        cells = topics.decode_camera_cells(msg.data)[3]
                        bag.rotation(f"/{topics.image_frame_id(camera)}/rotation", t, camera,
                                     cells.axis_deg, cells.rate_dps)
            except _DECODE_ERRORS:
                continue
        bag.close()
        os.replace(staging / out.name, out)
        ticker.finish()
        if early:
            say(progress, f"export rosbag2: {early} {clocks.gyro} messages from before the sensor's first record "
                          f"(on its time line) are left out of {IMU_TOPIC}.")
    except (OSError, WriterError) as exc:
        raise _cannot_write(out, exc) from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out
