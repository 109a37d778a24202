"""A tile whose generation fails is retried, so no stretch of the path stays unimagined; a stretch that fails every
attempt is reported (issue 27, item 5). ROS-free core, on the stage-1 baseline."""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from conftest import ManualClock, wait_for
from gdm_ros.config import GdmConfig
from gdm_ros.online.session import RETRY_DELAYS, OnlineSession
from gdm_ros.online.worker import TileWorker

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000


Clock = ManualClock


def config(**node) -> GdmConfig:
    base = GdmConfig()
    return base.replace(node=dataclasses.replace(base.node, **{'map_frame': 'map', 'max_tiles_per_run': 1, **node}))


def straight(n: int) -> tuple[np.ndarray, np.ndarray]:
    return T0 + DT * np.arange(n, dtype=np.int64), np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], 1)


def imagine_all(session: OnlineSession, fail: set[int] | None = None, log: list[str] | None = None) -> list:
    """What the worker does, in this thread: the tiles whose index is in ``fail`` raise (each attempt)."""
    done = []
    while (job := session.next_job()) is not None:
        try:
            if job.span.index in (fail or set()):
                raise RuntimeError('CUDA error: out of memory (injected)')
            result = session.run(job, None)
        except Exception as exc:
            (log if log is not None else []).append(session.failed(job, exc))
            continue
        session.complete(job, result)
        session.published(job.span)
        done.append(job)
    return done


def covered(session: OnlineSession) -> np.ndarray:
    """Metres along the (straight) path that hold map points."""
    points, _ = session.snapshot()
    return np.unique(np.floor(points[:, 0]).astype(int))


def test_a_tile_that_fails_once_is_retried_with_its_index_and_stamp_and_leaves_no_gap():
    clock = Clock()
    session = OnlineSession(config(), clock=clock)
    stamps, positions = straight(101)
    session.add_poses(stamps, positions, None, 'map', 'path')
    first = session.next_job()
    assert first is not None and first.span.index == 0
    line = session.failed(first, RuntimeError('CUDA error: out of memory (injected)'))
    assert line.startswith('tile 0 (0-30 m) failed (RuntimeError: CUDA error') and 'retrying in 0.5 s' in line
    assert 'attempt 2 of 4' in line
    later = imagine_all(session)  # the retry is not due yet: the worker goes on with the next tiles
    assert [j.span.index for j in later] == [1, 2] and not session.nothing_left()
    clock.now += RETRY_DELAYS[0]
    again = imagine_all(session)
    assert [j.span.index for j in again] == [0] and again[0].stamp == first.stamp and not again[0].replaces
    assert (again[0].span.start, again[0].span.end) == (0.0, 30.0)
    assert session.nothing_left() and session.unfilled == []
    assert set(range(0, 89)) <= set(covered(session).tolist())  # 0-90 m imagined: no gap where tile 0 failed
    status = session.finish()
    assert status.failed == 1 and 'could not fill' not in status.describe()


def test_a_stretch_that_fails_every_attempt_is_reported_and_a_parameter_change_fills_it():
    clock = Clock()
    session = OnlineSession(config(), clock=clock)
    stamps, positions = straight(101)
    session.add_poses(stamps, positions, None, 'map', 'path')
    log: list[str] = []
    for delay in (*RETRY_DELAYS, 0.0):
        imagine_all(session, fail={1}, log=log)
        clock.now += delay
    assert len(log) == len(RETRY_DELAYS) + 1 and all(line.startswith('tile 1 (30-60 m) failed') for line in log)
    assert 'given up: 30-60 m of the path stay unimagined' in log[-1], log[-1]
    assert session.unfilled == [(30.0, 60.0)] and session.nothing_left()
    answer = session.finish().describe()
    assert 'the map could not fill 30-60 m' in answer, answer
    assert not set(range(31, 59)) & set(covered(session).tolist())
    session.set_config(session.config)  # e.g. `ros2 param set ... steps 10` after a bad value
    assert [j.span.index for j in imagine_all(session)] == [1, 3]  # first the stretch given up (3: finish's rest)
    assert session.unfilled == [] and 'could not fill' not in session.finish().describe()
    assert set(range(0, 89)) <= set(covered(session).tolist())


def test_the_worker_retries_a_tile_whose_model_fails_once(caplog):
    session = OnlineSession(config())
    calls: list[int] = []
    real_run = session.run

    def run_fails_once(job, model, should_stop=None):
        calls.append(job.span.index)
        if len(calls) == 1:
            raise RuntimeError('CUDA error: an illegal memory access was encountered (injected)')
        return real_run(job, model, should_stop)

    session.run = run_fails_once  # type: ignore[method-assign]
    tiles = []

    def on_tile(job, result, record):
        tiles.append(job)
        session.published(job.span)

    worker = TileWorker(session, None, on_tile, lambda c: None, logging.getLogger('test_tile_retry'))
    worker.start()
    try:
        stamps, positions = straight(101)
        with caplog.at_level(logging.ERROR, logger='test_tile_retry'):
            session.add_poses(stamps, positions, None, 'map', 'path')
            worker.wake()
            assert wait_for(lambda: len(tiles) == 3, 10.0)
        assert sorted(j.span.index for j in tiles) == [0, 1, 2] and calls.count(0) == 2
        assert 'tile 0 (0-30 m) failed (RuntimeError' in caplog.text and 'retrying in 0.5 s' in caplog.text
        assert session.failures[0] == 1 and session.unfilled == []
        assert set(range(0, 89)) <= set(covered(session).tolist())
    finally:
        assert worker.stop(2.0)


def test_the_scheduler_claims_a_failed_span_again_at_its_retry_time_before_new_tiles():
    from gdm_ros.online.scheduler import TileScheduler

    scheduler = TileScheduler(20.0, 5.0, 1, 1.0)
    span = scheduler.claim(100.0, now=0.0)
    assert span is not None and (span.index, span.start) == (0, 0.0)
    scheduler.retry(span, not_before=1.0)
    assert scheduler.retrying == 1 and not scheduler.nothing_left()
    following = scheduler.claim(100.0, now=0.5)  # not yet: a new tile
    assert following is not None and following.index == 1
    scheduler.published(following)
    again = scheduler.claim(100.0, now=1.0)
    assert again == span and scheduler.retrying == 0  # its index, span and first due time
    scheduler.published(again)
    scheduler.finish(40.0)
    assert scheduler.nothing_left()
