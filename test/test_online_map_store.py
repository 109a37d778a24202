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
    np.testing.assert_allclose(pts, np.concatenate([a[0], b[0]]), rtol=0, atol=1e-5)  # float32 offsets
    np.testing.assert_allclose(conf, np.concatenate([a[1], b[1]]), rtol=2 ** -11, atol=0)  # float16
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


def test_the_mapped_cells_are_a_set_that_tiles_join_and_leave():
    from gdm_ros.voxels import CellSet, cell_keys

    rng = np.random.default_rng(4)
    keys = cell_keys(rng.uniform(-300, 300, (6000, 2)), 1.0)  # negative cells, blocks on every side of 0
    cells, held = CellSet(), set()
    for part in np.array_split(keys, 7):  # repeats inside a part and across parts
        cells.add(np.concatenate([part, part[:50]]))
        held |= set(part.tolist())
    asked = np.concatenate([keys[::3], cell_keys(rng.uniform(-900, 900, (3000, 2)), 1.0)])  # and unmapped ones
    assert cells.holds(asked).tolist() == [k in held for k in asked.tolist()]
    assert cells.sorted_keys().tolist() == sorted(held) and len(cells) == len(held)
    gone = np.concatenate([keys[::2], cell_keys(np.array([[5000.0, 5000.0]]), 1.0)])  # one never mapped
    cells.remove(gone)
    held -= set(gone.tolist())
    assert cells.holds(asked).tolist() == [k in held for k in asked.tolist()]
    assert cells.sorted_keys().tolist() == sorted(held) and len(cells) == len(held)
    assert not CellSet().holds(keys[:5]).any() and len(CellSet().sorted_keys()) == 0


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


def road_tile(index: int, x0: float, rng, length: float = 30.0, width: float = 40.0, per_meter: int = 333):
    # stations at x0 .. x0 + length - 1: tiles share none, so a correction of one stretch moves one tile rigidly
    """A tile as the session adds it: one centroid per 1 m cell of a straight road along x, points around them."""
    from gdm_ros.voxels import cell_keys
    from gdm_ros.online.tile_records import TileRecord

    gx, gy = np.meshgrid(np.arange(length) + x0 + 0.5, np.arange(width) - width / 2 + 0.5, indexing='ij')
    centroids = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    n = int(per_meter * length)
    group = np.sort(rng.integers(0, len(centroids), n)).astype(np.int32)
    points = centroids[group] + rng.uniform(-0.5, 0.5, (n, 3)) * [1.0, 1.0, 4.0]
    station_s = np.arange(x0, x0 + length)
    stations = np.column_stack([station_s, np.zeros_like(station_s), np.zeros_like(station_s)])
    record = TileRecord(index, 1000 + index, x0, x0 + length, station_s, stations, centroids, group)
    return points, rng.uniform(0, 1, n).astype(np.float32), cell_keys(centroids, 1.0), record


def test_a_tile_costs_at_most_16_bytes_a_point_plus_its_voxel_view_and_cells():
    rng = np.random.default_rng(5)
    store = MapStore(max_points=2_000_000, voxel=0.5)
    tiles = [road_tile(i, 30.0 * i, rng) for i in range(8)]
    for t in tiles:
        store.add_tile(*t)
    points = len(store)
    coarse = sum(len(t.coarse) for t in store._stored)
    cells = len(store.keys)
    geometry = sum(r.station_s.nbytes + r.stations.nbytes + r.centroids.nbytes for r in store.records)
    # 12 (float32 offsets) + 2 (float16 confidence) + 2 (uint16 group) a point; a uint16 index a voxel of the view
    # (no voxel keys kept); a cell's key twice (the map's and its tile's); the stations and centroids float64; the
    # origin and the voxel box of each tile
    assert {r.group.dtype for r in store.records} == {np.dtype(np.uint16)}
    assert {t.coarse.dtype for t in store._stored} == {np.dtype(np.uint16)}
    assert store.nbytes <= 16 * points + 2 * coarse + 16 * cells + geometry + 24 * store.tiles + store._boxes.nbytes
    assert store.nbytes / points <= 24.0  # here 1 in 8 points has a centroid; the float64 layout held 36-72 B


def test_points_far_from_the_origin_come_back_within_a_micrometre():
    rng = np.random.default_rng(6)
    store = MapStore(max_points=10**6, voxel=0.5)
    pts, conf, keys, record = road_tile(0, 0.0, rng)
    far = pts + [48_000.0, -31_000.0, 250.0]  # float32 world coordinates would be ~4 mm apart out here
    store.add_tile(far, conf, keys)
    (back, conf_back), = list(store.chunks())
    np.testing.assert_allclose(back, far, rtol=0, atol=1e-6)
    assert back.dtype == np.float64 and conf_back.dtype == np.float32
    np.testing.assert_allclose(conf_back, conf, rtol=2 ** -11, atol=0)


