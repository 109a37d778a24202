"""sensor_msgs/PointCloud2 as serialized CDR bytes, in numpy: written and read without a ROS message class.

Shared by the whole map the node publishes as bytes (:mod:`gdm_ros.ros.messages.pointcloud2_cdr`) and by the map
journal (:mod:`gdm_ros.online.journal`), whose files hold these bytes and must be written and read without rclpy.

The layout is the one rmw writes (checked against ``rclpy.serialization`` in test/test_pointcloud2_cdr.py and
test/test_journal_compat.py): encapsulation header ``00 01 00 00`` (little-endian; ``00 00``: big-endian, read
too), then, aligned relative to the byte after it, ``header`` (int32 sec, uint32 nanosec, string frame_id), uint32
height and width, the fields (uint32 count; per field: string name, uint32 offset, uint8 datatype, uint32 count),
bool is_bigendian, uint32 point_step and row_step, the data as a uint8 sequence (uint32 length, bytes) and bool
is_dense. A string is a uint32 length counting its terminating NUL, then its UTF-8 bytes and the NUL. The padding
bytes rmw leaves are uninitialized: readers skip them, and no test compares serialized bytes as a whole.
"""
from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from gdm_ros.errors import PointCloudError

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
#: PointField datatype -> numpy type code (byte order added per message).
DATATYPES: Final[dict[int, str]] = {INT8: 'i1', UINT8: 'u1', INT16: 'i2', UINT16: 'u2', INT32: 'i4', UINT32: 'u4',
                                    FLOAT32: 'f4', FLOAT64: 'f8'}
_CDR_LE: Final = b'\x00\x01\x00\x00'
_CDR_BE: Final = b'\x00\x00'
_NS: Final = 1_000_000_000
_XYZ: Final = ('x', 'y', 'z')


