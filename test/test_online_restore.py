"""A restart from a map journal in the ROS-free core: OnlineSession.restore and TileScheduler.resume, on the
stage-1 baseline (no model). The journal file itself is test_map_journal's; the node process is test_node_journal's."""
from __future__ import annotations

import dataclasses

import numpy as np

from gdm_ros.config import GdmConfig
from gdm_ros.online.tile_records import RestoredTile, TileAnchor
from gdm_ros.online.scheduler import TileScheduler
from gdm_ros.online.session import OnlineSession

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000


def config() -> GdmConfig:
    base = GdmConfig()
    return base.replace(node=dataclasses.replace(base.node, map_frame='map', tile_length=20.0, lookahead=5.0))


def straight(n: int) -> tuple[np.ndarray, np.ndarray]:
    return T0 + DT * np.arange(n, dtype=np.int64), np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], 1)


def drive(session: OnlineSession, stamps, positions, finish: bool = False, first: int = 10) -> list:
    """Feed a growing full-history path (``first`` poses, then 10 more at a time) and imagine each due tile as it
    becomes due, as the node's worker keeps up; returns (job, result) of each tile."""
    done = []
    for end in [*range(first, len(stamps), 10), len(stamps)]:
        session.add_poses(stamps[:end], positions[:end], None, 'map', 'path')
        if finish and end == len(stamps):
            session.finish()
        while (job := session.next_job()) is not None:
            result = session.run(job, None)
            session.complete(job, result)
            session.published(job.span)
            done.append((job, result))
    return done


def as_restored(done) -> list[RestoredTile]:
    return [RestoredTile(job.stamp, r.points, r.confidence, r.keys) for job, r in done]


def test_a_restart_on_the_full_path_goes_on_after_the_restored_tiles_without_doubles_or_gaps():
    stamps, positions = straight(200)
    whole = drive(OnlineSession(config()), stamps, positions, finish=True)  # the drive without a crash
    first = drive(OnlineSession(config()), stamps[:100], positions[:100])  # killed at 99 m: tiles 0-3 made
    assert [j.span.index for j, _ in first] == [0, 1, 2, 3]

    session = OnlineSession(config())
    update = session.restore(as_restored(first), next_index=4)
    assert update.total == sum(len(r.points) for _, r in first) == session.map_points
    np.testing.assert_allclose(update.points, np.concatenate([r.points for _, r in first]), rtol=0, atol=1e-5)
    rest = drive(session, stamps, positions, finish=True, first=100)  # the full path again, then growing

    assert [(j.span.index, j.span.start) for j, _ in rest][:1] == [(4, 80.0)]  # no tile over the restored stretch
    assert min(j.stamp for j, _ in rest) > max(j.stamp for j, _ in first)
    keys = np.concatenate([r.keys for _, r in first + rest])
    assert len(np.unique(keys)) == len(keys)  # no cell twice
    np.testing.assert_array_equal(np.unique(keys), np.unique(np.concatenate([r.keys for _, r in whole])))


def anchored(session: OnlineSession, done) -> list[RestoredTile]:
    """The tiles as a journal of format 2 gives them back: with the anchors of their records."""
    records = {r.index: r for r in session.records()}
    return [RestoredTile(job.stamp, r.points, r.confidence, r.keys, TileAnchor.of(records[job.span.index]))
            for job, r in done]


