"""Stage 1: centroids around straight, curved, looped, stopping, sloped and real paths; Modes 1-3; tiling."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gdm_ros.config import CorridorConfig
from gdm_ros.stage1.corridor import build_corridor, station_widths
from gdm_ros.voxels import cell_keys, keys_to_cells
from gdm_ros.errors import PathError, PointCloudError
from gdm_ros.stage1.driven_road import road_under
from gdm_ros.stage1.paths import resample_path

CFG = CorridorConfig()  # Mode 1, w = 20 m, ground offset 1.73 m


def _line(length=200.0, heading=0.0, origin=(0.37, 0.11, 0.0)):
    s = np.arange(0.0, length + 0.5, 0.5)
    t = np.array([np.cos(heading), np.sin(heading), 0.0])
    return np.asarray(origin) + s[:, None] * t


def _arc(radius, turns, start=(0.0, 0.0), n_per_turn=2000):
    th = np.linspace(0.0, 2 * np.pi * turns, int(n_per_turn * turns))
    return np.stack([start[0] + radius * np.cos(th), start[1] + radius * np.sin(th), np.zeros_like(th)], axis=1)


def _corridor(positions, cfg=CFG, sparse=None, seed=0, **kw):
    path = resample_path(positions, spacing=cfg.spacing, tangent_window=cfg.tangent_window)
    return build_corridor(path, cfg, sparse, np.random.default_rng(seed), **kw)


def _cell_centres(lo, hi):
    xs, ys = np.meshgrid(np.arange(np.floor(lo[0]), np.ceil(hi[0])), np.arange(np.floor(lo[1]), np.ceil(hi[1])),
                         indexing='ij')
    return np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)


def _uncovered(corridor, centres):
    """Cell centres whose cell holds no centroid."""
    return centres[~np.isin(cell_keys(centres), corridor.keys)]


def test_straight_path_mode1_band():
    c = _corridor(_line(100.0))
    m = len(c.path)
    assert len(c) == m * 41
    assert np.array_equal(np.unique(c.cell[:, 1]), np.arange(-20, 21))
    assert np.allclose(c.lateral, c.cell[:, 1] * 1.0)
    assert np.allclose(c.centroids[:, 1], 0.11 + c.lateral)
    assert np.allclose(c.centroids[:, 2], -1.73)  # road height: path height minus ground offset
    assert np.all(c.height == 0)
    assert np.allclose(c.width_left, 20) and np.allclose(c.width_right, 20)
    assert len(np.unique(c.keys)) == len(c)
    assert np.array_equal(keys_to_cells(c.keys), np.floor(c.centroids[:, :2]).astype(np.int64))


@pytest.mark.parametrize('heading_deg', [0.0, 17.0, 30.0, 45.0, 135.0, 250.0])
def test_one_centroid_per_cell_and_no_holes_at_any_heading(heading_deg):
    a = np.deg2rad(heading_deg)
    pos = _line(150.0, a)
    c = _corridor(pos)
    assert len(np.unique(c.keys)) == len(c)
    t, n = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    centres = _cell_centres(pos[:, :2].min(0) - 25, pos[:, :2].max(0) + 25)
    d = centres - pos[0, :2]
    along, lat = d @ t, d @ n
    inside = (along > 1.0) & (along < 149.0) & (np.abs(lat) < 19.3)
    assert len(_uncovered(c, centres[inside])) == 0
    # station-ray centroids sit on their grid node; fill points take free nodes, so (i, j) stays unique
    ray = c.station_position == c.cell[:, 0]
    assert np.allclose(c.lateral[ray], c.cell[ray, 1]) and ray.mean() > 0.8
    assert len(np.unique(c.cell, axis=0)) >= 0.98 * len(c)
    # ... and nothing outside the band: centroid count equals the covered cells
    rel = c.centroids[:, :2] - pos[0, :2]
    assert np.abs(rel @ n).max() <= 20.0 + 1e-6
    band_cells = 151 * 41  # stations x cells across (1 m spacing)
    assert abs(len(c) - band_cells) < 0.03 * band_cells


def test_curve_sharper_than_width_no_pileup_no_holes():
    # A left half-turn of radius 12 m with w = 20 m: on the inside the normals cross at the centre, on the outside
    # they fan out to 2.7 m apart at the edge.
    pos = _arc(12.0, 0.5)
    c = _corridor(pos)
    assert len(np.unique(c.keys)) == len(c)
    centres = _cell_centres([-35, -35], [35, 35])
    r = np.hypot(centres[:, 0], centres[:, 1])
    ang = np.arctan2(centres[:, 1], centres[:, 0])
    outer = (r > 13.5) & (r < 12 + 19.3) & (ang > 0.15) & (ang < np.pi - 0.15)
    inner = r < 10.0  # swept by the inner side of the turn
    assert len(_uncovered(c, centres[outer])) == 0
    assert len(_uncovered(c, centres[inner & (centres[:, 1] > 1.0)])) == 0
    # no pile-up: about one centroid per square metre of what the band covers
    assert len(c) < 1.1 * (np.pi * (12 + 20) ** 2 / 2 + 40 * 2)


def test_loop_driven_three_times_has_no_pileup():
    once = _corridor(_arc(60.0, 1.0))
    thrice = _corridor(_arc(60.0, 3.0))
    assert len(np.unique(thrice.keys)) == len(thrice)
    assert len(thrice) <= 1.02 * len(once)
    assert np.isin(once.keys, thrice.keys).mean() > 0.98


def test_stop_with_jitter_does_not_spray_centroids():
    rng = np.random.default_rng(3)
    stop = np.array([50.0, 0.0, 0.0]) + rng.normal(0, 0.02, (400, 3))
    pos = np.concatenate([_line(50.0, origin=(0, 0, 0)), stop, _line(50.0, origin=(50, 0, 0))])
    c = _corridor(pos)
    assert np.abs(c.centroids[:, 1]).max() <= 20.5
    near_stop = np.abs(c.centroids[:, 0] - 50.0) < 5.0
    assert near_stop.sum() < 12 * 41


def test_sloped_path_follows_local_height():
    pos = _line(120.0, origin=(0, 0, 0))
    pos[:, 2] = 0.1 * pos[:, 0] + 3.0
    c = _corridor(pos)
    station_z = np.interp(c.station_position, np.arange(len(c.path)), c.path.points[:, 2])
    assert np.allclose(c.centroids[:, 2], station_z - CFG.ground_offset)
    assert np.allclose(c.centroids[:, 2], 0.1 * c.centroids[:, 0] + 3.0 - 1.73, atol=0.06)


def test_ground_offset_zero_puts_band_at_path_height():
    c = _corridor(_line(30.0, origin=(0, 0, 2.0)), cfg=dataclasses.replace(CFG, ground_offset=0.0))
    assert np.allclose(c.centroids[:, 2], 2.0)


def _mode3(**kw):
    """Mode 3 with the paper's nearest-return rule unless a test asks otherwise."""
    return dataclasses.replace(CFG, mode=3, **{'sparse_width_rule': 'nearest', **kw})


