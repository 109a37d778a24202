"""imagine_node: imagine the map around the driven path, tile by tile, while the robot drives.

Inputs: ``path`` (nav_msgs/Path, full history or sliding window) or ``odom`` (nav_msgs/Odometry), optional
``sparse_points`` (sensor_msgs/PointCloud2) and sensor_msgs/Range topics. Outputs: ``imagined_map`` (the whole map,
latched) and ``imagined_map/tile`` (each new tile once), both x y z + confidence in the path frame, and the
``~/save_map`` service (std_srvs/Trigger) writing a PLY file.

Threading: subscription callbacks only convert and copy data into the shared state under a lock. One worker thread
owns the model; it wakes on new data, takes the latest state, and imagines the next tile once the track has grown
``tile_length`` past the last tile plus ``lookahead``. Nothing queues without bound: a worker that falls behind
joins the due tiles into one call (up to ``max_tiles_per_run``). Finished messages go back to the executor through
a guard condition and are published there.

Frames: tf2 has no PyPI wheel, so there is no TF tree here. Sparse data in the path frame is used as is; data in
``base_frame`` or in one of ``sensor_frames`` is placed with the track pose interpolated at the message stamp
composed with the frame's mounting parameter ``[x y z roll pitch yaw]`` relative to ``base_frame``. Data in any
other frame is dropped with a (throttled) warning.
"""
from __future__ import annotations

import collections
import datetime
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2, Range
from std_srvs.srv import Trigger

from gdm_ros.config import GdmConfig
from gdm_ros.corridor import keys_to_cells
from gdm_ros.errors import ConfigError, GdmError, PointCloudError
from gdm_ros.mapstore import MapStore, voxel_keys
from gdm_ros.ros import params, qos
from gdm_ros.ros.pointcloud2 import from_pointcloud2, stamp_to_ns, to_pointcloud2
from gdm_ros.ros.poses import PoseSeries, from_odometry, from_path
from gdm_ros.track import PathTrack
from gdm_ros.transforms import mounting_matrix, pose_matrix, transform_points

#: sparse data waiting for the track to reach its stamp; older entries are dropped beyond this
_MAX_PENDING = 256
#: sparse returns recorded farther than this behind the last tile end are forgotten [m]
_SPARSE_MEMORY = 300.0


@dataclass
class _Pending:
    stamp: int
    points: np.ndarray  # (K, 3) in base_frame


@dataclass
class _SparseChunk:
    s: float  # arc length of the track when the chunk was recorded [m]
    points: np.ndarray  # (K, 3) world
    lo: np.ndarray  # x-y bounding box
    hi: np.ndarray

    @classmethod
    def of(cls, s: float, points: np.ndarray) -> '_SparseChunk':
        return cls(s, points, points[:, :2].min(axis=0), points[:, :2].max(axis=0))


@dataclass
class _Job:
    index: int
    s0: float
    s1: float
    positions: np.ndarray
    s_window: float
    sparse: np.ndarray | None
    skip_keys: np.ndarray
    config: GdmConfig
    stamp: int
    due_since: float


def _keys_near(keys: np.ndarray, positions: np.ndarray, config: GdmConfig) -> np.ndarray:
    """The mapped cells a tile can touch: keeps the cost of skipping them O(tile), not O(map)."""
    if not len(keys):
        return keys
    reach = 1.5 * max(config.corridor.width_max, config.corridor.width, max(config.corridor.width_range)) + 2.0
    cells = keys_to_cells(keys) * config.corridor.spacing
    lo, hi = positions[:, :2].min(axis=0) - reach, positions[:, :2].max(axis=0) + reach
    return keys[((cells >= lo) & (cells <= hi)).all(axis=1)]


