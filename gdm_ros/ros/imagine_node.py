"""imagine_node: imagine the map around the driven path, tile by tile, while the robot drives.

Inputs: ``path`` (nav_msgs/Path, full history or sliding window) or ``odom`` (nav_msgs/Odometry), optional
``sparse_points`` (sensor_msgs/PointCloud2) and sensor_msgs/Range topics. Outputs: ``imagined_map`` (the whole map,
latched) and ``imagined_map/tile`` (each new tile once), both x y z + confidence in the path frame; the services
``~/save_map`` (writes a PLY file) and ``~/finish`` (the drive has ended: imagine the rest), both std_srvs/Trigger.

The node only turns messages into numpy and back: the track, the tile schedule, the sparse-return buffer and the
map live in :class:`gdm_ros.online.session.OnlineSession` (ROS-free, thread-safe). Threading: subscription
callbacks convert and hand the data to the session, never blocking. One worker thread owns the model; it wakes on
new data, claims the due tiles from the session and imagines them. Finished messages go back to the executor
through a guard condition and are published there.
"""
from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2, Range
from std_srvs.srv import Trigger

from gdm_ros.errors import Cancelled, ConfigError, GdmError, PointCloudError
from gdm_ros.imagine import ImaginedMap
from gdm_ros.online.scheduler import TileSpan
from gdm_ros.online.session import OnlineSession, TileJob, load_model, warm_up
from gdm_ros.ros import params, qos, spin
from gdm_ros.ros.pointcloud2 import from_pointcloud2, stamp_to_ns, to_pointcloud2
from gdm_ros.ros.poses import PoseSeries, from_odometry, from_path

_Outgoing = tuple[PointCloud2, PointCloud2, str, TileSpan, bool]  # tile, whole map, log line, span, replaces