def _walls(x0, x1, left, right, road=-1.73, height=3.0, step=2.0):
    x = np.arange(x0, x1, step)
    wl = np.stack([x, np.full_like(x, left), np.full_like(x, road + height)], axis=1)
    wr = np.stack([x, np.full_like(x, -right), np.full_like(x, road + height)], axis=1)
    ground = np.stack([x, np.where(np.arange(len(x)) % 2, 2.0, -2.0), np.full_like(x, road)], axis=1)
    return np.concatenate([wl, wr, ground])


def test_mode3_farthest_rule_reaches_the_farthest_return_of_any_height_per_side():
    pos = _line(200.0, origin=(0, 0, 0))
    x = np.arange(-10.0, 210.0, 2.0)
    ground_far = np.stack([x, np.full_like(x, 25.0), np.full_like(x, -1.73)], axis=1)  # open land on the left
    sparse = np.concatenate([_walls(-10, 210, left=8.3, right=15.6), ground_far])
    c = _corridor(pos, cfg=_mode3(sparse_width_rule='farthest', sparse_margin=2.0), sparse=sparse)
    assert np.allclose(c.width_left, 27.0, atol=1e-6)   # 25 m ground return + 2 m margin, not the 8.3 m wall
    assert np.allclose(c.width_right, 17.6, atol=1e-6)  # the farthest right return is the 15.6 m facade
    nearest = _corridor(pos, cfg=_mode3(), sparse=sparse)
    assert np.allclose(nearest.width_left, 8.3, atol=1e-6)


