"""``replay``: play a rosbag2 bag into ROS 2 with its original timing (``ros2 bag play`` is not on PyPI).

The stored CDR bytes are published as they are (``Publisher.publish`` takes serialized bytes), so nothing is
decoded and any message type whose Python package is installed can be replayed. Each topic is published with the
QoS recorded in the bag (``offered_qos_profiles``), adapted like rosbag2 does when several publishers were
recorded; a topic without recorded QoS gets reliable, volatile, keep-last 10.

:class:`Replayer` owns a thread that sleeps until each message is due and publishes it; it never spins a node, so
tests and the demo add the node to their own executor. :func:`main` creates the node and the executor.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos

from gdm_ros.cli.common import console_main
from gdm_ros.errors import BagError
from gdm_ros.ros.bags import bagio

FALLBACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)


def message_class(msgtype: str) -> type:
    """The Python message class of a ROS type name such as ``nav_msgs/msg/Path``.

    Raises:
        BagError: malformed name, or the message package is not installed.
    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagError(f'malformed message type name {msgtype!r} (expected package/msg/Name)')
    package, kind, name = parts
    try:
        module = importlib.import_module(f'{package}.{kind}')
        return getattr(module, name)
    except (ImportError, AttributeError):
        wheel = 'ros-jazzy-' + package.replace('_', '-')
        raise BagError(f'cannot replay {msgtype}: its Python package {package} is not installed '
                       f'(pip install {wheel})') from None


def _duration(t) -> Duration:
    # rosbag2 writes "infinite" as (2^63-1) ns split into sec/nsec; (0, 0) means "unset" in both.
    ns = int(t.sec) * 1_000_000_000 + int(t.nsec)
    return Duration(nanoseconds=min(ns, 2 ** 63 - 1))


def qos_from_bag(profiles: Sequence[Qos]) -> QoSProfile:
    """One publisher QoS from the profiles recorded for a topic.

    One profile is used as recorded. Several (the topic had several publishers) are merged as rosbag2's player
    does: reliable only if all were reliable, transient-local only if all were, the largest depth. Unknown or
    empty input gives :data:`FALLBACK_QOS`.
    """
    known = [q for q in profiles
             if q.reliability.name != 'UNKNOWN' and q.durability.name != 'UNKNOWN' and q.history.name != 'UNKNOWN']
    if not known:
        return FALLBACK_QOS
    if len(known) == 1:
        q = known[0]
        return QoSProfile(
            history=HistoryPolicy[q.history.name], depth=max(1, int(q.depth)),
            reliability=ReliabilityPolicy[q.reliability.name], durability=DurabilityPolicy[q.durability.name],
            deadline=_duration(q.deadline), lifespan=_duration(q.lifespan),
            liveliness=LivelinessPolicy[q.liveliness.name] if q.liveliness.name != 'UNKNOWN'
            else LivelinessPolicy.SYSTEM_DEFAULT,
            liveliness_lease_duration=_duration(q.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))
    reliable = all(q.reliability.name == 'RELIABLE' for q in known)
    latched = all(q.durability.name == 'TRANSIENT_LOCAL' for q in known)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, max(int(q.depth) for q in known)),
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class ReplayOptions:
    """How to play a bag.

    Attributes:
        rate: playback speed factor (2 plays twice as fast).
        loop: start again at the end, until stopped.
        start_offset: seconds into the bag to start at.
        topics: topics to play (None: all).
        delay: seconds to wait after :meth:`Replayer.start` before the first message (lets subscribers match).
    """

    rate: float = 1.0
    loop: bool = False
    start_offset: float = 0.0
    topics: tuple[str, ...] | None = None
    delay: float = 0.0


