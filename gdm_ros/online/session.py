"""One drive, imagined online: the track, the tile scheduler, the sparse buffer and the map store composed.

:class:`OnlineSession` is what imagine_node runs, without ROS: the node converts messages to numpy and feeds
them in (:meth:`~OnlineSession.add_poses`, :meth:`~OnlineSession.add_sparse`); its worker thread
(:class:`gdm_ros.online.worker.TileWorker`) takes the next :class:`~gdm_ros.online.jobs.TileJob`, imagines it
(:meth:`~OnlineSession.run`) and hands the result back (:meth:`~OnlineSession.complete`); the whole map to publish
is :meth:`~OnlineSession.map_view`; once the tile is on the wire the node says so (:meth:`~OnlineSession.published`).
Corrections: poses re-sent moved at known stamps (a loop closure) enter through :meth:`~OnlineSession.add_poses`;
:meth:`~OnlineSession.follow_correction` moves the map, and tiles it bent come back from ``next_job`` first.

Thread-safety: the locks live here, in the core; every public method may be called from any thread. The input
lock (track, scheduler, sparse buffer, config) is held for the microseconds a message takes, the map lock while
the worker adds a tile or moves the map (a second at 100 km): pose callbacks never wait for the map (when they did,
a 9.6 s loop closure overflowed the path queue and the hole read as a relocalisation). The input lock may be held
while taking the map lock, never the other way round; neither is held during :meth:`~OnlineSession.run` or while
calling ``on_warning``. The parts composed (track, scheduler, sparse_buffer, map_store) are single-threaded.
"""
from __future__ import annotations

import dataclasses
import datetime
import math
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from gdm_ros.config import GdmConfig
from gdm_ros.errors import GdmError
from gdm_ros.stage1.driven_road import farthest_centroid, narrowest_width
from gdm_ros.pipeline.results import ImaginedMap
from gdm_ros.pipeline.chunks import chunk_margin
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.online.density import check_density
from gdm_ros.online.jobs import Correction, FinishStatus, MapUpdate, TileJob
from gdm_ros.online.map_store import MapStore
from gdm_ros.online.revisits import RoadRule
from gdm_ros.online.tile_records import RestoredTile, TileRecord
from gdm_ros.online.scheduler import TileScheduler, TileSpan
from gdm_ros.online.sparse_buffer import MAX_WAITING, MAX_WAITING_POINTS, Added, Selection, SparseBuffer, mountings
from gdm_ros.online.track import PathTrack, TrackLimits

#: ``on_warning(message)``: receives the warnings, at most one of each kind per ``node.warn_period``
Warn = Callable[[str], Any]

#: Seconds before each retry of a tile whose generation failed; a tile fails ``len(RETRY_DELAYS) + 1`` times before
#: its stretch is given up. Spread over seconds: a fault that passes (a full GPU, a driver hiccup) has passed by then.
RETRY_DELAYS = (0.5, 2.0, 5.0)


