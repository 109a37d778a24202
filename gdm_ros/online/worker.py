"""The thread that owns the model: it wakes on new data, follows corrections and imagines the due tiles.

:class:`TileWorker` runs one :class:`~gdm_ros.online.session.OnlineSession` the way imagine_node does, without
ROS: the node (or a test, or a benchmark) wakes it when the track grew (:meth:`TileWorker.wake`) and receives
each finished tile and each correction through callbacks, called in the worker thread, where it packs and hands
them over for publishing; the tile counts as published once the caller says so
(:meth:`~gdm_ros.online.session.OnlineSession.published`). Whenever nothing is due (after the last due tile, and
at each half-second poll) it calls ``on_idle``: where the node sends a whole map it held back.

Faults: any exception in a tile costs that attempt (logged with the tile and the exception type, counted in the
session, which claims the tile again a little later and gives its stretch up, reported, only after its last retry:
:meth:`~gdm_ros.online.session.OnlineSession.failed`), and any exception between tiles costs that round; neither
ends the thread. Stopping: ``stop`` is asked
between two sampler steps, so a stop never waits for a whole tile (the tile in progress is abandoned).
"""
from __future__ import annotations

import threading
from typing import Any, Callable, Protocol

from gdm_ros.errors import Cancelled
from gdm_ros.pipeline.results import ImaginedMap
from gdm_ros.online.jobs import Correction, TileJob
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.startup import warm_up
from gdm_ros.online.tile_records import TileRecord


class Log(Protocol):
    """Where the worker's lines go (an rclpy logger, or ``logging.Logger``)."""

    def info(self, message: str) -> Any: ...

    def warning(self, message: str) -> Any: ...

    def error(self, message: str) -> Any: ...


#: ``on_tile(job, result, record)``: a finished tile is in the map (the worker thread calls it).
OnTile = Callable[[TileJob, ImaginedMap, TileRecord], None]
#: ``on_correction(correction)``: the map followed a correction of the track (the worker thread calls it).
OnCorrection = Callable[[Correction], None]


def imagine_due(session: OnlineSession, model: Any, on_revisit: OnCorrection | None = None,
                revisits: bool = True) -> int:
    """Imagine every due tile in the calling thread, as the worker does between two messages (for a benchmark or
    a test that replays a drive without threads); returns how many. ``revisits=False`` lets no earlier tile give
    way (the node before :meth:`~OnlineSession.give_way`, for comparison).

    Raises:
        GdmError: a tile cannot be imagined (the worker would skip it; a replay wants to know).
    """
    count = 0
    while (job := session.next_job()) is not None:
        job, revisit = session.give_way(job) if revisits else (job, None)
        if revisit is not None and on_revisit is not None:
            on_revisit(revisit)
        session.complete(job, session.run(job, model))
        session.published(job.span)
        count += 1
    return count


class TileWorker:
    """Imagines the due tiles of ``session`` in its own thread (see the module docstring).

    Args:
        session: the drive.
        model: the denoiser, or None for the stage-1 baseline; read per tile (the attribute may be replaced).
        on_tile: receives each finished tile.
        on_correction: receives each correction the map followed.
        log: receives the warm-up line and the failures.
        on_idle: called whenever nothing is due (in the worker thread).
    """

    def __init__(self, session: OnlineSession, model: Any, on_tile: OnTile, on_correction: OnCorrection,
                 log: Log, on_idle: Callable[[], None] | None = None) -> None:
        self.session = session
        self.model = model
        self._on_tile, self._on_correction, self._log = on_tile, on_correction, log
        self._on_idle = on_idle or (lambda: None)
        self._wake, self._stop = threading.Event(), threading.Event()
        self._thread = threading.Thread(target=self._work, name='imagine_worker', daemon=True)

    def start(self) -> None:
        self._thread.start()

    def wake(self) -> None:
        """New data (poses, a finish): look for due tiles now rather than at the next half-second poll."""
        self._wake.set()

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout: float) -> bool:
        """Stop (between two sampler steps), close the session to new tiles and join; True when ended in time."""
        self._stop.set()
        self._wake.set()
        self.session.close()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _work(self) -> None:
        stopping = self._stop.is_set  # asked between sampler steps: a stop never waits for a whole tile
        try:
            if self.model is not None:
                seconds = warm_up(self.session.config, self.model, stopping)
                self._log.info(f'model warmed up in {seconds:.1f} s')
        except Exception as exc:  # the first tile will tell whether the model really cannot run
            if not isinstance(exc, Cancelled):
                self._log.warning(f'model warm-up failed: {type(exc).__name__}: {exc}')
        while not stopping():
            self._wake.wait(timeout=0.5)
            self._wake.clear()
            try:
                self._imagine_due_tiles(stopping)
                if not stopping():
                    self._on_idle()
            except Cancelled:
                return
            except Exception as exc:  # a bug between tiles must not end the worker either
                self._log.error(self.session.failed(None, exc))

    def _imagine_due_tiles(self, stopping: Callable[[], bool]) -> None:
        self._follow_correction()
        while not stopping() and (job := self.session.next_job()) is not None:
            try:
                job, revisit = self.session.give_way(job)
                if revisit is not None:
                    self._on_correction(revisit)
                result = self.session.run(job, self.model, stopping)
                record = self.session.complete(job, result)
                if record is not None:
                    self._on_tile(job, result, record)
            except Cancelled:
                raise
            except Exception as exc:  # any failure costs an attempt of the tile, never the worker thread
                self._log.error(self.session.failed(job, exc))
            self._follow_correction()

    def _follow_correction(self) -> None:
        correction = self.session.follow_correction()
        if correction is not None:
            self._on_correction(correction)
