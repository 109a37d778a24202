#!/usr/bin/env python3
"""Benchmark of imagine_node on a simulated drive (not a test): tile latency, peak RSS, input backlog.

A driver node publishes a winding road as nav_msgs/Path at a fixed rate (default 20 Hz, sliding window of the
last poses, 10 m/s, 10 km) to an ImagineNode running as ``imagine_node``'s ``main()`` runs it (a
MultiThreadedExecutor with two threads, the model on the worker thread). Both run in this process so that the
node's track can be inspected: the driver is small, and the peak RSS reported is that of the whole process (an
upper bound of the node's).

Measured:
- tile latency: from the publication of the path message that completed a tile (the first message holding the
  pose stamped like the tile's header) to the arrival of the tile at a subscriber;
- input backlog: for every path message, the delay until its newest pose is in the node's track, and whether
  every pose arrived;
- peak RSS (ru_maxrss) and the wall time of the run.

Example (the command behind benchmarks/node/RESULTS.md)::

    .venv/bin/python benchmarks/node/bench_node.py --length 10000 --speed 10 --rate 20
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def road(length: float, step: float, seed: int = 0) -> np.ndarray:
    """A winding road: heading changes smoothly (curves of 50-300 m radius), gentle slopes."""
    rng = np.random.default_rng(seed)
    n = int(length / step) + 1
    s = np.arange(n) * step
    curvature = sum(a * np.sin(2 * np.pi * s / wl + ph) for a, wl, ph in
                    zip(rng.uniform(0.002, 0.01, 4), rng.uniform(200, 1500, 4), rng.uniform(0, 6.3, 4)))
    yaw = np.cumsum(curvature * step)
    z = 3.0 * np.sin(2 * np.pi * s / 900.0)
    xy = np.cumsum(np.stack([np.cos(yaw), np.sin(yaw)], axis=1) * step, axis=0)
    return np.column_stack([xy, z])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--length', type=float, default=10000.0, help='drive length [m]')
    parser.add_argument('--speed', type=float, default=10.0, help='vehicle speed [m/s]')
    parser.add_argument('--rate', type=float, default=20.0, help='path messages per second')
    parser.add_argument('--window', type=int, default=100, help='poses per path message (sliding window)')
    parser.add_argument('--model', choices=('checkpoint', 'untrained', 'none'), default='checkpoint',
                        help='checkpoint: --checkpoint or the shipped one; untrained: a fresh network of the '
                             'default architecture (same cost as a trained one); none: the stage-1 baseline')
    parser.add_argument('--checkpoint', default='', help='checkpoint file (default: the shipped one)')
    parser.add_argument('--mode', type=int, default=1, choices=(1, 2, 3))
    parser.add_argument('--steps', type=int, default=None, help='sampler steps (default: the config default)')
    parser.add_argument('--points-per-meter', type=float, default=None)
    parser.add_argument('--tile-length', type=float, default=30.0)
    args = parser.parse_args(argv)

    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from nav_msgs.msg import Path as PathMsg
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2
    from tqdm import tqdm

    from gdm_ros.errors import GdmError
    from gdm_ros.ros import qos
    from gdm_ros.ros.imagine_node import ImagineNode
    from gdm_ros.ros.pointcloud2 import stamp_to_ns
    from gdm_ros.ros.poses import to_path
    from gdm_ros.transforms import heading_quaternions

    overrides = {'map_frame': 'map', 'tile_length': args.tile_length, 'mode': args.mode, 'warn_period': 5.0,
                 'output_dir': tempfile.gettempdir()}
    if args.steps is not None:
        overrides['steps'] = args.steps
    if args.points_per_meter is not None:
        overrides['points_per_meter'] = args.points_per_meter
    if args.model == 'none':
        overrides['model'] = 'none'
    elif args.model == 'untrained':
        from gdm_ros.checkpoints import save_checkpoint
        from gdm_ros.config import GdmConfig
        from gdm_ros.model import build_model

        tmp = Path(tempfile.mkdtemp()) / 'untrained.pt'
        save_checkpoint(tmp, build_model(GdmConfig().model), GdmConfig(), {'note': 'untrained, benchmark only'})
        overrides['checkpoint'] = str(tmp)
    elif args.checkpoint:
        overrides['checkpoint'] = args.checkpoint

    step = args.speed / args.rate
    positions = road(args.length, step)
    quats = heading_quaternions(positions)
    t0_ns = 1_700_000_000 * 1_000_000_000
    stamps = t0_ns + (np.arange(len(positions)) * 1e9 / args.rate).astype(np.int64)

    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rclpy.init()
    try:
        node = ImagineNode(parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    except GdmError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    node_exec = MultiThreadedExecutor(num_threads=2)
    node_exec.add_node(node)
    driver = rclpy.create_node('bench_driver')
    drv_exec = SingleThreadedExecutor()
    drv_exec.add_node(driver)
    received: list[tuple[float, int, int]] = []  # (arrival time, header stamp, points)
    driver.create_subscription(PointCloud2, 'imagined_map/tile',
                               lambda m: received.append((time.monotonic(), stamp_to_ns(m.header.stamp), m.width)),
                               qos.TILE)
    pub = driver.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
    threads = [threading.Thread(target=e.spin, daemon=True) for e in (node_exec, drv_exec)]
    for t in threads:
        t.start()
    while pub.get_subscription_count() == 0:
        time.sleep(0.05)

    sent_at = np.zeros(len(positions))  # publication time of the first message holding each pose
    lags: list[float] = []
    period = 1.0 / args.rate
    start = time.monotonic()
    pending: list[tuple[int, float]] = []  # (stamp of the newest pose of a message, publication time)

    def drain() -> None:
        last = node.track.last_stamp or 0
        now = time.monotonic()
        while pending and pending[0][0] <= last:
            lags.append(now - pending.pop(0)[1])

    with tqdm(total=len(positions), unit='pose', desc='driving', mininterval=2.0) as bar:
        for i in range(len(positions)):
            target = start + i * period
            while (now := time.monotonic()) < target:
                drain()  # polled every ~2 ms: the resolution of the input lag
                time.sleep(min(0.002, target - now))
            a = max(0, i + 1 - args.window)
            pub.publish(to_path(positions[a:i + 1], quats[a:i + 1], stamps[a:i + 1], frame_id='map'))
            sent_at[i] = time.monotonic()
            pending.append((int(stamps[i]), sent_at[i]))
            bar.update(1)
    deadline = time.monotonic() + 30.0
    expected = int((node.track.length - node._config.node.lookahead) // args.tile_length)
    while time.monotonic() < deadline and (pending or sum(1 for _ in received) < 1 or
                                           node._tile_end < expected * args.tile_length):
        drain()
        time.sleep(0.002)
    wall = time.monotonic() - start
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    index = {int(s): k for k, s in enumerate(stamps)}
    latency = np.array([t - sent_at[index[s]] for t, s, _ in received if s in index])
    points = sum(n for _, _, n in received)
    lags_a = np.array(lags) if lags else np.array([np.nan])
    node.stop()
    node_exec.shutdown(timeout_sec=2.0)
    drv_exec.shutdown(timeout_sec=2.0)
    node.destroy_node()
    driver.destroy_node()
    rclpy.try_shutdown()

    cfg = node._config
    print()
    print(f'| drive | {args.length / 1000:g} km at {args.speed:g} m/s, path at {args.rate:g} Hz '
          f'(window {args.window} poses), {wall:.0f} s wall |')
    print('|---|---|')
    print(f'| model | {args.model} {overrides.get("checkpoint", "")} (mode {cfg.corridor.mode}, '
          f'{cfg.diffusion.sampler} {cfg.diffusion.steps} steps, {cfg.imagine.points_per_meter:g} pts/m) |')
    print(f'| tiles | {len(received)} of {args.tile_length:g} m, {points:,} points |')
    if len(latency):
        print(f'| tile latency p50 / p95 / max | {np.percentile(latency, 50):.2f} / '
              f'{np.percentile(latency, 95):.2f} / {latency.max():.2f} s |')
    print(f'| tile due -> on the wire (node clock) p50 / p95 | '
          f'{_pct(node.tile_latencies, 50)} / {_pct(node.tile_latencies, 95)} s |')
    print(f'| input lag (message -> in the track) p50 / p95 / max | {np.nanpercentile(lags_a, 50) * 1e3:.1f} / '
          f'{np.nanpercentile(lags_a, 95) * 1e3:.1f} / {np.nanmax(lags_a) * 1e3:.1f} ms |')
    print(f'| poses merged | {len(node.track)} of {len(positions)} (messages never waited: '
          f'{"yes" if len(node.track) == len(positions) else "NO"}) |')
    print(f'| peak RSS (whole process) | {rss / 1024:.0f} MiB (before the node: {rss_before / 1024:.0f} MiB) |')
    print(f'| machine | {os.cpu_count()} CPUs, torch threads default |')
    return 0


def _pct(values, q) -> str:
    return f'{np.percentile(values, q):.2f}' if len(values) else 'n/a'


if __name__ == '__main__':
    sys.exit(main())
