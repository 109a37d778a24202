"""PathTrack: merging full-history and sliding-window pose streams, rejections, interpolation, windows."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gdm_ros.config import NodeConfig
from gdm_ros.errors import PathError
from gdm_ros.online.track import PathTrack, TrackLimits

SEC = 1_000_000_000


def straight(n: int, step: float = 1.0, t0: int = 0, dt: int = SEC // 10):
    stamps = t0 + dt * np.arange(n, dtype=np.int64)
    positions = np.stack([step * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)
    return stamps, positions


def test_the_limits_are_the_node_parameters_of_the_same_names():
    node = NodeConfig()
    shared = [f.name for f in dataclasses.fields(TrackLimits) if f.name != 'segment_align']
    assert {name: getattr(TrackLimits(), name) for name in shared} == {name: getattr(node, name) for name in shared}
    assert (PathTrack().max_jump, PathTrack().max_speed) == (node.max_jump, node.max_speed)
    changed = dataclasses.replace(node, **{name: 2 * getattr(node, name) for name in shared}, tile_length=25.0)
    assert TrackLimits.from_node_config(changed) == TrackLimits(**{name: 2 * getattr(node, name) for name in shared},
                                                                segment_align=25.0)


def test_full_history_and_sliding_window_give_the_same_track():
    stamps, positions = straight(100)
    full, window = PathTrack(5.0), PathTrack(5.0)
    for end in range(5, 101, 5):
        u = full.add(stamps[:end], positions[:end])
        assert u.rejected == 0 and u.added == 5 and u.duplicates == end - 5
        u = window.add(stamps[max(0, end - 12):end], positions[max(0, end - 12):end])
        assert u.rejected == 0 and u.added == 5
    np.testing.assert_array_equal(full.stamps, window.stamps)
    np.testing.assert_array_equal(full.positions, window.positions)
    assert full.length == pytest.approx(99.0)
    np.testing.assert_allclose(full.s, np.arange(100.0))


def test_odometry_one_pose_at_a_time():
    stamps, positions = straight(20)
    track = PathTrack(5.0)
    for t, p in zip(stamps, positions):
        assert track.add([t], p[None]).added == 1
    assert len(track) == 20 and track.length == pytest.approx(19.0)


def test_rejections_name_their_reason_and_leave_the_track_unchanged():
    stamps, positions = straight(10)
    track = PathTrack(20.0)
    track.add(stamps, positions)
    before = track.positions.copy()
    u = track.add([stamps[-1] + 1], [[np.nan, 0, 0]])
    assert u.rejected == 1 and u.reasons[0].startswith('non-finite pose')
    u = track.add([stamps[-1] + 1], [[10, 0, 0]], [[0, 0, np.inf, 1]])
    assert u.rejected == 1 and 'non-finite' in u.reasons[0]
    u = track.add([stamps[3] + 5], [[9.5, 0, 0]])
    assert u.rejected == 1 and u.reasons[0].startswith('stamp goes back in time')
    u = track.add([stamps[-1] + SEC], [[1009.0, 0, 0]])
    assert u.rejected == 1 and u.reasons[0].startswith('jump') and '1000.0 m' in u.reasons[0]
    u = track.add(stamps[-3:], positions[-3:])
    assert u.duplicates == 3 and u.rejected == 0 and u.added == 0
    np.testing.assert_array_equal(track.positions, before)
    assert len(track) == 10


def test_mixed_message_keeps_the_good_poses():
    track = PathTrack(20.0)
    stamps = np.array([1, 2, 2, 5, 4, 6, 7], dtype=np.int64) * SEC
    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0], [1.5, 0, 0], [np.nan, 0, 0], [3, 0, 0.0]])
    u = track.add(stamps, positions)
    assert (u.added, u.duplicates, u.rejected) == (4, 1, 2)
    assert len(u.reasons) == 2
    np.testing.assert_array_equal(track.stamps, np.array([1, 2, 5, 7]) * SEC)


def test_empty_and_bad_shapes():
    track = PathTrack(1.0)
    assert track.add(np.empty(0), np.empty((0, 3))).added == 0
    assert track.length == 0.0 and track.pose_at(0) is None and track.window(0, 10).shape == (0, 3)
    with pytest.raises(PathError):
        track.add([1, 2], np.zeros((3, 3)))
    with pytest.raises(PathError):
        PathTrack(0.0)


def test_zero_quaternion_becomes_identity_and_views_are_read_only():
    track = PathTrack(1.0)
    track.add([1], [[0, 0, 0]], [[0, 0, 0, 0]])
    np.testing.assert_array_equal(track.quaternions[0], [0, 0, 0, 1])
    with pytest.raises(ValueError):
        track.positions[0, 0] = 5.0


def test_pose_interpolation_linear_and_slerp():
    track = PathTrack(100.0)
    yaw = np.array([0.0, np.pi / 2])
    q = np.stack([np.zeros(2), np.zeros(2), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    track.add([0, 2 * SEC], [[0, 0, 0], [10, 4, 2]], q)
    position, quaternion = track.pose_at(SEC // 2)
    np.testing.assert_allclose(position, [2.5, 1.0, 0.5])
    np.testing.assert_allclose(quaternion, [0, 0, np.sin(np.pi / 16), np.cos(np.pi / 16)], atol=1e-12)
    np.testing.assert_allclose(track.pose_at(2 * SEC)[0], [10, 4, 2])
    assert track.pose_at(-1) is None and track.pose_at(2 * SEC + 1) is None
    assert track.s_at(SEC) == pytest.approx(track.length / 2)


def test_window_has_exact_ends():
    stamps, positions = straight(11, step=3.0)
    track = PathTrack(5.0)
    track.add(stamps, positions)
    w = track.window(4.0, 10.0)
    np.testing.assert_allclose(w[:, 0], [4.0, 6.0, 9.0, 10.0])
    w = track.window(-5.0, 100.0)
    assert w[0, 0] == 0.0 and w[-1, 0] == 30.0


def test_growth_beyond_initial_capacity():
    stamps, positions = straight(2000, step=0.5)
    track = PathTrack(1.0)
    for a in range(0, 2000, 300):
        track.add(stamps[a:a + 300], positions[a:a + 300])
    assert len(track) == 2000 and track.length == pytest.approx(999.5)


def test_a_gap_in_the_input_is_driving_not_a_jump():
    """Dropped messages: the next pose is 30 m ahead after 3 s (10 m/s); it and the poses after it are accepted."""
    track = PathTrack(20.0, max_speed=40.0)
    t0 = 1_000_000_000
    dt = 100_000_000  # 10 Hz
    first = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], axis=1)
    track.add(t0 + dt * np.arange(10), first, np.tile([0.0, 0, 0, 1], (10, 1)))
    later = first + [39.0, 0, 0]  # 30 m past the last pose, 3 s later
    update = track.add(t0 + dt * (np.arange(10) + 39), later, np.tile([0.0, 0, 0, 1], (10, 1)))
    assert update.added == 10 and update.rejected == 0
    # A relocalisation jump of 1 km within one 20 Hz period is still rejected.
    jump = track.add(np.array([t0 + dt * 49 + 50_000_000]), later[-1:] + [1000.0, 0, 0], np.array([[0.0, 0, 0, 1]]))
    assert jump.rejected == 1 and jump.reasons[0].startswith('jump')
