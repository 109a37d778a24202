#!/usr/bin/env python3
"""Benchmark of imagine_node on a simulated drive (not a test): tile latency, peak RSS, input backlog.

The node runs as users run it: its console script (``imagine_node --ros-args --params-file ...``) in a process of
its own. This process plays the robot: it publishes a winding road as nav_msgs/Path at a fixed rate (default
20 Hz, a sliding window of the last 100 poses, 10 m/s, 10 km) and subscribes to the tiles.

Why two processes: an earlier version ran the driver and the node in one Python process. There the driver's
publish calls, its 2 ms polling loop and the node's worker shared one GIL, and tiles stalled for seconds while
using a tenth of a second of CPU (measured: a slow tile took 4.5 s of wall time and 0.18 s of thread CPU time,
and one path publish call blocked for 1.2 s). Those stalls belonged to the benchmark, not to the node.

Measured:
- tile latency: from the publication of the path message that completed a tile (the first message holding the
  pose stamped like the tile's header) to the arrival of the tile here, across both processes;
- the node's own view, from its log: time from "tile due" to "on the wire", and the generation time per tile;
- input backlog: the node's shutdown line reports how many poses its track merged (all of them, if the input
  never backed up), and the tiles must reach the end of the drive;
- peak RSS of the node process (VmHWM), and the time from SIGINT to its exit.

In Mode 3 (``--mode 3``) the driver also publishes sparse returns on ``sparse_points`` (``--sparse-per-150m``,
default 50 as in the paper), each in ``base_link`` stamped like the pose it comes with (see
:func:`harness.sparse_returns`); the node places them by the pose at that stamp, as it would a real sensor's.

It prints the run as a markdown table (:func:`gdm_ros.evaluation.report.node_table`, with the goals of issue 6);
the tables of benchmarks/node/RESULTS.md ("Current runs", which ``make benchmark`` copies into
benchmarks/RESULTS.md) are the output of::

    .venv/bin/python benchmarks/node/bench_node.py --mode 3 --length 2000 --speed 10
    .venv/bin/python benchmarks/node/bench_node.py --mode 3 --length 2000 --speed 15
    .venv/bin/python benchmarks/node/bench_node.py --mode 3 --length 2000 --speed 20

With ``--lidar`` a LiDAR's process (:func:`harness.start_lidar`) publishes, while the path goes out, a
120,064-point organized Ouster-like cloud (test/ouster_like.py: point_step 48, a street of ground and two walls
10 m either side of the vehicle, sky and (0, 0, 0) no-return pixels) at ``--lidar-hz`` (10) on ``sparse_points``
in the frame ``os``, mounted on ``base_link`` by the node's ``sensor_frames``/``sensor_mountings``, each stamped
like the pose published at that moment; it replaces the synthetic sparse returns. The run then also reports the
clouds published and the node's RSS at the end (VmRSS) beside its peak (VmHWM)::

    .venv/bin/python benchmarks/node/bench_node.py --mode 3 --length 2000 --speed 15 --lidar

``--json FILE`` keeps the whole record of a run (latencies, the node's first warnings, the load average).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

_TILE_LINE = re.compile(r'tile \d+: path .* in ([0-9.]+) s .*on the wire ([0-9.]+) s')
_SPAN_LINE = re.compile(r'tile \d+: path (\d+)-(\d+) m')  # more than tile_length: due tiles were joined
_STOP_LINE = re.compile(r'stopped: track of (\d+) poses over ([0-9.]+) m, map of (\d+) points')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--length', type=float, default=10000.0, help='drive length [m]')
    parser.add_argument('--speed', type=float, default=10.0, help='vehicle speed [m/s]')
    parser.add_argument('--rate', type=float, default=20.0, help='path messages per second')
    parser.add_argument('--window', type=int, default=100, help='poses per path message (sliding window)')
    harness.node_options(parser, mode=1)
    parser.add_argument('--lidar', action='store_true',
                        help='a 120k-point organized LiDAR cloud on sparse_points from a process of its own '
                             '(instead of the synthetic sparse returns)')
    parser.add_argument('--lidar-hz', type=float, default=10.0, help='--lidar: clouds per second')
    parser.add_argument('--node-log', type=Path, default=None, help="write the node's log lines here")
    parser.add_argument('--json', type=Path, default=None,
                        help='also write the whole record of the run here (JSON)')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    load_before = list(os.getloadavg())
    harness.isolate_ros()
    import rclpy
    from nav_msgs.msg import Path as PathMsg
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2

    from gdm_ros.evaluation.report import node_table
    from gdm_ros.config import GdmConfig
    from gdm_ros.ros.node import qos
    from gdm_ros.ros.messages.pointcloud2 import stamp_to_ns

    defaults = GdmConfig()  # what the node uses for every parameter the params file leaves out
    tmp = Path(tempfile.mkdtemp(prefix='bench_node_'))
    params_file = tmp / 'params.yaml'
    node_params = harness.node_parameters(args, tmp)
    if args.lidar:
        node_params.update(sensor_frames=[harness.LIDAR_FRAME], sensor_mountings=harness.LIDAR_MOUNTING)
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': node_params}}))
    positions = harness.road(args.length, args.speed / args.rate)
    stamps = 1_700_000_000 * 1_000_000_000 + (np.arange(len(positions)) * 1e9 / args.rate).astype(np.int64)
    lidar = harness.start_lidar(stamps, args.rate, args.lidar_hz, tmp) if args.lidar else None

    proc, log, ready = harness.start_node(params_file)
    rclpy.init()
    driver = rclpy.create_node('bench_driver')
    executor = SingleThreadedExecutor()
    executor.add_node(driver)
    received: list[tuple[float, int, int]] = []  # (arrival time, header stamp, points)
    driver.create_subscription(PointCloud2, 'imagined_map/tile',
                               lambda m: received.append((time.monotonic(), stamp_to_ns(m.header.stamp), m.width)),
                               qos.TILE)
    pub = driver.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
    sparse_pub = driver.create_publisher(PointCloud2, 'sparse_points', qos.SENSOR_DATA)
    sparse = harness.sparse_returns(positions, args.sparse_per_150m) if args.mode == 3 and not args.lidar else {}
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    deadline = time.monotonic() + 120.0
    while (pub.get_subscription_count() == 0 or not ready.is_set() or (lidar is not None and not lidar[1].is_set())) \
            and time.monotonic() < deadline:
        if proc.poll() is not None:
            print('\n'.join(log[-20:]), file=sys.stderr)
            return 2
        time.sleep(0.05)

    rss_samples: list[float] = []
    sampling = threading.Event()

    def sample_rss() -> None:
        while not sampling.wait(0.5):
            rss_samples.append(harness.status_mib(proc.pid)[0])

    threading.Thread(target=sample_rss, daemon=True).start()
    start = time.monotonic() + 0.05
    if lidar is not None:
        lidar[4].value = start
        lidar[2].set()
    sent_at = _drive(pub, sparse_pub, positions, stamps, sparse, args, start)
    # the last tile needs the node's lookahead of track past its end (the params file leaves it at its default)
    expected = int((args.length - defaults.node.lookahead) // args.tile_length)
    index = {int(s): k for k, s in enumerate(stamps)}
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))])

    def covered() -> float:
        """Track length the received tiles reach [m]: a tile's stamp is the pose a lookahead past its end. A
        worker that falls behind joins due tiles, so count metres, not messages."""
        return max((arc[index[t]] - defaults.node.lookahead for _, t, _ in received if t in index), default=0.0)

    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and covered() < expected * args.tile_length - args.speed / args.rate:
        time.sleep(0.05)
    time.sleep(1.0)  # a joined last tile or a straggler
    wall = time.monotonic() - start
    rss_end, rss = harness.status_mib(proc.pid)
    sampling.set()
    clouds = 0
    if lidar is not None:
        lidar[3].set()
        lidar[0].join(timeout=10.0)
        clouds = lidar[5].value
    exit_s = harness.interrupt(proc)
    executor.shutdown(timeout_sec=2.0)
    spinner.join(timeout=2.0)
    driver.destroy_node()
    rclpy.try_shutdown()
    time.sleep(0.2)  # the reader thread drains the last lines

    result = _summary(args, argv, log, received, sent_at, index, len(sparse), expected, covered())
    result.update(wall_s=wall, rss_mib=rss, rss_end_mib=rss_end, rss_sampled_max_mib=max(rss_samples, default=rss_end),
                  exit_s=exit_s, exit_code=proc.returncode, load_before=load_before, load_after=list(os.getloadavg()),
                  lidar_clouds=clouds if args.lidar else 0, lidar_hz=args.lidar_hz if args.lidar else 0.0)
    print()
    print(f"Made by `{result['command']}`:")
    print()
    table = node_table(result)
    if args.lidar:
        table += (f"\n| LiDAR (own process, Fast DDS shared memory) | {clouds:,} organized clouds of 120,064 points "
                  f"(point_step 48) published at {args.lidar_hz:g} Hz on sparse_points in `{harness.LIDAR_FRAME}` | |"
                  f"\n| RSS of the node process at the end (VmRSS) / peak (VmHWM) | {rss_end:.0f} / {rss:.0f} MiB | |")
    print(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + '\n')
    if args.node_log:
        args.node_log.write_text('\n'.join(log) + '\n')
    return 0


def _summary(args: argparse.Namespace, argv: list[str] | None, log: list[str], received: list[tuple[float, int, int]],
             sent_at: np.ndarray, index: dict[int, int], sparse_sent: int, expected: int,
             covered_m: float) -> dict[str, Any]:
    """The result record of a run (its ``--json``), from the tiles received and the node's log."""
    from gdm_ros.config import GdmConfig

    defaults = GdmConfig()
    latency = np.array([t - sent_at[index[s]] for t, s, _ in received if s in index])
    tiles = [_TILE_LINE.search(line) for line in log]
    generation = np.array([float(m.group(1)) for m in tiles if m])
    on_wire = np.array([float(m.group(2)) for m in tiles if m])
    stop = next((m for m in map(_STOP_LINE.search, log) if m), None)
    warnings = [line for line in log if '[WARN]' in line]
    result = {
        'command': harness.command_line('benchmarks/node/bench_node.py', argv),
        'length_km': args.length / 1000, 'speed': args.speed, 'rate': args.rate, 'window': args.window,
        'model': args.model, 'checkpoint': harness.checkpoint_name(args),
        'mode': args.mode, 'sparse_per_150m': args.sparse_per_150m if args.mode == 3 else 0,
        'sparse_sent': sparse_sent, 'sampler': args.sampler or defaults.sampling.sampler,
        'steps': args.steps or defaults.sampling.steps,
        'tile_length': args.tile_length, 'points_per_meter': args.points_per_meter or defaults.imagine.points_per_meter,
        'tiles': len(received), 'tiles_expected': expected, 'covered_m': covered_m,
        'joined_messages': sum(1 for m in map(_SPAN_LINE.search, log)
                               if m and float(m.group(2)) - float(m.group(1)) > args.tile_length + 0.5),
        'points': int(sum(n for _, _, n in received)),
        'poses': len(sent_at), 'merged': int(stop.group(1)) if stop else -1,
        'track_m': float(stop.group(2)) if stop else float('nan'),
        'latency_s': harness.stats(latency), 'node_latency_s': harness.stats(on_wire),
        'generation_s': harness.stats(generation),
        'warnings': len(warnings), 'first_warnings': warnings[:3],
        'cpus': os.cpu_count(),
    }
    return result