@dataclass(frozen=True)
class CloudField:
    """One sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass(frozen=True)
class CloudMessage:
    """A sensor_msgs/PointCloud2 as plain values: what its CDR bytes say, field by field.

    Attributes:
        sec: ``header.stamp.sec``.
        nanosec: ``header.stamp.nanosec``.
        frame_id: ``header.frame_id``.
        height: rows (1: unorganized).
        width: points per row.
        fields: the point fields.
        is_bigendian: byte order of ``data``.
        point_step: bytes per point.
        row_step: bytes per row.
        data: (height * row_step,) uint8 (read back: a view of the serialized bytes, not a copy).
        is_dense: the publisher says every point is finite.
    """

    sec: int
    nanosec: int
    frame_id: str
    height: int
    width: int
    fields: tuple[CloudField, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: np.ndarray
    is_dense: bool

    @property
    def stamp_ns(self) -> int:
        """``header.stamp`` [ns]."""
        return self.sec * _NS + self.nanosec


def stamp_parts(stamp_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a stamp [ns], as builtin_interfaces/Time holds it."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return sec, nanosec


def packed_cloud(spec: Sequence[tuple[str, str, int, np.ndarray]], frame_id: str, stamp_ns: int,
                 is_dense: bool | None = None) -> CloudMessage:
    """An unorganized little-endian cloud whose fields follow each other without padding.

    Args:
        spec: ``(name, numpy format such as '<f4', PointField datatype, (N,) values)`` per field, in order.
        frame_id: ``header.frame_id``.
        stamp_ns: ``header.stamp`` [ns], >= 0.
        is_dense: the flag to write; None: whether every value is finite.

    Returns:
        The cloud.

    Raises:
        PointCloudError: the fields differ in length.
    """
    lengths = {len(values) for *_, values in spec}
    if len(lengths) > 1:
        raise PointCloudError(f'the fields of a cloud differ in length: {sorted(lengths)}')
    dtype = np.dtype([(name, fmt) for name, fmt, _, _ in spec])
    rows = np.zeros(lengths.pop() if lengths else 0, dtype=dtype)
    for name, _, _, values in spec:
        rows[name] = values
    if is_dense is None:
        is_dense = all(bool(np.isfinite(rows[name]).all()) for name, fmt, _, _ in spec if 'f' in fmt)
    offsets = np.cumsum([0] + [np.dtype(fmt).itemsize for _, fmt, _, _ in spec])  # packed: sizes add up
    fields = tuple(CloudField(name, int(offset), datatype) for (name, _, datatype, _), offset in zip(spec, offsets))
    sec, nanosec = stamp_parts(stamp_ns)
    return CloudMessage(sec, nanosec, frame_id, 1, len(rows), fields, False, dtype.itemsize,
                        dtype.itemsize * len(rows), rows.view(np.uint8).reshape(-1), is_dense)


# ------------------------------------------------------------------------------------------------ writing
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


def serialize_fields(sec: int, nanosec: int, frame_id: str, height: int, width: int, fields: Iterable[CloudField],
                     is_bigendian: bool, point_step: int, row_step: int, data: np.ndarray, is_dense: bool) -> bytes:
    """The serialized (little-endian CDR) PointCloud2 of these values, ready for ``Publisher.publish`` or a file.

    ``data`` is read through the buffer protocol: one copy of the points in all (a ``tobytes()`` first would be
    two), which is what makes a 2 M point map cheap to send.

    Raises:
        PointCloudError: a value does not fit its CDR type.
    """
    fields = tuple(fields)
    out = _Writer()
    try:
        out.body.extend(struct.pack('<iI', sec, nanosec))
        out.string(frame_id)
        out.uint32(height, width, len(fields))
        for field in fields:
            out.string(field.name)
            out.uint32(field.offset)
            out.uint8(field.datatype)
            out.uint32(field.count)
        out.uint8(1 if is_bigendian else 0)
        out.uint32(point_step, row_step, data.nbytes)
    except (struct.error, ValueError) as exc:
        raise PointCloudError(f'a PointCloud2 value does not fit its CDR type: {exc}') from None
    tail = b'\x01' if is_dense else b'\x00'
    return b''.join((_CDR_LE, out.body, np.ascontiguousarray(data).data, tail))


def serialize(msg: CloudMessage) -> bytes:
    """:func:`serialize_fields` of a :class:`CloudMessage`.

    Raises:
        PointCloudError: a value does not fit its CDR type.
    """
    return serialize_fields(msg.sec, msg.nanosec, msg.frame_id, msg.height, msg.width, msg.fields, msg.is_bigendian,
                            msg.point_step, msg.row_step, msg.data, msg.is_dense)


# ------------------------------------------------------------------------------------------------ reading
class _Reader:
    """Reads CDR values from ``data``, aligned relative to the byte after the encapsulation header."""

    def __init__(self, data: memoryview, order: str):
        self.data, self.order, self.at = data, order, 4

    def align(self, to: int) -> None:
        self.at += -(self.at - 4) % to

    def take(self, size: int) -> memoryview:
        if size < 0 or self.at + size > len(self.data):
            raise PointCloudError(f'serialized PointCloud2 ends at byte {len(self.data)}, inside a value of '
                                  f'{size} byte(s) at byte {self.at}')
        view = self.data[self.at:self.at + size]
        self.at += size
        return view

    def uint32(self) -> int:
        self.align(4)
        return int(struct.unpack(self.order + 'I', self.take(4))[0])

    def int32(self) -> int:
        self.align(4)
        return int(struct.unpack(self.order + 'i', self.take(4))[0])

    def uint8(self) -> int:
        return int(self.take(1)[0])

    def string(self) -> str:
        raw = bytes(self.take(self.uint32()))
        return raw[:-1].decode('utf-8') if raw.endswith(b'\x00') else raw.decode('utf-8')


def deserialize(data: bytes | bytearray | memoryview) -> CloudMessage:
    """A serialized PointCloud2 back as values; ``data`` of the result is a view of ``data`` (no copy).

    Raises:
        PointCloudError: the bytes are not a serialized PointCloud2 (another encapsulation, cut short, a string
            that is not UTF-8).
    """
    view = memoryview(data).cast('B')
    head = bytes(view[:2])
    if len(view) < 4 or head not in (_CDR_LE[:2], _CDR_BE):
        raise PointCloudError(f'not a CDR-serialized message (encapsulation {bytes(view[:4]).hex() or "none"})')
    read = _Reader(view, '<' if head == _CDR_LE[:2] else '>')
    try:
        sec, nanosec = read.int32(), read.uint32()
        frame_id = read.string()
        height, width, count = read.uint32(), read.uint32(), read.uint32()
        if count > (len(view) - read.at) // 13:  # a field takes at least 13 bytes: a larger count is damage
            raise PointCloudError(f'serialized PointCloud2 claims {count} fields in {len(view)} bytes')
        fields = []
        for _ in range(count):
            name = read.string()
            offset, datatype = read.uint32(), read.uint8()
            fields.append(CloudField(name, offset, datatype, read.uint32()))
        is_bigendian = bool(read.uint8())
        point_step, row_step = read.uint32(), read.uint32()
        points = np.frombuffer(read.take(read.uint32()), dtype=np.uint8)
        is_dense = bool(read.uint8())
    except UnicodeDecodeError as exc:
        raise PointCloudError(f'serialized PointCloud2 holds a string that is not UTF-8 ({exc})') from None
    return CloudMessage(sec, nanosec, frame_id, height, width, tuple(fields), is_bigendian, point_step, row_step,
                        points, is_dense)


def columns(msg: CloudMessage, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The named fields of every point (``height * width`` of them, none dropped), in native byte order.

    Honours field offsets and ``count`` (a field with ``count > 1`` comes back as (N, count)), ``point_step``,
    ``row_step``, organized clouds and ``is_bigendian``.

    Raises:
        PointCloudError: the layout is inconsistent (data length, row_step, point_step), a field has an unknown
            datatype or overruns the point, or a named field is missing.
    """
    wanted = list(dict.fromkeys(names))
    layout = _layout(msg)
    for name in wanted:
        if name not in layout:
            raise PointCloudError(f'PointCloud2 has no field {name!r} (fields: {", ".join(layout) or "none"})')
    n = msg.height * msg.width
    if n == 0:
        return {name: np.empty(0, dtype=field_format('<', *layout[name][1:])) for name in wanted}
    order = '>' if msg.is_bigendian else '<'
    dtype = np.dtype({'names': wanted, 'formats': [field_format(order, *layout[name][1:]) for name in wanted],
                      'offsets': [layout[name][0] for name in wanted], 'itemsize': msg.point_step})
    cloud = np.ndarray(shape=(msg.height, msg.width), dtype=dtype, buffer=msg.data,
                       strides=(msg.row_step, msg.point_step))
    out = {}
    for name in wanted:
        column = cloud[name].reshape(n, *cloud[name].shape[2:])
        out[name] = column.astype(column.dtype.newbyteorder('='))
    return out


