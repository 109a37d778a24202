"""Arc-length resampling of paths: stations, tangents, normals, stops and bad input."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import PathError
from gdm_ros.stage1.paths import arc_length, check_positions, resample_path


def _line(n=101, step=1.0, heading=0.0):
    s = np.arange(n) * step
    return np.stack([s * np.cos(heading), s * np.sin(heading), np.zeros(n)], axis=1)


def test_stations_every_spacing_with_left_normals():
    path = resample_path(_line(51, step=0.37), spacing=1.0)
    assert np.allclose(np.diff(path.s), 1.0)
    assert path.s[0] == 0.0 and path.length == pytest.approx(18.0)
    assert np.allclose(path.tangents, [1, 0, 0])
    assert np.allclose(path.normals, [0, 1, 0])  # left of +x travel is +y


def test_s_offset_keeps_global_stations():
    path = resample_path(_line(20) + [5, 0, 0], spacing=1.0, s_offset=100.4)
    assert path.s[0] == pytest.approx(101.0)
    assert np.allclose(path.s % 1.0, 0.0)
    assert path.points[0, 0] == pytest.approx(5.6)


def test_curve_normals_point_to_the_inside_of_a_left_turn():
    th = np.linspace(0, np.pi, 400)
    pos = np.stack([30 * np.sin(th), 30 - 30 * np.cos(th), np.zeros_like(th)], axis=1)  # left turn about (0, 30)
    path = resample_path(pos)
    to_centre = np.array([0.0, 30.0]) - path.points[:, :2]
    assert (np.einsum('ij,ij->i', to_centre, path.normals[:, :2]) > 0).all()
    assert np.allclose(np.linalg.norm(path.normals, axis=1), 1.0)
    assert np.allclose(path.normals[:, 2], 0.0) and np.allclose(path.tangents[:, 2], 0.0)


def test_stop_with_jitter_adds_no_length_and_keeps_normals():
    rng = np.random.default_rng(0)
    stop = np.array([50.0, 0.0, 0.0]) + rng.normal(0, 0.01, (300, 3))  # a stopped car, odometry jitters 1 cm
    pos = np.concatenate([_line(51), stop, _line(51) + [50, 0, 0]])
    path = resample_path(pos)
    assert path.length == pytest.approx(100.0, abs=1.0)
    assert np.allclose(path.normals[:, :2], [0, 1], atol=0.05)


def test_exact_repeats_are_dropped_and_slopes_use_3d_arc_length():
    pos = _line(11)
    pos[:, 2] = pos[:, 0]  # 45 degree ramp
    pos = np.repeat(pos, 3, axis=0)
    path = resample_path(pos)
    assert path.length == pytest.approx(10 * np.sqrt(2), abs=1.0)
    assert np.allclose(path.points[:, 2], path.points[:, 0])
    assert arc_length(pos)[-1] == pytest.approx(10 * np.sqrt(2))


def test_slice_keeps_global_arc_length():
    path = resample_path(_line(30))
    part = path.slice(5, 10)
    assert len(part) == 5 and np.array_equal(part.s, path.s[5:10])


@pytest.mark.parametrize('bad, match', [
    (np.zeros((5, 2)), 'shape'),
    (np.zeros((1, 3)), 'at least 2'),
    (np.array([[0, 0, 0], [np.nan, 1, 0], [2, 0, 0.0]]), 'pose 1'),
])
def test_bad_positions_raise_path_error(bad, match):
    with pytest.raises(PathError, match=match):
        check_positions(bad)


def test_too_short_or_vertical_paths_raise():
    with pytest.raises(PathError, match='less than one spacing'):
        resample_path(np.array([[0, 0, 0], [0.2, 0, 0.0]]))
    with pytest.raises(PathError, match='horizontal'):
        resample_path(np.array([[0, 0, 0], [0, 0, 5.0]]))
