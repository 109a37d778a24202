#!/usr/bin/env python3
"""Soak benchmark of imagine_node (issue 15 item 4; not a test): a long drive with the faults of real inputs.

The node runs as in benchmarks/node/bench_node.py (both use benchmarks/harness.py): its console script in a process
of its own, started with a params file, in Mode 3 with the shipped checkpoint. This process plays a SLAM system
and the robot (:mod:`scenario`): it drives a long winding route at a fixed speed and publishes, at ``--rate`` Hz,
a nav_msgs/Path of the last ``--window`` poses of a drifting estimate, and:

- every ``--closure-every`` metres a loop closure: the corrected full-history path (drift removed from every pose
  so far, same stamps), as slam_toolbox or LIO-SAM publish it;
- two relocalisation jumps (at 32 % and 71 % of the drive): the estimate jumps by ``--jump`` metres and stays;
- a fraction ``--drop`` of the path messages not sent, and ``--reorder`` sent after the next one;
- sparse returns, ``--sparse-per-150m`` per 150 m (bench_node's Mode 3 input, :func:`harness.sparse_returns`);
- with ``--kill-at`` (the node's ``journal`` parameter must exist): one ``kill -9`` of the node at that fraction
  of the drive, and a restart on the same journal while the drive goes on. Nothing is published while no node
  runs (a dead node's subscription may count as matched for a while, so the driver does not rely on the count);
  2 s after the new node has warmed up, the full history goes out first, as a SLAM system republishes its path
  to a new subscriber, and the sliding windows resume after it.

At the end the driver calls ``~/finish`` and waits until no tile has come for 10 s. Measured (:mod:`measure`):
the node's VmRSS and VmHWM every second, tile latency (the first message holding the pose that completed a tile
-> the tile here), tiles the node logged as published vs received, stretches of the route no received tile
covers, cells mapped twice, and per loop closure the time until its replaced tiles and the republished
``imagined_map`` are here. :mod:`report` writes RESULTS.md, the ``--json`` and a PNG.

The 100 km run of RESULTS.md (83 min of driving at 20 m/s), and a 10 km check::

    .venv/bin/python benchmarks/soak/bench_soak.py --length 100000 --markdown benchmarks/soak/RESULTS.md
    .venv/bin/python benchmarks/soak/bench_soak.py --length 10000 --row-every 2000 --markdown /tmp/soak_10km.md

``--json FILE`` keeps the whole record (every tile, sample and log line), which ``report.py`` renders again.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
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
import measure  # noqa: E402
import report  # noqa: E402
from scenario import DriftModel, Scenario  # noqa: E402

#: the relocalisation jumps, as fractions of the drive: off the 3 km closures and the kill at 50 % (10 and 100 km)
_JUMPS_AT = (0.32, 0.71)


class NodeRuns:
    """The node's processes (one, or two around the kill -9): their logs with arrival times, and /proc samples."""

    def __init__(self, params_file: Path):
        self.params_file = params_file
        self.log: list[tuple[float, int, str]] = []  # (arrival time, run number, line)
        self.rss: list[tuple[float, int, int, float, float]] = []  # (time, pose index, run, VmRSS, VmHWM) [MiB]
        self.runs: list[subprocess.Popen] = []
        self.pose = 0  # the driver's current pose index (read by the sampler)
        self._lines: list[list[str]] = []
        self._seen: list[int] = []
        self._stop = threading.Event()
        self._sampler = threading.Thread(target=self._sample, daemon=True)

    def start(self) -> threading.Event:
        """Start a node process on the params file; the event is set once it has warmed up."""
        proc, lines, ready = harness.start_node(self.params_file)
        self.runs.append(proc)
        self._lines.append(lines)
        if not self._sampler.is_alive():
            self._sampler.start()
        return ready

    @property
    def proc(self) -> subprocess.Popen:
        return self.runs[-1]

    def kill(self) -> None:
        """kill -9 of the running node."""
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10.0)

    def stop(self, limit: float = 60.0) -> float:
        """SIGINT (a clean stop); seconds until the process ended (killed after ``limit``: bench_node's 10 s would
        hide how long a slow stop takes)."""
        seconds = harness.interrupt(self.proc, limit)
        time.sleep(0.5)  # the reader thread drains the last lines
        self._collect()
        self._stop.set()
        return seconds

    def _collect(self) -> None:
        """Stamp the log lines the reader threads appended since the last call (to within the 0.25 s poll)."""
        now = time.monotonic()
        for run, lines in enumerate(self._lines):
            while len(self._seen) <= run:
                self._seen.append(0)
            new = lines[self._seen[run]:]
            self.log.extend((now, run, line) for line in new)
            self._seen[run] += len(new)

    def _sample(self) -> None:
        tick = 0
        while not self._stop.is_set():
            self._collect()
            proc = self.proc
            if tick % 4 == 0 and proc.poll() is None:
                rss, hwm = harness.status_mib(proc.pid)
                self.rss.append((time.monotonic(), self.pose, len(self.runs) - 1, rss, hwm))
            tick += 1
            self._stop.wait(0.25)


