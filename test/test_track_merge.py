"""The track's vectorised merge (issue 27, item 4): a huge or overlapping path merges in bounded time and gives the
track the one-pose-at-a-time rules give; a re-sent history older than the track (a restart) is prepended."""
from __future__ import annotations

import time

import numpy as np
import pytest

from gdm_ros.online.track import PathTrack, TrackLimits

SEC = 1_000_000_000
T0 = 1_700_000_000 * SEC


class PerPose(PathTrack):
    """The reference: every pose the fast path refuses goes through ``_add_one``, one at a time."""

    def _fast_append(self, stamps, positions, quaternions, update) -> bool:
        return False

    def _add_new(self, stamps, positions, quaternions, update) -> None:
        for i in range(len(stamps)):
            self._add_one(int(stamps[i]), positions[i], quaternions[i], update)


def drive(n: int, step: float = 0.5, dt: int = SEC // 10) -> tuple[np.ndarray, np.ndarray]:
    return T0 + dt * np.arange(n, dtype=np.int64), np.stack([step * np.arange(n), np.zeros(n), np.zeros(n)], 1)


def messy(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A drive with NaNs, single-pose jumps, stamps going back, relocalised runs and clock resets."""
    stamps, positions = drive(n)
    quaternions = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    for _ in range(n // 20):
        i, kind = int(rng.integers(n)), int(rng.integers(5))
        if kind == 0:
            positions[i, 0] = np.nan
        elif kind == 1:
            positions[i] += [0.0, 50.0, 0.0]
        elif kind == 2:
            stamps[i] -= 5 * SEC
        elif kind == 3:
            positions[i:i + 30] += [0.0, 200.0, 0.0]
        else:
            stamps[i:] -= 30 * SEC
    return stamps, positions, quaternions


def assert_same(a: PathTrack, b: PathTrack) -> None:
    assert len(a) == len(b) and a._segments == b._segments
    np.testing.assert_array_equal(a.stamps, b.stamps)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_allclose(a.s, b.s, rtol=0, atol=1e-9)


@pytest.mark.parametrize('seed', range(12))
def test_the_vectorised_merge_gives_the_track_of_the_per_pose_rules(seed):
    rng = np.random.default_rng(seed)
    stamps, positions, quaternions = messy(600, rng)
    limits = TrackLimits(reanchor_distance=5.0)
    fast, slow = PathTrack(limits=limits), PerPose(limits=limits)
    previous = 0
    for cut in [*sorted(rng.integers(1, 600, 6).tolist()), 600]:
        lo = max(0, previous - int(rng.integers(0, 50)))  # messages overlap (the previous newest and more)
        a = fast.add(stamps[lo:cut], positions[lo:cut], quaternions[lo:cut])
        b = slow.add(stamps[lo:cut], positions[lo:cut], quaternions[lo:cut])
        assert (a.added, a.duplicates, a.corrected, a.rejected, a.breaks) == \
            (b.added, b.duplicates, b.corrected, b.rejected, b.breaks), (seed, a, b)
        assert [r.split(':')[0] for r in a.reasons] == [r.split(':')[0] for r in b.reasons]
        assert_same(fast, slow)
        previous = cut


def test_an_overlapping_200k_pose_path_merges_in_well_under_a_second():
    """The node hands the track the previous message's newest pose again with the new ones: a duplicate first
    pose (the one-at-a-time loop took 8 s for this)."""
    n = 200_000
    stamps, positions = drive(n, dt=SEC // 20)
    track = PathTrack()
    track.add(stamps[:1000], positions[:1000])
    t0 = time.perf_counter()
    update = track.add(stamps[999:], positions[999:])
    seconds = time.perf_counter() - t0
    assert update.added == n - 1000 and update.duplicates == 1 and not update.rejected
    assert len(track) == n and track.length == pytest.approx(0.5 * (n - 1))
    t0 = time.perf_counter()
    again = track.add(stamps, positions + [0.0, 0.5, 0.0])  # a loop closure re-sends all of it, moved
    closure = time.perf_counter() - t0
    assert again.corrected == n and len(track) == n
    print(f'200k-pose overlapping merge {seconds * 1e3:.0f} ms, 200k-pose correction {closure * 1e3:.0f} ms')
    assert seconds < 0.5 and closure < 0.5, (seconds, closure)


def test_a_long_message_with_faults_spread_over_it_stays_fast_and_exact():
    """Breaks cost per-pose work only where they are: 200k poses with 200 faults."""
    n = 200_000
    stamps, positions = drive(n, dt=SEC // 20)
    quaternions = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    positions[1000::1000, 0] = np.nan  # 199 non-finite poses
    positions[500::1000] += [0.0, 40.0, 0.0]  # 200 jumps
    track = PathTrack()
    track.add(stamps[:10], positions[:10])
    t0 = time.perf_counter()
    update = track.add(stamps[9:], positions[9:], quaternions[9:])
    seconds = time.perf_counter() - t0
    assert update.rejected == 399 and len(track) == n - 399
    assert seconds < 0.5, seconds
    small = PerPose()
    small.add(stamps[:10], positions[:10])
    small.add(stamps[9:5000], positions[9:5000], quaternions[9:5000])
    np.testing.assert_array_equal(small.stamps, track.stamps[:len(small)])


def test_a_history_older_than_the_track_is_prepended_where_it_leads_to_it():
    """After a restart the track starts at the first new pose; a re-sent full history brings the past back."""
    stamps, positions = drive(300)
    track = PathTrack()
    track.add(stamps[200:210], positions[200:210])  # odometry-like: the new poses first
    track.add(stamps[205:260], positions[205:260])
    update = track.add(stamps[:260], positions[:260])  # the full history
    assert update.prepended == 200 and update.added == 200 and not update.rejected
    assert len(track) == 260 and track.segments == 1
    np.testing.assert_array_equal(track.stamps, stamps[:260])
    np.testing.assert_allclose(track.s, 0.5 * np.arange(260) - 100.0, atol=1e-9)  # the arc lengths held stay
    assert track.s_at(int(stamps[50])) == pytest.approx(-75.0)


def test_an_older_history_that_does_not_lead_to_the_track_is_stale():
    stamps, positions = drive(300)
    track = PathTrack()
    track.add(stamps[200:260], positions[200:260])
    far = positions[:260] + np.where(np.arange(260)[:, None] < 150, [0.0, 300.0, 0.0], 0.0)  # a jump at 150
    update = track.add(stamps[:260], far)
    assert update.prepended == 50 and update.rejected == 150
    assert any(r.startswith('stale history') for r in update.reasons)
    assert int(track.stamps[0]) == int(stamps[150])


def test_after_a_restart_a_re_sent_history_anchors_the_restored_tiles():
    """Odometry first after the restart, then a loop closure re-sends the whole history: the restored tiles find
    their stations on the track again (issue 27, item 8: they stayed unanchored)."""
    from test_online_restore import DT, drive as feed, restarted

    stamps, positions, first, session = restarted(100)
    later = stamps[-1] + DT * np.arange(1, 61, dtype=np.int64)
    ahead = np.stack([100.0 + np.arange(60.0), np.zeros(60), np.zeros(60)], 1)
    feed(session, later, ahead)
    assert session._store.waiting == len(first)
    everything = np.concatenate([stamps, later]), np.concatenate([positions, ahead])
    session.add_poses(*everything, None, 'map', 'path')
    session.follow_correction()
    assert session._store.waiting == 0 and int(session.track.stamps[0]) == int(stamps[0])
