"""Shared test scaffolding.

ROS isolation (see ROS_NOTES): every pytest process gets its own ROS_DOMAIN_ID and localhost-only discovery, set
before anything imports rclpy, and every ROS test gets a private ``rclpy.Context``. rclpy is imported lazily inside
the fixtures so that unit tests of the core never load it.
"""
from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest

#: DDS domains of test processes; the benchmarks use others (benchmarks/harness.py BENCH_DOMAINS)
TEST_DOMAINS = range(1, 150)
os.environ.setdefault('ROS_DOMAIN_ID', str(TEST_DOMAINS[os.getpid() % len(TEST_DOMAINS)]))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('RMW_IMPLEMENTATION', None)

# A run started in the background by a non-interactive shell (`make test &`) inherits SIGINT ignored, and so would
# every process a test starts: the tests that stop a child with SIGINT (as Ctrl-C does) need it delivered there.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

REPO = Path(__file__).resolve().parents[1]
SHARED_REAL = REPO.parent / 'shared' / 'data' / 'real'


@pytest.fixture
def one_thread():
    """One torch thread: bitwise determinism needs a fixed summation order (with 2 threads MKL may regroup sums
    on a busy machine), and spinning OpenMP threads make tiny training steps 10x slower on a shared machine."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def real_data() -> Path:
    """The real trajectories in ../shared/data/real (skips the test when absent)."""
    if not SHARED_REAL.is_dir():
        pytest.skip('../shared/data/real is absent')
    return SHARED_REAL


@pytest.fixture
def ros_context():
    """A private, initialised rclpy Context, shut down after the test."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


@pytest.fixture
def ros_executor(ros_context):
    """A SingleThreadedExecutor on the private context, spun in a background thread, as the node spins in use
    (gdm_ros/ros/node/spin.py).

    Why not the multi-threaded one: with these rclpy wheels it handed a message published in the same process to
    its subscription 0.1-3 s late, for two plain nodes as for the node, while the single-threaded executor took
    under a millisecond; tests that wait 5 s for a message then failed on a busy machine.

    Yields the executor; add nodes with ``executor.add_node``. Spinning stops and the executor shuts down at
    the end of the test (bounded wait).
    """
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ros_context)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and ros_context.ok():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield executor
    finally:
        stop.set()
        thread.join(timeout=5.0)
        for node in list(executor.get_nodes()):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown(timeout_sec=2.0)


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` seconds pass; returns its last value."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


class ManualClock:
    """A monotonic clock the test moves by hand (``clock.now = 5.0``), for the session's retry and map timers."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now