def _header_stamp_ns(raw: bytes) -> int:
    """The header stamp of a serialized (CDR) message that starts with a std_msgs/Header: 4 bytes of
    encapsulation, then int32 sec and uint32 nanosec. Read so, the whole map is never deserialized here."""
    sec, nanosec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


class Wire:
    """The driver's ROS side: publishers of the inputs, subscribers of the outputs, the ~/finish client."""

    def __init__(self, rclpy: Any) -> None:
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from std_srvs.srv import Trigger

        from gdm_ros.ros.node import qos

        self.tiles: list[measure.Tile] = []
        self.replaced: list[measure.Tile] = []
        self.maps: list[tuple[float, int]] = []  # (arrival, header stamp) of imagined_map
        self.node = rclpy.create_node('soak_driver')
        self.path = self.node.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
        self.sparse = self.node.create_publisher(PointCloud2, 'sparse_points', qos.SENSOR_DATA)
        # Deeper queues than the node's publishers, so a loss seen here is the node's. Replaced tiles come in bursts
        # of hundreds (the 100 km soak's 42 km closure: 493, more than a keep-last-200 queue here kept): keep all,
        # as the README tells every consumer of tile_replaced.
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE)
        every = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        # (the message info's DDS timestamps say where a late tile's time went: the node, the wire or here)
        self.node.create_subscription(PointCloud2, 'imagined_map/tile', lambda m, info: self._tile(m, info, self.tiles),
                                      deep)
        self.node.create_subscription(PointCloud2, 'imagined_map/tile_replaced',
                                      lambda m, info: self._tile(m, info, self.replaced), every)
        self.node.create_subscription(PointCloud2, 'imagined_map',
                                      lambda raw: self.maps.append((time.monotonic(), _header_stamp_ns(raw))),
                                      qos.LATCHED_MAP, raw=True)
        self.finish = self.node.create_client(Trigger, '/imagine_node/finish')
        self._trigger = Trigger
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self._spinner.start()

    @staticmethod
    def _tile(msg: Any, info: dict[str, Any], into: list[measure.Tile]) -> None:
        from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2, stamp_to_ns

        arrival = time.monotonic()
        to_monotonic = arrival - time.time()  # DDS stamps are on the system clock

        def when(key: str) -> float:
            ns = info.get(key) if isinstance(info, dict) else None
            return ns * 1e-9 + to_monotonic if ns else float('nan')

        points, _ = from_pointcloud2(msg)
        into.append(measure.Tile(arrival, stamp_to_ns(msg.header.stamp), points.astype(np.float32),
                                 when('source_timestamp'), when('received_timestamp')))

    def call_finish(self, timeout: float = 30.0) -> str:
        """Ask the node to imagine the rest of the track; its answer (or why there is none)."""
        if not self.finish.wait_for_service(timeout_sec=timeout):
            return 'no ~/finish service'
        future = self.finish.call_async(self._trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.05)
        return future.result().message if future.done() else 'no answer from ~/finish'

    def close(self, rclpy: Any) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self._spinner.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


