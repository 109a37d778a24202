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
:func:`sparse_returns`); the node places them by the pose at that stamp, as it would a real sensor's.

The commands behind the imagine_node section of benchmarks/RESULTS.md (``make benchmark`` copies every
``benchmarks/node/results*.json`` there)::

    .venv/bin/python benchmarks/node/bench_node.py --mode 3 --length 2000 --speed 10 --json benchmarks/node/results.json
    .venv/bin/python benchmarks/node/bench_node.py --mode 3 --length 2000 --speed 15 \\
        --json benchmarks/node/results_15mps.json
    .venv/bin/python benchmarks/node/bench_node.py --mode 3 --length 2000 --speed 20 \\
        --json benchmarks/node/results_20mps.json
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

_TILE_LINE = re.compile(r'tile \d+: path .* in ([0-9.]+) s .*on the wire ([0-9.]+) s')
_SPAN_LINE = re.compile(r'tile \d+: path (\d+)-(\d+) m')  # more than tile_length: due tiles were joined
_STOP_LINE = re.compile(r'stopped: track of (\d+) poses over ([0-9.]+) m, map of (\d+) points')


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


def sparse_returns(positions: np.ndarray, per_150m: int, seed: int = 1) -> dict[int, np.ndarray]:
    """Sparse range returns along the road, as a roof sensor would report them, ``per_150m`` per 150 m of travel.

    Each return lies on one side of the road (alternating at random) at a width that changes slowly along it
    (8-25 m), 0-15 m ahead of the vehicle and -1.5-5 m above the sensor. It is given in ``base_link`` (the
    heading-aligned pose frame) and published with the pose at which it is due, so the node places it with the
    pose interpolated at its stamp.

    Returns:
        Pose index -> (1, 3) point in ``base_link``.
    """
    if per_150m <= 0:
        return {}
    rng = np.random.default_rng(seed)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))])
    marks = np.arange(0.0, s[-1], 150.0 / per_150m)
    width = 16.5 + 8.5 * np.sin(2 * np.pi * marks / 400.0 + rng.uniform(0, 6.3))
    side = rng.choice([-1.0, 1.0], len(marks))
    index = np.minimum(np.searchsorted(s, marks), len(positions) - 1)
    points = np.stack([rng.uniform(0.0, 15.0, len(marks)), side * width, rng.uniform(-1.5, 5.0, len(marks))], axis=1)
    return {int(i): p[None] for i, p in zip(index, points)}


def _node_script() -> Path:
    for candidate in (Path(sys.executable).parent / 'imagine_node',
                      Path(sys.prefix) / 'lib' / 'gdm_ros' / 'imagine_node'):
        if candidate.exists():
            return candidate
    raise SystemExit('imagine_node console script not found: run `make setup` first')


