"""A robot's rig in its own process: a standing-still path and an Ouster-like LiDAR at 10 Hz (test_node_lidar.py).

Run as ``python lidar_rig.py SECONDS``: it publishes, on ``path`` (a sliding window of the last 50 poses) and on
``sparse_points`` (120,064-point organized clouds, point_step 48, in the frame ``os``), first a drive from x = 0 to
x = ``DRIVE`` metres in one message, then for SECONDS seconds a robot standing still at its end, one pose and one
scan every 0.1 s, each scan stamped with the pose published just before it. Prints one line with what it sent.
A Fast DDS profile that gives shared memory segments big enough for such clouds is the caller's to set
(FASTRTPS_DEFAULT_PROFILES_FILE): with the defaults most of them never arrive (ROS_NOTES.md).
"""
from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from nav_msgs.msg import Path
from sensor_msgs.msg import PointCloud2

from gdm_ros.ros.node import qos
from gdm_ros.ros.messages.poses import to_path
from ouster_like import ouster_bytes, ouster_msg, street_scan

T0 = 1_700_000_000 * 1_000_000_000
DRIVE = 30.0
PERIOD = 0.1
WINDOW = 50


def main(seconds: float) -> int:
    rclpy.init()
    node = rclpy.create_node('lidar_rig')
    path_pub = node.create_publisher(Path, 'path', qos.PATH_INPUT)
    cloud_pub = node.create_publisher(PointCloud2, 'sparse_points', qos.SENSOR_DATA)
    deadline = time.monotonic() + 30.0
    while (path_pub.get_subscription_count() == 0 or cloud_pub.get_subscription_count() == 0) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    n = int(DRIVE) + 1
    positions = np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], axis=1)
    stamps = T0 + 50_000_000 * np.arange(n, dtype=np.int64)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    path_pub.publish(to_path(positions, quats, stamps, frame_id='map'))
    rng = np.random.default_rng(7)
    points, ranges = street_scan(rng)
    msg = ouster_msg(points, ranges, 'os', int(stamps[-1]))
    noisy = [ouster_bytes(*street_scan(rng)) for _ in range(10)]  # range noise differs from scan to scan
    start = time.monotonic()
    sent = 0
    while (now := time.monotonic()) < start + seconds:
        k = sent + 1
        positions = np.vstack([positions, positions[-1]])[-WINDOW:]
        stamps = np.append(stamps, stamps[-1] + int(PERIOD * 1e9))[-WINDOW:]
        path_pub.publish(to_path(positions, quats[:1].repeat(len(positions), axis=0), stamps, frame_id='map'))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamps[-1]), 1_000_000_000)
        msg.data = noisy[k % len(noisy)]
        cloud_pub.publish(msg)
        sent = k
        time.sleep(max(0.0, start + sent * PERIOD - time.monotonic()))
    print(f'lidar_rig: {sent} scans of {points.shape[0] * points.shape[1]} points in {now - start:.1f} s', flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(float(sys.argv[1])))