class Drive:
    """Publishes the scenario in real time and keeps the record of what was sent when."""

    def __init__(self, scenario: Scenario, stamps: np.ndarray, sparse: dict[int, np.ndarray], wire: Wire,
                 runs: NodeRuns, args: argparse.Namespace):
        self.scenario, self.stamps, self.sparse, self.wire, self.runs, self.args = (
            scenario, stamps, sparse, wire, runs, args)
        self.first_sent = np.zeros(len(stamps))  # monotonic time of the first message holding each pose (0: none)
        self.closures: list[measure.Closure] = []
        self.events: list[tuple[float, int, str]] = []  # (time, pose index, what)
        self.sent = {'window': 0, 'dropped': 0, 'reordered': 0, 'full': 0, 'node down': 0}
        self.kill_index = int(args.kill_at * len(stamps)) if args.kill_at > 0 else -1
        self.late = 0.0  # how far the publishing loop fell behind its schedule at most [s]
        self._down = False  # from the kill -9 until the restarted node has the full history
        self._republish_at: list[float] = []

    def run(self) -> None:
        from tqdm import tqdm

        period = 1.0 / self.args.rate
        held = None
        start = time.monotonic()
        with tqdm(total=len(self.stamps), unit='pose', desc='soak', mininterval=5.0) as bar:
            for i in range(len(self.stamps)):
                pause = start + i * period - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                self.late = max(self.late, -pause)
                self.runs.pose = i
                self.scenario.advance(i)
                if i == self.kill_index:
                    self._kill(i)
                if self._down:
                    self.sent['node down'] += 1
                else:
                    held = self._window(i, held)
                if i in self.scenario.closures:
                    if held is not None:
                        self._send(*held)
                        held = None
                    moved = self.scenario.close_loop(i)
                    t = self._full(i)
                    self.closures.append(measure.Closure(t, i, moved))
                if self._republish_at and time.monotonic() >= self._republish_at[0]:
                    self._republish_at.pop(0)
                    if held is not None:
                        held = None  # from before the kill: a stale window would only be a reordered duplicate
                    self._full(i)
                    self._down = False
                    self.events.append((time.monotonic(), i, 'full history republished'))
                if i in self.sparse:
                    self._sparse(i)
                bar.update(1)

    def _window(self, i: int, held: tuple[Any, int, int] | None) -> tuple[Any, int, int] | None:
        """Send (or drop, or hold back) the sliding window ending at pose ``i``; a held one goes out after it."""
        a = max(0, i + 1 - self.args.window)
        if self.scenario.dropped[i]:
            self.sent['dropped'] += 1
            return held
        msg = self._path(a, i)
        if self.scenario.reordered[i] and held is None:
            self.sent['reordered'] += 1
            return (msg, a, i)
        self._send(msg, a, i)
        if held is not None:
            self._send(*held)
        return None

    def _path(self, a: int, i: int) -> Any:
        from gdm_ros.ros.messages.poses import to_path

        return to_path(self.scenario.positions[a:i + 1], self.scenario.quaternions[a:i + 1], self.stamps[a:i + 1],
                       frame_id='map')

    def _send(self, msg: Any, a: int, i: int, kind: str = 'window') -> None:
        self.wire.path.publish(msg)
        window = self.first_sent[a:i + 1]
        window[window == 0] = time.monotonic()
        self.sent[kind] += 1

    def _full(self, i: int) -> float:
        """Publish the full history up to pose ``i``; the time just before it went out."""
        msg = self._path(0, i)
        t = time.monotonic()
        self._send(msg, 0, i, 'full')
        return t

    def _sparse(self, i: int) -> None:
        from gdm_ros.ros.messages.pointcloud2 import to_pointcloud2

        self.wire.sparse.publish(to_pointcloud2(self.sparse[i], frame_id='base_link', stamp=int(self.stamps[i])))

    def _kill(self, i: int) -> None:
        """kill -9 now; restart on the same journal in the background while the drive goes on."""
        self.runs.kill()
        self._down = True
        self.events.append((time.monotonic(), i, 'kill -9'))

        def restart() -> None:
            ready = self.runs.start()
            ready.wait(timeout=300.0)
            now = time.monotonic()
            self.events.append((now, self.runs.pose, 'restarted node warmed up'))
            self._republish_at.append(now + 2.0)

        threading.Thread(target=restart, daemon=True).start()


def _journal_supported() -> bool:
    import dataclasses

    from gdm_ros.config import NodeConfig

    return 'journal' in {f.name for f in dataclasses.fields(NodeConfig)}


