"""The topics' fixed names and the first release's names (`canonical`). The constants are the
patterns of the `groundstation.topics` specs; the families (a camera's `/camera/<i>/<part>`,
`/can/<i>/cells`, a MAVLink message's `/mavlink/<NAME>`) are the specs' own patterns, and making or
parsing such a name goes through the specs (`topics.camera_topic`, `topics.parse_camera_topic`, ...).
"""

from __future__ import annotations

from transports.codecs import Frame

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
#: the first release's names of camera 0's topics
LEGACY_TOPICS = {f"/camera/{part}": f"/camera/0/{part}" for part in CAMERA_PARTS}


def canonical(topic: str) -> str:
    """The topic's name in this release (a first-release name becomes camera 0's)."""
    return LEGACY_TOPICS.get(topic, topic)


def family(topic: str) -> str:
    """The family a topic belongs to, its first name: /camera/1/image is /camera's, /mavlink/ATTITUDE
    /mavlink's."""
    return "/" + topic.strip("/").split("/", 1)[0]


def frame_camera(frame: Frame) -> int:
    return frame.meta.camera if frame.meta is not None else 0
