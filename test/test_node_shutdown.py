"""Consecutive stops of the imagine_node process: idle, mid-tile with a slow sampler, during start-up, and two
Ctrl-C with save_on_shutdown. Each must end with status 0, no traceback, no rosout error, no abort, and (for the
double Ctrl-C) a complete PLY. The 2 s goal is the benchmark's (benchmarks/node/bench_stops.py, 50 stops); here a
hang guard keeps a loaded CI machine from failing the suite, and the slowest stop is reported.

Start-up stops include signals 0.05 and 0.15 s after the process started, while scripts/imagine_node (the launcher
`make setup` installs) holds the signals back during its imports; only the interpreter's own first ~30 ms are
out of reach (a signal there ends the process by its default action)."""
from __future__ import annotations

import importlib.util
import signal
import sys
from pathlib import Path

import pytest
import rclpy
from nav_msgs.msg import Path as PathMsg

from conftest import REPO, wait_for
from gdm_ros.ros.node import qos
from gdm_ros.ros.messages.poses import to_path

# the node process started and stopped fourteen times
pytestmark = [pytest.mark.slow, pytest.mark.multiprocess]

_HANG_GUARD_S = 6.0


def _bench_stops():
    spec = importlib.util.spec_from_file_location('bench_stops', REPO / 'benchmarks' / 'node' / 'bench_stops.py')
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules['bench_stops'] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def publish(ros_context, ros_executor):
    client = rclpy.create_node('stop_client', context=ros_context)
    pub = client.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
    ros_executor.add_node(client)

    def send(positions, quats, stamps) -> None:
        assert wait_for(lambda: pub.get_subscription_count() > 0, 20.0)
        pub.publish(to_path(positions, quats, stamps, frame_id='map'))

    return send


def test_fourteen_consecutive_stops_are_clean(publish, tmp_path, capsys):
    bench = _bench_stops()
    stops = [('idle', signal.SIGINT, 0.0), ('idle', signal.SIGTERM, 0.0), ('double', signal.SIGINT, 0.0),
             ('startup', signal.SIGINT, 0.05), ('startup', signal.SIGTERM, 0.15), ('startup', signal.SIGINT, 0.8),
             ('startup', signal.SIGTERM, 1.5), ('startup', signal.SIGINT, 2.5), ('startup', signal.SIGTERM, 3.5),
             ('mid_tile', signal.SIGINT, 0.0), ('mid_tile', signal.SIGTERM, 0.0), ('idle', signal.SIGTERM, 0.0),
             ('double', signal.SIGINT, 0.0), ('idle', signal.SIGINT, 0.0)]
    results = [bench.stop_once(scenario, sig, tmp_path / f'{k:02d}', publish, delay, limit=_HANG_GUARD_S)
               for k, (scenario, sig, delay) in enumerate(stops)]
    slowest = max(results, key=lambda r: r.seconds)
    with capsys.disabled():
        print(f'\n{len(results)} stops; slowest: {slowest.line()}')
    assert not [r.line() for r in results if r.problems]
    saved = list(Path(tmp_path).rglob('imagined_map_*.ply'))
    assert len(saved) == 2  # the two double Ctrl-C stops
