"""MapStore: tiles, remembered cells, the bounded publishing view."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import GdmError
from gdm_ros.online.map_store import MapStore
from gdm_ros.voxels import point_voxel_keys


def tile(x0: float, n: int, rng):
    pts = np.column_stack([rng.uniform(x0, x0 + 30, n), rng.uniform(-20, 20, n), rng.uniform(0, 5, n)])
    keys = np.unique(np.floor(pts[:, 0]).astype(np.int64) * 100000 + np.floor(pts[:, 1]).astype(np.int64))
    return pts, rng.uniform(0, 1, n).astype(np.float32), keys


def test_tiles_accumulate_full_map_and_keys():
    rng = np.random.default_rng(0)
    store = MapStore(max_points=10_000, voxel=0.5)
    assert len(store) == 0 and store.full()[0].shape == (0, 3) and store.view()[0].shape == (0, 3)
    a, b = tile(0, 3000, rng), tile(30, 3000, rng)
    store.add_tile(*a)
    store.add_tile(*b)
    pts, conf = store.full()
    assert len(store) == 6000 and store.tiles == 2 and pts.dtype == np.float64 and conf.dtype == np.float32
    np.testing.assert_array_equal(pts, np.concatenate([a[0], b[0]]))
    np.testing.assert_array_equal(store.keys, np.union1d(a[2], b[2]))
    assert (np.diff(store.keys) > 0).all()
    view = store.view()
    np.testing.assert_array_equal(view[0], pts)  # under the cap: the view is the full map


def test_view_is_downsampled_above_the_cap_and_full_map_kept():
    rng = np.random.default_rng(1)
    store = MapStore(max_points=5000, voxel=2.0)
    for x0 in (0, 30, 60):
        store.add_tile(*tile(x0, 4000, rng))
    pts, conf = store.view()
    assert len(store) == 12000 and len(store.full()[0]) == 12000
    assert 0 < len(pts) <= 5000 and len(conf) == len(pts)
    vk = point_voxel_keys(pts, 2.0)
    assert len(np.unique(vk)) == len(vk)  # one point per voxel, no duplicates across tile seams
    full_voxels = np.unique(point_voxel_keys(store.full()[0], 2.0))
    assert len(np.unique(vk)) == min(len(full_voxels), 5000)


def test_view_is_strided_to_the_cap_when_voxels_are_too_many():
    rng = np.random.default_rng(2)
    store = MapStore(max_points=1000, voxel=0.01)
    store.add_tile(*tile(0, 3000, rng))
    assert len(store.view()[0]) == 1000


def test_bad_tiles_rejected():
    store = MapStore(10, 1.0)
    with pytest.raises(GdmError):
        store.add_tile(np.zeros((3, 2)), np.zeros(3), np.zeros(0))
    with pytest.raises(GdmError):
        store.add_tile(np.zeros((3, 3)), np.zeros(2), np.zeros(0))
    with pytest.raises(GdmError):
        MapStore(0, 1.0)


def test_voxel_keys_distinguish_axes_and_negative_coordinates():
    pts = np.array([[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5], [-0.5, 0, 0], [0.2, 0.2, 0.2]])
    k = point_voxel_keys(pts, 0.4)
    assert len(np.unique(k[:4])) == 4 and k[4] == point_voxel_keys(np.array([[0.1, 0.1, 0.1]]), 0.4)[0]


def test_sorted_insert_merges_without_duplicates():
    from gdm_ros.online.map_store import _sorted_insert

    merged, fresh = _sorted_insert(np.array([2, 5, 9], dtype=np.int64), np.array([9, 1, 5, 7, 7, 12]))
    assert merged.tolist() == [1, 2, 5, 7, 9, 12]
    assert fresh.tolist() == [False, True, False, True, True, True]
    merged, fresh = _sorted_insert(np.empty(0, np.int64), np.array([3, 3]))
    assert merged.tolist() == [3] and fresh.all()


def test_map_arrays_are_read_only_views_that_survive_growth():
    rng = np.random.default_rng(3)
    store = MapStore(max_points=10**6, voxel=1.0)
    store.add_tile(*tile(0, 1000, rng))
    first, _ = store.full()
    with pytest.raises(ValueError):
        first[0, 0] = 1.0
    kept = first.copy()
    for x0 in range(30, 300, 30):  # grows past the initial capacity several times
        store.add_tile(*tile(x0, 1000, rng))
    np.testing.assert_array_equal(first, kept)
    np.testing.assert_array_equal(store.full()[0][:1000], kept)
    assert len(store) == 10_000 and store.tiles == 10
