"""What the component benchmarks share: the simulated drive, imagine_node as a process, /proc readings, provenance.

The benchmarks are scripts run from the repository root (``.venv/bin/python benchmarks/<component>/<script>.py``),
not a package (an ``__init__.py`` here would make setup.py's ``find_packages`` install them). A runner finds this
module with one line at its top::

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness

Used by benchmarks/node (bench_node.py, bench_stops.py), benchmarks/soak (bench_soak.py, measure.py) and
benchmarks/imagine (long_path.py); the others need only :mod:`gdm_ros.provenance`, re-exported here with the
checkout they describe.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from gdm_ros.provenance import git_commit, machine

#: The checkout the benchmarks live in (what :func:`commit` describes; never where results go).
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))  # test/ouster_like.py: the LiDAR the tests use, and its DDS profile
from ouster_like import FASTDDS_BIG_SHM  # noqa: E402

__all__ = ['REPO', 'checkpoint_name', 'command_line', 'commit', 'interrupt', 'isolate_ros', 'machine',
           'node_options', 'node_parameters', 'node_script', 'peak_rss_mib', 'road', 'sparse_returns',
           'start_lidar', 'start_node', 'stats', 'status_mib', 'FASTDDS_BIG_SHM', 'LIDAR_FRAME', 'LIDAR_MOUNTING']

#: the LiDAR's frame and its mounting on base_link [x y z roll pitch yaw] (the node's sensor_frames and
#: sensor_mountings): the scan's ground (test/ouster_like.py's SENSOR_HEIGHT below the sensor) lies at the pose
LIDAR_FRAME = 'os'
LIDAR_MOUNTING = [0.0, 0.0, 2.0, 0.0, 0.0, 0.0]


def commit() -> str:
    """The short commit of the checkout the benchmark ran from (``+dirty`` with changed tracked files)."""
    return git_commit(REPO, short=True)


def command_line(script: str, argv: list[str] | None) -> str:
    """The command a run was made with, as a user types it from the repository root (``script``: its path there)."""
    return ' '.join(['.venv/bin/python', script, *(argv if argv is not None else sys.argv[1:])])


#: DDS domains of the benchmarks' processes: apart from the test suite's (test/conftest.py TEST_DOMAINS) and the
#: path-depth probe's, so that a benchmark and a test run at the same time never see each other's nodes.
BENCH_DOMAINS = range(150, 220)
PROBE_DOMAINS = range(220, 233)  # 232 is the highest domain id Fast DDS accepts here


def domain_for(pid: int, domains: range) -> int:
    """The DDS domain of process ``pid`` within ``domains``."""
    return domains[pid % len(domains)]


def isolate_ros() -> None:
    """A DDS domain of this process's own and localhost discovery, so that concurrent runs do not see each other."""
    os.environ.setdefault('ROS_DOMAIN_ID', str(domain_for(os.getpid(), BENCH_DOMAINS)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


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


def _lidar_main(stamps: np.ndarray, rate: float, hz: float, profile: str, ready: Any, go: Any, stop: Any,
                start: Any, sent: Any) -> None:
    """The LiDAR's process: once ``go`` is set, an organized scan every ``1 / hz`` s on ``sparse_points`` in
    :data:`LIDAR_FRAME`, stamped like the pose the drive publishes at that moment (pose ``i`` at ``start.value +
    i / rate`` monotonic seconds, a clock all processes share), until the drive's last pose or ``stop``. ``ready``
    once its scans are made and the node subscribes."""
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile
    import rclpy
    from ouster_like import ouster_bytes, ouster_msg, street_scan
    from sensor_msgs.msg import PointCloud2

    from gdm_ros.ros.node import qos

    rclpy.init()
    node = rclpy.create_node('bench_lidar')
    pub = node.create_publisher(PointCloud2, 'sparse_points', qos.SENSOR_DATA)
    rng = np.random.default_rng(7)
    points, ranges = street_scan(rng)
    msg = ouster_msg(points, ranges, LIDAR_FRAME, int(stamps[0]))
    noisy = [ouster_bytes(*street_scan(rng)) for _ in range(10)]  # range noise differs from scan to scan
    deadline = time.monotonic() + 60.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    ready.set()
    go.wait()
    k = slot = 0
    while not stop.is_set():
        slot = max(slot + 1, int((time.monotonic() - start.value) * hz) + 1) if k else 0  # late: skip, no burst
        time.sleep(max(0.0, start.value + slot / hz - time.monotonic()))
        i = int((time.monotonic() - start.value) * rate)
        if i >= len(stamps):
            break
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamps[max(i, 0)]), 1_000_000_000)
        msg.data = noisy[k % len(noisy)]
        pub.publish(msg)
        k += 1
        sent.value = k
    node.destroy_node()
    rclpy.try_shutdown()