class ImagineNode(Node):
    """The imagine_node ROS 2 node. It never spins itself: add it to an executor (see :func:`main`).

    Args:
        **kwargs: passed to ``rclpy.node.Node`` (e.g. ``context``, ``parameter_overrides``, ``cli_args``).

    Raises:
        ConfigError: a parameter is invalid.
        CheckpointError: the checkpoint is missing, corrupt or does not match.
    """

    def __init__(self, **kwargs):
        super().__init__('imagine_node', **kwargs)
        params.declare(self)
        params.check_overrides(self)
        from gdm_ros.imagine import imagine  # the pipeline; torch loads only with a model

        self._imagine = imagine
        self._model, base = self._load_model(params.values(self))
        self._base = base
        self._config = params.build_config(params.values(self), base)
        node_cfg = self._config.node
        self._mounts = {frame: mounting_matrix(node_cfg.sensor_mountings[6 * k:6 * k + 6])
                        for k, frame in enumerate(node_cfg.sensor_frames)}
        self._mounts.setdefault(node_cfg.base_frame, np.eye(4))
        self._frame = node_cfg.map_frame

        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._track = PathTrack(node_cfg.max_jump, node_cfg.max_speed)
        self._pending: collections.deque[_Pending] = collections.deque()
        self._sparse: list[_SparseChunk] = []  # sparse returns placed in the world
        self._store = MapStore(node_cfg.max_map_points, node_cfg.publish_voxel)
        self._tile_end = 0.0  # end of the last tile made [m]
        self._published_end = 0.0  # end of the last tile on the wire (or skipped after an error) [m]
        self._claimed = 0.0  # end of the last tile handed to the worker [m]
        self._finish_to = 0.0  # finish(): imagine up to here without waiting for lookahead [m]
        self._tile_index = 0
        self._due_since: float | None = None
        self._outbox: collections.deque[tuple[PointCloud2, PointCloud2, str, float, float]] = collections.deque()
        self._last_warn: dict[str, float] = {}
        self.tile_latencies: list[float] = []  # seconds from the completing input to publication

        inputs = MutuallyExclusiveCallbackGroup()
        outputs = MutuallyExclusiveCallbackGroup()
        if node_cfg.path_source == 'path':
            self.create_subscription(PathMsg, 'path', self._on_path, qos.PATH_INPUT, callback_group=inputs)
        else:
            self.create_subscription(Odometry, 'odom', self._on_odom, qos.PATH_INPUT, callback_group=inputs)
        self.create_subscription(PointCloud2, 'sparse_points', self._on_sparse, qos.SENSOR_DATA,
                                 callback_group=inputs)
        for topic in node_cfg.range_topics:
            self.create_subscription(Range, topic, self._on_range, qos.SENSOR_DATA, callback_group=inputs)
        self._map_pub = self.create_publisher(PointCloud2, 'imagined_map', qos.LATCHED_MAP)
        self._tile_pub = self.create_publisher(PointCloud2, 'imagined_map/tile', qos.TILE)
        self.create_service(Trigger, '~/save_map', self._on_save_map, callback_group=outputs)
        self.create_service(Trigger, '~/finish', self._on_finish, callback_group=outputs)
        self._guard = self.create_guard_condition(self._publish_results, callback_group=outputs)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._worker = threading.Thread(target=self._work, name='imagine_worker', daemon=True)
        self._worker.start()
        model = 'stage-1 baseline (model: none)' if self._model is None else f'checkpoint {self._checkpoint_name}'
        self.get_logger().info(
            f'imagining with {model}, mode {self._config.corridor.mode}, tiles of {node_cfg.tile_length:g} m '
            f'from {node_cfg.path_source}; frame {self._frame or "(from the first pose message)"}')

    # ----------------------------------------------------------------------------------------- set-up
    def _load_model(self, values: dict):
        node_cfg = params.build_config(values).node
        if node_cfg.model == 'none':
            self._checkpoint_name = ''
            return None, None
        from gdm_ros.checkpoints import load_checkpoint  # torch is imported only when a model is used

        # torch threads are process-wide; the worker is their only user
        loaded = load_checkpoint(node_cfg.checkpoint or None, num_threads=node_cfg.model_threads)
        self._checkpoint_name = node_cfg.checkpoint or '(shipped default)'
        return loaded.model, loaded.config

    def _on_set_parameters(self, changes) -> SetParametersResult:
        values = params.values(self)
        for p in changes:
            if p.name not in params.RUNTIME:
                return SetParametersResult(successful=False, reason=f'{p.name} is read-only at run time')
            values[p.name] = p.value
        try:
            config = params.build_config(values, self._base)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self._config = config
        self.get_logger().info('parameters changed: ' + ', '.join(f'{p.name}={p.value!r}' for p in changes)
                               + ' (from the next tile on)')
        return SetParametersResult(successful=True)

    # ----------------------------------------------------------------------------------------- inputs
    def _warn(self, kind: str, message: str) -> None:
        now = time.monotonic()
        if now - self._last_warn.get(kind, -math.inf) >= self._config.node.warn_period:
            self._last_warn[kind] = now
            self.get_logger().warning(message)

    def _on_path(self, msg: PathMsg) -> None:
        poses = msg.poses
        if len(poses) > 1 and stamp_to_ns(poses[0].header.stamp) == stamp_to_ns(poses[-1].header.stamp):
            # Pose stamps left unset by the publisher: only the newest pose is usable, stamped by the header.
            self._warn('unstamped', 'path poses carry no distinct stamps; using only the last pose of each '
                                    'message, stamped with the header')
            last = from_path(msg, newer_than=2 ** 62)
            series = PoseSeries(last.positions[-1:], last.quaternions[-1:],
                                np.array([self._header_stamp(last.header_stamp)]), last.frame_id, last.header_stamp)
        else:
            with self._lock:
                newest = self._track.last_stamp
            series = from_path(msg, newer_than=newest)
            if len(poses) == 1 and series.stamps[0] == 0:
                series = PoseSeries(series.positions, series.quaternions,
                                    np.array([self._header_stamp(series.header_stamp)]), series.frame_id,
                                    series.header_stamp)
        self._add_poses(series, 'path')

    def _header_stamp(self, stamp: int) -> int:
        return stamp if stamp > 0 else self.get_clock().now().nanoseconds

    def _on_odom(self, msg: Odometry) -> None:
        self._add_poses(from_odometry(msg), 'odom')

    def _add_poses(self, series: PoseSeries, source: str) -> None:
        if len(series) == 0:
            self._warn('empty', f'{source} message without poses ignored')
            return
        with self._lock:
            if not self._frame:
                self._frame = series.frame_id
            if series.frame_id != self._frame:
                frame = self._frame
            else:
                frame = None
                update = self._track.add(series.stamps, series.positions, series.quaternions)
                self._note_due()
        if frame is not None:
            self._warn('frame', f'{source} message in frame {series.frame_id!r} dropped: the track is in {frame!r}')
            return
        for reason in update.reasons:
            self._warn(reason.split(':')[0], f'{source}: {update.rejected} pose(s) rejected, {reason}')
        if update.added:
            self._wake.set()

    def _note_due(self) -> None:
        """Remember when a tile first became due, for the latency the node reports (lock held)."""
        if self._due_since is None and self._next_range(self._config) is not None:
            self._due_since = time.monotonic()

    def _on_sparse(self, msg: PointCloud2) -> None:
        try:
            points, _ = from_pointcloud2(msg)
        except PointCloudError as exc:
            self._warn('cloud', f'sparse_points message dropped: {exc}')
            return
        self._add_sparse(msg.header.frame_id, stamp_to_ns(msg.header.stamp), points, 'sparse_points')

    def _on_range(self, msg: Range) -> None:
        r = float(msg.range)
        if not (math.isfinite(r) and msg.min_range <= r <= msg.max_range):
            return  # no echo (inf / max_range) or garbage: nothing to learn from this reading
        self._add_sparse(msg.header.frame_id, stamp_to_ns(msg.header.stamp), np.array([[r, 0.0, 0.0]]), 'range')

    def _add_sparse(self, frame: str, stamp: int, points: np.ndarray, source: str) -> None:
        if len(points) == 0:
            return
        overflow = False
        with self._lock:
            in_map = bool(frame) and frame == self._frame
            mount = None if in_map else self._mounts.get(frame)
            if in_map:
                self._sparse.append(_SparseChunk.of(self._track.length, self._downsample(points)))
            elif mount is not None:
                overflow = len(self._pending) >= _MAX_PENDING
                if overflow:
                    self._pending.popleft()
                self._pending.append(_Pending(stamp, transform_points(mount, points)))
        if overflow:
            self._warn('pending', f'{source}: more than {_MAX_PENDING} messages stamped after the newest pose; '
                                  f'dropping the oldest (is the pose source running?)')
        if not in_map and mount is None:
            known = sorted({self._frame, *self._mounts} - {''})
            self._warn('unknown frame', f'{source} message in unknown frame {frame!r} dropped (known: {known}; '
                                        f'add it to sensor_frames with its mounting: tf2 is not available here)')

    def _downsample(self, points: np.ndarray) -> np.ndarray:
        voxel = self._config.node.sparse_voxel
        if voxel <= 0 or len(points) < 2:
            return points
        _, first = np.unique(voxel_keys(points, voxel), return_index=True)
        return points[np.sort(first)]

    def _resolve_pending(self) -> None:
        """Place sparse data whose stamp the track now covers (lock held)."""
        if not self._pending or not len(self._track):
            return
        keep: collections.deque[_Pending] = collections.deque()
        first, last = int(self._track.stamps[0]), int(self._track.last_stamp)
        for item in self._pending:
            if item.stamp > last:
                keep.append(item)
                continue
            if item.stamp < first:
                self._warn('early', 'sparse data stamped before the first pose dropped')
                continue
            position, quaternion = self._track.pose_at(item.stamp)
            world = transform_points(pose_matrix(position, quaternion), item.points)
            self._sparse.append(_SparseChunk.of(self._track.s_at(item.stamp), self._downsample(world)))
        self._pending = keep

    # ----------------------------------------------------------------------------------------- worker
    def _next_range(self, config: GdmConfig) -> tuple[float, float] | None:
        node_cfg = config.node
        ready = self._track.length - node_cfg.lookahead - self._claimed
        count = min(int(ready // node_cfg.tile_length), node_cfg.max_tiles_per_run)
        if count >= 1:
            return self._claimed, self._claimed + count * node_cfg.tile_length
        if self._finish_to - self._claimed >= config.corridor.spacing:  # end of the drive: no lookahead
            return self._claimed, min(self._finish_to, self._claimed + node_cfg.max_tiles_per_run
                                      * node_cfg.tile_length)
        return None

    def _take_job(self) -> _Job | None:
        with self._lock:
            self._resolve_pending()
            config = self._config
            span = self._next_range(config)
            if span is None:
                return None
            s0, s1 = span
            self._claimed = s1
            spacing = config.corridor.spacing
            lookahead = config.node.lookahead
            start = max(0.0, math.floor((s0 - lookahead) / spacing) * spacing)
            positions = self._track.window(start, s1 + lookahead)
            sparse = self._sparse_near(positions, s0, config)
            due = self._due_since if self._due_since is not None else time.monotonic()
            self._due_since = None
            # The stamp of the pose that completed the tile: the same whatever the worker's timing.
            done = int(np.searchsorted(self._track.s, s1 + lookahead - 1e-9))
            stamp = int(self._track.stamps[min(done, len(self._track) - 1)])
            return _Job(self._tile_index, s0, s1, positions, start, sparse, self._store.keys, config, stamp, due)

    def _sparse_near(self, positions: np.ndarray, s0: float, config: GdmConfig) -> np.ndarray | None:
        """Sparse returns that can shape the tile; forgets chunks recorded long ago that lie out of reach (lock held).

        A chunk that still overlaps the tile (e.g. a prior map of returns published once) is kept however old.
        """
        reach = config.corridor.width_max + config.corridor.sparse_window
        lo, hi = positions[:, :2].min(axis=0) - reach, positions[:, :2].max(axis=0) + reach
        near = [c for c in self._sparse if (c.lo <= hi).all() and (c.hi >= lo).all()]
        self._sparse = [c for c in self._sparse if c.s >= s0 - _SPARSE_MEMORY or any(c is n for n in near)]
        if config.corridor.mode != 3 or not near:
            return None
        points = np.concatenate([c.points for c in near])
        inside = ((points[:, :2] >= lo) & (points[:, :2] <= hi)).all(axis=1)
        return points[inside] if inside.any() else None

    def _warm_up(self) -> None:
        """One tiny generation before the first tile: torch's first call costs seconds (allocations, kernels)."""
        if self._model is None:
            return
        t0 = time.perf_counter()
        positions = np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], axis=1)
        try:
            self._imagine(positions, None, self._config, self._model, s_range=(4.0, 6.0), seed=0)
        except GdmError as exc:
            self.get_logger().warning(f'model warm-up failed: {exc}')
            return
        self.get_logger().info(f'model warmed up in {time.perf_counter() - t0:.1f} s')

    def _work(self) -> None:
        self._warm_up()
        while not self._stop.is_set():
            self._wake.wait(timeout=0.5)
            self._wake.clear()
            while not self._stop.is_set():
                job = self._take_job()
                if job is None:
                    break
                try:
                    result = self._imagine(job.positions, job.sparse, job.config, self._model,
                                           s_range=(job.s0 - job.s_window, job.s1 - job.s_window),
                                           skip_keys=_keys_near(job.skip_keys, job.positions, job.config),
                                           seed=job.config.imagine.seed + job.index)
                except GdmError as exc:
                    self._warn('imagine', f'tile {job.index} ({job.s0:.0f}-{job.s1:.0f} m) failed: {exc}; '
                                          f'skipping it')
                    with self._lock:
                        self._tile_end = job.s1
                        self._published_end = job.s1
                        self._tile_index += 1
                    continue
                self._finish(job, result)

    def _finish(self, job: _Job, result) -> None:
        t0 = time.perf_counter()
        with self._lock:
            if self._stop.is_set():
                return
            self._store.add_tile(result.points, result.confidence, result.keys)
            self._tile_end = job.s1
            self._tile_index += 1
            map_points, map_conf = self._store.view()
            total = len(self._store)
            frame = self._frame
        tile_msg = to_pointcloud2(result.points, {'confidence': result.confidence}, frame, job.stamp)
        map_msg = to_pointcloud2(map_points, {'confidence': map_conf}, frame, job.stamp)
        line = (f'tile {job.index}: path {job.s0:.0f}-{job.s1:.0f} m, {len(result.points)} points in '
                f'{result.seconds:.2f} s (+{time.perf_counter() - t0:.2f} s to pack); map {total} points'
                + (f' (published {len(map_points)}, voxel {self._store.voxel:g} m)' if len(map_points) < total
                   else ''))
        with self._lock:
            self._outbox.append((tile_msg, map_msg, line, job.due_since, job.s1))
        self._guard.trigger()

    def _publish_results(self) -> None:
        while True:
            with self._lock:
                if not self._outbox:
                    return
                tile_msg, map_msg, line, due, end = self._outbox.popleft()
                newest_map = not self._outbox  # a backlog republishes only the newest whole map
            self._tile_pub.publish(tile_msg)
            if newest_map:
                self._map_pub.publish(map_msg)
            with self._lock:
                self._published_end = max(self._published_end, end)
            latency = time.monotonic() - due
            self.tile_latencies.append(latency)
            self.get_logger().info(f'{line}; on the wire {latency:.2f} s after the track completed it')

    # ----------------------------------------------------------------------------------------- end of drive
    def request_finish(self) -> float:
        """Imagine the rest of the track now, without waiting for ``lookahead`` (the drive has ended).

        Returns:
            The arc length [m] up to which the map will reach.
        """
        with self._lock:
            spacing = self._config.corridor.spacing
            self._finish_to = max(self._finish_to, math.floor(self._track.length / spacing) * spacing)
            target = self._finish_to
        self._wake.set()
        return target

    def finish(self, timeout: float = 60.0) -> bool:
        """:meth:`request_finish`, then wait until those tiles are published; False on timeout.

        The node must be spinning in an executor (the results are published there).
        """
        target = self.request_finish()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self._published_end >= target - 1e-6:
                    return True
            time.sleep(0.05)
        return False

    def _on_finish(self, request, response):
        target = self.request_finish()
        response.success = True
        response.message = f'imagining the track up to {target:.0f} m'
        return response

    # ----------------------------------------------------------------------------------------- outputs
    def save_map(self, directory: str | Path | None = None) -> Path:
        """Write the whole map as a binary little-endian PLY (x y z confidence) and return its path.

        Raises:
            OSError: the folder cannot be written.
            GdmError: the map cannot be encoded.
        """
        from gdm_ros.io.ply import write_ply

        with self._lock:
            points, confidence = self._store.full()
        folder = Path(directory if directory is not None else self._config.node.output_dir).expanduser()
        folder.mkdir(parents=True, exist_ok=True)
        stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S_%f')
        path = folder / f'imagined_map_{stamp}.ply'
        write_ply(path, points, {'confidence': confidence})
        return path

    def _on_save_map(self, request, response):
        try:
            path = self.save_map()
        except (OSError, GdmError) as exc:
            response.success, response.message = False, f'could not save the map: {exc}'
            self.get_logger().error(response.message)
            return response
        response.success, response.message = True, str(path)
        self.get_logger().info(f'map saved to {path} ({len(self._store)} points)')
        return response

    @property
    def map_points(self) -> int:
        with self._lock:
            return len(self._store)

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """A copy of the whole map (points, confidence), for tests and tools."""
        with self._lock:
            return self._store.full()

    @property
    def track(self) -> PathTrack:
        return self._track

    def sparse_status(self) -> tuple[int, int]:
        """(messages waiting for the track to reach their stamp, sparse points placed in the world)."""
        with self._lock:
            return len(self._pending), sum(len(c.points) for c in self._sparse)

    def stop(self, timeout: float = 1.5) -> bool:
        """Stop the worker and wait for it; True when it has ended (a tile in progress is abandoned)."""
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout)
        return not self._worker.is_alive()

    def destroy_node(self):
        self.stop()
        return super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script ``imagine_node``: run the node until Ctrl-C or SIGTERM."""
    # Before torch loads: OpenMP threads that spin while idle would take the cores the executor threads need.
    os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')
    try:
        rclpy.init(args=args)
    except Exception as exc:  # rclpy raises its C-level RCLError for malformed --ros-args
        print(f'error: imagine_node: cannot initialise ROS: {str(exc).splitlines()[0]}', file=sys.stderr)
        return 1
    try:
        node = ImagineNode()
    except ConfigError as exc:
        print(f'error: imagine_node: parameter {exc.key!r}: {exc.reason}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    except GdmError as exc:
        print(f'error: imagine_node: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stopped = node.stop()
        node.get_logger().info(f'stopped: track of {len(node.track)} poses over {node.track.length:.0f} m, '
                               f'map of {node.map_points} points')
        if node._config.node.save_on_shutdown and node.map_points:
            try:
                node.get_logger().info(f'map saved to {node.save_map()}')
            except (OSError, GdmError) as exc:
                node.get_logger().error(f'could not save the map on shutdown: {exc}')
        if not stopped:
            node.get_logger().warning('a tile was still being imagined at shutdown; it is abandoned')
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