def _drive(pub: Any, sparse_pub: Any, positions: np.ndarray, stamps: np.ndarray, sparse: dict[int, np.ndarray],
           args: argparse.Namespace, start: float) -> np.ndarray:
    """Publish the drive in real time: a sliding-window path per pose, and the sparse returns due at it.

    Pose ``i`` is due at ``start + i / rate`` (monotonic seconds; the LiDAR's process stamps its scans by it).

    Returns:
        The publication time of the first message holding each pose (monotonic seconds).
    """
    from tqdm import tqdm

    from gdm_ros.online.transforms import heading_quaternions
    from gdm_ros.ros.messages.pointcloud2 import to_pointcloud2
    from gdm_ros.ros.messages.poses import to_path

    quats = heading_quaternions(positions)
    sent_at = np.zeros(len(positions))
    period = 1.0 / args.rate
    with tqdm(total=len(positions), unit='pose', desc='driving', mininterval=2.0) as bar:
        for i in range(len(positions)):
            pause = start + i * period - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            a = max(0, i + 1 - args.window)
            pub.publish(to_path(positions[a:i + 1], quats[a:i + 1], stamps[a:i + 1], frame_id='map'))
            sent_at[i] = time.monotonic()
            if i in sparse:
                sparse_pub.publish(to_pointcloud2(sparse[i], frame_id='base_link', stamp=int(stamps[i])))
            bar.update(1)
    return sent_at


if __name__ == '__main__':
    sys.exit(main())