def test_mode3_farthest_rule_falls_back_where_no_return_is_near():
    pos = _line(200.0, origin=(0, 0, 0))
    sparse = _walls(0, 60, left=8.0, right=8.0)
    c = _corridor(pos, cfg=_mode3(sparse_width_rule='farthest', sparse_margin=0.0), sparse=sparse)
    assert np.allclose(c.width_left[20:40], 8.0, atol=1e-6)
    assert np.allclose(c.width_left[120:], CFG.width)


def test_mode3_widths_per_side_ignore_ground_returns():
    pos = _line(200.0, origin=(0, 0, 0))
    c = _corridor(pos, cfg=_mode3(), sparse=_walls(-10, 210, left=8.3, right=15.6))
    assert np.allclose(c.width_left, 8.3, atol=1e-6)
    assert np.allclose(c.width_right, 15.6, atol=1e-6)
    assert c.lateral.max() == pytest.approx(8.0) and c.lateral.min() == pytest.approx(-15.0)


def test_mode3_falls_back_smooths_and_clamps():
    pos = _line(300.0, origin=(0, 0, 0))
    cfg = _mode3()
    sparse = np.concatenate([_walls(0, 100, left=1.0, right=60.0), _walls(100, 150, left=10.0, right=12.0)])
    c = _corridor(pos, cfg=cfg, sparse=sparse)
    x = c.path.points[:, 0]
    early, late = x < 80, x > 150 + cfg.sparse_window + cfg.width_smoothing
    assert np.allclose(c.width_left[early], cfg.width_min)       # a return 1 m away clamps to width_min
    assert np.allclose(c.width_right[early], cfg.width_max)      # the nearest right return at 60 m: width_max
    assert np.allclose(c.width_left[late], cfg.width)            # no return near: the Mode 1 width
    # 15 m search window plus 5 m of smoothing past the last 1 m return at x = 98
    mid = (x > 98 + cfg.sparse_window + cfg.width_smoothing / 2 + 1) & (x < 160)
    assert np.allclose(c.width_left[mid], 10.0) and np.allclose(c.width_right[mid], 12.0)
    assert np.abs(np.diff(c.width_left)).max() < (cfg.width_max - cfg.width_min) / 3  # smoothed, no jumps


def test_mode3_without_returns_uses_fallback_and_rejects_bad_arrays():
    pos = _line(40.0)
    c = _corridor(pos, cfg=_mode3(), sparse=np.zeros((0, 3)))
    assert np.allclose(c.width_left, CFG.width)
    with pytest.raises(PointCloudError, match='shape'):
        _corridor(pos, cfg=_mode3(), sparse=np.zeros((4, 2)))
    with pytest.raises(PointCloudError, match='not finite'):
        _corridor(pos, cfg=_mode3(), sparse=np.array([[0, 0, np.nan]]))


def test_mode2_widths_random_smooth_seeded():
    cfg = dataclasses.replace(CFG, mode=2)
    path = resample_path(_line(1000.0))
    wl, wr = station_widths(path, cfg, None, np.random.default_rng(7))
    wl2, _ = station_widths(path, cfg, None, np.random.default_rng(7))
    wl3, _ = station_widths(path, cfg, None, np.random.default_rng(8))
    lo, hi = cfg.width_range
    assert np.array_equal(wl, wl2) and not np.allclose(wl, wl3)
    assert wl.min() >= lo and wl.max() <= hi and wr.min() >= lo and wr.max() <= hi
    assert wl.std() > 2.0 and not np.allclose(wl, wr)                    # it varies, per side
    assert np.abs(np.diff(wl)).max() < 0.2 * (hi - lo)                   # smoothly: no jumps between stations
    c = build_corridor(path, cfg, None, np.random.default_rng(7))
    per_station = np.bincount(c.cell[:, 0], minlength=len(path))
    assert per_station.min() >= 2 * lo and per_station.max() <= 2 * hi + 1 + 10


