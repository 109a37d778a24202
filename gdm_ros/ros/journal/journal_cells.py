"""The two messages a map journal keeps beside each tile: its cells and its stations (sensor_msgs/PointCloud2).

- *cells*: one float64 x y z stage-1 centroid per cell the tile covers (float32 could move one across a cell edge)
  and, since journal format 2, ``points`` (uint32): how many of the tile's points belong to that centroid (the
  tile's points are in centroid order). The centroids make a restored tile count as made; the counts let a
  correction drop a doubled cell's points.
- *stations* (format 2): the tile's stations, float64 x y z as its points were made (or last moved) for, with their
  stamps as uint32 ``sec`` and ``nanosec``. After a restart the stamps find the stations on the new run's track, so
  the tile follows later corrections (:class:`~gdm_ros.online.tile_records.TileAnchor`). Empty when unknown.

Both carry the tile message's header.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2, PointField

from gdm_ros.errors import JournalError
from gdm_ros.online.tile_records import TileAnchor
from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2

_F8, _U4 = PointField.FLOAT64, PointField.UINT32
_CELLS = [('x', '<f8', _F8), ('y', '<f8', _F8), ('z', '<f8', _F8)]
_COUNTS = [('points', '<u4', _U4)]
_STATIONS = _CELLS + [('sec', '<u4', _U4), ('nanosec', '<u4', _U4)]
_NS = 1_000_000_000


def cells_message(centroids: np.ndarray, counts: np.ndarray | None, tile: PointCloud2) -> PointCloud2:
    """The cells message of ``tile``: its (G, 3) centroids and, when known, its (G,) points per centroid."""
    columns = {'x': centroids[:, 0], 'y': centroids[:, 1], 'z': centroids[:, 2]}
    if counts is None:
        return _cloud(_CELLS, columns, tile)
    return _cloud(_CELLS + _COUNTS, {**columns, 'points': counts}, tile)


def stations_message(stamps: np.ndarray | None, stations: np.ndarray | None, tile: PointCloud2) -> PointCloud2:
    """The stations message of ``tile``: (M,) stamps [ns] and (M, 3) positions; empty when not known."""
    if stamps is None or stations is None:
        stamps, stations = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    stamps = np.asarray(stamps, dtype=np.int64)
    return _cloud(_STATIONS, {'x': stations[:, 0], 'y': stations[:, 1], 'z': stations[:, 2],
                              'sec': stamps // _NS, 'nanosec': stamps % _NS}, tile)


def _cloud(layout: list[tuple[str, str, int]], columns: dict[str, np.ndarray], tile: PointCloud2) -> PointCloud2:
    dtype = np.dtype([(name, fmt) for name, fmt, _ in layout])  # packed: offsets add up the sizes
    rows = np.zeros(len(columns['x']), dtype=dtype)
    offsets = np.cumsum([0] + [np.dtype(fmt).itemsize for _, fmt, _ in layout])
    for name, _, _ in layout:
        rows[name] = columns[name]
    msg = PointCloud2()
    msg.header = tile.header
    msg.height, msg.width = 1, len(rows)
    msg.fields = [PointField(name=name, offset=int(offset), datatype=datatype, count=1)
                  for (name, _, datatype), offset in zip(layout, offsets)]
    msg.is_bigendian, msg.point_step, msg.row_step = False, dtype.itemsize, dtype.itemsize * len(rows)
    msg.data = rows.tobytes()
    msg.is_dense = True
    return msg


def decode_cells(path: Path, index: int, data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    """``(centroids (G, 3), points per centroid (G,) or None)`` of a cells message.

    Raises:
        JournalError: the message does not decode or is malformed.
    """
    msg = decode_message(path, index, data)
    try:
        if any(f.name == 'points' for f in msg.fields):
            centroids, fields = from_pointcloud2(msg, ['points'])
            return centroids, fields['points'].astype(np.int64)
        return from_pointcloud2(msg)[0], None
    except Exception as exc:  # the cloud checks
        raise JournalError(path, f'tile {index} has malformed cells ({type(exc).__name__}: {exc})') from None


def decode_stations(path: Path, index: int, data: bytes | None) -> tuple[np.ndarray, np.ndarray] | None:
    """``(stamps (M,) int64 [ns], positions (M, 3))`` of a stations message; None for none or an empty one.

    Raises:
        JournalError: the message does not decode, is malformed, or its stamps do not increase.
    """
    if data is None:
        return None
    msg = decode_message(path, index, data)
    try:
        positions, fields = from_pointcloud2(msg, ['sec', 'nanosec'])
        stamps = fields['sec'].astype(np.int64) * _NS + fields['nanosec'].astype(np.int64)
    except Exception as exc:  # the cloud checks
        raise JournalError(path, f'tile {index} has malformed stations ({type(exc).__name__}: {exc})') from None
    if len(positions) != int(msg.width) * int(msg.height) or np.any(np.diff(stamps) <= 0):
        raise JournalError(path, f'tile {index} has stations that are not finite or whose stamps do not increase')
    return (stamps, positions) if len(stamps) else None


def anchor_of(index: int, stamp: int, cells: tuple[np.ndarray, np.ndarray | None],
              stations: tuple[np.ndarray, np.ndarray] | None, points: int) -> TileAnchor | None:
    """The anchor of a journal tile of ``points`` points; None when the journal lacks what one needs (format 1,
    or counts that do not add up to the tile's points)."""
    centroids, counts = cells
    if counts is None or stations is None or int(counts.sum()) != points:
        return None
    return TileAnchor(index, stamp, stations[0], stations[1], centroids, counts)


def decode_message(path: Path, index: int, data: bytes) -> PointCloud2:
    """A journal message back as a PointCloud2.

    Raises:
        JournalError: the bytes do not decode.
    """
    try:
        return deserialize_message(data, PointCloud2)
    except Exception as exc:  # the CDR decoder raises assorted errors on bad bytes
        raise JournalError(path, f'tile {index} does not decode ({type(exc).__name__}: {exc})') from None
