"""Sparse returns drawn from scans: over the map they make (one per voxel) or over the returns themselves."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.datasets import scan_draws
from gdm_ros.errors import ConfigError


def _ground_and_wall(seed: int):
    """Two scans: 200 ground voxels (0.25 m) hit 100 times each and a wall seen once per voxel, half of it new in
    the second scan, which re-observes the first's voxels with other returns."""
    rng = np.random.default_rng(seed)
    cells = np.stack(np.meshgrid(np.arange(20), np.arange(10), indexing='ij'), -1).reshape(-1, 2) * 0.25
    ground = np.repeat(np.column_stack([cells, np.zeros(len(cells))]), 100, axis=0)
    wall = np.column_stack([np.full(200, 10.0), np.arange(200) * 0.25, np.ones(200)])
    scans = []
    for frame, wall_part in ((3, wall[:100]), (4, wall)):
        pts = np.concatenate([ground, wall_part])
        scans.append((frame, pts + rng.uniform(0.01, 0.2, pts.shape)))  # inside each voxel
    return scans


def test_map_draw_weighs_space_and_returns_draw_weighs_returns(monkeypatch):
    on_wall = {}
    for draw in ('map', 'returns'):
        rng = np.random.default_rng(1)
        fn = (lambda s, r: scan_draws.draw_over_voxels(s, 100, 0.25, r)) if draw == 'map' else \
            (lambda s, r: scan_draws.draw_over_returns(s, 100, r))
        pts, frames = fn(iter(_ground_and_wall(0)), rng)
        assert len(pts) == 100 and set(frames) <= {3, 4}
        on_wall[draw] = np.mean(pts[:, 0] > 5.0)
    assert 0.35 < on_wall['map'] < 0.65  # 200 wall voxels of 400
    assert on_wall['returns'] < 0.05  # 300 wall returns of 40,300

    # More asked than held: every voxel once, with the point and frame of the first scan that saw it, also when
    # the held voxels are merged scan by scan (a long stop's bound on memory).
    scans = _ground_and_wall(0)
    for merge_rows in (scan_draws._MERGE_ROWS, 50):
        monkeypatch.setattr(scan_draws, '_MERGE_ROWS', merge_rows)
        pts, frames = scan_draws.draw_over_voxels(iter(scans), 1000, 0.25, np.random.default_rng(2))
        assert len(pts) == 400
        first_seen = {tuple(np.floor(p / 0.25).astype(int)): (f, p) for f, s in reversed(scans) for p in s[::-1]}
        for p, f in zip(pts, frames):
            want_frame, want_point = first_seen[tuple(np.floor(p / 0.25).astype(int))]
            assert f == want_frame
            np.testing.assert_array_equal(p, want_point)



@pytest.mark.parametrize('field, value', [('per_block', 0), ('block_length', 0.0), ('min_range', 90.0),
                                          ('max_lateral', -1.0), ('draw', 'ground'), ('voxel', float('nan'))])
def test_bad_settings_name_their_field(field, value):
    with pytest.raises(ConfigError) as exc:
        scan_draws.ScanDraw(**{field: value}).check()
    assert exc.value.key == field


def test_a_sequence_draws_from_its_scan_maps_as_the_converter_draws_from_its_blocks(tmp_path):
    from test_kitti360_to_bag import make_kitti_root

    from gdm_ros.datasets.kitti360 import Kitti360Drive
    from gdm_ros.evaluation.runs import RunSpec, fingerprint
    from gdm_ros.evaluation.sequences import Sequence
    from gdm_ros.config import GdmConfig
    from gdm_ros.errors import GdmError

    drive = Kitti360Drive(make_kitti_root(tmp_path / 'kitti360'), 3)
    frames, poses = drive.poses.frames, drive.poses.poses
    options = scan_draws.ScanDraw(voxel=0.5)
    maps = scan_draws.stretch_maps(drive, frames, poses, [(0.0, 150.0), (150.0, 300.0), (400.0, 500.0)], options)
    assert len(maps[0]) > 0 and len(maps[1]) > 0 and len(maps[2]) == 0  # the drive is 195 m long
    assert len(np.unique(np.floor(maps[0] / 0.5), axis=0)) == len(maps[0])  # one return per voxel
    # the converter's map draw of each block picks among that block's map
    drawn = scan_draws.sample_sparse(drive, frames, poses, options, np.random.default_rng(0))
    pool = np.concatenate(maps[:2])
    for _, pts in drawn:
        assert all(np.any(np.all(pool == p, axis=1)) for p in pts)

    gt = np.zeros((10, 3))
    seq = Sequence('b', drive.name, drive.poses.positions, 1.0, gt, [gt], scan_points=maps[:2])
    a, b = seq.sparse(20, 0, 'scans'), seq.sparse(20, 1, 'scans')
    assert len(a) == 40 and not np.array_equal(a, b)
    np.testing.assert_array_equal(a, seq.sparse(20, 0, 'scans'))
    assert np.all(seq.sparse(5, 0) == 0.0)  # the ground-truth draw is unchanged
    with pytest.raises(GdmError, match='without the maps of its scans'):
        Sequence('c', drive.name, drive.poses.positions, 1.0, gt, [gt]).sparse(5, 0, 'scans')
    with pytest.raises(GdmError, match='sparse source'):
        seq.sparse(5, 0, 'lidar')
    config = GdmConfig()
    keys = {fingerprint(RunSpec(seq, 'gdm', 3, config, 50, 0, source), 'ckpt') for source in ('map', 'scans')}
    assert len(keys) == 2
    assert fingerprint(RunSpec(seq, 'gdm', 3, config), 'ckpt') in keys  # the map draw's key as before


def test_training_blocks_carry_the_map_of_their_drives_scans(tmp_path):
    from test_kitti360_to_bag import DRIVE, make_kitti_root

    from gdm_ros.cli.train import load_training_blocks
    from gdm_ros.datasets.blocks import BlockMap, save_block
    from gdm_ros.datasets.kitti360 import Kitti360Drive
    from gdm_ros.errors import GdmError

    root = make_kitti_root(tmp_path / 'kitti360')
    drive = Kitti360Drive(root, DRIVE)
    folder = tmp_path / 'blocks' / DRIVE  # a block folder is named after its drive, as gdm_blocks writes it
    folder.mkdir(parents=True)
    ranges = [(0.0, 150.0), (150.0, 195.0)]
    for k, s_range in enumerate(ranges):
        save_block(folder / f'block_{k:05d}.npz', BlockMap(
            points=np.zeros((10, 3), np.float32), origin=np.zeros(3), path=drive.poses.positions,
            frames=np.arange(5, dtype=np.int64), ground_offset=1.0, s_range=np.array(s_range)))
    draw = scan_draws.ScanDraw()
    blocks, recipe = load_training_blocks(folder, (root, draw))
    want = scan_draws.stretch_maps(drive, drive.poses.frames, drive.poses.poses, ranges, draw)
    for block, points in zip(blocks, want):
        np.testing.assert_array_equal(block.scan_points, points)
    assert recipe['scans']['root'] == str(root) and recipe['scans']['voxel'] == draw.voxel
    assert all(b.scan_points is None for b in load_training_blocks(folder)[0])

    save_block(folder / 'block_00002.npz', BlockMap(points=np.zeros((10, 3), np.float32), origin=np.zeros(3),
                                                    path=drive.poses.positions, frames=np.arange(5, dtype=np.int64),
                                                    ground_offset=1.0))
    with pytest.raises(GdmError, match='without its s_range'):
        load_training_blocks(folder, (root, draw))
