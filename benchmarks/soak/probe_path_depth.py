#!/usr/bin/env python3
"""Probe (not a test): does a full-history nav_msgs/Path survive among 20 Hz sliding windows, per queue depth?

Why it exists: the 100 km soak of session 9 lost 5 of 33 full histories (a loop closure's path, 1.7-2.8 MB)
while the windows went on. This probe isolates the wire from the node: a publisher process sends 100-pose windows
at ``--rate`` Hz and, every ``--every`` seconds, a ``--history``-pose path (both reliable, keep-last, volatile);
a subscriber in this process takes them raw, as imagine_node does, and stalls its callback ``--stall`` seconds
every ``--stall-every`` messages, as the node's executor stalls while it publishes a whole map. Per pair of
(publisher depth, subscriber depth) it prints how many histories and windows arrived::

    .venv/bin/python benchmarks/soak/probe_path_depth.py            # depths 10/10, 100/10, 10/100, 100/100

A keep-last queue drops the oldest sample when a new one comes and it is full, and both sides have one: the
subscriber's, which holds what its stalled callback has not taken (20 Hz x 0.7 s = 14 windows, more than a depth of
10), and the publisher's, which holds a reliable sample until every reader has it (a 2.8 MB history goes out in
fragments behind a stalled reader while the windows come). So a history survives only where both keep enough.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

HISTORY_BYTES = 100_000  # a 100-pose window serializes to 5.7 kB, a 50 k-pose history to 2.8 MB


def _qos(depth: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _path(n: int, first_stamp: int):
    import numpy as np

    from gdm_ros.ros.messages.poses import to_path

    stamps = first_stamp + 50_000_000 * np.arange(n, dtype=np.int64)
    positions = np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], axis=1)
    return to_path(positions, None, stamps, 'map')


def publish(args: argparse.Namespace) -> int:
    """The publisher process: wait for the subscriber, then windows and histories on schedule."""
    import rclpy
    from nav_msgs.msg import Path

    rclpy.init()
    node = rclpy.create_node('probe_path_publisher')
    pub = node.create_publisher(Path, 'path', _qos(args.pub_depth))
    window, history = _path(100, 10**18), _path(args.history, 10**18)  # built once: the probe is the wire's
    while pub.get_subscription_count() == 0:
        time.sleep(0.05)
    time.sleep(1.0)
    t0, sent = time.monotonic(), 0
    for k in range(int(args.histories * args.every * args.rate)):
        time.sleep(max(0.0, t0 + k / args.rate - time.monotonic()))
        pub.publish(window)
        if k % int(args.every * args.rate) == int(args.rate):
            pub.publish(history)
            sent += 1
    time.sleep(args.linger)  # reliable samples still in flight are delivered before the writer goes
    print(f'sent {sent} histories', flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def probe(pub_depth: int, sub_depth: int, args: argparse.Namespace) -> tuple[int, int]:
    """One pair of depths: (histories received, windows received)."""
    import rclpy
    from nav_msgs.msg import Path
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('probe_path_subscriber', context=context)
    got = {'history': 0, 'window': 0, 'all': 0}

    def on_path(raw: bytes) -> None:
        got['history' if len(raw) > HISTORY_BYTES else 'window'] += 1
        got['all'] += 1
        if got['all'] % args.stall_every == 0:
            time.sleep(args.stall)

    node.create_subscription(Path, 'path', on_path, _qos(sub_depth), raw=True)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinning = threading.Thread(target=executor.spin, daemon=True)
    spinning.start()
    cmd = [sys.executable, __file__, '--publisher', '--pub-depth', str(pub_depth), '--history', str(args.history),
           '--histories', str(args.histories), '--every', str(args.every), '--rate', str(args.rate)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    time.sleep(2.0)
    executor.shutdown()
    spinning.join(5.0)  # a spinning thread left at interpreter exit aborts the process
    node.destroy_node()
    rclpy.shutdown(context=context)
    return got['history'], got['window']


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--publisher', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--pub-depth', type=int, default=10, help=argparse.SUPPRESS)
    parser.add_argument('--depths', default='10/10,100/10,10/100,100/100', help='publisher/subscriber pairs')
    parser.add_argument('--history', type=int, default=50_000, help='poses in a full history')
    parser.add_argument('--histories', type=int, default=10, help='full histories sent per pair')
    parser.add_argument('--every', type=float, default=2.0, help='seconds between two histories')
    parser.add_argument('--rate', type=float, default=20.0, help='windows per second')
    parser.add_argument('--stall', type=float, default=0.7, help='seconds the callback stalls')
    parser.add_argument('--stall-every', type=int, default=25, help='messages between two stalls')
    parser.add_argument('--linger', type=float, default=3.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    # the publisher inherits it; apart from the tests' and the other benchmarks' domains
    os.environ.setdefault('ROS_DOMAIN_ID', str(harness.domain_for(os.getpid(), harness.PROBE_DOMAINS)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if args.publisher:
        return publish(args)
    windows = int(args.histories * args.every * args.rate)
    print(f'{args.histories} histories of {args.history} poses among {windows} windows of 100 at {args.rate:g} Hz; '
          f'the subscriber stalls {args.stall:g} s every {args.stall_every} messages')
    print('| publisher depth | subscriber depth | histories received | windows received |\n|---|---|---|---|')
    for pair in args.depths.split(','):
        pub_depth, sub_depth = (int(v) for v in pair.split('/'))
        histories, got_windows = probe(pub_depth, sub_depth, args)
        print(f'| {pub_depth} | {sub_depth} | {histories} of {args.histories} | {got_windows} of {windows} |',
              flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
