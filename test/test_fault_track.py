"""Track faults in the ROS-free core: teleports after a pause, relocalisation, clock resets, corrections."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import PathError
from gdm_ros.online.scheduler import TileScheduler
from gdm_ros.online.track import PathTrack, TrackLimits

SEC = 1_000_000_000
T0 = 1_700_000_000 * SEC


def drive(n: int, start=(0.0, 0.0), t0: int = T0, step: float = 1.0, dt: int = SEC // 10):
    stamps = t0 + dt * np.arange(n, dtype=np.int64)
    positions = np.stack([start[0] + step * np.arange(n), np.full(n, start[1]), np.zeros(n)], axis=1)
    return stamps, positions


def test_a_teleport_after_a_long_pause_is_a_jump_not_a_phantom_road():
    track = PathTrack(limits=TrackLimits(max_jump=20.0, max_speed=40.0, max_gap=5.0))
    stamps, positions = drive(50)
    track.add(stamps, positions)
    # 1 km away 26 s later: max_speed * dt would allow 1040 m; the cap at max_gap allows 220 m
    u = track.add([stamps[-1] + 26 * SEC], [[1049.0, 0.0, 0.0]])
    assert u.added == 0 and u.rejected == 1 and 'max_gap 5 s' in u.reasons[0]
    # driving on after a 3 s pause is still accepted (dropped messages)
    u = track.add([stamps[-1] + 3 * SEC], [[49.0 + 100.0, 0.0, 0.0]])
    assert u.added == 1 and track.segments == 1


def test_a_relocalised_place_becomes_a_new_segment_after_reanchor_distance():
    track = PathTrack(limits=TrackLimits(reanchor_distance=30.0, segment_align=30.0))
    stamps, positions = drive(50)
    track.add(stamps, positions)
    old = track.positions.copy()
    later, there = drive(60, start=(5000.0, 200.0), t0=int(stamps[-1]) + SEC // 10)
    events = []
    for k in range(0, 60, 10):
        u = track.add(later[k:k + 10], there[k:k + 10])
        if not events and not u.breaks:  # before the new place is trusted: rejected, with the reason
            assert u.added == 0 and u.rejected == 10 and u.reasons[0].startswith('jump')
        events += u.events
    assert len(events) == 1 and events[0].startswith('relocalised: the pose jumped') and 'segment 2' in events[0]
    assert track.segments == 2 and len(track) == 110
    np.testing.assert_array_equal(track.positions[:50], old)  # the old segment stays
    lo, hi = track.segment_bounds(track.length)
    assert lo == 60.0 and hi == pytest.approx(119.0)  # 49 m rounded up to the 30 m grid, then 59 m driven
    window = track.window(lo - 10.0, lo + 20.0)  # never reaches back into the old segment
    assert (window[:, 0] >= 5000.0).all()
    assert track.pose_at(int(later[30]))[0][0] == pytest.approx(5030.0)


def test_an_outlier_jump_followed_by_good_poses_never_reanchors():
    track = PathTrack(limits=TrackLimits(reanchor_distance=5.0))
    stamps, positions = drive(100)
    for k in range(0, 100, 2):
        track.add(stamps[k:k + 1], positions[k:k + 1])
        track.add(stamps[k + 1:k + 2], positions[k + 1:k + 2] + [0.0, 500.0, 0.0])  # every other pose is garbage
    assert track.segments == 1 and len(track) == 50


def test_a_clock_reset_starts_a_new_segment_with_one_event():
    track = PathTrack(limits=TrackLimits(reanchor_distance=20.0))
    stamps, positions = drive(50)
    track.add(stamps, positions)
    reset, onward = drive(40, start=(50.0, 0.0), t0=SEC)  # the clock starts again at 1 s, the car drives on
    events, rejected = [], 0
    for k in range(40):
        u = track.add(reset[k:k + 1], onward[k:k + 1])
        events += u.events
        rejected += u.rejected
    assert len(events) == 1 and events[0].startswith('clock reset: stamps went back by')
    assert rejected == 20 and track.segments == 2 and len(track) == 90
    assert track.last_stamp == reset[-1]
    # poses re-sent from before the reset are still duplicates of the old segment, not another reset
    u = track.add(stamps[-5:], positions[-5:])
    assert u.duplicates == 5 and u.rejected == 0
    assert track.s_at(int(reset[-1])) == pytest.approx(track.length)


def test_a_looped_bag_repeats_known_stamps_and_changes_nothing():
    track = PathTrack(20.0)
    stamps, positions = drive(50)
    track.add(stamps, positions)
    for k in range(0, 50, 10):
        u = track.add(stamps[k:k + 10], positions[k:k + 10])
        assert u.duplicates == 10 and u.added == u.rejected == 0
    assert len(track) == 50


def test_a_correction_moves_the_known_poses_and_keeps_arc_length():
    track = PathTrack(limits=TrackLimits(correction_tolerance=0.05))
    stamps, positions = drive(50)
    track.add(stamps, positions)
    s_before = track.s.copy()
    moved = positions + np.array([0.0, 2.0, 0.0]) * (np.arange(50) / 49.0)[:, None]  # a drift removed
    u = track.add(stamps, moved)
    assert u.corrected == 48 and u.duplicates == 2 and u.first_corrected == 2 and track.revision == 1  # 4 cm: noise
    np.testing.assert_allclose(track.positions[2:], moved[2:])
    np.testing.assert_array_equal(track.s, s_before)
    tiny = moved + 1e-4  # float noise of a re-sent path is not a correction
    assert track.add(stamps, tiny).duplicates == 50 and track.revision == 1
    assert not track.moved(stamps, tiny, np.tile([0.0, 0, 0, 1], (50, 1)))
    assert track.moved(stamps[:3], moved[:3] + 1.0, np.tile([0.0, 0, 0, 1], (3, 1)))


@pytest.mark.parametrize('kind', ['NaN', 'teleport of the history'])
def test_implausible_corrections_are_rejected_with_the_reason(kind):
    track = PathTrack(limits=TrackLimits(max_correction=100.0))
    stamps, positions = drive(50)
    track.add(stamps, positions)
    before = track.positions.copy()
    bad = positions.copy()
    if kind == 'NaN':
        bad[10:20, 1] = np.nan
        expect = 'non-finite pose: a correction of pose 10'
    else:
        bad += [1000.0, 0.0, 0.0]
        expect = 'correction: 50 pose(s) would move by up to 1000.0 m, more than max_correction 100 m'
    u = track.add(stamps, bad)
    assert u.rejected >= 10 and u.reasons[0].startswith(expect) and u.corrected == 0
    if kind == 'NaN':
        assert u.duplicates == 40
    np.testing.assert_array_equal(track.positions, before)


def test_limits_are_checked_for_finiteness():
    with pytest.raises(PathError, match='max_gap'):
        TrackLimits(max_gap=float('nan'))
    with pytest.raises(PathError, match='reanchor_distance'):
        TrackLimits(reanchor_distance=0.0)


def test_the_scheduler_releases_the_old_segment_and_never_claims_across_a_break():
    sched = TileScheduler(tile_length=30.0, lookahead=10.0, max_tiles_per_run=4, spacing=1.0)
    first = sched.claim(100.0, 0.0)
    assert first.end == 90.0  # 3 tiles due at 100 m with 10 m lookahead
    sched.published(first)
    assert sched.claim(100.0, 0.0) is None
    sched.new_segment(old_end=100.4, new_start=120.0)
    rest = sched.claim(130.0, 1.0)
    assert (rest.start, rest.end) == (90.0, 100.0)  # the rest, without lookahead, up to the break
    sched.published(rest)
    assert sched.claim(159.0, 2.0) is None  # the new segment starts at 120: 30 m + 10 m lookahead needed
    tile = sched.claim(160.0, 3.0)
    assert (tile.start, tile.end) == (120.0, 150.0)
    sched.published(tile)
    assert sched.nothing_left()



def test_a_100000_pose_path_is_merged_in_one_step_and_claimed_in_bounded_spans():
    """One 100,000-pose (50 km) history at once (the node's path callback hands it over whole): one vectorised
    merge, then re-sent as full history it is all duplicates; the worker claims max_tiles_per_run tiles at a time."""
    import dataclasses

    from gdm_ros.config import GdmConfig
    from gdm_ros.online.session import OnlineSession

    base = GdmConfig()
    session = OnlineSession(base.replace(node=dataclasses.replace(base.node, map_frame='map', max_tiles_per_run=2)))
    n = 100_000
    stamps = T0 + SEC // 20 * np.arange(n, dtype=np.int64)
    positions = np.stack([0.5 * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)
    assert session.add_poses(stamps, positions, None, 'map', 'path') == n
    assert session.add_poses(stamps, positions, None, 'map', 'path') == 0  # all duplicates, nothing moved
    job = session.next_job()
    assert (job.span.start, job.span.end) == (0.0, 60.0) and len(job.positions) < 200


def test_history_the_track_never_took_is_ignored_when_a_closure_resends_it():
    """The 10 km soak: a closure re-sent the poses lost in the gaps before it; they went back in time for
    97 m and the clock-reset rule made a phantom segment of them."""
    track = PathTrack(limits=TrackLimits(reanchor_distance=30.0))
    stamps, positions = drive(120)
    track.add(stamps[:40], positions[:40])
    track.add(stamps[80:], positions[80:])  # 40 poses lost on the way (dropped messages): driving, not a jump
    assert track.segments == 1 and len(track) == 80
    u = track.add(stamps, positions + [0.0, 1.0, 0.0])  # the closure: the whole history, moved by 1 m
    assert u.corrected == 80 and u.added == 0 and not u.breaks and track.segments == 1
    assert u.rejected == 40 and any(r.startswith('stale history') for r in u.reasons)
