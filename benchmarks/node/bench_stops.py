#!/usr/bin/env python3
"""Many consecutive stops of imagine_node (SIGINT / SIGTERM), each in its own process; reports the slowest.

Scenarios (each a fresh ``imagine_node`` process started as users start it, from its console script):

- ``idle``: the node is up and spinning, no input (stage-1 baseline, no model);
- ``mid_tile``: the shipped checkpoint with a slow sampler (DDIM, ``steps: 100``), signalled while a tile is being
  imagined: the worker must stop between two sampler steps and be joined;
- ``startup``: signalled after a delay, while the process imports its modules and loads the checkpoint;
- ``double``: two SIGINTs 50 ms apart after tiles were made, with ``save_on_shutdown``: the PLY must be complete.

Each stop must exit with status 0 within 2 s, without a traceback, a rosout error or an abort. The test suite runs
a dozen of these (test/test_node_shutdown.py); the 50-stop run is this script::

    .venv/bin/python benchmarks/node/bench_stops.py --stops 50
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

#: signal -> exit within this many seconds
LIMIT_S = 2.0
_BAD = ('Traceback', 'Failed to publish log message', 'terminate called', 'exception', 'Aborted')
_STOPPED = re.compile(r'stopped: track of \d+ poses over [0-9.]+ m, map of (\d+) points')
_SAVED = re.compile(r'map saved to (\S+\.ply)')
SCENARIOS = ('idle', 'mid_tile', 'startup', 'double')


@dataclass
class StopResult:
    """One stop: how long the process took to exit after the (first) signal, and what went wrong."""

    scenario: str
    signal: str
    seconds: float
    returncode: int | None
    problems: list[str] = field(default_factory=list)

    def line(self) -> str:
        verdict = 'ok' if not self.problems else '; '.join(self.problems)
        return f'{self.scenario:9s} {self.signal:8s} {self.seconds:5.2f} s  exit {self.returncode}  {verdict}'


class _Process:
    """An imagine_node process whose stderr is read line by line in the background."""

    def __init__(self, params: dict[str, Any], folder: Path):
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / 'params.yaml'
        path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
        self.proc = subprocess.Popen([str(harness.node_script()), '--ros-args', '--params-file', str(path)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     env=dict(os.environ))
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())

    def wait_line(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            if any(text in line for line in self.lines):
                return True
            time.sleep(0.02)
        return any(text in line for line in self.lines)

    def stop(self, sig: signal.Signals, second_after: float | None = None, timeout: float = 10.0) -> float:
        """Send ``sig`` (and a second SIGINT ``second_after`` seconds later); seconds until the process ended."""
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        if second_after is not None:
            time.sleep(second_after)
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        elapsed = time.monotonic() - t0
        self._reader.join(timeout=2.0)
        return elapsed


def _drive(publish: Callable[[np.ndarray, np.ndarray, np.ndarray], None], length: float) -> None:
    """Publish a straight path of ``length`` metres (1 m steps, 20 Hz stamps) as growing full-history messages."""
    n = int(length) + 1
    positions = np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], axis=1)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    stamps = 1_700_000_000 * 1_000_000_000 + 50_000_000 * np.arange(n, dtype=np.int64)
    for end in range(10, n + 10, 10):
        end = min(end, n)
        publish(positions[:end], quats[:end], stamps[:end])
        time.sleep(0.02)


def _problems(p: _Process, seconds: float, saved_must_match: bool, limit: float) -> list[str]:
    problems = [f'{bad!r} in the output' for bad in _BAD if any(bad in line for line in p.lines)]
    if p.proc.returncode != 0:
        problems.append(f'exit status {p.proc.returncode}')
    if seconds > limit:
        problems.append(f'took {seconds:.2f} s > {limit:g} s')
    if saved_must_match:
        from gdm_ros.io.ply import read_ply

        stopped = next((m for m in map(_STOPPED.search, p.lines) if m), None)
        saved = next((m for m in map(_SAVED.search, p.lines) if m), None)
        if stopped is None or saved is None:
            problems.append('no "stopped" or "map saved" line')
        else:
            points, _ = read_ply(saved.group(1))
            if len(points) != int(stopped.group(1)) or not len(points):
                problems.append(f'PLY has {len(points)} points, the map {stopped.group(1)}')
    return problems


def stop_once(scenario: str, sig: signal.Signals, folder: Path,
              publish: Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None = None,
              startup_delay: float = 1.0, limit: float = LIMIT_S) -> StopResult:
    """Start a node, bring it to ``scenario``, signal it and check how it ended (see the module docstring).

    ``publish(positions, quaternions, stamps)`` sends a nav_msgs/Path to the node (``mid_tile``, ``double``);
    a stop slower than ``limit`` seconds counts as a problem.
    """
    base = {'map_frame': 'map', 'output_dir': str(folder / 'maps'), 'warn_period': 0.0}
    model = {'model': 'checkpoint', 'sampler': 'ddim', 'steps': 100, 'tile_length': 30.0}
    params = {**base, **({'model': 'none'} if scenario in ('idle', 'double') else model),
              'save_on_shutdown': scenario in ('double', 'mid_tile')}
    p = _Process(params, folder)
    ready = 'model warmed up' if params['model'] == 'checkpoint' else 'imagining with'
    second = None
    if scenario == 'startup':
        time.sleep(startup_delay)
    elif not p.wait_line(ready, 60.0):
        p.stop(signal.SIGKILL)
        return StopResult(scenario, sig.name, float('nan'), p.proc.returncode, ['never became ready'] + p.lines[-3:])
    if scenario in ('mid_tile', 'double'):
        if publish is None:
            raise ValueError(f'{scenario} needs a path publisher')
        _drive(publish, 45.0)
        if scenario == 'double':
            second = 0.05
            p.wait_line('tile 0:', 10.0)
        else:
            time.sleep(0.5)  # the tile (100 sampler steps, seconds) is under way
    seconds = p.stop(sig, second)
    (folder / 'node.log').write_text('\n'.join(p.lines) + '\n')
    result = StopResult(scenario, sig.name, seconds, p.proc.returncode,
                        _problems(p, seconds, scenario == 'double', limit))
    if scenario == 'mid_tile' and any('tile 0:' in line for line in p.lines):
        result.problems.append('the tile finished before the signal: not a mid-tile stop')
    return result


def plan(stops: int) -> list[tuple[str, signal.Signals, float]]:
    """``stops`` stops cycling through the scenarios and both signals, start-up delays spread over 0.05-4 s.

    Not earlier: in its first ~30 ms the interpreter itself starts, before the first line of scripts/imagine_node
    can hold the signals back (a signal there ends the process by its default action).
    """
    out = []
    for k in range(stops):
        scenario = SCENARIOS[k % len(SCENARIOS)]
        sig = signal.SIGINT if (k // len(SCENARIOS)) % 2 == 0 or scenario == 'double' else signal.SIGTERM
        out.append((scenario, sig, 0.05 + (k * 0.37) % 3.95))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--stops', type=int, default=50)
    parser.add_argument('--folder', type=Path, default=Path('/tmp/bench_stops'))
    args = parser.parse_args(argv)
    harness.isolate_ros()
    import rclpy
    from nav_msgs.msg import Path as PathMsg
    from rclpy.executors import SingleThreadedExecutor

    from gdm_ros.ros.node import qos
    from gdm_ros.ros.messages.poses import to_path

    rclpy.init()
    driver = rclpy.create_node('stop_driver')
    pub = driver.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
    executor = SingleThreadedExecutor()
    executor.add_node(driver)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()

    def publish(positions: np.ndarray, quats: np.ndarray, stamps: np.ndarray) -> None:
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        pub.publish(to_path(positions, quats, stamps, frame_id='map'))

    results = []
    for k, (scenario, sig, delay) in enumerate(plan(args.stops)):
        result = stop_once(scenario, sig, args.folder / f'{k:03d}', publish, delay)
        results.append(result)
        print(f'{k + 1:3d}/{args.stops} {result.line()}', flush=True)
    executor.shutdown(timeout_sec=2.0)
    spinner.join(timeout=2.0)
    driver.destroy_node()
    rclpy.try_shutdown()
    slowest = max(results, key=lambda r: r.seconds)
    failed = [r for r in results if r.problems]
    print(f'\n{len(results)} stops, {len(failed)} with problems; slowest: {slowest.line()}')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