def start_lidar(stamps: np.ndarray, rate: float, hz: float, folder: Path) -> tuple[Any, Any, Any, Any, Any, Any]:
    """A 120,064-point organized Ouster-like LiDAR (test/ouster_like.py, point_step 48) in a process of its own,
    as a driver runs, publishing with :data:`FASTDDS_BIG_SHM` (written to ``folder``).

    Returns:
        (process, ready, go, stop, start, sent): once ``ready`` is set, set ``start.value`` (monotonic seconds of
        pose 0) and then ``go``; ``stop`` ends it early; ``sent.value`` counts the clouds published.
    """
    import multiprocessing

    profile = folder / 'fastdds_lidar.xml'
    profile.write_text(FASTDDS_BIG_SHM)
    ctx = multiprocessing.get_context('spawn')  # a fresh interpreter: no rclpy state of this one
    ready, go, stop = ctx.Event(), ctx.Event(), ctx.Event()
    start, sent = ctx.Value('d', 0.0), ctx.Value('i', 0)
    proc = ctx.Process(target=_lidar_main, args=(stamps, rate, hz, str(profile), ready, go, stop, start, sent),
                       daemon=True)
    proc.start()
    return proc, ready, go, stop, start, sent


def node_script() -> Path:
    """The ``imagine_node`` console script of this environment (what ``ros2 run`` starts)."""
    for candidate in (Path(sys.executable).parent / 'imagine_node',
                      Path(sys.prefix) / 'lib' / 'gdm_ros' / 'imagine_node'):
        if candidate.exists():
            return candidate
    raise SystemExit('imagine_node console script not found: run `make setup` first')


def start_node(params_file: Path) -> tuple[subprocess.Popen, list[str], threading.Event]:
    """The node's console script in its own process; its log lines are collected, ``ready`` set once it is up."""
    proc = subprocess.Popen([str(node_script()), '--ros-args', '--params-file', str(params_file)],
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


def interrupt(proc: subprocess.Popen, limit: float = 10.0) -> float:
    """SIGINT, as Ctrl-C would; seconds until the process ended (killed after ``limit`` seconds)."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=limit)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10.0)
    return time.monotonic() - t0


def status_mib(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of a live process [MiB] from ``/proc/<pid>/status``; NaN where /proc cannot tell."""
    values = {'VmRSS:': float('nan'), 'VmHWM:': float('nan')}
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            key = line.split(':')[0] + ':'
            if key in values:
                values[key] = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return values['VmRSS:'], values['VmHWM:']


def peak_rss_mib(pid: int) -> float:
    """VmHWM (peak resident set) of a live process [MiB], NaN when /proc cannot tell."""
    return status_mib(pid)[1]


def node_options(parser: argparse.ArgumentParser, mode: int) -> None:
    """The options :func:`node_parameters` turns into the node's parameters."""
    parser.add_argument('--model', choices=('checkpoint', 'untrained', 'none'), default='checkpoint',
                        help='checkpoint: --checkpoint or the shipped one; untrained: a fresh network of the '
                             'default architecture (same cost as a trained one); none: the stage-1 baseline')
    parser.add_argument('--checkpoint', default='', help='checkpoint file (default: the shipped one)')
    parser.add_argument('--mode', type=int, default=mode, choices=(1, 2, 3))
    parser.add_argument('--sparse-per-150m', type=int, default=50,
                        help='Mode 3: sparse returns published on sparse_points per 150 m of travel (paper: 50)')
    parser.add_argument('--sampler', default=None, choices=('distilled', 'ddim', 'dpmsolver', 'ddpm'),
                        help='sampler (default: the config default; an untrained model has no students: ddim)')
    parser.add_argument('--steps', type=int, default=None, help='sampler steps (default: the config default)')
    parser.add_argument('--points-per-meter', type=float, default=None)
    parser.add_argument('--tile-length', type=float, default=30.0)


def node_parameters(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """The node's parameters for the options of :func:`node_options` (an untrained checkpoint is written to ``tmp``)."""
    params: dict[str, Any] = {'map_frame': 'map', 'tile_length': args.tile_length, 'mode': args.mode,
                              'warn_period': 5.0, 'output_dir': str(tmp)}
    if args.steps is not None:
        params['steps'] = args.steps
    if args.sampler is not None:
        params['sampler'] = args.sampler
    if args.points_per_meter is not None:
        params['points_per_meter'] = args.points_per_meter
    if args.model == 'none':
        params['model'] = 'none'
    elif args.model == 'untrained':
        from gdm_ros.config import GdmConfig
        from gdm_ros.stage2.network import build_model
        from gdm_ros.training.checkpoints import save_checkpoint

        path = tmp / 'untrained.pt'
        config = GdmConfig()
        save_checkpoint(path, build_model(config.model, config.schedule), config, {'note': 'untrained, benchmark only'})
        params['checkpoint'] = str(path)
        params.setdefault('sampler', 'ddim')
    elif args.checkpoint:
        params['checkpoint'] = args.checkpoint
    return params


def checkpoint_name(args: argparse.Namespace) -> str:
    """Which network ran: the file and the start of its sha256 (the cost depends on its size, not its weights)."""
    if args.model != 'checkpoint':
        return args.model
    from gdm_ros.evaluation.runs import file_digest
    from gdm_ros.training.checkpoints import default_checkpoint_path

    path = Path(args.checkpoint or default_checkpoint_path())
    return f'{path.name}, sha256 {file_digest(path)[:12]}'


def stats(values: np.ndarray) -> dict[str, float] | None:
    """p50 / p95 / max (and n) of a sample, or None when it is empty."""
    if len(values) == 0:
        return None
    return {'p50': float(np.percentile(values, 50)), 'p95': float(np.percentile(values, 95)),
            'max': float(np.max(values)), 'n': int(len(values))}
