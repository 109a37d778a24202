"""numpy <-> sensor_msgs/PointCloud2, without sensor_msgs_py (it has no wheel).

Writing produces the simplest layout every consumer understands: little-endian x y z float32 followed by any extra
float32 fields (e.g. ``confidence``), packed, ``height = 1``. That layout is described once, message-free
(:func:`pack_cloud`), and both the rclpy message (:func:`to_pointcloud2`) and the rosbags message of a bag
(:func:`gdm_ros.ros.bags.bag_messages.pointcloud2_msg`) are filled from it.

Reading accepts any layout real drivers publish: arbitrary field offsets and ``count``, ``point_step`` with padding
(Velodyne/Ouster: x y z intensity ring ...), ``row_step`` larger than ``width * point_step``, organized clouds
(``height > 1``), big-endian data and every PointField datatype. The message buffer is viewed in place
(``np.frombuffer`` with strides); only the selected fields are copied out.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField

from gdm_ros.errors import PointCloudError
from gdm_ros.io.pointcloud2_cdr import FLOAT32, CloudField, field_format, field_layout

_XYZ = ('x', 'y', 'z')
#: One PointField, independent of the message class that will carry it (rclpy or rosbags).
FieldSpec = CloudField


@dataclass(frozen=True)
class PackedCloud:
    """An unorganized cloud in the layout this package writes, ready to be put into any PointCloud2 class.

    Attributes:
        fields: x, y, z, then the extra fields, each little-endian float32 at offset ``4 * i``.
        point_step: bytes per point.
        width: number of points (``height`` is 1).
        data: (width * point_step,) uint8, the message's ``data``.
        is_dense: every written value is finite.
    """

    fields: tuple[FieldSpec, ...]
    point_step: int
    width: int
    data: np.ndarray
    is_dense: bool

    @property
    def row_step(self) -> int:
        """Bytes per row: the whole cloud, as ``height`` is 1."""
        return self.point_step * self.width


def float32_fields(names: Sequence[str]) -> tuple[FieldSpec, ...]:
    """The fields of a packed little-endian float32 cloud holding ``names`` in this order."""
    return tuple(FieldSpec(name=name, offset=4 * i, datatype=FLOAT32) for i, name in enumerate(names))


def pack_cloud(points: np.ndarray, fields: Mapping[str, np.ndarray] | None = None) -> PackedCloud:
    """Pack points (and per-point float fields) into the layout every cloud of this package has.

    Args:
        points: (N, 3) coordinates (any float type; written as float32).
        fields: extra per-point values by field name, each (N,), written as float32 after x y z.

    Returns:
        The packed cloud.

    Raises:
        PointCloudError: wrong shapes, a field length that is not N, or a field named x, y or z.
    """
    extra = dict(fields or {})
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PointCloudError(f'points must be an (N, 3) array, got shape {points.shape}')
    n = len(points)
    for name, values in extra.items():
        if name in _XYZ or not name:
            raise PointCloudError(f'extra field name {name!r} is reserved or empty')
        if np.shape(values) != (n,):
            raise PointCloudError(f'field {name!r} has shape {np.shape(values)}, expected ({n},)')
    names = [*_XYZ, *extra]
    dtype = np.dtype({'names': names, 'formats': ['<f4'] * len(names)})
    packed = np.empty(n, dtype=dtype)
    for axis, name in enumerate(_XYZ):
        packed[name] = points[:, axis]
    for name, values in extra.items():
        packed[name] = values
    dense = bool(np.isfinite(packed.view(np.float32)).all()) if n else True
    return PackedCloud(fields=float32_fields(names), point_step=dtype.itemsize, width=n,
                       data=packed.view(np.uint8).reshape(-1), is_dense=dense)


def stamp_from_ns(ns: int) -> Time:
    """A builtin_interfaces/Time from integer nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_ns(stamp: Time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def to_pointcloud2(points: np.ndarray, fields: Mapping[str, np.ndarray] | None = None, frame_id: str = '',
                   stamp: Time | int | None = None) -> PointCloud2:
    """Pack points (and per-point float fields) into an unorganized PointCloud2.

    Args:
        points: (N, 3) coordinates (any float type; written as float32).
        fields: extra per-point values by field name, each (N,), written as float32 after x y z.
        frame_id: ``header.frame_id``.
        stamp: ``header.stamp`` as a Time message or integer nanoseconds (None: zero).

    Returns:
        The message, ``is_dense`` true when every written value is finite.

    Raises:
        PointCloudError: wrong shapes, a field length that is not N, or a field named x, y or z.
    """
    packed = pack_cloud(points, fields)
    msg = PointCloud2()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp if isinstance(stamp, Time) else stamp_from_ns(stamp)
    msg.height = 1
    msg.width = packed.width
    msg.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in packed.fields]
    msg.is_bigendian = False
    msg.point_step = packed.point_step
    msg.row_step = packed.row_step
    # One bytes assignment: rclpy converts a bytes object to its array in one copy (element-wise is ~100x slower).
    msg.data = packed.data.tobytes()
    msg.is_dense = packed.is_dense
    return msg


