"""The topic contract: names, types, frames and the QoS of every topic (docs/architecture.md).

One place for it, so that nodes, the recorder, the player and the tests agree. QoS choices:
sensor streams whose loss is tolerable for live use are offered *reliable* by their drivers
(REP 2003: drivers publish with the system default QoS) and may be subscribed best effort by
live consumers; the topics training, evaluation and control depend on are reliable end to end.
"""
from __future__ import annotations

from dataclasses import dataclass

FRAME_BASE = 'inflasense_base'
FRAME_CAMERA = 'inflasense_camera'
FRAME_TOF = 'inflasense_tof'

#: Ambient (atmospheric) pressure used to turn gauge into absolute pressure (Pa) [S: ISO 2533].
P_ATM_PA = 101325.0


@dataclass(frozen=True)
class Topic:
    """One row of the topic contract."""

    name: str
    type: str            # ROS 2 type name, e.g. 'sensor_msgs/msg/Image'
    reliable: bool       # offered reliable by the publisher
    depth: int           # keep-last depth of the publisher
    rate_hz: float       # nominal rate (0: on change)
    note: str = ''


#: Keep-last depths of the image -> features -> estimate chain. A reliable keep-last writer drops
#: the oldest sample once its history is full, acknowledged or not, so the depth is the stall a
#: consumer may have without losing a frame: 30 images are 0.3 s at 100 fps (9 MB of history at
#: 640x480 mono8); features and estimates are small, 100 of them cost nothing. [A: a 600 s soak
#: at depth 10 lost 1 of 24766 frames on the loaded 2-core machine]
IMAGE_DEPTH = 30
CHAIN_DEPTH = 100

TOPICS: dict[str, Topic] = {t.name: t for t in (
    Topic('/camera/image_raw', 'sensor_msgs/msg/Image', True, IMAGE_DEPTH, 100.0,
          'mono8 640x480'),
    Topic('/camera/camera_info', 'sensor_msgs/msg/CameraInfo', True, 10, 100.0, 'equidistant'),
    Topic('/features', 'sensor_msgs/msg/Image', True, CHAIN_DEPTH, 100.0, '32FC1, 6S x S'),
    Topic('/estimate/position', 'geometry_msgs/msg/PointStamped', True, CHAIN_DEPTH, 100.0,
          'm'),
    Topic('/estimate/pose', 'geometry_msgs/msg/PoseWithCovarianceStamped', True, CHAIN_DEPTH,
          100.0, 'poi + lid orientation, 6x6 covariance (m^2, rad^2)'),
    Topic('/estimate/shape', 'geometry_msgs/msg/PoseArray', True, CHAIN_DEPTH, 100.0,
          'one pose per fabric layer, base up, lid last'),
    Topic('/estimate/quality', 'diagnostic_msgs/msg/DiagnosticArray', True, CHAIN_DEPTH, 100.0,
          'image quality: OK, or WARN when out of distribution'),
    Topic('/tof/range', 'sensor_msgs/msg/Range', True, 10, 50.0, 'raw m, REP 117'),
    Topic('/mocap/pose', 'geometry_msgs/msg/PoseStamped', True, 50, 200.0, 'ground truth'),
    Topic('/mocap/shape', 'geometry_msgs/msg/PoseArray', True, 50, 200.0,
          'ground truth of every fabric layer, base up, lid last'),
    Topic('/pressure/measured', 'sensor_msgs/msg/FluidPressure', True, 10, 100.0, 'abs Pa'),
    Topic('/pressure/setpoint', 'sensor_msgs/msg/FluidPressure', True, 10, 50.0, 'abs Pa'),
    Topic('/valves/duty', 'std_msgs/msg/Float32MultiArray', True, 10, 100.0, '[inlet, outlet]'),
    Topic('/elongation/setpoint', 'geometry_msgs/msg/PointStamped', True, 10, 0.0, 'z (m)'),
    Topic('/sim/pose', 'geometry_msgs/msg/PoseStamped', True, 50, 200.0, 'sim truth'),
    Topic('/sim/pressure', 'sensor_msgs/msg/FluidPressure', True, 50, 200.0, 'sim truth'),
    Topic('/sim/state', 'std_msgs/msg/Float64MultiArray', True, 50, 100.0,
          'the 200 Hz plant states, 2 per message, for the sim sensor backends'),
    Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', True, 10, 1.0, ''),
)}

#: Topics recorded by ``launch --record`` (images only with ``--images``).
RECORD_TOPICS = tuple(n for n in TOPICS if n not in ('/camera/image_raw', '/camera/camera_info'))
IMAGE_TOPICS = ('/camera/image_raw', '/camera/camera_info')


def qos(topic: str, *, sensor_data: bool = False):
    """QoS profile for ``topic`` as its publisher offers it (or sensor-data QoS on request).

    Args:
        topic: a contract topic name.
        sensor_data: return rclpy's sensor-data profile (best effort, keep last 5) for a live
            consumer that prefers fresh data to complete data.
    """
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    if sensor_data:
        return qos_profile_sensor_data
    t = TOPICS[topic]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=t.depth,
        reliability=ReliabilityPolicy.RELIABLE if t.reliable else ReliabilityPolicy.BEST_EFFORT)