def _parameters(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    params: dict[str, Any] = harness.node_parameters(args, tmp)
    if args.kill_at > 0:
        params['journal'] = str(tmp / 'journal')
    return params


def _wait_until_quiet(wire: Wire, quiet: float, limit: float) -> None:
    """Wait until no tile (new or replaced) has arrived for ``quiet`` seconds, at most ``limit`` seconds."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        last = max([t.arrival for t in wire.tiles[-1:] + wire.replaced[-1:]], default=0.0)
        if time.monotonic() - last > quiet:
            return
        time.sleep(0.2)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.kill_at > 0 and not _journal_supported():
        raise SystemExit('--kill-at needs the node parameter `journal` (not in this checkout): pass --kill-at 0')
    load_before = list(os.getloadavg())
    commit = harness.commit()  # at the start: the checkout may move on during a long run
    harness.isolate_ros()
    import rclpy

    tmp = Path(tempfile.mkdtemp(prefix='bench_soak_'))
    params_file = tmp / 'params.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': _parameters(args, tmp)}}))
    step = args.speed / args.rate
    truth = harness.road(args.length, step, seed=args.seed)
    n = len(truth)
    stamps = 1_700_000_000 * 1_000_000_000 + (np.arange(n) * 1e9 / args.rate).astype(np.int64)
    jump_dir = np.array([[0.6, -0.8, 0.0], [-0.8, -0.6, 0.0]]) * args.jump
    jumps = {int(f * n): v for f, v in zip(_JUMPS_AT, jump_dir)} if args.jump > 0 else {}
    scenario = Scenario(truth, int(round(args.closure_every / step)), jumps, DriftModel(), args.drop, args.reorder,
                        seed=args.seed)
    sparse = harness.sparse_returns(truth, args.sparse_per_150m)

    runs = NodeRuns(params_file)
    ready = runs.start()
    rclpy.init()
    wire = Wire(rclpy)
    deadline = time.monotonic() + 180.0
    while (wire.path.get_subscription_count() == 0 or not ready.is_set()) and time.monotonic() < deadline:
        if runs.proc.poll() is not None:
            print('\n'.join(line for _, _, line in runs.log[-20:]), file=sys.stderr)
            return 2
        time.sleep(0.05)
    drive = Drive(scenario, stamps, sparse, wire, runs, args)
    started = time.monotonic()
    drive.run()
    drive.events.append((time.monotonic(), n - 1, 'end of drive; ~/finish: ' + wire.call_finish()))
    _wait_until_quiet(wire, quiet=10.0, limit=180.0)
    wall = time.monotonic() - started
    rss, hwm = harness.status_mib(runs.proc.pid)
    exit_s = runs.stop()
    wire.close(rclpy)
    (tmp / 'node.log').write_text(''.join(f'{t - started:9.2f} run{run + 1} {line}\n' for t, run, line in runs.log))

    result = measure.analyse(measure.Record(
        args=vars(args), step=step, stamps=stamps, truth=truth, estimate=np.array(scenario.positions),
        jumps=scenario.jumps, first_sent=drive.first_sent, late=drive.late, closures=drive.closures,
        events=drive.events, sent=drive.sent, tiles=wire.tiles, replaced=wire.replaced, maps=wire.maps, log=runs.log,
        rss=runs.rss,
        journal=tmp / 'journal' if args.kill_at > 0 else None))
    result.update(command=harness.command_line('benchmarks/soak/bench_soak.py', argv),
                  checkpoint=harness.checkpoint_name(args), commit=commit, wall_s=wall, final_rss_mib=rss,
                  final_hwm_mib=hwm,
                  exit_s=exit_s, exit_code=runs.proc.returncode, load_before=load_before,
                  load_after=list(os.getloadavg()), cpus=os.cpu_count(), work_dir=str(tmp))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + '\n')
    text = report.markdown(result)
    print(text)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text)
        report.plot(result, args.markdown.with_name('soak.png'))
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--length', type=float, default=100000.0, help='drive length [m]')
    parser.add_argument('--speed', type=float, default=20.0, help='vehicle speed [m/s]')
    parser.add_argument('--rate', type=float, default=20.0, help='path messages (and poses) per second')
    parser.add_argument('--window', type=int, default=100, help='poses per sliding-window path message')
    parser.add_argument('--closure-every', type=float, default=3000.0,
                        help='a loop closure every this far [m]; 0: none')
    parser.add_argument('--jump', type=float, default=40.0,
                        help='size of the two relocalisation jumps (at 32 %% and 71 %% of the drive) [m]; 0: none')
    parser.add_argument('--drop', type=float, default=0.02, help='fraction of path messages not sent')
    parser.add_argument('--reorder', type=float, default=0.01, help='fraction of path messages sent after the next')
    parser.add_argument('--kill-at', type=float, default=0.5,
                        help='kill -9 the node at this fraction of the drive and restart it on its journal; 0: never')
    parser.add_argument('--row-every', type=float, default=10000.0, help='one table row per this distance [m]')
    parser.add_argument('--seed', type=int, default=0, help='route, drift and faults')
    harness.node_options(parser, mode=3)
    parser.add_argument('--json', type=Path, default=None, help='write the result record here')
    parser.add_argument('--markdown', type=Path, default=None,
                        help='write the report here (and a PNG of RSS and latency beside it)')
    return parser


if __name__ == '__main__':
    sys.exit(main())