def test_chunks_are_the_full_map_tile_by_tile_and_unchanged_by_later_tiles():
    rng = np.random.default_rng(7)
    store = MapStore(max_points=10**6, voxel=0.5)
    for x0 in (0, 30):
        store.add_tile(*tile(x0, 500, rng))
    chunks = store.chunks()
    store.add_tile(*tile(60, 500, rng))
    parts = list(chunks)
    assert [len(p) for p, _ in parts] == [500, 500]
    np.testing.assert_array_equal(np.concatenate([p for p, _ in parts]), store.full()[0][:1000])
    np.testing.assert_array_equal(np.concatenate([c for _, c in parts]), store.full()[1][:1000])


def test_view_above_the_cap_picks_the_same_points_as_striding_the_whole_voxel_view():
    rng = np.random.default_rng(8)
    store = MapStore(max_points=3000, voxel=0.25)
    for x0 in (0, 30, 60):
        store.add_tile(*tile(x0, 4000, rng))
    whole = np.concatenate([t.points(t.coarse) for t in store._stored])
    assert len(whole) > 3000
    pts, conf = store.view()
    np.testing.assert_array_equal(pts, whole[np.linspace(0, len(whole) - 1, 3000).astype(np.int64)])
    assert len(conf) == 3000 and conf.dtype == np.float32


def turn(angle: float, shift) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.asarray(shift, dtype=float)


def test_a_rigid_correction_moves_each_tile_as_the_float64_map_did():
    rng = np.random.default_rng(9)
    store = MapStore(max_points=10**6, voxel=0.5)
    tiles = [road_tile(i, 30.0 * i, rng, width=6.0) for i in range(4)]
    for t in tiles:
        store.add_tile(*t)
    rotation, shift = turn(np.pi / 2, [120.0, -40.0, 2.0])  # a quarter turn keeps cell centres apart

    def corrected(s: np.ndarray) -> np.ndarray:
        return np.column_stack([s, np.zeros_like(s), np.zeros_like(s)]) @ rotation.T + shift

    followed = store.follow(corrected, bend=0.5)
    assert not followed.removed and followed.dropped_points == 0
    assert [m.record.index for m in followed.moved] == [0, 1, 2, 3]
    expect = np.concatenate([t[0] for t in tiles]) @ rotation.T + shift  # what the float64 store computed
    np.testing.assert_allclose(store.full()[0], expect, rtol=0, atol=1e-3)
    np.testing.assert_allclose(np.concatenate([m.points for m in followed.moved]), expect, rtol=0, atol=1e-3)
    assert np.abs(store.full()[0] - expect).max() < 1e-5  # and in fact far closer than a millimetre
    np.testing.assert_array_equal(store.keys, np.unique(np.concatenate(
        [cell_keys_of(t[3].centroids @ rotation.T + shift) for t in tiles])))


def cell_keys_of(centroids: np.ndarray) -> np.ndarray:
    from gdm_ros.voxels import cell_keys

    return cell_keys(centroids, 1.0)


def test_a_correction_that_lays_a_tile_over_an_earlier_one_drops_its_doubled_cells():
    rng = np.random.default_rng(10)
    store = MapStore(max_points=10**6, voxel=0.5)
    first, second = road_tile(0, 0.0, rng, width=4.0), road_tile(1, 30.0, rng, width=4.0)
    for t in (first, second):
        store.add_tile(*t)

    def corrected(s: np.ndarray) -> np.ndarray:  # the second tile's stretch comes back 20 m, onto the first
        x = np.where(s >= 30.0, s - 20.0, s)
        return np.column_stack([x, np.zeros_like(s), np.zeros_like(s)])

    followed = store.follow(corrected, bend=0.01)
    assert [m.record.index for m in followed.moved] == [1] and not followed.removed
    moved = followed.moved[0]
    # the second tile now covers x in [10, 40): its cells in [10, 30) stay with the first tile
    lost = second[3].centroids[:, 0] < 50.0
    assert followed.dropped_points == int(lost[second[3].group].sum()) > 0
    assert len(moved.record.centroids) == int((~lost).sum()) and (moved.record.centroids[:, 0] > 30.0).all()
    assert (moved.record.group < len(moved.record.centroids)).all() and moved.record.group.dtype == np.uint16
    assert len(moved.points) == len(store) - len(first[0]) == int((~lost[second[3].group]).sum())
    np.testing.assert_allclose(moved.points, second[0][~lost[second[3].group]] - [20.0, 0.0, 0.0], rtol=0,
                               atol=1e-5)
    assert len(store.keys) == 4 * 30 + 4 * 10  # every cell once
    np.testing.assert_allclose(store.full()[0][:len(first[0])], first[0], rtol=0, atol=1e-5)  # the first stays


