"""What imagine_node's worker thread hands its executor: messages packed in the worker, published in the executor.

The worker packs a finished tile (and writes it to the journal) before anything else, hands it over, and only then
packs the whole map, serialized directly (:mod:`gdm_ros.ros.pointcloud2_cdr`), so that a tile never waits for the
map. The executor, woken through a guard condition, takes everything waiting at once (:meth:`Outbox.drain`): the
tiles in order, and of several whole maps only the newest.
"""
from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from sensor_msgs.msg import PointCloud2

from gdm_ros.imagine import ImaginedMap
from gdm_ros.online.jobs import Correction, MapUpdate, TileJob
from gdm_ros.online.scheduler import TileSpan
from gdm_ros.ros.node_journal import NodeJournal
from gdm_ros.ros.pointcloud2 import pack_cloud, to_pointcloud2
from gdm_ros.ros.pointcloud2_cdr import serialize_cloud
from gdm_ros.ros.process_memory import release_freed_memory


@dataclass(frozen=True)
class Outgoing:
    """One hand-over.

    Attributes:
        tiles: tile messages, each with "replaces a tile".
        whole_map: the serialized whole map, or None.
        line: the log line ('' for none).
        latency_of: the span the tile completes: its latency is logged once the tile is on the wire.
        completes: the span that counts as published once this whole map is on the wire.
    """

    tiles: list[tuple[PointCloud2, bool]] = field(default_factory=list)
    whole_map: bytes | None = None
    line: str = ''
    latency_of: TileSpan | None = None
    completes: TileSpan | None = None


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
        frame: the map frame (read at packing time: the first pose message sets it).
        journal: where each tile goes before it is on the wire.
        wake: wakes the executor (a guard condition's ``trigger``).
    """

    def __init__(self, frame: Callable[[], str], journal: NodeJournal, wake: Callable[[], None]) -> None:
        self._frame, self._journal, self._wake = frame, journal, wake
        self._queue: queue.SimpleQueue[Outgoing] = queue.SimpleQueue()

    def _cloud(self, points: np.ndarray, confidence: np.ndarray, stamp: int) -> PointCloud2:
        return to_pointcloud2(points, {'confidence': confidence}, self._frame(), stamp)

    def whole_map(self, points: np.ndarray, confidence: np.ndarray, stamp: int, line: str = '') -> None:
        """Hand over the whole map (up to max_map_points points: a rclpy message would cost two more copies)."""
        self._put(Outgoing(whole_map=self._serialized(points, confidence, stamp), line=line))

    def tile(self, job: TileJob, result: ImaginedMap, update: MapUpdate) -> None:
        """A finished tile (the worker's ``on_tile``): the tile first, then the whole map."""
        t0 = time.perf_counter()
        msg = self._cloud(result.points, result.confidence, job.stamp)
        line = job.report(result, update, time.perf_counter() - t0) + (' (replaces a tile)' if job.replaces else '')
        if update.record is not None:
            self._journal.tile(msg, update.record, job.replaces)  # on disk before on the wire
        self._put(Outgoing(tiles=[(msg, job.replaces)], line=line, latency_of=job.span))
        self._put(Outgoing(whole_map=self._serialized(update.points, update.confidence, job.stamp),
                           completes=job.span))
        release_freed_memory()  # hours of tile-sized blocks fragment glibc's heaps (process_memory.py)

    def correction(self, correction: Correction) -> None:
        """The map followed a correction or made way for a revisit (the worker's ``on_correction``): the moved
        tiles as replacements, then the whole map (a revisit's goes out with the tile that follows it)."""
        tiles = [(self._cloud(m.points, m.confidence, m.record.stamp), True) for m in correction.moved]
        for moved, (msg, _) in zip(correction.moved, tiles):
            self._journal.tile(msg, moved.record, True)
        whole = None if correction.map is None else \
            self._serialized(correction.map.points, correction.map.confidence, correction.stamp)
        self._put(Outgoing(tiles=tiles, whole_map=whole, line=correction.describe()))
        release_freed_memory()

    def drain(self) -> Drained:
        """Everything handed over so far (called in the executor)."""
        out = Drained()
        while not self._queue.empty():
            item = self._queue.get()
            out.tiles += item.tiles
            if item.whole_map is not None:
                out.whole_map = item.whole_map
            if item.completes is not None:
                out.completed.append(item.completes)
            if item.line:
                out.lines.append((item.line, item.latency_of))
        return out

    def _serialized(self, points: np.ndarray, confidence: np.ndarray, stamp: int) -> bytes:
        return serialize_cloud(pack_cloud(points, {'confidence': confidence}), self._frame(), stamp)

    def _put(self, item: Outgoing) -> None:
        self._queue.put(item)
        self._wake()
