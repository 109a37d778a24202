"""imagine_node's side of the map journal (:mod:`gdm_ros.online.journal.map_journal`), parameter ``journal``.

At start the journal is opened (or created) and its tiles go back into the session (:meth:`OnlineSession.restore`):
they count as made, so their cells are not imagined again, tile numbering goes on after them, and the node
republishes the whole map before anything new. While the node runs, every tile is appended in the worker thread
just before it is handed over for publishing (so a tile on the wire is always in the journal, and the disk sync
never blocks the executor), replacements after a correction included. At shutdown the journal is closed cleanly.

A journal that fails while the node runs (disk full, the folder removed) is closed with one error line and the
node goes on without it: losing the journal must not stop the map. A journal that cannot be opened stops the start
(:class:`~gdm_ros.errors.JournalError`, one line), so that a restart never silently begins an empty map.

The journal itself knows no ROS messages (its API is numpy); the conversions between its tiles and PointCloud2
messages are here (:func:`tile_cloud`, :func:`tile_message`).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from sensor_msgs.msg import PointCloud2

from gdm_ros.errors import JournalError, PointCloudError
from gdm_ros.io.pointcloud2_cdr import CloudField, CloudMessage, columns
from gdm_ros.online.jobs import MapUpdate
from gdm_ros.online.journal.map_journal import MapJournal, TileCloud, current_tiles
from gdm_ros.online.tile_records import RestoredTile, TileAnchor, TileRecord
from gdm_ros.online.session import OnlineSession
from gdm_ros.ros.messages.pointcloud2 import stamp_to_ns, to_pointcloud2
from gdm_ros.online.process_memory import release_freed_memory


class Log(Protocol):
    def info(self, message: str) -> Any: ...

    def error(self, message: str) -> Any: ...


@dataclass(frozen=True)
class Restored:
    """The map a journal brought back: to republish (stamped with its newest tile), and a line for the log."""

    map: MapUpdate
    stamp: int
    line: str


class NodeJournal:
    """The node's journal, or a no-op when the ``journal`` parameter is empty.

    Use :meth:`start`; then :meth:`tile` for every published tile and :meth:`close` at shutdown.
    """

    def __init__(self, journal: MapJournal | None, log: Log):
        self._journal = journal
        self._log = log
        self._lock = threading.Lock()  # the worker appends; shutdown closes, perhaps while a tile is finishing

    @classmethod
    def start(cls, folder: str, session: OnlineSession, log: Log) -> tuple[NodeJournal, Restored | None]:
        """Open the journal in ``folder`` ('' = none) and restore its tiles into ``session``.

        Returns:
            The journal, and the restored map to republish (None when there was nothing to restore).

        Raises:
            JournalError: the folder is not a map journal, was made with another cell size, is in use by another
                process, or cannot be read or written (a disk without room for the rewrite at start included);
                its one line says what to do.
        """
        if not folder:
            return cls(None, log), None
        journal = MapJournal.open(folder, cell=session.config.corridor.spacing)
        try:
            tiles = current_tiles(journal.recovered)
            # decoded one at a time into the store (a list of them all would cost 28 B a point more at a restart)
            restored = (_restored(t.stamp_ns, *t.read()) for t in tiles)
            update = session.restore(restored, journal.next_index) if tiles else None
        except BaseException:
            journal.close()
            raise
        journal.recovered.clear()  # the messages are in the map store now; do not keep them twice
        release_freed_memory()  # they lay between the restored map's arrays: give their pages back
        log.info(f'map journal {journal.folder}: {journal.recovery.describe()}')
        if update is None:
            return cls(journal, log), None
        line = (f'map journal: {len(tiles)} tile(s), {update.total} points restored and republished; new tiles '
                f'from tile {journal.next_index} on')
        return cls(journal, log), Restored(update, max(t.stamp_ns for t in tiles), line)

    @property
    def active(self) -> bool:
        return self._journal is not None

    def tile(self, msg: PointCloud2, record: TileRecord, replaced: bool) -> None:
        """Append a tile about to be published, with its record's anchor (called in the worker thread)."""
        with self._lock:
            journal = self._journal
            if journal is None:
                return
            try:
                journal.append(tile_cloud(msg), record.index, record.centroids, replaced, TileAnchor.of(record))
                return
            except (JournalError, PointCloudError) as exc:
                self._journal, failure = None, exc
        self._log.error(f'map journal stopped, the node goes on without it: {failure}')
        try:
            journal.close()  # what was appended before stays in it
        except JournalError:
            pass  # a write failed already: the next start repairs the file

    def close(self) -> None:
        """Close the journal cleanly (idempotent)."""
        with self._lock:
            journal, self._journal = self._journal, None
        if journal is None:
            return
        try:
            journal.close()
            self._log.info(f'map journal {journal.folder} closed: {journal.tiles} tile(s)')
        except JournalError as exc:
            self._log.error(f'could not close the map journal (the next start repairs it): {exc}')


def tile_cloud(msg: PointCloud2) -> TileCloud:
    """A tile message as the journal takes it: every point (none dropped), its confidence, frame and stamp.

    Raises:
        PointCloudError: the message is not a tile (no x, y, z or confidence, or an inconsistent layout).
    """
    cloud = CloudMessage(int(msg.header.stamp.sec), int(msg.header.stamp.nanosec), msg.header.frame_id,
                         int(msg.height), int(msg.width),
                         tuple(CloudField(f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields),
                         bool(msg.is_bigendian), int(msg.point_step), int(msg.row_step),
                         np.frombuffer(memoryview(msg.data), dtype=np.uint8), bool(msg.is_dense))
    values = columns(cloud, ('x', 'y', 'z', 'confidence'))
    return TileCloud(np.stack([values['x'], values['y'], values['z']], axis=1), values['confidence'],
                     msg.header.frame_id, stamp_to_ns(msg.header.stamp))


def tile_message(tile: TileCloud) -> PointCloud2:
    """A journal tile as the PointCloud2 the node published."""
    return to_pointcloud2(tile.points, {'confidence': tile.confidence}, tile.frame_id, tile.stamp_ns)


def _restored(stamp: int, tile: TileCloud, keys: np.ndarray, anchor: TileAnchor | None) -> RestoredTile:
    points, confidence = tile.finite()
    if anchor is not None and int(anchor.counts.sum()) != len(points):
        anchor = None  # a point with a non-finite coordinate was dropped: the counts no longer say which is whose
    return RestoredTile(stamp, points, confidence, keys, anchor)
