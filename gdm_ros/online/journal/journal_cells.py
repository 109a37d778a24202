"""The messages of a journal tile (all sensor_msgs/PointCloud2, as :mod:`gdm_ros.io.pointcloud2_cdr` values): the
tile itself and the two kept beside it, its cells and its stations.

- *tile*: x y z ``confidence``, little-endian float32, packed, ``height = 1``: the message as the node publishes it
  (:class:`TileCloud` is it in numpy).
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

import struct
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gdm_ros.errors import JournalError
from gdm_ros.io.pointcloud2_cdr import FLOAT32, FLOAT64, UINT32, CloudMessage, columns, deserialize, finite_points, \
    packed_cloud
from gdm_ros.online.tile_records import TileAnchor

_CELLS = [('x', '<f8', FLOAT64), ('y', '<f8', FLOAT64), ('z', '<f8', FLOAT64)]
_COUNTS = [('points', '<u4', UINT32)]
_STATIONS = _CELLS + [('sec', '<u4', UINT32), ('nanosec', '<u4', UINT32)]
_TILE = ('x', 'y', 'z', 'confidence')
_NS = 1_000_000_000


@dataclass(frozen=True)
class TileCloud:
    """A tile as the node publishes it, in numpy.

    Attributes:
        points: (N, 3) coordinates (written as float32; read back as the float32 of the file).
        confidence: (N,) per-point confidence (float32 likewise).
        frame_id: ``header.frame_id`` of the tile message.
        stamp_ns: ``header.stamp`` of the tile message [ns].
    """

    points: np.ndarray
    confidence: np.ndarray
    frame_id: str
    stamp_ns: int

    @property
    def width(self) -> int:
        """Its number of points (the width of its message, which is one row)."""
        return len(self.points)

    def finite(self) -> tuple[np.ndarray, np.ndarray]:
        """``(points (K, 3) float64, confidence (K,) float32)`` of the points whose coordinates are all finite
        (what a subscriber's reader keeps of the message)."""
        points = np.asarray(self.points, dtype=np.float64)
        keep = np.isfinite(points).all(axis=1)
        confidence = np.asarray(self.confidence, dtype=np.float32)
        return (points, confidence) if keep.all() else (points[keep], confidence[keep])


def packed_tile(tile: TileCloud) -> CloudMessage:
    """The tile message of ``tile`` (``is_dense`` when every written value is finite)."""
    points = np.asarray(tile.points)
    return packed_cloud([(name, '<f4', FLOAT32, values) for name, values in
                         zip(_TILE, (points[:, 0], points[:, 1], points[:, 2], tile.confidence))],
                        tile.frame_id, tile.stamp_ns)


def tile_of(path: Path, index: int, msg: CloudMessage) -> TileCloud:
    """A tile message back as a :class:`TileCloud`: every point, none dropped.

    Raises:
        JournalError: the message lacks a field of a tile or its layout is inconsistent.
    """
    try:
        values = columns(msg, _TILE)
    except ValueError as exc:  # PointCloudError: the layout checks
        raise JournalError(path, f'tile {index} is not a tile cloud ({exc})') from None
    points = np.stack([values['x'], values['y'], values['z']], axis=1)
    return TileCloud(points, values['confidence'], msg.frame_id, msg.stamp_ns)


def cells_message(centroids: np.ndarray, counts: np.ndarray | None, tile: CloudMessage) -> CloudMessage:
    """The cells message of ``tile``: its (G, 3) centroids and, when known, its (G,) points per centroid."""
    values = [centroids[:, 0], centroids[:, 1], centroids[:, 2]]
    if counts is None:
        return _cloud(_CELLS, values, tile)
    return _cloud(_CELLS + _COUNTS, [*values, counts], tile)


def stations_message(stamps: np.ndarray | None, stations: np.ndarray | None, tile: CloudMessage) -> CloudMessage:
    """The stations message of ``tile``: (M,) stamps [ns] and (M, 3) positions; empty when not known."""
    if stamps is None or stations is None:
        stamps, stations = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    stamps = np.asarray(stamps, dtype=np.int64)
    return _cloud(_STATIONS, [stations[:, 0], stations[:, 1], stations[:, 2], stamps // _NS, stamps % _NS], tile)


def _cloud(layout: list[tuple[str, str, int]], values: list[np.ndarray], tile: CloudMessage) -> CloudMessage:
    cloud = packed_cloud([(name, fmt, datatype, column) for (name, fmt, datatype), column in zip(layout, values)],
                         tile.frame_id, 0, is_dense=True)
    return replace(cloud, sec=tile.sec, nanosec=tile.nanosec)  # the tile's header, as it is in the file


def decode_cells(path: Path, index: int, data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    """``(centroids (G, 3), points per centroid (G,) or None)`` of a cells message.

    Raises:
        JournalError: the message does not decode or is malformed.
    """
    msg = decode_message(path, index, data)
    try:
        if any(f.name == 'points' for f in msg.fields):
            centroids, fields = finite_points(msg, ['points'])
            return centroids, fields['points'].astype(np.int64)
        return finite_points(msg)[0], None
    except ValueError as exc:  # PointCloudError: the layout checks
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
        positions, fields = finite_points(msg, ['sec', 'nanosec'])
        stamps = fields['sec'].astype(np.int64) * _NS + fields['nanosec'].astype(np.int64)
    except ValueError as exc:  # PointCloudError: the layout checks
        raise JournalError(path, f'tile {index} has malformed stations ({type(exc).__name__}: {exc})') from None
    if len(positions) != msg.width * msg.height or np.any(np.diff(stamps) <= 0):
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


def decode_message(path: Path, index: int, data: bytes) -> CloudMessage:
    """A journal message back as PointCloud2 values.

    Raises:
        JournalError: the bytes are not a serialized PointCloud2.
    """
    try:
        return deserialize(data)
    except (ValueError, struct.error) as exc:  # PointCloudError: cut short, another encoding, not UTF-8
        raise JournalError(path, f'tile {index} does not decode ({type(exc).__name__}: {exc})') from None
