"""Corrections of the track (loop closures) in the ROS-free core: the map follows, rigidly or imagined again."""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from gdm_ros.config import GdmConfig
from gdm_ros.voxels import cell_keys
from gdm_ros.online.corrections import rigid_fit
from gdm_ros.online.session import OnlineSession

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000


def config(**node) -> GdmConfig:
    base = GdmConfig()
    return base.replace(node=dataclasses.replace(base.node, **{'map_frame': 'map', 'max_tiles_per_run': 1, **node}))


def straight(n: int) -> tuple[np.ndarray, np.ndarray]:
    return T0 + DT * np.arange(n, dtype=np.int64), np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], 1)


def run_all(session: OnlineSession) -> list:
    jobs = []
    while (job := session.next_job()) is not None:
        session.complete(job, session.run(job, None))
        session.published(job.span)
        jobs.append(job)
    return jobs


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_rigid_fit_recovers_a_motion_of_straight_stations():
    old = np.stack([np.arange(20.0), np.zeros(20), np.zeros(20)], axis=1)  # on one line: the roll is open
    rot, shift = rotation_z(0.3), np.array([5.0, -2.0, 0.1])
    fit = rigid_fit(old, old @ rot.T + shift)
    np.testing.assert_allclose(fit.rotation, rot, atol=1e-9)
    np.testing.assert_allclose(fit.translation, shift, atol=1e-9)
    assert fit.residual < 1e-9
    bent = old.copy()
    bent[10:, 1] = (bent[10:, 0] - 10.0) * 0.5  # a kink: no rigid motion fits
    assert rigid_fit(old, bent).residual > 1.0


def test_a_rigid_correction_moves_every_tile_by_its_fit():
    warnings: list[str] = []
    session = OnlineSession(config(), warnings.append)
    stamps, positions = straight(101)
    session.add_poses(stamps, positions, None, 'map', 'path')
    jobs = run_all(session)
    assert len(jobs) == 3
    before = np.array(session.snapshot()[0])
    rot, shift = rotation_z(0.05), np.array([3.0, -1.0, 0.0])
    assert session.add_poses(stamps, positions @ rot.T + shift, None, 'map', 'path') > 0
    assert any('came back moved' in w for w in warnings)
    followed = session.follow_correction()
    assert followed is not None and session.follow_correction() is None  # once per correction
    assert len(followed.moved) == 3 and not followed.removed and followed.dropped_points == 0
    np.testing.assert_allclose(session.snapshot()[0], before @ rot.T + shift, atol=1e-6)
    assert [m.record.stamp for m in followed.moved] == [j.stamp for j in jobs]  # replacements keep their stamp
    assert followed.map.total == len(before) and followed.stamp == jobs[-1].stamp
    assert followed.describe().startswith('correction: 3 tile(s) moved, 0 to imagine again')
    # the map goes on from the corrected track: new tiles join the moved ones
    more, ahead = straight(161)
    session.add_poses(more, ahead @ rot.T + shift, None, 'map', 'path')
    assert len(run_all(session)) == 2 and session.nothing_left()


def test_a_correction_that_bends_a_tile_imagines_it_again_with_its_index_and_stamp():
    session = OnlineSession(config(correction_bend=0.5))
    stamps, positions = straight(101)
    session.add_poses(stamps, positions, None, 'map', 'path')
    jobs = run_all(session)
    bent = positions.copy()
    bent[40:, 1] = (bent[40:, 0] - 40.0) * 0.2  # a 11 degree turn in the middle of tile 1 (30-60 m)
    session.add_poses(stamps, bent, None, 'map', 'path')
    followed = session.follow_correction()
    assert [r.index for r in followed.removed] == [1]
    assert [m.record.index for m in followed.moved] == [2]  # tile 0 did not move, tile 2 moved rigidly
    redo = session.next_job()
    assert redo.replaces and redo.span.index == 1 and redo.stamp == jobs[1].stamp and redo.seed == jobs[1].seed
    session.complete(redo, session.run(redo, None))
    session.published(redo.span)
    assert session.nothing_left()
    points = session.snapshot()[0]
    assert np.isfinite(points).all()
    # the re-imagined tile lies on the bent road: its points near 55 m are ~3 m to the left
    near = points[np.abs(points[:, 0] - 55.0) < 0.5]
    assert abs(np.median(near[:, 1]) - 3.0) < 1.0


