"""TileWorker without ROS: the thread imagines due tiles, follows corrections, survives failures and stops."""
from __future__ import annotations

import dataclasses
import logging
import threading

import numpy as np

from conftest import wait_for
from gdm_ros.config import GdmConfig
from gdm_ros.online.jobs import Correction, TileJob
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.worker import TileWorker

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000


class Sink:
    """What a node does with the worker's results, without ROS: keep them and mark the tiles published."""

    def __init__(self, session: OnlineSession) -> None:
        self.session = session
        self.tiles: list[TileJob] = []
        self.corrections: list[Correction] = []
        self.lock = threading.Lock()

    def tile(self, job: TileJob, result, record) -> None:
        with self.lock:
            self.tiles.append(job)
        self.session.published(job.span)

    def correction(self, correction: Correction) -> None:
        with self.lock:
            self.corrections.append(correction)


def straight(n: int) -> tuple[np.ndarray, np.ndarray]:
    return T0 + DT * np.arange(n, dtype=np.int64), np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], 1)


def start(**node) -> tuple[OnlineSession, Sink, TileWorker]:
    base = GdmConfig()
    session = OnlineSession(base.replace(node=dataclasses.replace(base.node, map_frame='map', **node)))
    sink = Sink(session)
    worker = TileWorker(session, None, sink.tile, sink.correction, logging.getLogger('test_online_worker'))
    worker.start()
    return session, sink, worker


def test_the_worker_imagines_due_tiles_and_follows_a_correction():
    session, sink, worker = start(max_tiles_per_run=1)
    try:
        stamps, positions = straight(101)
        session.add_poses(stamps, positions, None, 'map', 'path')
        worker.wake()
        assert wait_for(lambda: len(sink.tiles) == 3, 10.0)
        session.add_poses(stamps, positions + [0.0, 2.0, 0.0], None, 'map', 'path')  # the whole past moved
        worker.wake()
        assert wait_for(lambda: len(sink.corrections) == 1, 10.0)
        moved = sink.corrections[0]
        assert [m.record.stamp for m in moved.moved] == [j.stamp for j in sink.tiles] and not moved.removed
        assert np.allclose(np.median(session.snapshot()[0][:, 1]), 2.0, atol=0.5)
    finally:
        assert worker.stop(2.0)


def test_a_failing_tile_is_counted_retried_and_the_worker_goes_on(caplog):
    session, sink, worker = start(max_tiles_per_run=1)
    real_run, calls = session.run, []

    def run_fails_once(job, model, should_stop=None):
        calls.append(job.span.index)
        if len(calls) == 1:
            raise ValueError('negative dimensions are not allowed (injected)')
        return real_run(job, model, should_stop)

    session.run = run_fails_once
    try:
        stamps, positions = straight(101)
        with caplog.at_level(logging.ERROR, logger='test_online_worker'):
            session.add_poses(stamps, positions, None, 'map', 'path')
            worker.wake()
            assert wait_for(lambda: len(sink.tiles) == 3, 10.0)
        assert session.failures[0] == 1 and 'tile 0 (0-30 m) failed (ValueError' in caplog.text
        assert sorted(j.span.index for j in sink.tiles) == [0, 1, 2] and worker.is_alive()  # tile 0 retried
    finally:
        assert worker.stop(2.0) and not worker.is_alive()
