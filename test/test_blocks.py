"""Block maps: 50,000 FPS points within 40 m of the block path, manifest, resumable, malformed files."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gdm_ros.config import BlocksConfig
from gdm_ros.datasets.blocks import (BlockMap, block_radius, block_ranges, build_blocks, farthest_point_sample,
                                     list_blocks, load_block, save_block)
from gdm_ros.datasets.kitti360 import Kitti360Drive
from gdm_ros.voxels import first_per_voxel
from gdm_ros.datasets.synth.lidar import LidarModel, PushbroomModel
from gdm_ros.datasets.synth.world import DriveRecipe, write_drive
from gdm_ros.errors import DataFormatError, PathError

RECIPE = DriveRecipe(9, 'blocks-test', (('procedural', 21, 100.0),), scene_seed=9, scan_spacing=2.0)
CFG = BlocksConfig(block_length=45.0)


# Writing this drive (ray-cast scans) takes seconds: the tests that use it are marked slow.
@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp('world')
    write_drive(root, RECIPE, lidar=LidarModel(beams=32, azimuth_step_deg=1.0),
                pushbroom=PushbroomModel(angle_step_deg=2.0, lines_per_meter=1.0))
    return Kitti360Drive(root, RECIPE.drive)


@pytest.fixture(scope='module')
def blocks(drive, tmp_path_factory):
    out = tmp_path_factory.mktemp('blocks')
    return out, build_blocks(drive, out, CFG)


@pytest.mark.slow
def test_blocks_hold_50000_points_within_40m_of_their_path(drive, blocks):
    out, files = blocks
    assert files == list_blocks(out) and len(files) == 2
    for f in files:
        b = load_block(f)
        assert b.points.shape == (50000, 3) and b.points.dtype == np.float32
        world = b.points_world()
        assert world.dtype == np.float64
        dist, _ = cKDTree(b.path[:, :2]).query(world[:, :2])
        assert dist.max() <= 40.0 + 1e-3
        assert len(np.unique(b.points, axis=0)) == 50000  # FPS picks distinct points
        np.testing.assert_allclose(np.linalg.norm(np.diff(b.path, axis=0), axis=1), 1.0, atol=0.05)
        assert b.ground_offset == pytest.approx(drive.ground_offset)
        assert set(b.frames) <= set(drive.frames_with_scans)
        assert b.labels is not None and b.labels.shape == (50000,)
    manifest = json.loads((out / 'manifest.json').read_text())
    assert manifest['complete'] and [e['file'] for e in manifest['blocks']] == [f.name for f in files]
    assert manifest['config']['num_points'] == 50000


@pytest.mark.slow
def test_block_points_come_from_scans_within_range(drive, blocks):
    _, files = blocks
    b = load_block(files[0])
    sensors = np.stack([drive.velo_to_world(f)[:3, 3] for f in b.frames])
    dist, _ = cKDTree(sensors).query(b.points_world())
    assert dist.max() <= 80.0 + 1e-3


@pytest.mark.slow
def test_build_is_resumable_and_checks_settings(drive, blocks):
    out, files = blocks
    mtimes = [f.stat().st_mtime_ns for f in files]
    files[1].unlink()
    again = build_blocks(drive, out, CFG)
    assert again == files and files[0].stat().st_mtime_ns == mtimes[0] and files[1].is_file()
    with pytest.raises(DataFormatError, match='other settings'):
        build_blocks(drive, out, BlocksConfig(block_length=45.0, radius=30.0))


@pytest.mark.slow
def test_block_ranges_and_short_drive(drive, tmp_path):
    assert block_ranges(320.0, BlocksConfig()) == [(0.0, 150.0), (150.0, 300.0)]
    assert len(block_ranges(1199.6, BlocksConfig())) == 8 and len(block_ranges(1190.0, BlocksConfig())) == 7
    assert block_ranges(320.0, BlocksConfig(stride=75.0))[-1] == (150.0, 300.0)
    with pytest.raises(PathError, match='shorter than one block'):
        build_blocks(drive, tmp_path, BlocksConfig(block_length=5000.0))


@pytest.mark.slow
def test_too_few_points_is_a_clear_error(drive, tmp_path):
    with pytest.raises(DataFormatError, match='fewer than num_points'):
        build_blocks(drive, tmp_path, BlocksConfig(block_length=45.0, num_points=5_000_000))


def _first_per_block_voxel(points, voxel):
    """The blocks' voxel filter written out: voxels anchored at the cloud's lowest point, one flat key each."""
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = keys.max(axis=0) + 1
    _, first = np.unique((keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2], return_index=True)
    return np.sort(first)


def test_voxel_filter_and_fps():
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.normal(0, 0.01, (5000, 3)), rng.uniform(-10, 10, (500, 3))])
    keep = first_per_voxel(pts, 0.1, origin=pts.min(axis=0))
    assert len(keep) < 1000  # the dense clump collapses to a few voxels
    np.testing.assert_array_equal(keep, _first_per_block_voxel(pts, 0.1))
    pick = farthest_point_sample(pts, 200)
    assert len(np.unique(pick)) == 200
    np.testing.assert_array_equal(farthest_point_sample(pts, 200), pick)  # deterministic
    # FPS spreads out: far fewer picks inside the clump than a random draw would make
    in_clump = (np.linalg.norm(pts[pick], axis=1) < 0.1).sum()
    assert in_clump < 10
    with pytest.raises(ValueError):
        farthest_point_sample(pts[:10], 20)


def test_block_radius_is_the_manifests_and_a_broken_manifest_a_clear_error(tmp_path):
    assert block_radius(tmp_path) == BlocksConfig().radius  # no manifest
    (tmp_path / 'manifest.json').write_text(json.dumps({'config': {'radius': 25.0}}))
    assert block_radius(tmp_path) == 25.0
    (tmp_path / 'manifest.json').write_text('{not json')
    with pytest.raises(DataFormatError, match='not JSON'):
        block_radius(tmp_path)


def test_malformed_block_files(tmp_path):
    with pytest.raises(DataFormatError, match='not found'):
        load_block(tmp_path / 'block_00000.npz')
    (tmp_path / 'junk.npz').write_bytes(b'not a zip')
    with pytest.raises(DataFormatError, match='not a block file'):
        load_block(tmp_path / 'junk.npz')
    np.savez(tmp_path / 'missing.npz', points=np.zeros((3, 3), np.float32))
    with pytest.raises(DataFormatError, match="missing array 'origin'"):
        load_block(tmp_path / 'missing.npz')
    np.savez(tmp_path / 'shape.npz', points=np.zeros((3, 2)), origin=np.zeros(3), path=np.zeros((2, 3)),
             frames=np.zeros(1, np.int64), ground_offset=2.0)
    with pytest.raises(DataFormatError, match=r'points must be \(N, 3\)'):
        load_block(tmp_path / 'shape.npz')
    ok = BlockMap(points=np.ones((4, 3), np.float32), origin=np.array([1e6, 2e6, 3.0]), path=np.zeros((2, 3)),
                  frames=np.arange(2), ground_offset=2.2)
    save_block(tmp_path / 'ok.npz', ok)
    back = load_block(tmp_path / 'ok.npz')
    np.testing.assert_array_equal(back.points_world(), np.ones((4, 3)) + [1e6, 2e6, 3.0])
    assert back.labels is None