class Replayer:
    """Publishes a bag's messages on a node's publishers from a background thread, at the bag's timing.

    The node is not spun here: add it to an executor (the replayer only needs publishers, which work from any
    thread). Typical use::

        replayer = Replayer(node, 'bags/demo', ReplayOptions(rate=2.0))
        replayer.start()
        replayer.wait(timeout=30)
        replayer.stop()

    Attributes:
        info: the bag's :class:`~gdm_ros.ros.bags.bagio.BagInfo`.
        published: number of messages published so far.
        loops: number of complete passes through the bag.
        error: the error that ended playback early, or None.

    Raises:
        BagError: unreadable bag, unknown topic, bad option, or a message package that is not installed.
    """

    def __init__(self, node: Node, bag: str | Path, options: ReplayOptions = ReplayOptions()):
        if not options.rate > 0:
            raise BagError(f'replay rate must be > 0, got {options.rate}')
        if options.start_offset < 0 or options.delay < 0:
            raise BagError('replay start offset and delay must be >= 0 seconds')
        self.bag = Path(bag)
        self.options = options
        self.info = bagio.bag_info(self.bag)
        names = list(self.info.topics) if options.topics is None else list(dict.fromkeys(options.topics))
        if missing := [t for t in names if t not in self.info.topics]:
            raise BagError(f'{self.bag}: no topic {", ".join(missing)} (it has {", ".join(self.info.topics)})')
        if sum(self.info.topics[t].message_count for t in names) == 0:
            raise BagError(f'{self.bag}: nothing to replay (no messages on {", ".join(names) or "any topic"})')
        self.topics = tuple(names)
        classes = {t: message_class(self.info.topics[t].msgtype) for t in names}
        self._publishers = {t: node.create_publisher(classes[t], t, qos_from_bag(self.info.topics[t].qos))
                            for t in names}
        self._node = node
        self._begin_ns = self.info.start_ns + int(round(options.start_offset * 1e9))
        if self.info.message_count and self._begin_ns > self.info.end_ns:
            raise BagError(f'{self.bag}: start offset {options.start_offset} s is past the bag\'s end '
                           f'({self.info.duration_s:.3f} s)')
        self.published = 0
        self.loops = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def done(self) -> bool:
        """True once playback has ended (bag finished, stopped, or failed)."""
        return self._done.is_set()

    def start(self) -> None:
        """Start playing in a background thread (once).

        Raises:
            BagError: already started.
        """
        if self._thread is not None:
            raise BagError('replayer already started')
        self._thread = threading.Thread(target=self._run, name=f'replay:{self.bag.name}', daemon=True)
        self._thread.start()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until playback ends or ``timeout`` seconds pass; True when it ended."""
        return self._done.wait(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop playing and join the thread (bounded wait)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def destroy(self) -> None:
        """Stop and destroy the publishers this replayer created on its node."""
        self.stop()
        for pub in self._publishers.values():
            self._node.destroy_publisher(pub)
        self._publishers.clear()

    def _run(self) -> None:
        try:
            if self._stop.wait(self.options.delay):
                return
            rate = self.options.rate
            start_ns = self._begin_ns if self.options.start_offset > 0 else None
            span_s = max(0, self.info.end_ns - self._begin_ns) * 1e-9 / rate
            wall0 = time.monotonic()
            while not self._stop.is_set():
                sent = 0
                for msg in bagio.iter_messages(self.bag, self.topics, start_ns=start_ns):
                    due = wall0 + (msg.stamp_ns - self._begin_ns) * 1e-9 / rate
                    if self._stop.wait(max(0.0, due - time.monotonic())):
                        return
                    self._publishers[msg.topic].publish(msg.data)
                    self.published += 1
                    sent += 1
                self.loops += 1
                if not self.options.loop or sent == 0:  # an empty pass would make --loop spin forever
                    return
                wall0 += span_s
        except Exception as exc:  # noqa: BLE001 - reported through .error; the thread must not die silently
            self.error = exc
        finally:
            self._done.set()


def build_parser() -> argparse.ArgumentParser:
    """The ``replay`` argument parser (ROS arguments are removed before parsing)."""
    p = argparse.ArgumentParser(prog='replay', description='Play a rosbag2 bag (mcap or sqlite3) into ROS 2 with '
                                'its recorded timing and QoS, publishing the stored messages unchanged.')
    p.add_argument('bag', type=Path, help='bag folder (with metadata.yaml)')
    p.add_argument('-r', '--rate', type=float, default=1.0, help='playback speed factor (default 1)')
    p.add_argument('-l', '--loop', action='store_true', help='play again and again until Ctrl-C')
    p.add_argument('--start-offset', type=float, default=0.0, help='seconds into the bag to start at')
    p.add_argument('--topics', nargs='+', default=None, help='topics to play (default: all)')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds to wait before the first message, for subscribers to match (default 0.5)')
    return p


@console_main('replay')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``replay``; returns the exit status (2 on a user error, 0 after Ctrl-C)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else ['replay', *argv])
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    options = ReplayOptions(rate=args.rate, loop=args.loop, start_offset=args.start_offset,
                            topics=tuple(args.topics) if args.topics else None, delay=args.delay)
    context = rclpy.Context()
    rclpy.init(args=argv, context=context)
    node = executor = replayer = None
    try:
        node = Node('replay', context=context)
        replayer = Replayer(node, args.bag, options)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        info = replayer.info
        print(f'replaying {args.bag}: {info.message_count} messages, {info.duration_s:.1f} s, '
              f'topics {", ".join(replayer.topics)} at x{args.rate:g}', file=sys.stderr)
        offset = info.custom.get(f'{bagio.CUSTOM_PREFIX}ground_offset')
        if offset is not None:
            # The node cannot read the bag's metadata; say which parameter value matches these poses.
            print(f'the pose frame is {offset} m above the road: run imagine_node with -p ground_offset:={offset}',
                  file=sys.stderr)
        replayer.start()
        while context.ok() and not replayer.done:
            executor.spin_once(timeout_sec=0.1)
        if replayer.error is not None:
            raise replayer.error
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if replayer is not None:
            replayer.stop()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