class ImagineNode(Node):
    """The imagine_node ROS 2 node. It never spins itself: add it to an executor (see :func:`main`).

    Args:
        **kwargs: passed to ``rclpy.node.Node`` (e.g. ``context``, ``parameter_overrides``, ``cli_args``).

    Raises:
        ConfigError: a parameter is invalid.
        CheckpointError: the checkpoint is missing, corrupt or does not match.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('imagine_node', **kwargs)
        params.declare(self)
        self._model, self._base, model_name = load_model(params.build_config(params.values(self)).node)
        self.session = OnlineSession(params.build_config(params.values(self), self._base), self.get_logger().warning)
        node_cfg = self.session.config.node
        self._wake, self._stop = threading.Event(), threading.Event()
        self._last_path_stamp: int | None = None  # newest pose stamp of the previous path message
        self._outbox: queue.SimpleQueue[_Outgoing] = queue.SimpleQueue()
        self.tile_latencies: list[float] = []  # seconds from the completing input to publication

        inputs, outputs = MutuallyExclusiveCallbackGroup(), MutuallyExclusiveCallbackGroup()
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
        self._replaced_pub = self.create_publisher(PointCloud2, 'imagined_map/tile_replaced', qos.TILE)
        self._corrected: queue.SimpleQueue[tuple[list[PointCloud2], PointCloud2, str]] = queue.SimpleQueue()
        self.create_service(Trigger, '~/save_map', self._on_save_map, callback_group=outputs)
        self.create_service(Trigger, '~/finish', self._on_finish, callback_group=outputs)
        self._guard = self.create_guard_condition(self._publish_results, callback_group=outputs)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._worker = threading.Thread(target=self._work, name='imagine_worker', daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'imagining with {model_name}, mode {self.session.config.corridor.mode}, tiles of '
            f'{node_cfg.tile_length:g} m from {node_cfg.path_source}; frame '
            f'{self.session.frame or "(from the first pose message)"}')

    def _on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        try:
            self.session.set_config(params.changed_config(self, changes, self._base))
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=f'parameter {exc.key!r}: {exc.reason}')
        self.get_logger().info('parameters changed: ' + ', '.join(f'{p.name}={p.value!r}' for p in changes)
                               + ' (from the next tile on)')
        return SetParametersResult(successful=True)

    # ----------------------------------------------------------------------------------------- inputs
    def _on_path(self, msg: PathMsg) -> None:
        if len(msg.poses) > 1 and stamp_to_ns(msg.poses[0].header.stamp) == stamp_to_ns(msg.poses[-1].header.stamp):
            # Pose stamps left unset by the publisher: only the newest pose is usable, stamped by the header.
            self.session.warn('unstamped', 'path poses carry no distinct stamps; using only the last pose of each '
                                    'message, stamped with the header')
            self._add_poses(self._restamped(from_path(msg, newer_than=2 ** 62)), 'path')
            return
        series = from_path(msg, newer_than=self._convert_after(msg))
        self._add_poses(self._restamped(series) if len(msg.poses) == 1 and series.stamps[0] == 0 else series, 'path')

    def _convert_after(self, msg: PathMsg) -> int | None:
        """Poses of a path message newer than this need converting (None: all of them).

        Normally the poses after the previous message's newest: a full-history path then costs O(new poses). A
        message whose newest pose is older than the previous one's (a clock reset, a replay) is converted whole
        once, so that the track sees the new time line in full; a moved history (a correction) too.
        """
        newest = stamp_to_ns(msg.poses[-1].header.stamp) if msg.poses else None
        previous, self._last_path_stamp = self._last_path_stamp, newest
        if previous is None or newest is None or newest < previous or self._history_moved(msg):
            return None
        return previous

    def _history_moved(self, msg: PathMsg, probes: int = 32) -> bool:
        """Whether the re-sent history of a full path moved (a loop closure), judged on a sample of its poses.

        Converting a long history costs O(poses) per message; the sample (spread over the history, plus its
        newest poses, where local smoothing acts) costs O(probes), and only a moved history is converted whole.
        """
        last = self.session.last_stamp
        old = len(msg.poses)
        while last is not None and old > 0 and stamp_to_ns(msg.poses[old - 1].header.stamp) > last:
            old -= 1
        if last is None or old == 0:
            return False
        picks = sorted({*np.linspace(0, old - 1, probes).astype(int).tolist(), *range(max(0, old - probes), old)})
        sample = from_path(PathMsg(header=msg.header, poses=[msg.poses[i] for i in picks]))
        return self.session.history_moved(sample.stamps, sample.positions, sample.quaternions)

    def _restamped(self, series: PoseSeries) -> PoseSeries:
        """The last pose of ``series`` stamped with the header stamp (or now, when the header has none)."""
        stamp = series.header_stamp if series.header_stamp > 0 else self.get_clock().now().nanoseconds
        return PoseSeries(series.positions[-1:], series.quaternions[-1:], np.array([stamp]), series.frame_id,
                          series.header_stamp)

    def _on_odom(self, msg: Odometry) -> None:
        self._add_poses(from_odometry(msg), 'odom')

    def _add_poses(self, series: PoseSeries, source: str) -> None:
        if len(series) == 0:
            self.session.warn('empty', f'{source} message without poses ignored')
        elif self.session.add_poses(series.stamps, series.positions, series.quaternions, series.frame_id, source):
            self._wake.set()

    def _on_sparse(self, msg: PointCloud2) -> None:
        try:
            points, _ = from_pointcloud2(msg)
        except PointCloudError as exc:
            self.session.warn('cloud', f'sparse_points message dropped: {exc}')
            return
        self.session.add_sparse(msg.header.frame_id, stamp_to_ns(msg.header.stamp), points, 'sparse_points')

    def _on_range(self, msg: Range) -> None:
        r = float(msg.range)
        if math.isfinite(r) and msg.min_range <= r <= msg.max_range:  # else no echo (inf, max_range) or garbage
            self.session.add_sparse(msg.header.frame_id, stamp_to_ns(msg.header.stamp), np.array([[r, 0.0, 0.0]]),
                                    'range')

    # ----------------------------------------------------------------------------------------- worker
    def _work(self) -> None:
        stopping = self._stop.is_set  # asked between sampler steps: a stop never waits for a whole tile
        try:
            if self._model is not None:
                seconds = warm_up(self.session.config, self._model, stopping)
                self.get_logger().info(f'model warmed up in {seconds:.1f} s')
        except Exception as exc:  # the first tile will tell whether the model really cannot run
            if not isinstance(exc, Cancelled):
                self.get_logger().warning(f'model warm-up failed: {type(exc).__name__}: {exc}')
        while not stopping():
            self._wake.wait(timeout=0.5)
            self._wake.clear()
            try:
                self._imagine_due_tiles(stopping)
            except Cancelled:
                return
            except Exception as exc:  # a bug between tiles must not end the worker either
                self.get_logger().error(self.session.failed(None, exc))

    def _imagine_due_tiles(self, stopping: Callable[[], bool]) -> None:
        self._follow_correction()
        while not stopping() and (job := self.session.next_job()) is not None:
            try:
                self._send(job, self.session.run(job, self._model, stopping))
            except Cancelled:
                raise
            except Exception as exc:  # any failure costs the tile, never the worker thread
                self.get_logger().error(self.session.failed(job, exc))
            self._follow_correction()

    def _follow_correction(self) -> None:
        """After a correction of the track: move the map, republish the moved tiles as replacements and the map."""
        t0 = time.perf_counter()
        outcome = self.session.follow_correction()
        if outcome is None:
            return
        followed, update = outcome
        frame = self.session.frame
        tiles = [to_pointcloud2(m.points, {'confidence': m.confidence}, frame, m.record.stamp) for m in followed.moved]
        stamp = max((r.stamp for r in self.session.records()), default=0)
        whole = to_pointcloud2(update.points, {'confidence': update.confidence}, frame, stamp)
        self._corrected.put((tiles, whole, f'correction: {len(followed.moved)} tile(s) moved, '
                                           f'{len(followed.removed)} to imagine again, {followed.dropped_points} '
                                           f'point(s) of cells now mapped twice dropped, in '
                                           f'{time.perf_counter() - t0:.2f} s'))
        self._guard.trigger()

    def _send(self, job: TileJob, result: ImaginedMap) -> None:
        """Pack a finished tile and the whole map here, off the executor, and hand them over for publishing."""
        t0 = time.perf_counter()
        update = self.session.complete(job, result)
        if update is None:
            return
        frame = self.session.frame
        tile_msg = to_pointcloud2(result.points, {'confidence': result.confidence}, frame, job.stamp)
        map_msg = to_pointcloud2(update.points, {'confidence': update.confidence}, frame, job.stamp)
        line = job.report(result, update, time.perf_counter() - t0) + (' (replaces a tile)' if job.replaces else '')
        self._outbox.put((tile_msg, map_msg, line, job.span, job.replaces))
        self._guard.trigger()

    def _publish_results(self) -> None:
        while not self._corrected.empty():
            replaced, whole, line = self._corrected.get()
            for msg in replaced:
                self._replaced_pub.publish(msg)
            self._map_pub.publish(whole)
            self.get_logger().info(line)
        while not self._outbox.empty():
            tile_msg, map_msg, line, span, replaces = self._outbox.get()
            (self._replaced_pub if replaces else self._tile_pub).publish(tile_msg)
            if self._outbox.empty():  # a backlog republishes only the newest whole map
                self._map_pub.publish(map_msg)
            self.session.published(span)
            latency = time.monotonic() - span.due_since
            self.tile_latencies.append(latency)
            self.get_logger().info(f'{line}; on the wire {latency:.2f} s after the track completed it')

    # ----------------------------------------------------------------------------------------- services
    def finish(self, timeout: float = 60.0) -> bool:
        """The drive has ended: imagine the rest now, wait until it is published (False on timeout; needs spinning)."""
        self._on_finish(Trigger.Request(), Trigger.Response())
        return self.session.wait_until_published(timeout)

    def _on_finish(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        status = self.session.finish()
        self._wake.set()
        response.success, response.message = True, status.describe()
        return response

    def save_map(self, directory: str | Path | None = None) -> Path:
        """Write the whole map as a binary little-endian PLY (x y z confidence) and return its absolute path.

        Raises:
            GdmError: the map is empty, or it cannot be encoded.
            OSError: the folder cannot be created or written.
        """
        return self.session.save_map(directory if directory is not None else self.session.config.node.output_dir)

    def _on_save_map(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            path = self.save_map()
        except (OSError, GdmError) as exc:
            response.success, response.message = False, f'could not save the map: {exc}'
            self.get_logger().error(response.message)
            return response
        response.success, response.message = True, str(path)
        self.get_logger().info(f'map saved to {path} ({self.session.map_points} points)')
        return response

    # ----------------------------------------------------------------------------------------- shutdown
    def stop(self, timeout: float = 1.5) -> bool:
        """Stop the worker (between two sampler steps) and join it; True when it has ended in time."""
        self._stop.set()
        self._wake.set()
        self.session.close()
        self._worker.join(timeout)
        return not self._worker.is_alive()

    def shut_down(self) -> None:
        """The end of the process (ROS still up): stop the worker, report, and save the map when asked to."""
        stopped = self.stop()
        track, session = self.session.track, self.session
        failed, last = session.failures
        self.get_logger().info(f'stopped: track of {len(track)} poses over {track.length:.0f} m, map of '
                               f'{session.map_points} points, {failed} tile(s) failed'
                               + (f' (last: {last})' if failed else '')
                               + ('' if stopped else '; a tile in progress abandoned'))
        if session.config.node.save_on_shutdown and session.map_points:
            try:
                self.get_logger().info(f'map saved to {self.save_map()}')
            except (OSError, GdmError) as exc:
                self.get_logger().error(f'could not save the map on shutdown: {exc}')

    def destroy_node(self) -> None:
        self.stop()
        super().destroy_node()


def main(args: list[str] | None = None, stop: spin.StopRequest | None = None) -> int:
    """Run the node until Ctrl-C or SIGTERM (exit status 0; 1 on a bad start). The console script enters at
    :func:`gdm_ros.ros.spin.imagine_node`, which installs the signal handlers before this module is imported."""
    # Before torch loads: OpenMP threads that spin while idle would take the cores the executor threads need.
    os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')
    return spin.run_node('imagine_node', ImagineNode, ImagineNode.shut_down, args, stop)


if __name__ == '__main__':
    sys.exit(main())
