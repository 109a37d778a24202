"""What a map journal declares to ROS tools, as constants: the message definition of its channels' schema, the
QoS its channels and metadata.yaml record, and the type hash in metadata.yaml.

These were produced by ``rosbags`` (its ROS 2 Jazzy typestore and ``dump_qos_v9``) when the journal was written
with it; they are kept here, byte for byte, so that the journal is written without ROS and its files stay what
they were (test/test_journal_compat.py compares them with what rosbags produces).
"""
from __future__ import annotations

from typing import Any, Final

MSGTYPE: Final = 'sensor_msgs/msg/PointCloud2'

#: The ros2msg definition of sensor_msgs/msg/PointCloud2 with its dependencies (the mcap schema's data).
SCHEMA_TEXT: Final = (
    'std_msgs/Header header\n'
    'uint32 height\n'
    'uint32 width\n'
    'sensor_msgs/PointField[] fields\n'
    'bool is_bigendian\n'
    'uint32 point_step\n'
    'uint32 row_step\n'
    'uint8[] data\n'
    'bool is_dense\n'
    '================================================================================\n'
    'MSG: std_msgs/Header\n'
    'builtin_interfaces/Time stamp\n'
    'string frame_id\n'
    '================================================================================\n'
    'MSG: builtin_interfaces/Time\n'
    'int32 sec\n'
    'uint32 nanosec\n'
    '================================================================================\n'
    'MSG: sensor_msgs/PointField\n'
    'uint8 INT8=1\n'
    'uint8 UINT8=2\n'
    'uint8 INT16=3\n'
    'uint8 UINT16=4\n'
    'uint8 INT32=5\n'
    'uint8 UINT32=6\n'
    'uint8 FLOAT32=7\n'
    'uint8 FLOAT64=8\n'
    'string name\n'
    'uint32 offset\n'
    'uint8 datatype\n'
    'uint32 count\n')

#: RIHS01 type description hash of sensor_msgs/msg/PointCloud2 (ROS 2 Jazzy), for metadata.yaml.
TYPE_HASH: Final = 'RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5'


def _channel_qos(history: str, depth: int) -> str:
    return ('- avoid_ros_namespace_conventions: false\n'
            '  deadline:\n'
            '    nsec: 0\n'
            '    sec: 0\n'
            f'  depth: {depth}\n'
            '  durability: volatile\n'
            f'  history: {history}\n'
            '  lifespan:\n'
            '    nsec: 0\n'
            '    sec: 0\n'
            '  liveliness: automatic\n'
            '  liveliness_lease_duration:\n'
            '    nsec: 0\n'
            '    sec: 0\n'
            '  reliability: reliable')


#: The ``offered_qos_profiles`` metadata string of a channel: reliable, volatile, keep last 10.
QOS_KEEP_LAST_10: Final = _channel_qos('keep_last', 10)
#: The same with keep all (recorded with depth 0, as rosbag2 does).
QOS_KEEP_ALL: Final = _channel_qos('keep_all', 0)


def offered_qos(keep_all: bool) -> list[dict[str, Any]]:
    """A topic's ``offered_qos_profiles`` in metadata.yaml (rosbag2 version 9), in rosbag2's key order.

    A fresh structure on every call: YAML writes an object met twice as an anchor and an alias, which rosbag2
    never writes.
    """
    def zero() -> dict[str, int]:
        return {'sec': 0, 'nsec': 0}

    return [{'history': 'keep_all' if keep_all else 'keep_last', 'depth': 0 if keep_all else 10,
             'reliability': 'reliable', 'durability': 'volatile', 'deadline': zero(), 'lifespan': zero(),
             'liveliness': 'automatic', 'liveliness_lease_duration': zero(), 'avoid_ros_namespace_conventions': False}]
