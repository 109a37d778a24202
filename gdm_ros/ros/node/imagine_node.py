"""imagine_node: imagine the map around the driven path, tile by tile, while the robot drives.

Inputs: ``path`` (nav_msgs/Path, full history or sliding window) or ``odom`` (nav_msgs/Odometry), optional
``sparse_points`` (sensor_msgs/PointCloud2) and sensor_msgs/Range topics. Outputs: ``imagined_map`` (the whole map,
latched), ``imagined_map/tile`` (each new tile once) and ``imagined_map/tile_replaced`` (a tile moved or imagined
again after a loop closure, stamped as the tile it replaces), all x y z + confidence in the path frame; the
services ``~/save_map`` (writes a PLY file) and ``~/finish`` (the drive has ended: imagine the rest), both
std_srvs/Trigger.

The node only turns messages into numpy and back (path messages: :mod:`gdm_ros.ros.node.path_input`): the track, the
tile schedule, the sparse-return buffer, the map and its corrections live in
:class:`gdm_ros.online.session.OnlineSession` (ROS-free, thread-safe). Threading: subscription callbacks convert
and hand the data to the session, never blocking. One worker thread (:class:`gdm_ros.online.worker.TileWorker`)
owns the model; it wakes on new data, follows corrections, claims the due tiles and imagines them. Finished
messages are packed in that thread (:mod:`gdm_ros.ros.node.outbox`: a tile before the whole map, so that it need
not wait for it), go back to the executor through a guard condition and are published there.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2, Range
from std_srvs.srv import Trigger

from gdm_ros.errors import ConfigError, GdmError, PathError, PointCloudError
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.startup import check_sampler, load_model
from gdm_ros.online.worker import TileWorker
from gdm_ros.ros.node import params, qos, spin
from gdm_ros.ros.node.journal import NodeJournal
from gdm_ros.ros.node.path_input import PathInput, read_path
from gdm_ros.ros.node.outbox import Outbox
from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2, stamp_to_ns
from gdm_ros.ros.messages.poses import PoseSeries, from_odometry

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
        self._loaded = load_model(params.build_config(params.values(self)).node)
        model, self._base = self._loaded.model, self._loaded.config
        params.fit_to_checkpoint(self, self._base)  # steps: what the checkpoint's schedule can run
        config = params.build_config(params.values(self), self._base)
        check_sampler(self._loaded, config)
        self.session = OnlineSession(config, self.get_logger().warning)
        node_cfg = self.session.config.node
        self._path_input = PathInput(self.session, lambda: self.get_clock().now().nanoseconds)
        self._journal, restored = NodeJournal.start(node_cfg.journal, self.session, self.get_logger())
        self._outbox = Outbox(self.session, self._journal, lambda: self._guard.trigger(), node_cfg.map_period)
        self.tile_latencies: list[float] = []  # seconds from the completing input to publication
        self._destroying = False

        inputs, outputs = MutuallyExclusiveCallbackGroup(), MutuallyExclusiveCallbackGroup()
        if node_cfg.path_source == 'path':
            # raw: the poses are read from the bytes with numpy (gdm_ros/ros/messages/path_cdr.py), not as objects
            self.create_subscription(PathMsg, 'path', self._on_path, qos.PATH_INPUT, callback_group=inputs, raw=True)
        else:
            self.create_subscription(Odometry, 'odom', self._on_odom, qos.PATH_INPUT, callback_group=inputs)
        self.create_subscription(PointCloud2, 'sparse_points', self._on_sparse, qos.SENSOR_DATA,
                                 callback_group=inputs)
        for topic in node_cfg.range_topics:
            self.create_subscription(Range, topic, self._on_range, qos.SENSOR_DATA, callback_group=inputs)
        self._map_pub = self.create_publisher(PointCloud2, 'imagined_map', qos.LATCHED_MAP)
        self._tile_pub = self.create_publisher(PointCloud2, 'imagined_map/tile', qos.TILE)
        self._replaced_pub = self.create_publisher(PointCloud2, 'imagined_map/tile_replaced', qos.TILE_REPLACED)
        self.create_service(Trigger, '~/save_map', self._on_save_map, callback_group=outputs)
        self.create_service(Trigger, '~/finish', self._on_finish, callback_group=outputs)
        self._guard = self.create_guard_condition(self._publish_results, callback_group=outputs)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if restored is not None:  # the journal's map goes out first, latched
            self._outbox.whole_map(restored.map.points, restored.map.confidence, restored.stamp, restored.line)
        self._worker = TileWorker(self.session, model, self._outbox.tile, self._outbox.correction, self.get_logger(),
                                  self._outbox.idle)
        self._worker.start()
        self.get_logger().info(
            f'imagining with {self._loaded.name}, mode {self.session.config.corridor.mode}, tiles of '
            f'{node_cfg.tile_length:g} m from {node_cfg.path_source}; frame '
            f'{self.session.frame or "(from the first pose message)"}')

    def _on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        try:
            config = params.changed_config(self, changes, self._base)
            check_sampler(self._loaded, config)
            self.session.set_config(config)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=f'parameter {exc.key!r}: {exc.reason}')
        self.get_logger().info('parameters changed: ' + ', '.join(f'{p.name}={p.value!r}' for p in changes)
                               + ' (from the next tile on)')
        return SetParametersResult(successful=True)

    # ----------------------------------------------------------------------------------------- inputs
    def _on_path(self, raw: bytes) -> None:
        try:
            path = read_path(raw)
        except PathError as exc:
            self.session.warn('malformed', f'path message dropped: {exc}')
            return
        self._add_poses(self._path_input.convert(path), 'path')

    def _on_odom(self, msg: Odometry) -> None:
        self._add_poses(from_odometry(msg), 'odom')

    def _add_poses(self, series: PoseSeries, source: str) -> None:
        if len(series) == 0:
            self.session.warn('empty', f'{source} message without poses ignored')
        elif self.session.add_poses(series.stamps, series.positions, series.quaternions, series.frame_id, source):
            self._worker.wake()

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

    # ------------------------------------------------------------------ results (packed in the worker thread)
    def _publish_results(self) -> None:
        try:
            self._publish_waiting()
        except RuntimeError:  # rclpy's InvalidHandle: a publisher destroyed under us while the node goes down
            if not self._destroying:
                raise

    def _publish_waiting(self) -> None:
        waiting = self._outbox.drain()
        for msg, replaces in waiting.tiles:
            (self._replaced_pub if replaces else self._tile_pub).publish(msg)
        for line, span in waiting.lines:
            if span is None:
                self.get_logger().info(line)
                continue
            latency = time.monotonic() - span.due_since
            self.tile_latencies.append(latency)
            self.get_logger().info(f'{line}; on the wire {latency:.2f} s after the track completed it')
        if waiting.whole_map is not None:
            self._map_pub.publish(waiting.whole_map)
        for span in waiting.completed:  # after the map that holds them: ~/finish returns once the whole map is out
            self.session.published(span)

    # ----------------------------------------------------------------------------------------- services
    def finish(self, timeout: float = 60.0) -> bool:
        """The drive has ended: imagine the rest now, wait until it is published (False on timeout; needs spinning)."""
        self._on_finish(Trigger.Request(), Trigger.Response())
        return self.session.wait_until_published(timeout)

    def _on_finish(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        status = self.session.finish()
        self._outbox.drive_ended()
        self._worker.wake()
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
        return self._worker.stop(timeout)

    def shut_down(self) -> None:
        """The end of the process (ROS still up): stop the worker, report, and save the map when asked to."""
        stopped = self.stop()
        self._journal.close()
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
        self._destroying = True
        self.stop()
        self._journal.close()
        super().destroy_node()


def main(args: list[str] | None = None, stop: spin.StopRequest | None = None) -> int:
    """Run the node until Ctrl-C or SIGTERM (exit status 0; 1 on a bad start). The console script enters at
    :func:`gdm_ros.ros.node.spin.imagine_node`, which installs the signal handlers before this module is imported."""
    # Before torch loads: OpenMP threads that spin while idle would take the cores the executor threads need.
    os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')
    return spin.run_node('imagine_node', ImagineNode, ImagineNode.shut_down, args, stop)


if __name__ == '__main__':
    sys.exit(main())