@pytest.mark.parametrize('mode', [1, 2, 3])
def test_tiles_with_s_range_join_without_seams_or_duplicates(mode):
    pos = np.concatenate([_arc(40.0, 0.6), _line(120.0, heading=np.pi / 2 + 1.2, origin=_arc(40.0, 0.6)[-1])])
    cfg = dataclasses.replace(CFG, mode=mode)
    rng = np.random.default_rng(1)
    sparse = pos[::7] + rng.normal(0, 10, (len(pos[::7]), 3)) + [0, 0, 1.0] if mode == 3 else None
    path = resample_path(pos)
    full = build_corridor(path, cfg, sparse, np.random.default_rng(5))
    cuts = [0.0, 37.0, 90.0, 151.0, path.s[-1] + 1]
    parts, done = [], np.zeros(0, np.int64)
    for a, b in zip(cuts[:-1], cuts[1:]):
        tile = build_corridor(path, cfg, sparse, np.random.default_rng(5), s_range=(a, b), skip_keys=done)
        assert ((path.s[tile.cell[:, 0]] >= a - 2) & (path.s[tile.cell[:, 0]] < b + 2)).all()  # fill: +-2 nodes
        assert np.array_equal(tile.emitted_stations, np.flatnonzero((path.s >= a) & (path.s < b)))
        done = np.concatenate([done, tile.keys])
        parts.append(tile)
    joined = np.concatenate([p.centroids for p in parts])
    assert len(np.unique(done)) == len(done)
    assert np.array_equal(joined, full.centroids)


def test_skip_keys_drop_mapped_cells():
    pos = _line(60.0)
    full = _corridor(pos)
    skip = full.keys[::3]
    c = _corridor(pos, skip_keys=skip)
    assert not np.isin(c.keys, skip).any()
    assert len(c) == len(full) - len(skip)
    assert len(_corridor(pos, skip_keys=full.keys)) == 0


def test_empty_path_and_empty_range():
    path = resample_path(_line(10.0))
    assert len(build_corridor(path, CFG, None, np.random.default_rng(0), s_range=(500.0, 600.0))) == 0
    with pytest.raises(PathError):
        build_corridor(path.slice(0, 0), CFG, None, np.random.default_rng(0))


def _kitti_positions(file):
    """z-up positions of a KITTI odometry pose file (12 floats a line, camera frame)."""
    from gdm_ros.datasets.kitti_odometry import kitti_odometry_to_z_up, read_kitti_odometry
    return kitti_odometry_to_z_up(read_kitti_odometry(file)).positions


@pytest.mark.parametrize('name', ['kitti_odometry_gt_poses/00.txt', 'kitti00_slam_estimates/KITTI_00_ORB.txt',
                                  'ouster_os1_poses/OS-1-128_v3.0.1_1024x10_20230216_142857_poses_kitti.txt'])
@pytest.mark.slow
def test_real_paths_cover_the_band_once(real_data, name):
    file = real_data / name
    if 'ouster' in name:  # T_world_lidar: already z up
        from gdm_ros.datasets.kitti_odometry import read_kitti_odometry
        pos = read_kitti_odometry(file).positions
    else:
        pos = _kitti_positions(file)
    c = _corridor(pos)
    assert len(np.unique(c.keys)) == len(c)  # loops and repeated passes: one centroid per cell
    # Every cell within w - 1.5 m of the path (away from its two ends) holds a centroid: no holes at turns...
    dense = resample_path(pos, spacing=0.25).points[:, :2]
    tree = cKDTree(dense)
    centres = _cell_centres(dense.min(0) - 22, dense.max(0) + 22)
    dist, idx = tree.query(centres, distance_upper_bound=25.0)
    interior = (idx > 100) & (idx < len(dense) - 100)
    near = (dist < CFG.width - 1.5) & interior
    missing = _uncovered(c, centres[near])
    assert len(missing) == 0, missing[:10]
    # ... and nothing lies farther than w from the path, nor does anything pile up beyond the band's cells.
    far, _ = tree.query(c.centroids[:, :2])
    assert far.max() <= CFG.width + 1.0
    assert len(c) <= ((dist < CFG.width + 1.0).sum())


