"""The map journal: every tile imagine_node publishes, appended to a rosbag2 (mcap) folder as it is published.

A crash of the node (``kill -9``, an OOM kill, a power loss) loses at most the tile being written; the next start
on the same folder gets every complete tile back (:attr:`MapJournal.recovered`) and goes on appending.

Layout: ``<folder>/<folder name>_0.mcap`` + ``<folder>/metadata.yaml``, a rosbag2 bag (metadata version 9) with
four topics, all ``sensor_msgs/msg/PointCloud2`` in CDR (a folder copied or renamed keeps its file's name, the one
its metadata.yaml lists: :func:`~gdm_ros.online.journal.journal_format.check_folder`):

- ``/imagined_map/tile``: a new tile, the message as published (x y z confidence, float32: :class:`TileCloud`);
- ``/imagined_map/tile_replaced``: a tile published again after a correction moved it; it replaces the tile of
  the same index (the journal keeps both: replay them in order and the last of an index wins);
- ``/imagined_map/tile_cells``: the world cells the tile that follows it covers, one float64 x y z stage-1
  centroid per cell (the cell of a centroid is ``gdm_ros.voxels.cell_keys(centroid, cell)``, ``cell`` is in
  the journal record below) and the tile's points per centroid: what makes a restored tile count as made, so its
  cells are not imagined again;
- ``/imagined_map/tile_stations``: the tile's stations with their stamps, which let a restored tile follow later
  corrections (:mod:`gdm_ros.online.journal.journal_cells` has both layouts).

Rules: each tile is one mcap chunk (uncompressed, with its CRC) holding its cells message, its stations message
and then its tile message (format 1 had no stations message; such a journal is read and rewritten in format 2);
all carry the tile index in the mcap ``sequence`` field and the same log time, the wall-clock time of the append
made strictly increasing, so file order, log-time order and append order agree. Their header is the tile's. An
mcap Metadata record ``gdm_ros.map_journal`` right after the mcap header holds the format version and the cell
side; ``metadata.yaml`` repeats them in ``custom_data``.

Crash safety: :meth:`MapJournal.append` returns once the tile's chunk is flushed to the operating system and, by
default, fsynced. A killed process loses nothing that is flushed (the page cache outlives it); the fsync makes it
survive a power loss or kernel panic too, which on a robot is the likelier crash. It costs one disk sync per tile
(tiles come every few seconds; see test_map_journal for the measured cost). Until :meth:`MapJournal.close` the mcap
file has no summary and ``metadata.yaml`` the counts of the last open: bag tools read the journal after a clean
close, or after :meth:`MapJournal.open` has repaired it.

Opening reads the file record by record. A file cut at any byte (or ending in zeros, or in a chunk whose CRC fails,
as a write torn by a power loss leaves it) is repaired: its complete tiles are copied into a fresh file that
atomically replaces it, and the report (:attr:`MapJournal.recovery`) says what was cut. A file that is not a map
journal (another profile, topic or schema, a damaged record followed by more data, garbage) is refused with a
:class:`~gdm_ros.errors.JournalError`, and nothing in the folder is changed. So is a journal that cannot be
rewritten (a full disk, a folder the node may not read or write): the fresh file is removed, the old one stays,
and the error says what to do. The folder is locked while open.

No ROS here: the messages are written and read with :mod:`gdm_ros.io.pointcloud2_cdr`, and what the files declare to
ROS tools (schema, QoS, type hash) is in :mod:`gdm_ros.online.journal.journal_schema`. The API takes and returns
numpy arrays; imagine_node's side (:mod:`gdm_ros.ros.node.journal`) converts its messages.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from gdm_ros.errors import JournalError
from gdm_ros.io.pointcloud2_cdr import serialize
from gdm_ros.online.journal.journal_cells import (TileCloud, anchor_of, cells_message, decode_cells, decode_message,
                                                  decode_stations, stations_message, packed_tile, tile_of)
from gdm_ros.online.journal.journal_format import (CELLS_TOPIC, CHANNEL_QOS, LIBRARY, RECORD, REPLACED_TOPIC,
                                                   STATIONS_TOPIC, TILE_TOPIC, TOPICS, VERSION, CutOff, JournalScan,
                                                   bag_metadata, check_folder, io_failure, journal_file_name,
                                                   lock_folder, read_tile_chunk, sync_folder, write_metadata)
from gdm_ros.online.journal.journal_schema import MSGTYPE, SCHEMA_TEXT
from gdm_ros.online.tile_records import TileAnchor
from gdm_ros.voxels import cell_keys

__all__ = ['CELLS_TOPIC', 'REPLACED_TOPIC', 'STATIONS_TOPIC', 'TILE_TOPIC', 'JournalTile', 'MapJournal', 'Recovery',
           'TileCloud', 'current_tiles']


@dataclass(frozen=True)
class JournalTile:
    """One complete tile of a journal: where it lies in the file; its messages are read when asked for.

    A restart reads a journal of hundreds of megabytes (every tile and every replacement): holding them all
    decoded while the map store is rebuilt from them doubled the restarted node's peak memory, so a recovered tile
    keeps only its place in the file and is decoded from there, one tile at a time.

    Attributes:
        index: the tile index (the mcap ``sequence`` of its messages).
        replaced: True for a tile published on ``imagined_map/tile_replaced`` (it replaces the earlier tile of
            the same index).
        log_time: when it was appended [ns, wall clock].
        stamp_ns: header stamp of the tile message [ns].
        path: the journal file.
        offset: where its chunk record starts in it.
        cell: the journal's cell side [m] (for :attr:`keys`).
    """

    index: int
    replaced: bool
    log_time: int
    stamp_ns: int
    path: Path
    offset: int
    cell: float

    def _messages(self) -> tuple[bytes, bytes | None, bytes]:
        return read_tile_chunk(self.path, self.offset)

    @property
    def tile(self) -> TileCloud:
        """The tile as published, every point of it (read from the file).

        Raises:
            JournalError: the file changed since it was opened.
        """
        return tile_of(self.path, self.index, decode_message(self.path, self.index, self._messages()[2]))

    @property
    def centroids(self) -> np.ndarray:
        """(G, 3) float64 stage-1 centroids, one per cell the tile covered (read from the file).

        Raises:
            JournalError: the file changed since it was opened.
        """
        return decode_cells(self.path, self.index, self._messages()[0])[0]

    @property
    def keys(self) -> np.ndarray:
        """(G,) int64 cell keys of :attr:`centroids` (:func:`gdm_ros.voxels.cell_keys`), with the journal's
        cell.

        Raises:
            JournalError: the file changed since it was opened.
        """
        return cell_keys(self.centroids, self.cell)

    def read(self) -> tuple[TileCloud, np.ndarray, TileAnchor | None]:
        """``(tile, cell keys, anchor or None)`` from one read of the file (what a restore needs of it).

        Raises:
            JournalError: the file changed since it was opened.
        """
        cells, stations, data = self._messages()
        tile = tile_of(self.path, self.index, decode_message(self.path, self.index, data))
        centroids = decode_cells(self.path, self.index, cells)
        anchor = anchor_of(self.index, self.stamp_ns, centroids, decode_stations(self.path, self.index, stations),
                           tile.width)
        return tile, cell_keys(centroids[0], self.cell), anchor

    @property
    def topic(self) -> str:
        return REPLACED_TOPIC if self.replaced else TILE_TOPIC


@dataclass(frozen=True)
class Recovery:
    """What :meth:`MapJournal.open` found.

    Attributes:
        tiles: complete tiles recovered.
        clean: the file was closed cleanly (or did not exist).
        dropped_bytes: bytes cut off the end (a tile being written, a torn write, an unfinished summary).
        detail: one line on what was cut, '' when nothing was.
    """

    tiles: int
    clean: bool
    dropped_bytes: int = 0
    detail: str = ''

    def describe(self) -> str:
        if self.clean:
            return f'{self.tiles} tile(s), closed cleanly'
        return f'{self.tiles} complete tile(s) recovered, {self.dropped_bytes} byte(s) cut: {self.detail}'


@dataclass
class _Counts:
    """Per-topic message counts and the log-time range, for metadata.yaml."""

    messages: dict[str, int]
    first: int = 0
    last: int = 0

    def add(self, topic: str, log_time: int) -> None:
        if not any(self.messages.values()):
            self.first = log_time
        self.messages[topic] += 1
        self.last = log_time


class MapJournal:
    """An open map journal; use :meth:`open` (or ``with MapJournal.open(folder) as journal:``).

    Not thread-safe: one thread appends (imagine_node's publishing callback).
    """

    def __init__(self, folder: Path, cell: float, sync: bool, lock_fd: int, file_name: str | None = None):
        self.folder = folder
        self.path = folder / (file_name or journal_file_name(folder))
        self.cell = cell
        self.sync = sync
        self.recovered: list[JournalTile] = []
        self.recovery = Recovery(0, True)
        self._lock_fd: int | None = lock_fd
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._counts = _Counts(dict.fromkeys(TOPICS, 0))
        self._last_log_time = 0
        self._new: set[int] = set()  # indices of the new tiles (each is journaled once; replacements any number)
        self._replaced = False  # the fresh file of :meth:`_start` is in place of the old one

    @classmethod
    def open(cls, folder: str | Path, cell: float = 1.0, sync: bool = True) -> MapJournal:
        """Open (or create) the journal in ``folder``, recovering what it holds.

        Args:
            folder: the journal folder; created (with its parents) when missing; an empty folder is fine.
            cell: side of the cells of the tiles' keys (``corridor.spacing``) [m]; must match an existing journal.
            sync: fsync every tile, and the files and renames of open and close (survives a power loss), instead
                of only flushing them to the operating system (survives a kill of the process).

        Returns:
            The journal, ready to append; :attr:`recovered` holds its tiles in append order.

        Raises:
            JournalError: the folder holds something that is not a map journal, made with another ``cell``,
                is locked by another process, or cannot be read or written (a full disk included: a start
                rewrites the journal into a fresh file beside it, which needs as much room as the journal).
        """
        folder = Path(folder).expanduser().absolute()
        if not cell > 0 or not np.isfinite(cell):
            raise JournalError(folder, f'cell must be a positive number of metres, got {cell!r}')
        file_name = check_folder(folder)
        journal = cls(folder, float(cell), sync, lock_folder(folder), file_name)
        try:
            journal._start()
        except OSError as exc:
            journal._abandon()
            raise journal._start_failure(exc) from exc
        except BaseException:
            journal._abandon()
            raise
        return journal

    # ------------------------------------------------------------------------------------------ writing
    def append(self, tile: TileCloud, index: int, centroids: np.ndarray, replaced: bool = False,
               anchor: TileAnchor | None = None) -> None:
        """Append one tile; on return it is on disk (flushed, and fsynced when ``sync``).

        Args:
            tile: the tile as published (its points and confidence, frame and stamp).
            index: its tile index, 0 <= index < 2**32.
            centroids: (G, 3) the stage-1 centroids of the cells it covered (one per cell).
            replaced: it is published on ``imagined_map/tile_replaced`` (a correction moved it).
            anchor: its stations by stamp and its points per centroid (None: a restart keeps it where it is).

        Raises:
            JournalError: the journal is closed, the arguments are malformed, a new tile's index is in the journal
                already, or the write failed (the journal is then closed: what was appended before stays
                recoverable).
        """
        if self._writer is None:
            raise JournalError(self.folder, 'the journal is closed')
        points, confidence = np.asarray(tile.points), np.asarray(tile.confidence)
        if points.ndim != 2 or points.shape[1] != 3 or confidence.shape != (len(points),):
            raise JournalError(self.folder, f'tile {index}: points must be (N, 3) and confidence (N,), got shapes '
                                            f'{points.shape} and {confidence.shape}')
        centroids = np.asarray(centroids, dtype=np.float64)
        if centroids.ndim != 2 or centroids.shape[1] != 3 or not np.isfinite(centroids).all():
            raise JournalError(self.folder, f'centroids must be a finite (G, 3) array, got shape {centroids.shape}')
        if not 0 <= int(index) < 1 << 32:
            raise JournalError(self.folder, f'tile index must be in [0, 2**32), got {index}')
        if not replaced and int(index) in self._new:
            raise JournalError(self.folder, f'tile {index} is in the journal already (a replacement is replaced=True)')
        if anchor is not None and len(anchor.counts) != len(centroids):
            raise JournalError(self.folder, f'tile {index}: {len(anchor.counts)} point counts for {len(centroids)} '
                                            f'centroids')
        log_time = max(time.time_ns(), self._last_log_time + 1)
        try:
            msg = packed_tile(tile)
            cells = serialize(cells_message(centroids, None if anchor is None else anchor.counts, msg))
            stations = serialize(stations_message(None if anchor is None else anchor.station_stamps,
                                                  None if anchor is None else anchor.stations, msg))
            data = serialize(msg)
        except ValueError as exc:  # PointCloudError: a stamp or a value that does not fit the message
            raise JournalError(self.folder, f'tile {index} cannot be written: {exc}') from None
        try:
            self._write(int(index), log_time, (cells, stations, data), replaced, self.sync)
        except OSError as exc:
            self._abandon()
            raise JournalError(self.path, f'appending tile {index} failed ({exc}); the journal is closed') from exc

    def _write(self, index: int, log_time: int, messages: tuple[bytes, bytes, bytes], replaced: bool,
               sync: bool) -> None:
        """One tile = one chunk: its cells, stations and tile messages, flushed (and synced) together."""
        assert self._writer is not None and self._stream is not None
        topics = (CELLS_TOPIC, STATIONS_TOPIC, REPLACED_TOPIC if replaced else TILE_TOPIC)
        for topic, data in zip(topics, messages):
            self._writer.add_message(self._channels[topic], log_time, data, log_time, sequence=index)
        self._writer.flush()  # ends the chunk and flushes the stream to the OS
        if sync:
            os.fsync(self._stream.fileno())
        for topic in topics:
            self._counts.add(topic, log_time)
        self._last_log_time = log_time
        if not replaced:
            self._new.add(index)

    @property
    def tiles(self) -> int:
        """Tiles in the journal (recovered and appended; a replacement counts as one)."""
        return self._counts.messages[CELLS_TOPIC]

    @property
    def next_index(self) -> int:
        """One past the highest new tile index in the journal (0 when empty): where a restarted drive goes on."""
        return max(self._new, default=-1) + 1

    def close(self) -> None:
        """Finish the file (mcap summary and footer), write metadata.yaml and release the folder; idempotent.

        Raises:
            JournalError: finishing the file failed (its tiles stay recoverable by the next open).
        """
        writer, stream = self._writer, self._stream
        if writer is None or stream is None:
            self._release()
            return
        self._writer = self._stream = None
        try:
            writer.finish()
            stream.flush()
            if self.sync:
                os.fsync(stream.fileno())
            write_metadata(self.folder, self._metadata(), self.sync)
        except OSError as exc:
            raise JournalError(self.path, f'closing the journal failed: {exc}') from exc
        finally:
            stream.close()
            self._release()

    def __enter__(self) -> MapJournal:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _abandon(self) -> None:
        """Close the file as it is (no summary: the next open repairs it) and release the folder."""
        stream, self._stream, self._writer = self._stream, None, None
        if stream is not None:
            try:
                stream.close()
            except OSError:
                pass  # a failed flush of a dead journal: the next open recovers what is on disk
        self._release()

    def _release(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is not None:
            os.close(fd)  # closing the descriptor drops its flock

    # ------------------------------------------------------------------------------------------ opening
    def _start(self) -> None:
        """Copy the complete tiles of the existing file (if any) into a fresh file and put it in its place.

        Raises:
            OSError: a read or write failed; the fresh file is removed (the old one stays, or the complete fresh
                one is in its place when only metadata.yaml failed: :attr:`_replaced`).
            JournalError: the file is not a map journal.
        """
        fresh = self.folder / f'.{self.path.name}.rewrite'
        self._stream = stream = open(fresh, 'wb')
        try:
            self._writer = self._begin(stream)
            if self.path.exists():
                self.recovery = self._copy()
            stream.flush()
            if self.sync:
                os.fsync(stream.fileno())
            os.replace(fresh, self.path)  # atomic: the folder holds the old file or the whole new one
            self._replaced = True
            if self.sync:
                sync_folder(self.folder)
            write_metadata(self.folder, self._metadata(), self.sync)
        except BaseException:
            self._stream = self._writer = None
            # on a full disk closing fails too (it flushes what the disk refused): the file must go all the same
            with contextlib.suppress(OSError):
                stream.close()
            with contextlib.suppress(OSError):
                fresh.unlink(missing_ok=True)
            raise

    def _start_failure(self, exc: OSError) -> JournalError:
        """What to tell about an ``OSError`` of :meth:`_start`: what failed, and what to do."""
        try:
            doing = f'rewriting the journal at start (a copy of its {self.path.stat().st_size / 1e6:.1f} MB beside it)'
        except OSError:
            doing = 'creating the journal file'
        outcome = ('its tiles are intact (metadata.yaml is rewritten at the next start)' if self._replaced
                   else 'nothing was changed')
        return io_failure(self.path, exc, doing, outcome)

    def _begin(self, stream: IO[bytes]) -> Writer:
        # One chunk per tile, never closed by size: append() ends it (Writer.flush). No compression: a few per
        # cent on float clouds is not worth a tile's latency, and bag tools read plain chunks fastest.
        writer = Writer(stream, chunk_size=sys.maxsize, compression=CompressionType.NONE)
        writer.start(profile='ros2', library=LIBRARY)
        writer.add_metadata(RECORD, {'version': VERSION, 'cell': repr(self.cell)})
        schema = writer.register_schema(MSGTYPE, 'ros2msg', SCHEMA_TEXT.encode())
        for topic in TOPICS:
            self._channels[topic] = writer.register_channel(topic, 'cdr', schema,
                                                            {'offered_qos_profiles': CHANNEL_QOS[topic]})
        return writer

    def _copy(self) -> Recovery:
        """Copy the complete tiles of the file in place into the fresh one (one fsync at the end, by the caller)."""
        size = self.path.stat().st_size
        with open(self.path, 'rb') as old:
            scan = JournalScan(self.path, old, size, self.cell)
            try:
                for log_time, index, topic, cells, stations, tile in scan.tiles():
                    assert self._stream is not None
                    offset = self._stream.tell()  # where this tile's chunk starts in the fresh file
                    stamp, stations = _checked(self.path, index, cells, stations, tile)
                    self._write(index, log_time, (cells, stations, tile), topic == REPLACED_TOPIC, sync=False)
                    self.recovered.append(JournalTile(index, topic == REPLACED_TOPIC, log_time, stamp, self.path,
                                                      offset, self.cell))
            except CutOff as cut:
                return Recovery(self.tiles, False, size - cut.offset, f'{cut.detail} at byte {cut.offset}')
        if not scan.closed:
            return Recovery(self.tiles, False, size - scan.data_end, 'the file was not closed (no mcap summary)')
        return Recovery(self.tiles, True)

    def _metadata(self) -> dict[str, Any]:
        counts = self._counts
        return bag_metadata(self.path.name, counts.messages, counts.first, counts.last, self.cell)


def current_tiles(tiles: list[JournalTile]) -> list[JournalTile]:
    """The map a journal describes: the last version of each tile index, in the order the indices first appear.

    The order is the order the tiles were first made, which decides which of two tiles keeps a cell both cover
    (the first); a replacement takes its tile's place in that order.
    """
    latest = {t.index: t for t in tiles}
    return [latest[index] for index in dict.fromkeys(t.index for t in tiles)]


def _checked(path: Path, index: int, cells: bytes, stations: bytes | None, tile: bytes) -> tuple[int, bytes]:
    """The tile's stamp and its stations message (an empty one for a format-1 tile), once all its messages decode
    (a journal that does not is refused whole, at open)."""
    decode_cells(path, index, cells)
    decode_stations(path, index, stations)
    msg = decode_message(path, index, tile)
    if stations is None:
        stations = serialize(stations_message(None, None, msg))
    return msg.stamp_ns, stations