def test_the_view_holds_each_voxel_once_when_a_loop_comes_back_past_the_recent_tiles():
    rng = np.random.default_rng(11)
    store = MapStore(max_points=100, voxel=1.0)
    for x0 in (0, 30, 60, 90, 120, 150, 5, 40):  # the last two lie over the first two, six tiles later
        store.add_tile(*tile(x0, 2000, rng))
    whole = np.concatenate([t.points(t.coarse) for t in store._stored])
    vk = point_voxel_keys(whole, 1.0)
    assert len(np.unique(vk)) == len(vk) == len(np.unique(point_voxel_keys(store.full()[0], 1.0)))
    store.add_tile(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64))  # an empty tile meets nothing
    assert store.tiles == 9 and len(store) == 16000


def test_a_correction_that_fails_leaves_the_map_as_it_was():
    rng = np.random.default_rng(12)
    store = MapStore(max_points=10**6, voxel=0.5)
    for i in range(3):
        store.add_tile(*road_tile(i, 30.0 * i, rng, width=4.0))
    before, keys = store.full()[0], store.keys

    def broken(s: np.ndarray) -> np.ndarray:
        if (s >= 60.0).any():  # the last tile's stations (the store asks for every tile's at once)
            raise GdmError('no pose there')
        return np.column_stack([s + 1.0, np.zeros_like(s), np.zeros_like(s)])

    with pytest.raises(GdmError):
        store.follow(broken, bend=1.0)
    assert store.tiles == 3 and len(store.records) == 3
    np.testing.assert_array_equal(store.full()[0], before)
    np.testing.assert_array_equal(store.keys, keys)


def test_a_correction_of_the_last_stretch_keeps_the_tiles_before_it_as_they_are():
    """Only the tiles from the first one the correction changes are rebuilt; the result is that of a rebuild."""
    rng = np.random.default_rng(13)
    tiles = [road_tile(i, 30.0 * i, rng, width=4.0) for i in range(6)]
    store, fresh = MapStore(max_points=10**6, voxel=0.5), MapStore(max_points=10**6, voxel=0.5)
    for t in tiles:
        store.add_tile(*t)
    before = list(store._stored)

    def corrected(s: np.ndarray) -> np.ndarray:  # the last two tiles (from 120 m on) come back 2 m to the side
        return np.column_stack([s, np.where(s >= 120.0, 2.0, 0.0), np.zeros_like(s)])

    followed = store.follow(corrected, bend=0.5)
    assert [m.record.index for m in followed.moved] == [4, 5] and not followed.removed
    assert all(a is b for a, b in zip(store._stored[:4], before[:4]))  # untouched, not rewritten
    for points, confidence, keys, record in tiles[:4]:
        fresh.add_tile(points, confidence, keys, record)
    for m in followed.moved:
        fresh.add_tile(m.points, m.confidence, cell_keys_of(m.record.centroids), m.record)
    np.testing.assert_array_equal(store.full()[0], fresh.full()[0])
    np.testing.assert_array_equal(store.view()[0], fresh.view()[0])
    np.testing.assert_array_equal(store.keys, fresh.keys)
    assert store.tiles == 6 and len(store) == len(fresh) and store._coarse == fresh._coarse
    assert store.follow(corrected, bend=0.5).moved == []  # nothing moved since: nothing rebuilt


def test_a_street_driven_twice_that_a_correction_pulls_apart_is_imagined_again_where_its_lane_went_bare():
    """The second pass skipped the cells the first held; when a correction moves the two differently, the ground
    between them is nobody's: the second pass is removed to be imagined again, and nothing else."""
    rng = np.random.default_rng(14)
    store = MapStore(max_points=10**6, voxel=0.5)
    first = road_tile(0, 0.0, rng, width=8.0)
    back = road_tile(1, 30.0, rng, width=12.0)  # the same street again (arc length 30 .. 59, x 0 .. 29) ...
    record = back[3]
    keep = np.abs(record.centroids[:, 1]) > 4.0  # ... without the cells the first pass holds
    group = np.searchsorted(np.flatnonzero(keep), record.group)
    points = keep[record.group]
    stations = record.stations - [30.0, 0.0, 0.0]
    from gdm_ros.online.tile_records import TileRecord
    second = TileRecord(1, record.stamp, 30.0, 60.0, record.station_s, stations, record.centroids[keep],
                        group[points].astype(np.int32))
    store.add_tile(*first)
    store.add_tile(back[0][points], back[1][points], back[2][keep], second)
    assert len(store.keys) == 30 * 12  # the street mapped once, by both passes together

    def corrected(s: np.ndarray) -> np.ndarray:  # the first pass was 3 m off to one side, the second 2 m the other
        x = np.where(s >= 30.0, s - 30.0, s)
        return np.column_stack([x, np.where(s >= 30.0, 2.0, -3.0), np.zeros_like(s)])

    followed = store.follow(corrected, bend=0.5, half_lane=1.5)
    assert [r.index for r in followed.removed] == [1] and [m.record.index for m in followed.moved] == [0]
    assert store.tiles == 1 and len(store) == len(first[0])
    np.testing.assert_allclose(store.full()[0], first[0] + [0.0, -3.0, 0.0], rtol=0, atol=1e-5)
    assert store.follow(corrected, bend=0.5, half_lane=1.5).removed == []  # one removal, not one a follow


