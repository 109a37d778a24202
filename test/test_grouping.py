"""Training groups: the stage-1 cells of the block path, exact frames, and features shared with inference."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gdm_ros.config import CorridorConfig
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage1.grouping import (NUM_GROUP_FEATURES, assign_to_groups, corridor_features, group_block,
                              mean_frame_oracle_shift, path_coordinates, station_frames)
from gdm_ros.stage1.paths import resample_path


def make_path(heading_deg: float, length: float = 40.0, bend: float = 0.0, slope: float = 0.02) -> np.ndarray:
    s = np.linspace(0.0, length, 4 * int(length) + 1)
    h = math.radians(heading_deg)
    side = bend * (s / length) ** 2
    return np.stack([10.3 + s * math.cos(h) - side * math.sin(h), 20.4 + s * math.sin(h) + side * math.cos(h),
                     3.0 + slope * s], axis=1)


def corridor_for(positions, width=8.0, ground_offset=1.7):
    path = resample_path(positions)
    cfg = CorridorConfig(mode=1, width=width, ground_offset=ground_offset)
    return build_corridor(path, cfg, None, np.random.default_rng(0))


def street_points(path, rng, n=6000, wall=7.0):
    """Road points and a 6 m wall on the left, in the path's own frame, to world."""
    k = rng.integers(1, len(path) - 1, n)
    along = rng.uniform(-0.5, 0.5, n)
    on_wall = rng.random(n) < 0.4
    lat = np.where(on_wall, wall, rng.uniform(-7.5, 7.5, n))
    up = np.where(on_wall, rng.uniform(0.0, 6.0, n), 0.0)
    xy = path.points[k, :2] + along[:, None] * path.tangents[k, :2] + lat[:, None] * path.normals[k, :2]
    z = path.points[k, 2] - 1.7 + up
    return np.concatenate([xy, z[:, None]], axis=1)


def test_straight_path_groups_are_station_lateral_cells():
    corridor = corridor_for(make_path(0.0, slope=0.0))
    rng = np.random.default_rng(0)
    pts = street_points(corridor.path, rng)
    owner = assign_to_groups(pts, corridor)
    pc = path_coordinates(pts, corridor.path)
    ok = owner >= 0
    assert ok.all()
    np.testing.assert_array_equal(corridor.cell[owner[ok], 0], pc.station[ok])
    np.testing.assert_array_equal(corridor.cell[owner[ok], 1], np.round(pc.lateral[ok]).astype(int))


@pytest.mark.parametrize('heading', [0.0, 33.0, 135.0])
def test_local_frames_reconstruct_the_points_exactly(heading):
    corridor = corridor_for(make_path(heading, bend=6.0))
    pts = street_points(corridor.path, np.random.default_rng(1))
    groups = group_block(pts, corridor)
    frames = station_frames(corridor.path, groups.cell[:, 0])
    np.testing.assert_allclose(np.einsum('nij,nj->ni', frames, np.eye(3)[None].repeat(len(frames), 0)[:, :, 0]),
                               corridor.path.tangents[groups.cell[:, 0]])
    np.testing.assert_allclose(np.einsum('nij,nkj->nik', frames, frames), np.eye(3)[None].repeat(len(frames), 0),
                               atol=1e-12)
    world = groups.origin[groups.group] + np.einsum('nij,nj->ni', frames[groups.group], groups.local)
    owner = assign_to_groups(pts, corridor)
    kept = pts[owner >= 0]
    assert len(world) == len(kept)
    # same multiset of points (group-sorted order)
    np.testing.assert_allclose(np.sort(world, axis=0), np.sort(kept, axis=0), atol=1e-9)
    assert np.all(np.diff(groups.group) >= 0)
    np.testing.assert_array_equal(np.bincount(groups.group), groups.counts)


def test_group_mean_is_eq_5_and_origin_is_the_road_anchor():
    corridor = corridor_for(make_path(20.0))
    pts = street_points(corridor.path, np.random.default_rng(2))
    groups = group_block(pts, corridor)
    world = groups.origin[groups.group] + np.einsum(
        'nij,nj->ni', station_frames(corridor.path, groups.cell[:, 0])[groups.group], groups.local)
    for g in (0, len(groups) // 2, len(groups) - 1):
        np.testing.assert_allclose(groups.mean[g], world[groups.group == g].mean(0), atol=1e-9)
    # origins are stage-1 centroids: on the road, ground_offset below the path
    road = corridor.path.points[groups.cell[:, 0], 2] - 1.7
    np.testing.assert_allclose(groups.origin[:, 2], road, atol=0.05)


def test_features_are_the_inference_features_and_wall_groups_sit_high():
    corridor = corridor_for(make_path(-60.0))
    pts = street_points(corridor.path, np.random.default_rng(3))
    groups = group_block(pts, corridor)
    assert groups.features.shape == (len(groups), NUM_GROUP_FEATURES)
    owner = assign_to_groups(pts, corridor)
    used = np.unique(owner[owner >= 0])
    np.testing.assert_array_equal(groups.features, corridor_features(corridor)[used])
    wall = groups.cell[:, 1] == 7
    assert groups.local[np.isin(groups.group, np.flatnonzero(wall)), 2].mean() == pytest.approx(3.0, abs=0.3)
    # the paper-literal frame would lose the height of the wall groups
    assert mean_frame_oracle_shift(groups) > 0.5


def test_points_outside_the_corridor_are_dropped():
    corridor = corridor_for(make_path(0.0), width=3.0)
    pts = street_points(corridor.path, np.random.default_rng(4))
    groups = group_block(pts, corridor)
    assert np.all(np.abs(groups.cell[:, 1]) <= 3)
    assert len(groups.local) < len(pts)
    empty = group_block(pts + np.array([500.0, 0.0, 0.0]), corridor)
    assert len(empty) == 0 and len(empty.local) == 0
