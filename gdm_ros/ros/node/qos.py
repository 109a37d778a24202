"""QoS profiles of gdm_ros, named by what they carry.

- path/odometry input: reliable, keep last 100, volatile. Poses must not be lost silently, and a loop closure's
  full history among 20 Hz sliding windows survives a busy executor only where both queues keep enough: the
  subscriber's (20 Hz x a 0.7 s stall = 14 windows, more than 10) and the publisher's, which holds the multi-MB
  sample until every reader has it. benchmarks/soak/probe_path_depth.py (50 k-pose histories, the callback stalled
  0.7 s every 25 messages) got 5-6 of 10 histories through at 10/10, 100/10 and 10/100 (publisher/subscriber
  depth) and 10 of 10 at 100/100; the 100 km soak lost 5 of 33 at 10/10 and none at 100/100.
- sensor data (sparse PointCloud2, Range): best effort, keep last 5 (rclpy's sensor-data profile); a best-effort
  subscription also matches reliable publishers.
- the latched map: reliable + transient local, depth 1, so a subscriber that joins late (RViz) gets the last map.
- tiles: reliable, keep last 10, volatile: each tile once to whoever listens.
- replaced tiles: reliable, keep all, volatile: a loop closure republishes every tile it moved in one burst
  (the 10 km soak moved 26-98 tiles at once; with keep last 10 up to half of them never arrived), so the publisher
  keeps them all until each reliable subscriber has them. A subscriber should keep all too (or a depth above the
  number of tiles a correction can move).
"""
from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

PATH_INPUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
SENSOR_DATA = qos_profile_sensor_data
LATCHED_MAP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
TILE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.VOLATILE)
TILE_REPLACED = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
