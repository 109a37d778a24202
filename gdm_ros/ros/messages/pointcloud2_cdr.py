"""A packed cloud straight into the serialized bytes of a sensor_msgs/PointCloud2 (little-endian CDR).

Why: the whole map goes out on ``imagined_map`` after every tile, up to ``max_map_points`` (2 M) points. Put into
a rclpy message, its data is copied into the message's array and then again by rclpy into the C message, with
the GIL held: 0.16 s of packing plus 0.06 s of publishing for 2 M points. Written here it is one copy of the
points into a bytes object (published with ``Publisher.publish(bytes)``), about a fifth of that.

The layout is the one rmw writes (checked against ``rclpy.serialization`` in test/test_pointcloud2_cdr.py):
encapsulation header ``00 01 00 00``, then, aligned relative to the byte after it, ``header`` (int32 sec,
uint32 nanosec, string frame_id), uint32 height and width, the fields (uint32 count; per field: string name,
uint32 offset, uint8 datatype, uint32 count), bool is_bigendian, uint32 point_step and row_step, the data as a
uint8 sequence (uint32 length, bytes) and bool is_dense.
"""
from __future__ import annotations

import struct

import numpy as np

from gdm_ros.ros.messages.pointcloud2 import PackedCloud

_CDR_LE = b'\x00\x01\x00\x00'
_NS = 1_000_000_000


class _Writer:
    def __init__(self) -> None:
        self.body = bytearray()

    def align(self, to: int) -> None:
        self.body.extend(b'\x00' * (-len(self.body) % to))

    def uint32(self, *values: int) -> None:
        self.align(4)
        self.body.extend(struct.pack(f'<{len(values)}I', *values))

    def string(self, text: str) -> None:
        data = text.encode('utf-8')
        self.uint32(len(data) + 1)
        self.body.extend(data + b'\x00')

    def uint8(self, value: int) -> None:
        self.body.append(value)


def serialize_cloud(packed: PackedCloud, frame_id: str, stamp_ns: int) -> bytes:
    """The serialized PointCloud2 of ``packed`` (height 1), ready for ``Publisher.publish``.

    Args:
        packed: from :func:`gdm_ros.ros.messages.pointcloud2.pack_cloud`.
        frame_id: ``header.frame_id``.
        stamp_ns: ``header.stamp`` [ns], >= 0.
    """
    out = _Writer()
    sec, nanosec = divmod(int(stamp_ns), _NS)
    out.body.extend(struct.pack('<iI', sec, nanosec))
    out.string(frame_id)
    out.uint32(1, packed.width, len(packed.fields))
    for field in packed.fields:
        out.string(field.name)
        out.uint32(field.offset)
        out.uint8(field.datatype)
        out.uint32(field.count)
    out.uint8(0)  # is_bigendian: pack_cloud writes little-endian
    out.uint32(packed.point_step, packed.row_step, packed.data.nbytes)
    tail = b'\x01' if packed.is_dense else b'\x00'
    # join reads the points through the buffer protocol: one copy of them (a tobytes() first would be two)
    return b''.join((_CDR_LE, out.body, np.ascontiguousarray(packed.data).data, tail))
