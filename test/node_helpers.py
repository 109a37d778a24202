"""Helpers of the imagine_node tests: a node plus a client node on one private context and executor."""
from __future__ import annotations

import sys
import threading
import pathlib

import numpy as np
import pytest
from nav_msgs.msg import Odometry, Path
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2, Range

from conftest import wait_for
from gdm_ros.ros.node import qos
from gdm_ros.ros.node.imagine_node import ImagineNode
from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2
from gdm_ros.ros.messages.poses import to_odometry, to_path

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000  # 20 Hz


def node_script() -> pathlib.Path:
    """The installed imagine_node executable, next to this interpreter (what `ros2 run` and users start)."""
    for candidate in (pathlib.Path(sys.executable).parent / 'imagine_node',
                      pathlib.Path(sys.prefix) / 'lib' / 'gdm_ros' / 'imagine_node'):
        if candidate.exists():
            return candidate
    pytest.fail('the imagine_node console script is not installed next to the interpreter (run make setup)')


def straight_track(length: float, step: float = 0.5, heading: float = 0.0):
    """Positions every ``step`` metres along a straight line, stamps 20 Hz."""
    n = int(round(length / step)) + 1
    d = np.array([np.cos(heading), np.sin(heading), 0.0])
    positions = np.arange(n)[:, None] * step * d
    stamps = T0 + DT * np.arange(n, dtype=np.int64)
    yaw = np.full(n, heading)
    quats = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    return positions, quats, stamps


class Harness:
    """An ImagineNode and a client that publishes inputs and records outputs."""

    def __init__(self, context, executor, **params):
        defaults = {'model': 'none', 'map_frame': 'map', 'warn_period': 0.0, 'map_period': 0.0}
        defaults.update(params)
        self.node = ImagineNode(context=context,
                                parameter_overrides=[Parameter(k, value=v) for k, v in defaults.items()])
        import rclpy

        self.client = rclpy.create_node('test_client', context=context)
        self.tiles: list[PointCloud2] = []
        self.maps: list[PointCloud2] = []
        self._lock = threading.Lock()
        tile_sub = self.client.create_subscription(PointCloud2, 'imagined_map/tile', self._on_tile, qos.TILE)
        self.client.create_subscription(PointCloud2, 'imagined_map', self._on_map, qos.LATCHED_MAP)
        self.path_pub = self.client.create_publisher(Path, 'path', qos.PATH_INPUT)
        self.odom_pub = self.client.create_publisher(Odometry, 'odom', qos.PATH_INPUT)
        self.sparse_pub = self.client.create_publisher(PointCloud2, 'sparse_points', qos.SENSOR_DATA)
        self.range_pubs = {}
        executor.add_node(self.node)
        executor.add_node(self.client)
        pub = self.odom_pub if defaults.get('path_source') == 'odom' else self.path_pub
        # tiles are volatile: a tile sent before the tile subscription matched would be lost
        assert wait_for(lambda: pub.get_subscription_count() > 0 and tile_sub.get_publisher_count() > 0, 5.0)

    def _on_tile(self, msg):
        with self._lock:
            self.tiles.append(msg)

    def _on_map(self, msg):
        with self._lock:
            self.maps.append(msg)

    def range_pub(self, topic: str):
        if topic not in self.range_pubs:
            self.range_pubs[topic] = self.client.create_publisher(Range, topic, qos.SENSOR_DATA)
            assert wait_for(lambda: self.range_pubs[topic].get_subscription_count() > 0, 5.0)
        return self.range_pubs[topic]

    def publish_path(self, positions, quats, stamps, frame='map'):
        self.path_pub.publish(to_path(positions, quats, stamps, frame_id=frame))

    def expected_tiles(self) -> int:
        cfg = self.node.session.config.node
        return max(0, int((self.node.session.track.length - cfg.lookahead) // cfg.tile_length))

    def drive(self, positions, quats, stamps, *, every: int = 10, window: int | None = None):
        """Publish growing paths (full history, or a sliding window of ``window`` poses).

        After each message it waits until the node has merged it and published the tiles it completed, so the
        tile split does not depend on the worker's speed.
        """
        for end in range(every, len(positions) + every, every):
            end = min(end, len(positions))
            start = 0 if window is None else max(0, end - window)
            self.publish_path(positions[start:end], quats[start:end], stamps[start:end])
            assert self.wait_track(end), f'track has {len(self.node.session.track)} poses, expected {end}'
            assert self.wait_tiles(self.expected_tiles())

    def wait_tiles(self, count: int, timeout: float = 10.0) -> bool:
        return wait_for(lambda: len(self.tiles) >= count, timeout)

    def wait_track(self, count: int, timeout: float = 5.0) -> bool:
        return wait_for(lambda: len(self.node.session.track) >= count, timeout)

    def publish_odometry(self, positions, quats, stamps, frame='map'):
        for p, q, t in zip(positions, quats, stamps):
            self.odom_pub.publish(to_odometry(p, q, int(t), frame_id=frame))


def cloud_points(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray]:
    points, fields = from_pointcloud2(msg, ['confidence'])
    return points, fields['confidence']