def test_real_kitti360_cam0_to_world_sample(real_data):
    from gdm_ros.datasets.kitti360 import read_cam0_to_world
    pos = read_cam0_to_world(real_data / 'kitti360_cam0_to_world_sample' / 'cam0_to_world_frames1-192.txt').positions
    c = _corridor(pos)
    assert len(np.unique(c.keys)) == len(c)
    assert 0.9 * 150 * 41 < len(c) < 1.1 * 151 * 41
    station_z = np.interp(c.station_position, np.arange(len(c.path)), c.path.points[:, 2])
    assert np.allclose(c.centroids[:, 2], station_z - CFG.ground_offset)


def _parallel_street(gap=8.0, rise=1.0):
    """Two parallel passes ``gap`` metres apart, the second ``rise`` metres higher: (pass A, pass B, road)."""
    a = _line(100.0)
    b = a + np.array([0.0, gap, rise])
    return a, b, road_under([a, b], CFG.ground_offset)


def test_without_another_pass_the_road_changes_nothing():
    a = _line(100.0)
    flat = _corridor(a)
    own = _corridor(a, road=road_under([a], CFG.ground_offset))
    np.testing.assert_array_equal(own.keys, flat.keys)
    np.testing.assert_array_equal(own.centroids, flat.centroids)


def test_cells_nearer_to_another_pass_are_left_to_it_within_the_narrowest_width():
    a, b, road = _parallel_street(gap=8.0, rise=1.0)
    c = _corridor(a, road=road)  # Mode 1: every station of B reaches 20 m, so B covers all it is nearest to
    lateral = c.centroids[:, 1] - 0.11
    inner = (c.centroids[:, 0] > 2.0) & (c.centroids[:, 0] < 98.0)  # at B's ends A keeps them (no hole past B)
    assert lateral[inner].max() < 4.0 + 0.25 + 1e-9  # beyond the midline (plus the margin) the cells are B's
    assert lateral.max() > 3.0 and lateral.min() == pytest.approx(-20.0)
    np.testing.assert_allclose(c.centroids[inner, 2], -1.73)  # what it keeps is nearest to its own road
    # B, built after A with A's cells skipped, covers the rest of the street: no hole between the passes
    other = _corridor(b, road=road, skip_keys=c.keys)
    both = np.concatenate([c.keys, other.keys])
    assert len(np.unique(both)) == len(both)
    centres = _cell_centres((5.0, -15.0), (95.0, 25.0))
    assert np.isin(cell_keys(centres), both).all()
    np.testing.assert_allclose(other.centroids[:, 2], -0.73)


def _hairpin(radius=8.0):
    """Up a street, a U-turn of ``radius`` (less than the 20 m band: each leg's band reaches over the other), back."""
    up = _line(80.0, origin=(0.0, 0.0, 0.0))
    th = np.linspace(-np.pi / 2, np.pi / 2, 200)[1:-1]
    turn = np.column_stack([80.0 + radius * np.cos(th), radius + radius * np.sin(th), np.zeros_like(th)])
    back = _line(80.0, heading=np.pi, origin=(80.0, 2 * radius, 0.3))
    return np.concatenate([up, turn, back])


@pytest.mark.parametrize('case', ['hairpin', 'loop', 'parallel', 'crossing', 'alone'])
def test_the_half_ray_shortcuts_change_no_centroid(case, monkeypatch):
    """other_pass skips the half-rays whose outermost candidate belongs to its own station and bisects the others
    for their first candidate nearer to another pass; the corridor must be exactly the one of looking at every
    candidate, wherever the drive comes back."""
    import gdm_ros.stage1.corridor as corridor_module
    from gdm_ros.stage1.driven_road import other_pass

    ramp = _arc(15.0, 1.2) + np.array([0.0, 0.0, 1.0]) * np.linspace(0.0, 1.5, 2400)[:, None]  # a loop over itself
    drive = {'hairpin': _hairpin(), 'loop': ramp,
             'parallel': np.concatenate([_line(100.0), _line(100.0, np.pi, (100.37, 9.11, 0.4))]),
             'crossing': np.concatenate([_line(100.0), _line(100.0, np.pi / 2, (50.0, -50.0, 0.2))]),
             'alone': _arc(60.0, 0.3)}[case]
    road = road_under([drive], CFG.ground_offset)
    for cfg in (CFG, dataclasses.replace(CFG, mode=3)):
        shortcut = _corridor(drive, cfg=cfg, road=road)
        with monkeypatch.context() as m:
            m.setattr(corridor_module, 'other_pass', lambda *a, half_ray=None, takes=None: other_pass(*a, takes=takes))
            whole = _corridor(drive, cfg=cfg, road=road)
        np.testing.assert_array_equal(shortcut.keys, whole.keys)
        np.testing.assert_array_equal(shortcut.centroids, whole.centroids)
        if case != 'alone':  # the drive comes back: some candidates are another pass's, or the test shows nothing
            flat = _corridor(drive, cfg=cfg)
            assert len(whole) != len(flat) or not np.array_equal(whole.centroids, flat.centroids)