class OnlineSession:
    """The state of one drive (see the module docstring).

    Args:
        config: the validated configuration (``node`` section: track, tiles, sparse data, map store).
        on_warning: receives the warnings (throttled: see :meth:`warn`).
        clock: monotonic seconds, for the tile latencies and the throttling of warnings.

    Raises:
        ConfigError: the density does not fit in memory with the node's tiles (:mod:`~gdm_ros.online.density`).
    """

    def __init__(self, config: GdmConfig, on_warning: Warn | None = None,
                 clock: Callable[[], float] = time.monotonic):
        check_density(config)
        node = config.node
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # notified when a span is published
        self._map_lock = threading.Lock()  # the store (and _closed, written under both)
        self._config = config
        self._frame = node.map_frame
        self._on_warning = on_warning or (lambda message: None)
        self._last_warning: dict[str, float] = {}
        self._clock = clock
        self._track = PathTrack(limits=TrackLimits.from_node_config(node))
        self._scheduler = TileScheduler(node.tile_length, node.lookahead, node.max_tiles_per_run,
                                        config.corridor.spacing)
        self._sparse = SparseBuffer(mountings(node), node.sparse_voxel, min_range=node.sparse_min_range)
        self._selection: Selection | None = None  # what the last claim's tile takes, until next_job copies it
        self._store = MapStore(node.max_map_points, node.publish_voxel, config.corridor.spacing)
        self._closed = False
        self._last_tile_stamp = -1
        self._redo_stamps: dict[int, int] = {}  # index -> stamp of the tiles to imagine again
        self._follow_revision = 0  # the track revision the map follows
        self._failed = 0
        self._last_failure = ''
        self._attempts: dict[int, int] = {}  # index -> failed attempts of a tile not made yet
        self._retry_stamps: dict[int, tuple[int, bool]] = {}  # index -> (stamp, replaces) of a tile to retry
        self._unfilled: dict[int, tuple[TileSpan, int, bool]] = {}  # given up: index -> (span, stamp, replaces)
        self._resume_stamp: int | None = None  # stamp of the newest tile restored from a journal, until resumed

    # ------------------------------------------------------------------ state, read by the node and by tests
    @property
    def config(self) -> GdmConfig:
        with self._lock:
            return self._config

    def set_config(self, config: GdmConfig) -> None:
        """Use ``config`` from the next tile on (run-time parameters: mode, steps, width); the stretches given up
        after failing every attempt (:attr:`unfilled`) are tried again with it, first.

        Raises:
            ConfigError: its density does not fit in memory (:mod:`~gdm_ros.online.density`); the old config stays.
        """
        check_density(config)
        with self._lock:
            self._config = config
            # a stretch given up may fail no more with the new parameters: another round of attempts
            for index, (span, stamp, replaces) in self._unfilled.items():
                self._retry_stamps[index] = (stamp, replaces)
                self._attempts.pop(index, None)
                self._scheduler.redo([span])
            self._unfilled.clear()

    @property
    def frame(self) -> str:
        """Frame of the track and the map ('' until adopted from the first pose message)."""
        with self._lock:
            return self._frame

    @property
    def track(self) -> PathTrack:
        """The track (its arrays are read-only views; read ``len`` and ``length`` freely)."""
        return self._track

    @property
    def last_stamp(self) -> int | None:
        with self._lock:
            return self._track.last_stamp

    @property
    def published_end(self) -> float:
        with self._lock:
            return self._scheduler.published_end

    @property
    def map_points(self) -> int:
        with self._map_lock:
            return len(self._store)

    def map_view(self) -> MapUpdate:
        """The whole map to publish now (voxel-downsampled above ``max_map_points``); it costs O(map)."""
        with self._map_lock:
            return self._map_update()

    def records(self) -> list[TileRecord]:
        """The tiles of the map with their geometry, in the order first made."""
        with self._map_lock:
            return self._store.records

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole map (points, confidence) as a read-only copy (28 B a point: :meth:`save_map` streams instead)."""
        with self._map_lock:
            return self._store.full()

    def sparse_status(self) -> tuple[int, int]:
        """(messages waiting for the track to reach their stamp, sparse points placed in the world)."""
        with self._lock:
            return self._sparse.status()

    def warn(self, kind: str, message: str) -> None:
        """Pass ``message`` on, unless one of the same ``kind`` went out less than ``node.warn_period`` ago.

        Never call with the lock held: ``on_warning`` may take a while (a ROS logger publishes to /rosout).
        """
        now = self._clock()
        with self._lock:
            due = now - self._last_warning.get(kind, -math.inf) >= self._config.node.warn_period
            if due:
                self._last_warning[kind] = now
        if due:
            self._on_warning(message)

    # ------------------------------------------------------------------------------------------ inputs
    def add_poses(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray | None, frame: str,
                  source: str) -> int:
        """Merge poses in ``frame`` into the track (the first message's frame is adopted when none is set).

        A message in another frame than the track's is dropped whole with the reason: poses of two frames are
        never mixed (there is no tf2 to relate them). A new track segment (relocalisation, clock reset) is warned
        about once, unthrottled; a correction is taken here and followed by the map in the worker
        (:meth:`follow_correction`).

        Returns:
            The number of poses added or corrected (duplicates and rejected poses are not; rejections are warned).
        """
        with self._lock:
            if not self._frame:
                self._frame = frame
            track_frame = self._frame
            if frame == track_frame:
                update = self._track.add(stamps, positions, quaternions)
                for old_end, new_start in update.breaks:
                    self._scheduler.new_segment(old_end, new_start)
                self._scheduler.track_grew(self._track.length, self._clock())
        if frame != track_frame:
            self.warn('frame', f'{source} message in frame {frame!r} dropped: the track is in {track_frame!r} '
                               f'(a frame change mid-drive is not followed)')
            return 0
        for reason in update.reasons if update.rejected else ():
            self.warn(reason.split(':')[0], f'{source}: {update.rejected} pose(s) rejected, {reason}')
        for event in update.events:
            self._on_warning(f'{source}: {event}')
        if update.corrected:
            self.warn('correction', f'{source}: {update.corrected} pose(s) of the track came back moved (from pose '
                                    f'{update.first_corrected} on): the map follows')
        return update.added + update.corrected

    def history_moved(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray) -> bool:
        """Whether a sample of re-sent poses shows a correction (so the caller converts the whole history)."""
        with self._lock:
            return self._track.moved(stamps, positions, quaternions)

    def add_sparse(self, frame: str, stamp: int, points: np.ndarray, source: str) -> None:
        """Take (K, 3) sparse returns in ``frame`` stamped ``stamp`` [ns] (see :mod:`sparse_buffer`).

        The message is filtered, mounted and thinned without the lock (tens of milliseconds for a 120,000-point
        scan); under it, what the track already covers is placed, so a worker busy with a tile finds no backlog.
        """
        with self._lock:
            map_frame = self._frame
        prepared = self._sparse.prepare(frame, stamp, points, map_frame)
        with self._lock:
            added = self._sparse.put(prepared, self._frame, self._track.length)
            early = self._sparse.place(self._track)
            known = sorted({self._frame, *self._sparse.mounts} - {''})
        if early:
            self.warn('early', 'sparse data stamped before the first pose dropped')
        if added is Added.OVERFLOW:
            self.warn('pending', f'{source}: more than {MAX_WAITING} messages or {MAX_WAITING_POINTS} returns '
                                  f'stamped after the newest pose; dropping the oldest (is the pose source running?)')
        elif added is Added.UNKNOWN_FRAME:
            self.warn('unknown frame', f'{source} message in unknown frame {frame!r} dropped (known: {known}; '
                                        f'add it to sensor_frames with its mounting: tf2 is not available here)')

    # ------------------------------------------------------------------------------------------ tiles
    def next_job(self) -> TileJob | None:
        """Claim the due span and copy out what imagining it needs; None when nothing is due."""
        with self._lock:
            early = self._sparse.place(self._track)
            self._selection = None
            job = self._claim()
            selection, self._selection = self._selection, None
        if early:
            self.warn('early', 'sparse data stamped before the first pose dropped')
        if job is not None and selection is not None:
            # copied and thinned without the lock: the returns near a tile are tens of thousands
            node = job.config.node
            job = dataclasses.replace(job, sparse=selection.points(node.sparse_per_cell, job.config.corridor.spacing,
                                                                   node.max_sparse_points))
        return job

    def restore(self, tiles: Iterable[RestoredTile], next_index: int) -> MapUpdate:
        """A restart: put a journal's tiles back (they count as made) and return the map.

        Claims are numbered from ``next_index``, new tiles stamped after the newest restored one. Once the track
        holds that tile's stamp (a full-history path again) claims jump to its end, and every restored tile whose
        stations' stamps it holds follows corrections and revisits like any tile (:class:`~gdm_ros.online.
        tile_records.TileAnchor`); a track that starts after it (odometry, a sliding window) is imagined from its
        start, its cells already mapped skipped. ``tiles`` is read once (a generator: one journal tile at a time).
        """
        with self._lock, self._map_lock:
            newest: int | None = None
            for tile in tiles:
                self._store.add_tile(tile.points, tile.confidence, tile.keys, anchor=tile.anchor)
                newest = tile.stamp if newest is None else max(newest, tile.stamp)
            self._scheduler.resume(next_index)
            self._resume_stamp = newest
            self._last_tile_stamp = max(self._last_tile_stamp, self._resume_stamp or -1)
            return self._map_update()

    def _anchor_restored(self) -> int:
        """Restored tiles whose station stamps the track holds again get their record; returns how many."""
        if not self._store.waiting:
            return 0
        with self._lock:
            arcs = self._track.arc_lengths()  # on copies: the tiles are looked up without the input lock
        with self._map_lock:
            count = self._store.anchor(arcs)
        if count:
            with self._lock:
                self._follow_revision = -1  # (the track may differ from the journal's stations: follow it)
        return count

    def _claim(self) -> TileJob | None:
        config = self._config
        if self._resume_stamp is not None and len(self._track):
            at = self._track.s_at(self._resume_stamp)  # None: the track does not reach that stamp (yet)
            if at is not None or int(self._track.stamps[0]) > self._resume_stamp:
                self._scheduler.resume(0, at)
                self._resume_stamp = None
        span = self._scheduler.claim(self._track.length, self._clock())
        if span is None:
            return None
        spacing, lookahead = config.corridor.spacing, config.node.lookahead
        # behind the tile the track and its returns are known: a Mode 3 tile reaches back as far as its cells hear,
        # as gdm_imagine's chunks do (ahead, the lookahead is all the track there is)
        behind = max(lookahead, chunk_margin(config)) if config.corridor.mode == 3 else lookahead
        lo, hi = self._track.segment_bounds(span.start)
        start = max(lo, math.floor((span.start - behind) / spacing) * spacing)
        positions = self._track.window(start, min(hi, span.end + lookahead))
        reach = config.corridor.width_max + config.corridor.sparse_window
        # references to the returns near the tile; next_job copies them out after the lock
        self._selection = self._sparse.near(positions, span.start, reach, use=config.corridor.mode == 3)
        sparse = None
        replaces = span.index in self._redo_stamps
        if span.index in self._retry_stamps:  # a retry keeps the stamp (and the role) of its first claim
            stamp, replaces = self._retry_stamps.pop(span.index)
        elif replaces:
            stamp = self._redo_stamps.pop(span.index)
        else:
            done = int(np.searchsorted(self._track.s, min(hi, span.end + lookahead) - 1e-9))
            stamp = max(int(self._track.stamps[min(done, len(self._track) - 1)]), self._last_tile_stamp + 1)
            self._last_tile_stamp = stamp
        driven = np.array(self._track.positions)  # every pass: stage 1's road heights and the driven volume
        near = farthest_centroid(config.corridor) + 2 * config.corridor.spacing  # the cells iter_chunks keeps
        with self._map_lock:
            skip_keys = self._store.keys_near(positions, near)
        return TileJob(span, positions, float(start), sparse, skip_keys, config, stamp,
                       self._track.revision, replaces, driven)

    def run(self, job: TileJob, model: Any, should_stop: Callable[[], bool] | None = None) -> ImaginedMap:
        """Imagine ``job`` (without the lock: this is the long part).

        Raises:
            Cancelled: ``should_stop`` returned True (checked between sampler steps).
            GdmError: the generation failed (the caller skips the span with :meth:`skip`).
        """
        return imagine(job.positions, job.sparse, job.config, model, s_range=job.s_range,
                       skip_keys=job.skip_keys, seed=job.seed, driven=job.driven, should_stop=should_stop)

    def complete(self, job: TileJob, result: ImaginedMap) -> TileRecord | None:
        """Add a finished tile to the map; its record (what a journal keeps), or None once the session is closed."""
        station_s = job.window_start + np.asarray(result.stations, dtype=np.float64)
        with self._lock:  # the stamps of the stations: what a journal finds them by after a restart
            station_stamps = self._track.stamps_at_s(station_s)
        record = TileRecord(job.span.index, job.stamp, job.span.start, job.span.end, station_s,
                            np.asarray(result.path, dtype=np.float64), np.asarray(result.centroids),
                            np.asarray(result.group, dtype=np.int32), station_stamps)
        with self._map_lock:
            if self._closed:
                return None
            self._store.add_tile(result.points, result.confidence, result.keys, record)
        with self._lock:
            self._attempts.pop(job.span.index, None)
            if job.revision != self._track.revision:
                self._follow_revision = -1  # made on the track before a correction: the next follow moves it
        return record

    def _map_update(self) -> MapUpdate:  # with the map lock held
        return MapUpdate(*self._store.view(), len(self._store), self._store.voxel)

    def follow_correction(self) -> Correction | None:
        """Make the map follow the last correction of the track; None when the map already follows the track.

        Call it from the worker (it costs O(map)) before each job; it returns at once when no correction came. Each
        tile moves by the rigid motion that best maps its stations from the old track to the corrected one; tiles
        the correction bends more than ``correction_bend`` leave the map and are claimed again first, keeping their
        index, seed and stamp. The caller republishes the moved tiles (as replacements) and the whole map.

        Returns:
            What was done (see :class:`~gdm_ros.online.jobs.Correction`), or None.
        """
        t0 = time.perf_counter()
        self._anchor_restored()
        with self._lock:  # the track as it is now; poses arriving meanwhile wait for the next follow
            if self._closed or self._track.revision == self._follow_revision:
                return None
            self._follow_revision = self._track.revision
            shape, bend = self._track.shape(), self._config.node.correction_bend  # the lane: what every tile maps
            lane = min(self._config.vehicle.half_width, narrowest_width(self._config.corridor))
            rule = RoadRule.of(self._config.corridor)
        with self._map_lock:
            if self._closed:
                return None
            followed = self._store.follow(shape, bend, lane, rule)
            update = self._map_update()
            stamp = max((r.stamp for r in self._store.records), default=0)
        with self._lock:  # only the worker claims, so no claim came between the follow and this
            self._redo_stamps.update({record.index: record.stamp for record in followed.removed})
            self._scheduler.redo([TileSpan(r.index, r.start, r.end, 0.0) for r in followed.removed])
        return Correction(followed.moved, followed.removed, followed.dropped_points, update, stamp,
                          time.perf_counter() - t0)

    def give_way(self, job: TileJob) -> tuple[TileJob, Correction | None]:
        """Before imagining ``job``: the earlier tiles give way to its road (:mod:`~gdm_ros.online.revisits`).

        Call it from the worker after :meth:`next_job`. Where the tile's road runs beside or over streets imagined
        before, their cells nearer to it are freed for the job (its ``skip_keys`` no longer hold them) or moved
        onto its height; the caller republishes the rewritten tiles; a later whole map holds them.

        Returns:
            The job to imagine, and what the map did (None when nothing gave way).
        """
        t0 = time.perf_counter()
        rule = RoadRule.of(job.config.corridor)
        road = rule.road(job.positions, job.s_range)  # job.s_range counts the window's arc length
        self._anchor_restored()  # restored tiles give way too, once the track holds their stamps
        with self._map_lock:
            if self._closed:
                return job, None
            gave = self._store.give_way(road, rule.widest)
            if not gave.moved:
                return job, None
            skip_keys = self._store.keys_near(job.positions, rule.widest + 2 * job.config.corridor.spacing)
            job = dataclasses.replace(job, skip_keys=skip_keys)
        # no whole map here (tens of ms of the next tile's latency at 2 M points): the next one out holds this
        return job, Correction(gave.moved, [], 0, None, 0, time.perf_counter() - t0, revisit=(gave.freed, gave.lifted))

    def skip(self, job: TileJob) -> None:
        """Give up on ``job`` (its generation failed): the map has a gap there, and nobody waits for it."""
        self.published(job.span)

    def failed(self, job: TileJob | None, exc: BaseException) -> str:
        """Count a failure (of ``job``, or of the worker between tiles) and say what happened.

        Any exception counts, not only :class:`~gdm_ros.errors.GdmError`: a bug in one tile must cost that tile,
        never the worker. A failed tile is claimed again after each of :data:`RETRY_DELAYS` (with the parameters
        of that time, its index, seed and stamp); after the last it is given up: its stretch stays unimagined and is
        reported (:attr:`unfilled`, :meth:`finish`) until a parameter change (:meth:`set_config`) tries it again.

        Returns:
            The one-line reason to log, naming the tile, the exception type and what happens next.
        """
        where = job.describe() if job is not None else 'the worker between tiles'
        reason = f'{type(exc).__name__}: {exc}'
        with self._lock:
            self._failed += 1
            self._last_failure = f'{where}: {reason}'
            count = self._failed
            if job is None:
                return f'{where} failed ({reason}); the node goes on ({count} failure(s) so far)'
            index = job.span.index
            attempt = self._attempts.get(index, 0) + 1
            if attempt <= len(RETRY_DELAYS):
                delay = RETRY_DELAYS[attempt - 1]
                self._attempts[index] = attempt
                self._retry_stamps[index] = (job.stamp, job.replaces)
                self._scheduler.retry(job.span, self._clock() + delay)
                return (f'{where} failed ({reason}); retrying in {delay:g} s (attempt {attempt + 1} of '
                        f'{len(RETRY_DELAYS) + 1}; {count} failure(s) so far)')
            self._attempts.pop(index, None)
            self._unfilled[index] = (job.span, job.stamp, job.replaces)
            gaps = self._describe_unfilled()
        self.skip(job)
        return (f'{where} failed ({reason}) {attempt} times; given up: {job.span.start:.0f}-{job.span.end:.0f} m of '
                f'the path stay unimagined until a parameter change retries them (unfilled: {gaps}; '
                f'{count} failure(s) so far)')

    def _describe_unfilled(self) -> str:  # with the lock held
        spans = sorted((span.start, span.end) for span, _, _ in self._unfilled.values())
        return ', '.join(f'{a:.0f}-{b:.0f} m' for a, b in spans)

    @property
    def unfilled(self) -> list[tuple[float, float]]:
        """Stretches of the path ``(start, end)`` [m] whose tile failed every attempt: the map has no points there."""
        with self._lock:
            return sorted((span.start, span.end) for span, _, _ in self._unfilled.values())

    @property
    def failures(self) -> tuple[int, str]:
        """(tile attempts or worker rounds that failed, the last failure in words)."""
        with self._lock:
            return self._failed, self._last_failure

    def published(self, span: TileSpan) -> None:
        """``span`` is on the wire."""
        with self._lock:
            self._scheduler.published(span)
            self._changed.notify_all()

    def finish(self) -> FinishStatus:
        """The drive has ended: imagine the rest of the track without waiting for lookahead."""
        with self._lock:
            target = self._scheduler.finish(self._track.length)
            return FinishStatus(target, self._scheduler.nothing_left(), len(self._track), self._failed,
                                self._last_failure, self._scheduler.retrying,
                                tuple(sorted((span.start, span.end) for span, _, _ in self._unfilled.values())))

    def nothing_left(self) -> bool:
        """Everything claimed or released so far is published."""
        with self._lock:
            return self._scheduler.nothing_left()

    def wait_until_published(self, timeout: float) -> bool:
        """Wait until :meth:`nothing_left`; False when ``timeout`` [s] passed first."""
        with self._changed:
            return self._changed.wait_for(self._scheduler.nothing_left, timeout)

    def save_map(self, folder: str | Path) -> Path:
        """Write the whole map as a binary little-endian PLY (x y z confidence) named by the time, tile by tile
        (:func:`~gdm_ros.io.ply.write_ply_chunks`: a tile's memory, not a copy of the map); returns its path.

        The file appears only complete: a save that fails (a full disk) leaves no file.

        Raises:
            GdmError: the map is empty (nothing imagined yet), it cannot be encoded, or the folder cannot be
                created or written (:class:`~gdm_ros.errors.DataFormatError`, with the reason).
        """
        from gdm_ros.io.ply import write_ply_chunks

        with self._map_lock:
            count = len(self._store)
            if not count:
                raise GdmError('the map is empty: no tile has been imagined yet')
            chunks = self._store.chunks()  # the tiles of the map now: later tiles do not change the file
        name = f'imagined_map_{datetime.datetime.now().strftime("%Y%m%d_%H%M%S_%f")}.ply'
        return write_ply_chunks(Path(folder).expanduser().resolve() / name, chunks, count)

    def close(self) -> None:
        """Stop taking tiles into the map (at shutdown: a tile finishing late does not change a map being saved)."""
        with self._lock, self._map_lock:
            self._closed = True
