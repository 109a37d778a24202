"""A serialized nav_msgs/Path (CDR, as it arrives on the wire) straight into pose arrays.

Why: rclpy turns every pose of a Path into Python message objects (PoseStamped, Header, Pose, Point, ...) while
holding the GIL. A 100-pose sliding window at 20 Hz is 2,000 PoseStamped objects per second, and the time the
executor thread spends building them is time the model's worker thread waits for the GIL between two torch
operations (measured with py-spy: the executor held the GIL about as long as the worker ran). imagine_node
therefore subscribes to ``path`` with ``raw=True`` and reads the bytes here with numpy.

The layout (OMG CDR, which rmw_fastrtps and rmw_cyclonedds write for ROS 2 messages): a 4-byte encapsulation
header, then, aligned relative to the byte after it, ``header`` (int32 sec, uint32 nanosec, string frame_id as a
uint32 length that counts the NUL, then the bytes), a uint32 pose count, and per pose its header and 7 float64
(position x y z, orientation x y z w). Classic CDR aligns a float64 to 8 bytes, CDR2 (XCDR2) to 4; padding
bytes hold anything. When every pose's frame_id has the same length (the normal case) all poses after the first
sit at one stride and are read in one vectorised step; otherwise pose by pose.
"""
from __future__ import annotations

import struct

import numpy as np

from gdm_ros.errors import PathError
from gdm_ros.ros.messages.poses import PoseSeries

#: Encapsulation id -> (byte order, alignment of a float64): CDR and PLAIN_CDR2, big and little endian.
_ENCAPSULATIONS = {0x0000: ('>', 8), 0x0001: ('<', 8), 0x0006: ('>', 4), 0x0007: ('<', 4)}
_NS = 1_000_000_000


class UnsupportedEncoding(PathError):
    """The bytes are in an encapsulation this reader does not know (the caller deserializes them with rclpy)."""


def _align(offset: int, to: int) -> int:
    return (offset + to - 1) // to * to


class _Reader:
    """Offsets relative to the byte after the encapsulation header; every read is bounds-checked."""

    def __init__(self, raw: bytes | memoryview, order: str, double_align: int):
        self.raw, self.order, self.double_align = raw, order, double_align
        self.size = len(raw) - 4

    def need(self, offset: int, count: int, what: str) -> None:
        if offset + count > self.size:
            raise PathError(f'serialized Path cut short: {what} needs bytes {offset}-{offset + count} of '
                            f'{self.size}')

    def uint32(self, offset: int, what: str) -> int:
        offset = _align(offset, 4)
        self.need(offset, 4, what)
        return int(struct.unpack_from(self.order + 'I', self.raw, 4 + offset)[0])

    def stamp_and_frame(self, offset: int, what: str) -> tuple[int, str, int]:
        """``(stamp ns, frame_id, offset after it)`` of a std_msgs/Header at ``offset``."""
        offset = _align(offset, 4)
        self.need(offset, 12, what)
        sec, nanosec, length = struct.unpack_from(self.order + 'iII', self.raw, 4 + offset)
        if length == 0:
            raise PathError(f'serialized Path: {what} has a string without its terminating NUL')
        self.need(offset + 12, length, what)
        text = bytes(self.raw[4 + offset + 12:4 + offset + 11 + length]).decode('utf-8', errors='replace')
        return sec * _NS + nanosec, text, offset + 12 + length


def parse_path(raw: bytes | memoryview) -> PoseSeries:
    """The poses of a serialized nav_msgs/Path, each taken to be in the path's frame (as nav2 does).

    Args:
        raw: the message as ``raw=True`` subscriptions (or ``rclpy.serialization.serialize_message``) give it.

    Returns:
        All poses: positions (N, 3), quaternions (N, 4) x y z w, stamps (N,) int64 ns, frame_id, header stamp.

    Raises:
        UnsupportedEncoding: not classic CDR or PLAIN_CDR2 (deserialize with rclpy instead).
        PathError: the bytes are cut short or inconsistent.
    """
    if len(raw) < 4:
        raise PathError(f'serialized Path of {len(raw)} bytes: no encapsulation header')
    kind = int.from_bytes(bytes(raw[:2]), 'big')
    if kind not in _ENCAPSULATIONS:
        raise UnsupportedEncoding(f'serialized Path with encapsulation 0x{kind:04x} (known: CDR, PLAIN_CDR2)')
    reader = _Reader(raw, *_ENCAPSULATIONS[kind])
    header_stamp, frame_id, offset = reader.stamp_and_frame(0, 'the header')
    count = reader.uint32(offset, 'the pose count')
    offset = _align(offset, 4) + 4
    # a pose is at least 12 header bytes, a NUL and 56 value bytes: refuse a count the buffer cannot hold
    reader.need(offset, 69 * count, f'{count} poses')
    stamps = np.empty(count, dtype=np.int64)
    values = np.empty((count, 7), dtype=np.float64)
    if count:
        offset = _read_pose(reader, offset, 0, stamps, values)
        if count > 1 and not _read_uniform(reader, offset, stamps, values):
            for i in range(1, count):
                offset = _read_pose(reader, offset, i, stamps, values)
    return PoseSeries(values[:, :3].copy(), values[:, 3:].copy(), stamps, frame_id, header_stamp)


def _read_pose(reader: _Reader, offset: int, i: int, stamps: np.ndarray, values: np.ndarray) -> int:
    stamps[i], _, offset = reader.stamp_and_frame(offset, f'pose {i}')
    offset = _align(offset, reader.double_align)
    reader.need(offset, 56, f'pose {i}')
    values[i] = np.frombuffer(reader.raw, dtype=reader.order + 'f8', count=7, offset=4 + offset)
    return offset + 56


def _read_uniform(reader: _Reader, offset: int, stamps: np.ndarray, values: np.ndarray) -> bool:
    """Poses 1.. read at one stride, if their frame_id lengths all equal pose 1's and the sizes agree."""
    count = len(stamps) - 1
    start = _align(offset, 4)
    reader.need(start, 12, 'pose 1')
    length = int(struct.unpack_from(reader.order + 'I', reader.raw, 4 + start + 8)[0])
    values_at = _align(start + 12 + length, reader.double_align) - start
    stride = values_at + 56
    # only at a stride that keeps every pose's alignment is the layout the same for all of them
    if length == 0 or stride % reader.double_align or start + stride * count != reader.size:
        return False
    order = reader.order
    layout = np.dtype({'names': ['sec', 'nanosec', 'length', 'values'],
                       'formats': [order + 'i4', order + 'u4', order + 'u4', (order + 'f8', (7,))],
                       'offsets': [0, 4, 8, values_at], 'itemsize': stride})
    poses = np.frombuffer(reader.raw, dtype=layout, count=count, offset=4 + start)
    if not np.all(poses['length'] == length):
        return False
    stamps[1:] = poses['sec'].astype(np.int64) * _NS + poses['nanosec'].astype(np.int64)
    values[1:] = poses['values']
    return True