def test_cells_a_corrected_loop_maps_twice_stay_with_the_first_tile():
    session = OnlineSession(config())
    n = 121
    stamps = T0 + DT * np.arange(n, dtype=np.int64)
    there = np.stack([np.arange(60.0), np.zeros(60), np.zeros(60)], 1)
    back = np.stack([59.0 - np.arange(61.0), np.full(61, 40.0), np.zeros(61)], 1)  # comes back 40 m aside
    drift = np.concatenate([there, back])
    session.add_poses(stamps, drift, None, 'map', 'path')
    session.finish()
    run_all(session)
    made = len(session.snapshot()[0])
    closed = drift.copy()
    closed[60:, 1] = 0.0  # the loop closure: the way back was on the same road
    closed[60:, 2] = 0.0
    session.add_poses(stamps, closed, None, 'map', 'path')
    followed = session.follow_correction()
    assert followed is not None
    # the tiles of the way back were bent (a 40 m shift over a U-turn) or moved onto the road already mapped
    assert followed.dropped_points > 0 or followed.removed
    while (job := session.next_job()) is not None:
        session.complete(job, session.run(job, None))
        session.published(job.span)
    keys = session._store.keys
    assert len(keys) == len(np.unique(keys))
    assert len(session.snapshot()[0]) < made


@pytest.mark.parametrize('bad', ['nan', 'teleport'])
def test_an_implausible_correction_leaves_the_map_as_it_was(bad):
    warnings: list[str] = []
    session = OnlineSession(config(), warnings.append)
    stamps, positions = straight(101)
    session.add_poses(stamps, positions, None, 'map', 'path')
    run_all(session)
    before = np.array(session.snapshot()[0])
    moved = positions + (np.nan if bad == 'nan' else 1000.0)
    assert session.add_poses(stamps, moved, None, 'map', 'path') == 0
    assert session.follow_correction() is None
    np.testing.assert_array_equal(session.snapshot()[0], before)
    assert any(('non-finite' if bad == 'nan' else 'max_correction') in w for w in warnings)


def test_poses_are_taken_while_the_map_follows_a_correction():
    """A loop closure at 100 km took seconds to follow; poses arriving meanwhile must not wait for it.

    When they did (one lock for track and map), the executor stalled, queued path messages overflowed and the
    hole in the track read as a relocalisation. A second correction that arrives during the follow is followed
    next, onto the track as it is then.
    """
    session = OnlineSession(config())
    stamps, positions = straight(101)
    session.add_poses(stamps, positions, None, 'map', 'path')
    run_all(session)
    inside, release = threading.Event(), threading.Event()
    follow = session._store.follow

    def slow_follow(*args):  # the store is busy for as long as the test says
        inside.set()
        assert release.wait(10.0)
        return follow(*args)

    session._store.follow = slow_follow
    shift = np.array([2.0, 0.0, 0.0])
    session.add_poses(stamps, positions + shift, None, 'map', 'path')
    worker = threading.Thread(target=session.follow_correction)
    worker.start()
    try:
        assert inside.wait(10.0)
        more, ahead = straight(131)
        taker = threading.Thread(target=session.add_poses, args=(more[101:], ahead[101:] + shift, None, 'map', 'p'))
        taker.start()
        taker.join(5.0)
        assert not taker.is_alive(), 'add_poses waited for the map to follow'
        assert len(session.track) == 131
        session.add_poses(stamps, positions + 2 * shift, None, 'map', 'path')  # a second correction meanwhile
    finally:
        release.set()
        worker.join(10.0)
    session._store.follow = follow
    second = session.follow_correction()
    assert second is not None  # the track changed during the first follow: the map follows it again
    np.testing.assert_allclose(np.min(session.snapshot()[0][:, 0]), np.min(positions[:, 0]) + 4.0, atol=1.0)


def test_a_tile_that_loses_cells_to_a_moved_one_is_republished_though_it_did_not_move():
    """A correction that moves only the middle of the drive onto the road of a later tile: that tile stays where it
    is, but the cells the moved one now holds leave it, so it must go out again (else the wire keeps them twice)."""
    session = OnlineSession(config())
    stamps, positions = straight(121)
    session.add_poses(stamps, positions, None, 'map', 'path')
    session.finish()
    run_all(session)
    corrected = positions.copy()
    corrected[30:60, 0] += 20.0  # tile 1 (30-60 m) is moved 20 m on, over tile 2; tile 2's stations stay put
    session.add_poses(stamps, corrected, None, 'map', 'path')
    followed = session.follow_correction()
    assert followed is not None
    republished = {m.record.index for m in followed.moved}
    records = {r.index: r for r in session.records()}
    assert 2 in records and np.allclose(records[2].stations[:, 0], np.arange(60.0, 90.0), atol=1.0)  # not moved
    assert 1 in republished and 2 in republished  # tile 2 lost cells to tile 1, so it goes out again
    keys = np.concatenate([cell_keys(r.centroids, 1.0) for r in records.values()])
    assert len(np.unique(keys)) == len(keys)
