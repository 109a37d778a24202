"""Run one node as a process: start up, spin until SIGINT or SIGTERM, then shut down in order.

rclpy's own signal handlers shut the ROS context down the moment a signal arrives. Whatever the node then logs
while stopping ("stopped: ...", "map saved to ...") fails with "Failed to publish log message to rosout:
publisher's context is invalid", and a second Ctrl-C raises KeyboardInterrupt wherever the main thread is (for
instance half-way through writing a PLY file). Here a signal only *requests* the stop: the main thread runs the
node's own shutdown while ROS is still up, and shuts ROS down last; signals arriving meanwhile are absorbed.

Start-up (importing rclpy, scipy and torch, loading a checkpoint) takes seconds and makes nothing that a stop
could lose, so a signal during it ends the process at once, quietly, with status 0 (``os._exit``). It does not
raise KeyboardInterrupt: raised inside an import, C extensions turn it into other errors (numpy reports a failed
import of its C core) and the process died with a traceback. This module imports nothing heavy at the top: the
console scripts enter here (:func:`imagine_node`) and install the handlers before the node's module is imported,
and ``scripts/imagine_node`` (what ``make setup`` installs) holds both signals back from its first line until then.
"""
from __future__ import annotations

import importlib
import os
import signal
import sys
import threading
from types import FrameType
from typing import TYPE_CHECKING, Callable, NoReturn, TypeVar

if TYPE_CHECKING:
    from rclpy.node import Node

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
N = TypeVar('N', bound='Node')


class StopRequest:
    """SIGINT and SIGTERM handlers for the whole life of the process (installed on construction).

    Attributes:
        requested: set by the first signal.
    """

    def __init__(self) -> None:
        self.requested = threading.Event()
        self._starting = True
        for sig in _SIGNALS:
            signal.signal(sig, self._on_signal)
        # scripts/imagine_node blocks both signals before its imports; one that arrived meanwhile is delivered
        # to the handler now (a no-op when nothing blocked them).
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.requested.set()
        if self._starting:
            _exit_now(0)

    def started(self) -> None:
        """From now on a signal only sets :attr:`requested` (the node is up and can stop in order)."""
        self._starting = False


def spin_until_stopped(node: Node, stop: StopRequest, on_stop: Callable[[], None]) -> None:
    """Spin ``node`` in a single-threaded executor until ``stop`` is requested, then shut everything down.

    ``on_stop()`` runs in the main thread while the executor still spins and the context is valid, so it may log,
    publish and answer services. Then the executor, the node and rclpy are shut down, in that order. A callback
    that raises ends the spinning too (its traceback is printed by rclpy).

    Single-threaded because rclpy's executors rebuild their wait set in Python on every wake-up, holding the GIL
    that imagine_node's model thread needs between two torch calls, and the multi-threaded one adds a thread pool,
    its futures and more wake-ups to that: on a 41 s drive with a 25 Hz path (stage-1 baseline, so the executor is
    most of the work) the node's process used 8.4 s of CPU instead of 11.3 s (benchmarks/node/RESULTS.md). Every
    callback of the node is short; a ``~/save_map`` of a long map holds the inputs back while it writes.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    stop.started()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, name='executor', daemon=True)
    spinner.start()
    try:
        while spinner.is_alive() and not stop.requested.wait(0.1):
            pass
        on_stop()
    finally:
        executor.shutdown(timeout_sec=1.0)
        spinner.join(timeout=1.0)
        node.destroy_node()
        rclpy.try_shutdown()


def run_node(name: str, make: Callable[[], N], on_stop: Callable[[N], None], args: list[str] | None = None,
             stop: StopRequest | None = None) -> int:
    """The ``main`` of a node's process: start up, spin until SIGINT or SIGTERM, shut down in order.

    Args:
        name: the executable's name, for the error line.
        make: builds the node (after ``rclpy.init``).
        on_stop: the node's own shutdown, run with ROS still up (see :func:`spin_until_stopped`).
        args: command line (``--ros-args ...``); None: ``sys.argv``.
        stop: the signal handlers, when the caller installed them already.

    Returns:
        The exit status: 0 after a signal (one during start-up ends the process at once, also with 0), 1 when the
        start-up failed (one line on stderr says why).
    """
    stop = stop or StopRequest()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from gdm_ros.errors import ConfigError, GdmError
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rclpy raises its C-level RCLError for malformed --ros-args
        print(f'error: {name}: cannot initialise ROS: {str(exc).splitlines()[0]}', file=sys.stderr)
        return 1
    try:
        node = make()
    except (GdmError, OSError) as exc:
        # OSError: a file the start-up reads or writes that no check turned into a GdmError; still one line
        reason = f'parameter {exc.key!r}: {exc.reason}' if isinstance(exc, ConfigError) else str(exc)
        print(f'error: {name}: {reason}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    spin_until_stopped(node, stop, lambda: on_stop(node))
    return 0


def _console(module: str) -> NoReturn:
    """Install the signal handlers, import ``module`` (seconds), run its ``main`` and end the process.

    The process ends with ``os._exit``, without the interpreter's teardown: tearing torch down takes 1.3-1.9 s on
    these machines (measured: ``python -c 'import torch'`` exits 1.3 s after its last statement), which alone
    would break the 2 s stop, and a worker thread still inside torch then aborts the process. By then the node
    is shut down, its files are written and closed, and ROS is shut down; only the output streams need a flush.
    """
    stop = StopRequest()  # delivers a signal that scripts/imagine_node held back during its imports
    status = int(importlib.import_module(module).main(None, stop))
    for sig in _SIGNALS:  # nothing is left to stop: later signals must not kill a process that is ending well
        signal.signal(sig, signal.SIG_IGN)
    _exit_now(status)


def _exit_now(status: int) -> NoReturn:
    """End the process with ``status`` after flushing the output streams, without the interpreter's teardown."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def imagine_node() -> NoReturn:
    """Console script ``imagine_node`` (see :func:`gdm_ros.ros.node.imagine_node.main`)."""
    _console('gdm_ros.ros.node.imagine_node')