def from_pointcloud2(msg: PointCloud2, fields: Iterable[str] = ()) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read x y z (and the requested fields) from a PointCloud2 of any layout.

    Points with a non-finite x, y or z (the "no return" of organized clouds) are dropped, together with their
    field values.

    Args:
        msg: the message.
        fields: names of extra fields to return; a field with ``count > 1`` comes back as (N, count).

    Returns:
        ``(points, values)``: (N, 3) float64 coordinates and a dict of (N,) or (N, count) arrays in the
        field's own numpy type.

    Raises:
        PointCloudError: the layout is inconsistent (data length, row_step, point_step), a field has an unknown
            datatype or overruns the point, x/y/z or a requested field is missing, or the ``is_bigendian`` flag
            is wrong (see :func:`_check_byte_order`).
    """
    wanted = list(fields)
    layout = _layout(msg)
    needed = [*_XYZ, *[name for name in wanted if name not in _XYZ]]
    for name in needed:
        if name not in layout:
            have = ', '.join(layout) or 'none'
            raise PointCloudError(f'PointCloud2 has no field {name!r} (fields: {have})')
    height, width = int(msg.height), int(msg.width)
    if height * width == 0:
        return np.empty((0, 3)), {name: np.empty(0) for name in wanted}

    order = '>' if msg.is_bigendian else '<'
    dtype = np.dtype({
        'names': needed,
        'formats': [field_format(order, *layout[name][1:]) for name in needed],
        'offsets': [layout[name][0] for name in needed],
        'itemsize': int(msg.point_step),
    })
    buffer = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    # A strided view over the message buffer: rows of row_step bytes, each holding width points.
    cloud = np.ndarray(shape=(height, width), dtype=dtype, buffer=buffer,
                       strides=(int(msg.row_step), int(msg.point_step)))
    xyz = [_first_element(cloud[name]).reshape(-1) for name in _XYZ]
    _check_byte_order(msg, xyz)
    points = np.stack(xyz, axis=1).astype(np.float64)
    finite = np.isfinite(points).all(axis=1)
    keep = None if finite.all() else finite
    if keep is not None:
        points = points[keep]
    values: dict[str, np.ndarray] = {}
    for name in wanted:
        column = cloud[name].reshape(height * width, *cloud[name].shape[2:])
        column = column.astype(column.dtype.newbyteorder('='))
        values[name] = column if keep is None else column[keep]
    return points, values


#: coordinates whose magnitude lies outside this range (or that are not finite) are implausible in metres
_PLAUSIBLE = (1e-15, 1e9)
_BYTE_ORDER_SAMPLE = 1024


def _implausible(values: np.ndarray) -> float:
    """Fraction of coordinate values no sensor reports: non-finite, or non-zero but outside :data:`_PLAUSIBLE`."""
    with np.errstate(invalid='ignore', over='ignore'):
        magnitude = np.abs(values.astype(np.float64))
        bad = ~np.isfinite(magnitude) | ((magnitude > 0) & ((magnitude < _PLAUSIBLE[0]) | (magnitude > _PLAUSIBLE[1])))
    return float(bad.mean()) if values.size else 0.0


def _check_byte_order(msg: PointCloud2, xyz: list[np.ndarray]) -> None:
    """Refuse float coordinates that only make sense with the other byte order (a wrong ``is_bigendian``).

    A float32 written little-endian and read big-endian turns 12.5 into about 1e-40 or into NaN: that is not an
    error of the layout, and dropping the values as "no return" would hide a misconfigured driver. Checked on a
    sample of at most :data:`_BYTE_ORDER_SAMPLE` points, so the cost does not grow with the cloud.

    Args:
        msg: the message (for its flag).
        xyz: the x, y, z columns as read (views of the buffer in the flagged byte order).

    Raises:
        PointCloudError: most sampled coordinates are implausible as read, and plausible byte-swapped.
    """
    if not xyz[0].size or any(c.dtype.kind != 'f' for c in xyz):
        return
    step = max(1, xyz[0].size // _BYTE_ORDER_SAMPLE)
    sample = [c[::step] for c in xyz]
    if _implausible(np.concatenate(sample)) <= 0.5:
        return
    swapped = np.concatenate([c.view(c.dtype.newbyteorder()) for c in sample])
    if _implausible(swapped) < 0.1:
        flag = 'true' if msg.is_bigendian else 'false'
        raise PointCloudError(f'PointCloud2 coordinates decode to values like 1e-40 or non-finite ones with '
                              f'is_bigendian {flag}, and to plausible ones with the other byte order: the '
                              f'publisher sets is_bigendian wrong; message dropped')


def _first_element(column: np.ndarray) -> np.ndarray:
    """x, y and z with ``count > 1`` are unusual; the first element is the coordinate."""
    return column[..., 0] if column.ndim > 2 else column


def _layout(msg: PointCloud2) -> dict[str, tuple[int, int, int]]:
    """Check the header fields of a cloud; returns name -> (offset, datatype, count).

    Raises:
        PointCloudError: with the specific inconsistency.
    """
    return field_layout(msg.height, msg.width, msg.point_step, msg.row_step, len(msg.data), msg.fields)
