"""What imagine_node's worker thread hands its executor: messages packed in the worker, published in the executor.

The worker packs a finished tile (and writes it to the journal) before anything else and hands it over. The whole
map goes out at most every ``map_period`` seconds: after a tile once that long has passed since the last one, else
when the worker is next idle after it has, and at once after a correction; once ~/finish was asked, whenever the
worker is idle. Why: the whole map is up to ``max_map_points`` (2 M) points, 32 MB serialized
(:mod:`gdm_ros.ros.messages.pointcloud2_cdr`), and the 100 km soak spent up to 0.4 s a tile on it at 20 m/s, in the
worker
and in the executor, where the path messages wait meanwhile. The tiles on ``imagined_map/tile`` are never held
back. The executor, woken through a guard condition, takes everything waiting at once (:meth:`Outbox.drain`): the
tiles in order, and of several whole maps only the newest.
"""
from __future__ import annotations

import math
import queue
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from sensor_msgs.msg import PointCloud2

from gdm_ros.pipeline.results import ImaginedMap
from gdm_ros.online.jobs import Correction, MapUpdate, TileJob
from gdm_ros.online.scheduler import TileSpan
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.tile_records import TileRecord
from gdm_ros.ros.node.journal import NodeJournal
from gdm_ros.ros.messages.pointcloud2 import pack_cloud, to_pointcloud2
from gdm_ros.ros.messages.pointcloud2_cdr import serialize_cloud
from gdm_ros.online.process_memory import release_freed_memory


@dataclass(frozen=True)
class Outgoing:
    """One hand-over.

    Attributes:
        tiles: tile messages, each with "replaces a tile".
        whole_map: the serialized whole map, or None.
        line: the log line ('' for none).
        latency_of: the span the tile completes: its latency is logged once the tile is on the wire.
        completes: the spans that count as published once this whole map is on the wire.
    """

    tiles: list[tuple[PointCloud2, bool]] = field(default_factory=list)
    whole_map: bytes | None = None
    line: str = ''
    latency_of: TileSpan | None = None
    completes: tuple[TileSpan, ...] = ()


@dataclass
class Drained:
    """Everything waiting, merged: tiles in order, the newest whole map, log lines, spans the map completes."""

    tiles: list[tuple[PointCloud2, bool]] = field(default_factory=list)
    whole_map: bytes | None = None
    lines: list[tuple[str, TileSpan | None]] = field(default_factory=list)
    completed: list[TileSpan] = field(default_factory=list)


class Outbox:
    """Packs results in the worker thread and queues them for the executor.

    Args:
        session: the drive (its frame, read at packing time, and its map).
        journal: where each tile goes before it is on the wire.
        wake: wakes the executor (a guard condition's ``trigger``).
        map_period: least seconds between two whole maps (0: after every tile).
        clock: seconds, for that period (monotonic).
    """

    def __init__(self, session: OnlineSession, journal: NodeJournal, wake: Callable[[], None], map_period: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._session, self._journal, self._wake = session, journal, wake
        self._period, self._clock = float(map_period), clock
        self._queue: queue.SimpleQueue[Outgoing] = queue.SimpleQueue()
        self._held: list[TileSpan] = []  # tiles on the wire whose whole map is not yet
        self._held_stamp = 0  # the newest of them: the stamp of the whole map that holds them
        self._last_map = -math.inf
        self._drive_ended = False
        self._downsampled = False

    def _cloud(self, points: np.ndarray, confidence: np.ndarray, stamp: int) -> PointCloud2:
        return to_pointcloud2(points, {'confidence': confidence}, self._session.frame, stamp)

    def whole_map(self, points: np.ndarray, confidence: np.ndarray, stamp: int, line: str = '') -> None:
        """Hand over the whole map (up to max_map_points points: a rclpy message would cost two more copies)."""
        self._put(Outgoing(whole_map=self._serialized(points, confidence, stamp), line=line))

    def tile(self, job: TileJob, result: ImaginedMap, record: TileRecord) -> None:
        """A finished tile (the worker's ``on_tile``): the tile at once, the whole map when it is due."""
        t0 = time.perf_counter()
        msg = self._cloud(result.points, result.confidence, job.stamp)
        line = job.report(result, self._session.map_points, time.perf_counter() - t0) + \
            (' (replaces a tile)' if job.replaces else '')
        self._journal.tile(msg, record, job.replaces)  # on disk before on the wire
        self._put(Outgoing(tiles=[(msg, job.replaces)], line=line, latency_of=job.span))
        self._held.append(job.span)
        self._held_stamp = job.stamp
        if self._clock() - self._last_map >= self._period:
            self._send_map(job.stamp)
        release_freed_memory()  # hours of tile-sized blocks fragment glibc's heaps (process_memory.py)

    def idle(self) -> None:
        """The worker has nothing due (its ``on_idle``): a whole map held back goes out once it is due."""
        if self._held and (self._drive_ended or self._clock() - self._last_map >= self._period):
            self._send_map(self._held_stamp)

    def drive_ended(self) -> None:
        """~/finish was asked: from now on the worker sends a held-back whole map whenever it is idle."""
        self._drive_ended = True

    def correction(self, correction: Correction) -> None:
        """The map followed a correction or made way for a revisit (the worker's ``on_correction``): the moved
        tiles as replacements, then the whole map (a revisit's goes out with the tile that follows it)."""
        tiles = [(self._cloud(m.points, m.confidence, m.record.stamp), True) for m in correction.moved]
        for moved, (msg, _) in zip(correction.moved, tiles):
            self._journal.tile(msg, moved.record, True)
        self._put(Outgoing(tiles=tiles, line=correction.describe()))
        if correction.map is not None:
            self._send_map(correction.stamp, correction.map)
        release_freed_memory()

    def _send_map(self, stamp: int, update: MapUpdate | None = None) -> None:
        update = update or self._session.map_view()
        line = ''
        if len(update.points) < update.total and not self._downsampled:
            line = (f'imagined_map: the map has {update.total} points, more than max_map_points: from now on it goes '
                    f'out as a {update.voxel:g} m voxel view ({len(update.points)} points now)')
        self._downsampled = len(update.points) < update.total
        held, self._held, self._last_map = tuple(self._held), [], self._clock()
        self._put(Outgoing(whole_map=self._serialized(update.points, update.confidence, stamp), line=line,
                           completes=held))

    def drain(self) -> Drained:
        """Everything handed over so far (called in the executor)."""
        out = Drained()
        while not self._queue.empty():
            item = self._queue.get()
            out.tiles += item.tiles
            if item.whole_map is not None:
                out.whole_map = item.whole_map
            out.completed.extend(item.completes)
            if item.line:
                out.lines.append((item.line, item.latency_of))
        return out

    def _serialized(self, points: np.ndarray, confidence: np.ndarray, stamp: int) -> bytes:
        return serialize_cloud(pack_cloud(points, {'confidence': confidence}), self._session.frame, stamp)

    def _put(self, item: Outgoing) -> None:
        self._queue.put(item)
        self._wake()