def finite_points(msg: CloudMessage, names: Iterable[str] = ()) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """x y z as (N, 3) float64 and the named fields of the points whose x, y and z are finite.

    Points with a non-finite coordinate (the "no return" of organized clouds) are dropped with their values.

    Raises:
        PointCloudError: as :func:`columns`, or no x, y or z.
    """
    wanted = list(names)
    values = columns(msg, [*_XYZ, *wanted])
    points = np.stack([_first(values[axis]) for axis in _XYZ], axis=1).astype(np.float64)
    keep = np.isfinite(points).all(axis=1)
    if keep.all():
        return points, {name: values[name] for name in wanted}
    return points[keep], {name: values[name][keep] for name in wanted}


def _first(column: np.ndarray) -> np.ndarray:
    """x, y and z with ``count > 1`` are unusual; the first element is the coordinate."""
    return column[:, 0] if column.ndim > 1 else column


def field_format(order: str, datatype: int, count: int) -> str | tuple[str, tuple[int]]:
    """The numpy format of one field: ``order`` ('<' or '>') and the datatype's code, a sub-array for count > 1."""
    base = order + DATATYPES[datatype]
    return base if count == 1 else (base, (count,))


def _layout(msg: CloudMessage) -> dict[str, tuple[int, int, int]]:
    return field_layout(msg.height, msg.width, msg.point_step, msg.row_step, msg.data.nbytes, msg.fields)


def field_layout(height: int, width: int, point_step: int, row_step: int, size: int,
                 fields: Iterable[Any]) -> dict[str, tuple[int, int, int]]:
    """name -> (offset, datatype, count) of a cloud whose header fields are consistent (``size``: bytes of its
    data; ``fields``: anything with ``name``, ``offset``, ``datatype`` and ``count``, a message's PointFields
    included).

    Raises:
        PointCloudError: with the specific inconsistency.
    """
    height, width, point_step, row_step = int(height), int(width), int(point_step), int(row_step)
    if height * width > 0:
        if point_step <= 0:
            raise PointCloudError(f'PointCloud2 point_step is {point_step} for {height}x{width} points')
        if row_step < width * point_step:
            raise PointCloudError(f'PointCloud2 row_step {row_step} is smaller than width*point_step '
                                  f'= {width}*{point_step} = {width * point_step}')
    if size != height * row_step:
        raise PointCloudError(f'PointCloud2 data holds {size} bytes, expected height*row_step '
                              f'= {height}*{row_step} = {height * row_step}')
    layout: dict[str, tuple[int, int, int]] = {}
    for f in fields:
        if f.name in layout:
            raise PointCloudError(f'PointCloud2 field {f.name!r} appears twice')
        if f.datatype not in DATATYPES:
            raise PointCloudError(f'PointCloud2 field {f.name!r} has unknown datatype {f.datatype} '
                                  f'(known: {sorted(DATATYPES)})')
        count = max(int(f.count), 1)
        end = int(f.offset) + np.dtype(DATATYPES[f.datatype]).itemsize * count
        if height * width > 0 and end > point_step:
            raise PointCloudError(f'PointCloud2 field {f.name!r} (offset {f.offset}, count {count}) ends at '
                                  f'byte {end}, past point_step {point_step}')
        layout[f.name] = (int(f.offset), int(f.datatype), count)
    return layout
