"""numpy <-> nav_msgs/Path and nav_msgs/Odometry round trips."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import PathError
from gdm_ros.ros.messages.poses import from_odometry, from_path, to_odometry, to_path
from gdm_ros.online.transforms import heading_quaternions


def test_path_roundtrip():
    rng = np.random.default_rng(0)
    positions = rng.normal(0, 100, (50, 3))
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    stamps = 1_700_000_000_000_000_000 + np.arange(50, dtype=np.int64) * 50_000_001
    msg = to_path(positions, q, stamps, frame_id='odom')
    assert msg.header.frame_id == 'odom' and msg.poses[3].header.frame_id == 'odom'
    series = from_path(msg)
    np.testing.assert_array_equal(series.positions, positions)
    np.testing.assert_array_equal(series.quaternions, q)
    np.testing.assert_array_equal(series.stamps, stamps)
    assert series.header_stamp == stamps[-1] and series.frame_id == 'odom' and len(series) == 50


def test_path_defaults_and_empty():
    msg = to_path(np.zeros((2, 3)))
    s = from_path(msg)
    np.testing.assert_array_equal(s.quaternions, [[0, 0, 0, 1]] * 2)
    assert s.stamps.dtype == np.int64 and (s.stamps == 0).all()
    empty = from_path(to_path(np.empty((0, 3)), header_stamp=7))
    assert len(empty) == 0 and empty.positions.shape == (0, 3) and empty.header_stamp == 7


def test_non_finite_values_pass_through_unvalidated():
    s = from_path(to_path(np.array([[np.nan, np.inf, 0.0]])))
    assert np.isnan(s.positions[0, 0]) and np.isinf(s.positions[0, 1])


def test_odometry_roundtrip():
    q = heading_quaternions(np.array([[0, 0, 0], [1, 1, 0.0]]))[0]
    msg = to_odometry([1.5, -2.0, 0.25], q, stamp=12_345_678_901, frame_id='odom', child_frame_id='base')
    s = from_odometry(msg)
    np.testing.assert_array_equal(s.positions, [[1.5, -2.0, 0.25]])
    np.testing.assert_allclose(s.quaternions[0], [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)])
    assert s.stamps.tolist() == [12_345_678_901] and s.frame_id == 'odom' and msg.child_frame_id == 'base'


@pytest.mark.parametrize('args', [
    (np.zeros((3, 2)),), (np.zeros((3, 3)), np.zeros((2, 4))), (np.zeros((3, 3)), None, np.zeros(2)),
])
def test_shape_errors(args):
    with pytest.raises(PathError):
        to_path(*args)


def test_tail_of_a_series():
    stamps = np.arange(1, 11, dtype=np.int64) * 100
    msg = to_path(np.arange(30.0).reshape(10, 3), stamps=stamps)
    tail = from_path(msg).tail(700)
    assert tail.stamps.tolist() == [700, 800, 900, 1000]
    np.testing.assert_array_equal(tail.positions, msg_positions(msg)[6:])
    assert from_path(msg).tail(5000).stamps.tolist() == [1000]
    assert from_path(msg).tail(0).stamps.tolist() == stamps.tolist()


def msg_positions(msg):
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses])