def test_cells_nearer_to_another_pass_beyond_the_narrowest_width_take_its_road_height():
    mode3 = dataclasses.replace(CFG, mode=3)  # no returns: the 20 m fallback, but only width_min (3 m) is sure
    a, b, road = _parallel_street(gap=12.0, rise=1.0)
    c = _corridor(a, cfg=mode3, road=road)
    lateral = c.centroids[:, 1] - 0.11
    mine, theirs = lateral < 6.0 - 0.25, lateral > 6.0 + 0.25
    np.testing.assert_allclose(c.centroids[mine, 2], -1.73)
    np.testing.assert_allclose(c.centroids[theirs, 2], -0.73)  # B's road height: the road under them
    inner = (c.centroids[:, 0] > 2.0) & (c.centroids[:, 0] < 98.0)
    assert np.all(np.abs(lateral[inner] - 12.0) > 2.5 - 1e-9)  # within width_min less half a cell of B: B's
    assert theirs.any() and lateral.max() == pytest.approx(20.0)  # past B the band goes on, on B's road


def _grid_cells_one_by_one(station, lateral, fill, n_stations):
    """The fill points' node rule written plainly: in order, each takes the nearest node within two nodes (ties
    in the order of the 4 x 4 neighbourhood) held by no station ray and no earlier fill point, else the nearest."""
    cell = np.stack([np.rint(station), np.rint(lateral)], axis=1).astype(np.int64)
    taken = {tuple(c) for c in cell[~fill].tolist()}
    for g in np.flatnonzero(fill):
        nodes = [(int(np.floor(station[g])) + di, int(np.floor(lateral[g])) + dj)
                 for di in range(-1, 3) for dj in range(-1, 3)]
        nodes = [n for n in nodes if 0 <= n[0] < n_stations]
        nodes.sort(key=lambda n: np.hypot(station[g] - n[0], lateral[g] - n[1]))  # stable: ties keep their order
        choice = next((n for n in nodes if n not in taken), nodes[0])
        taken.add(choice)
        cell[g] = choice
    return cell


@pytest.mark.parametrize('crowd', [0.1, 0.5, 2.0, 8.0])
def test_fill_points_take_the_nodes_the_sequential_rule_gives(crowd):
    """_grid_cells settles its fill points all at once; crowded fill points (up to eight per node, so that some
    find no free node and chains of them compete) must get exactly the nodes that taking them one by one gives."""
    from gdm_ros.stage1.corridor import _grid_cells

    rng = np.random.default_rng(int(crowd * 10))
    stations, half = 30, 6
    ray_i, ray_j = np.meshgrid(np.arange(stations), np.arange(-half, half + 1), indexing='ij')
    rays = rng.random(ray_i.size) < 0.7  # the rest of the nodes lost their world cell: free for fill points
    n_fill = int(crowd * ray_i.size)
    station = np.concatenate([ray_i.ravel()[rays], rng.uniform(0.0, stations - 1, n_fill)])
    lateral = np.concatenate([ray_j.ravel()[rays], np.round(rng.uniform(-half, half, n_fill) * 2) / 2])
    fill = np.concatenate([np.zeros(rays.sum(), dtype=bool), np.ones(n_fill, dtype=bool)])
    mix = rng.permutation(len(fill))  # station rays and fill points interleave in path order
    station, lateral, fill = station[mix], lateral[mix], fill[mix]
    expected = _grid_cells_one_by_one(station, lateral, fill, stations)
    np.testing.assert_array_equal(_grid_cells(station, lateral, fill, stations), expected)
    taken = np.unique(expected[fill], axis=0)
    assert len(taken) < fill.sum() or crowd < 1  # crowded: some fill points share a node (the rule's last resort)