def test_a_correction_that_moves_both_passes_alike_leaves_their_lanes_mapped_and_removes_nothing():
    rng = np.random.default_rng(15)
    store = MapStore(max_points=10**6, voxel=0.5)
    for i in range(3):
        store.add_tile(*road_tile(i, 30.0 * i, rng, width=4.0))

    def corrected(s: np.ndarray) -> np.ndarray:
        return np.column_stack([s, np.full_like(s, 2.3), np.zeros_like(s)])

    followed = store.follow(corrected, bend=0.5, half_lane=1.5)
    assert not followed.removed and len(followed.moved) == 3


def test_a_cell_stays_held_while_a_tile_keeps_a_centroid_in_it_after_giving_one_away():
    """A tile a correction turned holds some world cells with two centroids; giving one of them to a new road must
    not free the cell, or the new tile maps it too (the 10 km soak: 40 cells in two tiles of the journal)."""
    from gdm_ros.voxels import cell_keys
    from gdm_ros.online.revisits import NewRoad
    from gdm_ros.online.tile_records import TileRecord

    rng = np.random.default_rng(16)
    points, confidence, keys, record = road_tile(0, 0.0, rng, width=6.0)
    pair = np.array([[10.5, 3.2, 0.0], [10.5, 3.8, 0.0]])  # two centroids in the cell (10, 3)
    centroids = np.concatenate([record.centroids, pair])
    group = np.concatenate([record.group, [len(centroids) - 2, len(centroids) - 1]]).astype(np.int32)
    record = TileRecord(0, record.stamp, record.start, record.end, record.station_s, record.stations, centroids,
                        group)
    store = MapStore(max_points=10**6, voxel=0.5)
    store.add_tile(np.concatenate([points, pair]), np.concatenate([confidence, [0.5, 0.5]]),
                   cell_keys(centroids, 1.0), record)
    road = np.column_stack([np.arange(0.0, 30.0, 0.25), np.full(120, 6.0), np.zeros(120)])  # a street 6 m over
    gave = store.give_way(NewRoad(road, reach=2.5), widest=10.0)
    assert gave.freed == 1 and len(gave.moved[0].record.centroids) == len(centroids) - 1  # the far one stays
    (cell,) = cell_keys(pair[:1], 1.0)
    assert cell in store.keys and cell in cell_keys(store._stored[0].record.centroids, 1.0)


def test_the_keys_near_a_box_hold_every_mapped_cell_in_it_restored_tiles_included():
    """A tile skips the cells near it only: keys_near gives those without the whole map's keys, and misses none."""
    from gdm_ros.voxels import keys_to_cells

    rng = np.random.default_rng(17)
    store = MapStore(max_points=10**6, voxel=0.5)
    for i in range(6):
        store.add_tile(*road_tile(i, 30.0 * i, rng, width=8.0))
    points, confidence, keys = tile(200.0, 500, rng)  # a restored tile: keys, no record
    store.add_tile(points, confidence, keys)
    for lo, hi in (([40.0, -2.0], [70.0, 2.0]), ([195.0, -30.0], [240.0, 30.0]), ([500.0, 0.0], [510.0, 1.0])):
        near = store.keys_near(np.array([[*lo, 0.0], [*hi, 0.0]]), reach=3.0)
        cells = keys_to_cells(store.keys)
        inside = np.all((cells >= np.floor(np.array(lo) - 3.0)) & (cells <= np.floor(np.array(hi) + 3.0)), axis=1)
        assert set(store.keys[inside].tolist()) <= set(near.tolist())
        assert len(near) < len(store.keys) and np.all(np.diff(near) > 0)
    assert len(store.keys_near(np.zeros((0, 3)), 3.0)) == 0