def turned(positions: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return positions @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def test_restored_tiles_follow_a_loop_closure_once_the_track_holds_their_stamps_again():
    stamps, positions = straight(200)
    before = OnlineSession(config())
    first = drive(before, stamps[:100], positions[:100])  # killed at 99 m: tiles 0-3 made
    restored = anchored(before, first)
    assert all(t.anchor is not None and len(t.anchor.station_stamps) for t in restored)

    session = OnlineSession(config())
    session.restore(restored, next_index=len(first))
    drive(session, stamps[:150], positions[:150], first=100)  # the full history again, then on to 149 m
    # a loop closure shifts the whole drive by 1.1 m and turns it by 1 degree (every pose moves, by up to 3.7 m)
    shift = np.array([0.5, 1.0, 0.0])
    moved = turned(positions[:150], np.radians(1.0)) + shift
    session.add_poses(stamps[:150], moved, None, 'map', 'path')
    correction = session.follow_correction()
    assert correction is not None
    assert {m.record.index for m in correction.moved} >= {j.span.index for j, _ in first}
    points, _ = session.snapshot()
    want = np.concatenate([turned(r.points, np.radians(1.0)) + shift for _, r in first])
    np.testing.assert_allclose(points[:len(want)], want, rtol=0, atol=1e-4)  # the restored tiles, turned


def restarted(n: int, killed_at: int | None = None, step: float = 1.0):
    """A straight drive of ``n`` poses ``step`` apart whose node was killed after ``killed_at`` (default: all) and
    restarted on its journal (format 2: anchored tiles): the stamps, positions, tiles made and the new session."""
    stamps, positions = straight(n)
    positions = positions * step
    before = OnlineSession(config())
    first = drive(before, stamps[:killed_at], positions[:killed_at])
    session = OnlineSession(config())
    session.restore(anchored(before, first), next_index=len(first))
    return stamps, positions, first, session


def test_restored_tiles_follow_a_loop_closed_while_the_node_was_down():
    stamps, positions, first, session = restarted(100)
    shift = np.array([0.0, -2.0, 0.0])
    session.add_poses(stamps, positions + shift, None, 'map', 'path')  # the first path after the restart: corrected
    correction = session.follow_correction()  # no correction of this run's track: the restored tiles' own
    assert correction is not None and {m.record.index for m in correction.moved} == {j.span.index for j, _ in first}
    points, _ = session.snapshot()
    np.testing.assert_allclose(points, np.concatenate([r.points for _, r in first]) + shift, rtol=0, atol=1e-4)


def test_restored_tiles_without_their_stamps_in_the_track_stay_where_they_are():
    stamps, positions, first, session = restarted(100)
    later = stamps[-1] + DT * np.arange(1, 61, dtype=np.int64)  # odometry after the restart: new stamps only
    ahead = np.stack([100.0 + np.arange(60.0), np.zeros(60), np.zeros(60)], 1)
    drive(session, later, ahead)
    session.add_poses(later, ahead + [0.0, 1.0, 0.0], None, 'map', 'path')  # its own stretch corrected
    session.follow_correction()
    points, _ = session.snapshot()
    want = np.concatenate([r.points for _, r in first])
    np.testing.assert_allclose(points[:len(want)], want, rtol=0, atol=1e-5)
    assert session.records()[0].index == len(first)  # the restored tiles have no record yet


def test_a_track_after_the_restored_stamps_starts_at_its_own_start_and_skips_mapped_cells():
    stamps, positions = straight(100)
    first = drive(OnlineSession(config()), stamps, positions)
    session = OnlineSession(config())
    session.restore(as_restored(first), next_index=len(first))
    # Odometry after the restart: new stamps only, the robot drives back over the first 60 m and on.
    later = stamps[-1] + DT * np.arange(1, 121, dtype=np.int64)
    back = np.stack([np.arange(120.0) - 40.0, np.zeros(120), np.zeros(120)], 1)
    rest = drive(session, later, back, finish=True)
    assert rest[0][0].span.index == len(first) and rest[0][0].span.start == 0.0
    keys = np.concatenate([r.keys for _, r in first + rest])
    assert len(np.unique(keys)) == len(keys)


def test_a_replay_from_the_start_jumps_once_it_reaches_the_restored_stamp():
    stamps, positions = straight(200)
    first = drive(OnlineSession(config()), stamps[:100], positions[:100])
    session = OnlineSession(config())
    session.restore(as_restored(first), next_index=len(first))
    early = drive(session, stamps[:60], positions[:60])  # the replay has not reached the journal's end yet
    assert early and all(len(r.points) == 0 for _, r in early)  # what it claims is mapped already
    rest = drive(session, stamps, positions, finish=True, first=60)
    starts = [j.span.start for j, _ in rest]
    assert 80.0 in starts and 60.0 not in starts, starts  # once the replay reached it, 60-80 m was jumped over
    assert all(len(r.points) == 0 for j, r in early + rest if j.span.start < 80.0)


def test_scheduler_resume_rounds_to_the_restored_tile_end():
    scheduler = TileScheduler(20.0, 5.0, 4, 1.0)
    scheduler.resume(7)
    assert scheduler.next_index == 7 and scheduler.claimed_end == 0.0
    scheduler.resume(0, completed_at=85.4)  # the pose a lookahead past the end of the tile 60-80 m
    assert scheduler.next_index == 7 and scheduler.claimed_end == scheduler.published_end == 80.0
    span = scheduler.claim(130.0, 0.0)
    assert span is not None and (span.index, span.start) == (7, 80.0)


def test_save_map_streams_a_restored_map_tile_by_tile_into_the_same_bytes_as_one_write(tmp_path):
    from gdm_ros.io.ply import read_ply, write_ply

    stamps, positions = straight(100)
    first = drive(OnlineSession(config()), stamps, positions)
    session = OnlineSession(config())
    session.restore(iter(as_restored(first)), next_index=len(first))  # a generator: read once, a tile at a time
    path = session.save_map(tmp_path / 'maps')
    points, confidence = session.snapshot()
    write_ply(tmp_path / 'one_write.ply', points, {'confidence': confidence})
    assert len(first) > 1 and path.read_bytes() == (tmp_path / 'one_write.ply').read_bytes()
    back, fields = read_ply(path)
    np.testing.assert_allclose(back, np.concatenate([r.points for _, r in first]), rtol=0, atol=1e-5)
    np.testing.assert_allclose(fields['confidence'], np.concatenate([r.confidence for _, r in first]), rtol=2 ** -11,
                               atol=0)


def test_restored_tiles_on_the_same_track_again_are_not_republished_as_moved():
    """A journal's stations come back through nanosecond stamps, a few nanometres off the track: that is no
    correction (the 10 km soak republished all 166 restored tiles on the restart, as moved)."""
    stamps, positions, _, session = restarted(300, 150, step=0.7)  # the stations fall between poses: rounded stamps
    drive(session, stamps[:200], positions[:200], first=150)
    correction = session.follow_correction()
    assert session._store.waiting == 0  # every restored tile anchored, on the track it was made on
    assert correction is None or (not correction.moved and not correction.removed)
