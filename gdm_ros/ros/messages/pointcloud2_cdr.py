"""A packed cloud straight into the serialized bytes of a sensor_msgs/PointCloud2 (little-endian CDR).

Why: the whole map goes out on ``imagined_map`` after every tile, up to ``max_map_points`` (2 M) points. Put into
a rclpy message, its data is copied into the message's array and then again by rclpy into the C message, with
the GIL held: 0.16 s of packing plus 0.06 s of publishing for 2 M points. Written here it is one copy of the
points into a bytes object (published with ``Publisher.publish(bytes)``), about a fifth of that.

The encoding is :mod:`gdm_ros.io.pointcloud2_cdr`'s (the map journal writes its files with it too); it is the
layout rmw writes, checked against ``rclpy.serialization`` in test/test_pointcloud2_cdr.py.
"""
from __future__ import annotations

from gdm_ros.io.pointcloud2_cdr import CloudField, serialize_fields, stamp_parts
from gdm_ros.ros.messages.pointcloud2 import PackedCloud


def serialize_cloud(packed: PackedCloud, frame_id: str, stamp_ns: int) -> bytes:
    """The serialized PointCloud2 of ``packed`` (height 1), ready for ``Publisher.publish``.

    Args:
        packed: from :func:`gdm_ros.ros.messages.pointcloud2.pack_cloud`.
        frame_id: ``header.frame_id``.
        stamp_ns: ``header.stamp`` [ns], >= 0.

    Raises:
        PointCloudError: the stamp or a size does not fit its CDR type.
    """
    sec, nanosec = stamp_parts(stamp_ns)
    fields = (CloudField(f.name, f.offset, f.datatype, f.count) for f in packed.fields)
    # is_bigendian false: pack_cloud writes little-endian
    return serialize_fields(sec, nanosec, frame_id, 1, packed.width, fields, False, packed.point_step,
                            packed.row_step, packed.data, packed.is_dense)