def _start_node(params_file: Path) -> tuple[subprocess.Popen, list[str], threading.Event]:
    """The node's console script in its own process; its log lines are collected, ``ready`` set once it is up."""
    proc = subprocess.Popen([str(_node_script()), '--ros-args', '--params-file', str(params_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    log: list[str] = []
    ready = threading.Event()

    def read_log() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            log.append(line.rstrip())
            if 'warmed up' in line or 'model: none' in line:
                ready.set()

    threading.Thread(target=read_log, daemon=True).start()
    return proc, log, ready


def _interrupt(proc: subprocess.Popen) -> float:
    """SIGINT, as Ctrl-C would; seconds until the process ended (killed after 10 s)."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
    return time.monotonic() - t0


def _peak_rss_mib(pid: int) -> float:
    """VmHWM (peak resident set) of a live process [MiB], NaN when /proc cannot tell."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmHWM:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float('nan')


def _parameters(args, tmp: Path) -> dict[str, Any]:
    params: dict[str, Any] = {'map_frame': 'map', 'tile_length': args.tile_length, 'mode': args.mode,
                              'warn_period': 5.0, 'output_dir': str(tmp)}
    if args.steps is not None:
        params['steps'] = args.steps
    if args.points_per_meter is not None:
        params['points_per_meter'] = args.points_per_meter
    if args.model == 'none':
        params['model'] = 'none'
    elif args.model == 'untrained':
        from gdm_ros.training.checkpoints import save_checkpoint
        from gdm_ros.config import GdmConfig
        from gdm_ros.stage2.network import build_model

        path = tmp / 'untrained.pt'
        save_checkpoint(path, build_model(GdmConfig().model), GdmConfig(), {'note': 'untrained, benchmark only'})
        params['checkpoint'] = str(path)
    elif args.checkpoint:
        params['checkpoint'] = args.checkpoint
    return params


def node_options(parser: argparse.ArgumentParser, mode: int) -> None:
    """The options :func:`_parameters` turns into the node's parameters (benchmarks/soak/bench_soak.py too)."""
    parser.add_argument('--model', choices=('checkpoint', 'untrained', 'none'), default='checkpoint',
                        help='checkpoint: --checkpoint or the shipped one; untrained: a fresh network of the '
                             'default architecture (same cost as a trained one); none: the stage-1 baseline')
    parser.add_argument('--checkpoint', default='', help='checkpoint file (default: the shipped one)')
    parser.add_argument('--mode', type=int, default=mode, choices=(1, 2, 3))
    parser.add_argument('--sparse-per-150m', type=int, default=50,
                        help='Mode 3: sparse returns published on sparse_points per 150 m of travel (paper: 50)')
    parser.add_argument('--steps', type=int, default=None, help='sampler steps (default: the config default)')
    parser.add_argument('--points-per-meter', type=float, default=None)
    parser.add_argument('--tile-length', type=float, default=30.0)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--length', type=float, default=10000.0, help='drive length [m]')
    parser.add_argument('--speed', type=float, default=10.0, help='vehicle speed [m/s]')
    parser.add_argument('--rate', type=float, default=20.0, help='path messages per second')
    parser.add_argument('--window', type=int, default=100, help='poses per path message (sliding window)')
    node_options(parser, mode=1)
    parser.add_argument('--node-log', type=Path, default=None, help="write the node's log lines here")
    parser.add_argument('--json', type=Path, default=None,
                        help='write the result here (benchmarks/node/results.json feeds benchmarks/RESULTS.md)')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    load_before = list(os.getloadavg())
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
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
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': _parameters(args, tmp)}}))
    positions = road(args.length, args.speed / args.rate)
    stamps = 1_700_000_000 * 1_000_000_000 + (np.arange(len(positions)) * 1e9 / args.rate).astype(np.int64)

    proc, log, ready = _start_node(params_file)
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
    sparse = sparse_returns(positions, args.sparse_per_150m) if args.mode == 3 else {}
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    deadline = time.monotonic() + 120.0
    while (pub.get_subscription_count() == 0 or not ready.is_set()) and time.monotonic() < deadline:
        if proc.poll() is not None:
            print('\n'.join(log[-20:]), file=sys.stderr)
            return 2
        time.sleep(0.05)

    start = time.monotonic()
    sent_at = _drive(pub, sparse_pub, positions, stamps, sparse, args)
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
    rss = _peak_rss_mib(proc.pid)
    exit_s = _interrupt(proc)
    executor.shutdown(timeout_sec=2.0)
    spinner.join(timeout=2.0)
    driver.destroy_node()
    rclpy.try_shutdown()
    time.sleep(0.2)  # the reader thread drains the last lines

    result = _summary(args, argv, log, received, sent_at, index, len(sparse), expected, covered())
    result.update(wall_s=wall, rss_mib=rss, exit_s=exit_s, exit_code=proc.returncode, load_before=load_before,
                  load_after=list(os.getloadavg()))
    print()
    print(node_table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + '\n')
    if args.node_log:
        args.node_log.write_text('\n'.join(log) + '\n')
    return 0


def _summary(args: argparse.Namespace, argv: list[str] | None, log: list[str], received: list[tuple[float, int, int]],
             sent_at: np.ndarray, index: dict[int, int], sparse_sent: int, expected: int,
             covered_m: float) -> dict[str, Any]:
    """The result record of a run (benchmarks/node/results.json), from the tiles received and the node's log."""
    from gdm_ros.config import GdmConfig

    defaults = GdmConfig()
    latency = np.array([t - sent_at[index[s]] for t, s, _ in received if s in index])
    tiles = [_TILE_LINE.search(line) for line in log]
    generation = np.array([float(m.group(1)) for m in tiles if m])
    on_wire = np.array([float(m.group(2)) for m in tiles if m])
    stop = next((m for m in map(_STOP_LINE.search, log) if m), None)
    warnings = [line for line in log if '[WARN]' in line]
    result = {
        'command': ' '.join(['.venv/bin/python benchmarks/node/bench_node.py',
                             *(argv if argv is not None else sys.argv[1:])]),
        'length_km': args.length / 1000, 'speed': args.speed, 'rate': args.rate, 'window': args.window,
        'model': args.model, 'checkpoint': _checkpoint_name(args),
        'mode': args.mode, 'sparse_per_150m': args.sparse_per_150m if args.mode == 3 else 0,
        'sparse_sent': sparse_sent, 'sampler': defaults.sampling.sampler,
        'steps': args.steps or defaults.sampling.steps,
        'tile_length': args.tile_length, 'points_per_meter': args.points_per_meter or defaults.imagine.points_per_meter,
        'tiles': len(received), 'tiles_expected': expected, 'covered_m': covered_m,
        'joined_messages': sum(1 for m in map(_SPAN_LINE.search, log)
                               if m and float(m.group(2)) - float(m.group(1)) > args.tile_length + 0.5),
        'points': int(sum(n for _, _, n in received)),
        'poses': len(sent_at), 'merged': int(stop.group(1)) if stop else -1,
        'track_m': float(stop.group(2)) if stop else float('nan'),
        'latency_s': _stats(latency), 'node_latency_s': _stats(on_wire), 'generation_s': _stats(generation),
        'warnings': len(warnings), 'first_warnings': warnings[:3],
        'cpus': os.cpu_count(),
    }
    return result


def _drive(pub: Any, sparse_pub: Any, positions: np.ndarray, stamps: np.ndarray, sparse: dict[int, np.ndarray],
           args: argparse.Namespace) -> np.ndarray:
    """Publish the drive in real time: a sliding-window path per pose, and the sparse returns due at it.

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
    start = time.monotonic()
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


def _checkpoint_name(args) -> str:
    """Which network ran: the file and the start of its sha256 (the cost depends on its size, not its weights)."""
    if args.model != 'checkpoint':
        return args.model
    from gdm_ros.evaluation.runs import file_digest
    from gdm_ros.training.checkpoints import default_checkpoint_path

    path = Path(args.checkpoint or default_checkpoint_path())
    return f'{path.name}, sha256 {file_digest(path)[:12]}'


def _stats(values: np.ndarray) -> dict[str, float] | None:
    """p50 / p95 / max of a sample, or None when it is empty."""
    if len(values) == 0:
        return None
    return {'p50': float(np.percentile(values, 50)), 'p95': float(np.percentile(values, 95)),
            'max': float(np.max(values)), 'n': int(len(values))}


if __name__ == '__main__':
    sys.exit(main())
