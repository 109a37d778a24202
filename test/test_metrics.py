"""Chamfer distance and sparse-voxel IoU on cases with known answers."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import PointCloudError
from gdm_ros.metrics import chamfer_distance, evaluate, iou, nearest_distances
from gdm_ros.voxels import occupied_voxel_keys


def _grid(n=20, step=1.0):
    g = np.arange(n) * step
    return np.stack(np.meshgrid(g, g, g, indexing='ij'), axis=-1).reshape(-1, 3)


def test_identical_clouds():
    pts = np.random.default_rng(0).uniform(-50, 50, (5000, 3))
    out = evaluate(pts, pts.copy())
    assert out['cd'] == 0.0 and out['cd_gt_to_gen'] == 0.0
    assert out['iou_6'] == out['iou_4'] == out['iou_2'] == 1.0
    assert set(out) == {'cd', 'cd_gt_to_gen', 'cd_gen_to_gt', 'iou_6', 'iou_4', 'iou_2'}


def test_shift_by_known_distance():
    gt = _grid(12, step=1.0)
    gen = gt + [0.3, 0.0, 0.0]  # nearest neighbour is the shifted copy (0.3 < 0.5 step)
    assert chamfer_distance(gt, gen) == pytest.approx(0.3)
    # A cloud of voxel centres shifted by exactly one voxel along x: the first slab is lost, a new one appears.
    centres = _grid(10, step=2.0) + 1.0
    shifted = centres + [2.0, 0.0, 0.0]
    assert iou(centres, shifted, 2.0) == pytest.approx(900 / 1100)   # |G & P| = 9 slabs of 100, |G | P| = 11
    # 4 m voxels: x = 1..19 occupy voxels 0..4, x = 3..21 occupy 0..5 (absolute grid floor(x / 4)); y, z 5 each
    assert iou(centres, shifted, 4.0) == pytest.approx(125 / 150)


def test_asymmetric_terms():
    gt = np.zeros((1, 3))
    gen = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    out = evaluate(gt, gen)
    assert out['cd_gt_to_gen'] == 0.0 and out['cd_gen_to_gt'] == pytest.approx(1.5)
    assert out['cd'] == pytest.approx(0.75)


def test_disjoint_voxels_give_zero_iou():
    a = _grid(5, step=1.0)
    b = a + 100.0
    assert iou(a, b, 2.0) == 0.0 and iou(a, b, 6.0) == 0.0


def test_iou_matches_a_set_computation_and_is_sparse():
    rng = np.random.default_rng(1)
    a = rng.uniform(-30, 30, (3000, 3))
    b = a[:2000] + rng.normal(0, 1.5, (2000, 3))
    for v in (2.0, 4.0, 6.0):
        sa = {tuple(k) for k in np.floor(a / v).astype(int)}
        sb = {tuple(k) for k in np.floor(b / v).astype(int)}
        assert iou(a, b, v) == pytest.approx(len(sa & sb) / len(sa | sb))
    # maps kilometres apart in two corners cost two voxels, not a dense grid between them
    far = np.array([[0.0, 0, 0], [1e6, 1e6, 10.0]])
    assert len(occupied_voxel_keys(far, 0.5)) == 2
    assert iou(far, far + [0.1, 0, 0], 0.5) == 1.0


def test_huge_coordinates_use_row_keys_and_agree():
    rng = np.random.default_rng(2)
    a = rng.uniform(0, 100, (500, 3))
    b = a + rng.normal(0, 2, (500, 3))
    offset = np.array([3e7, -2e7, 0.0])  # beyond 2^21 voxels of 2 m from the origin
    assert occupied_voxel_keys(a + offset, 2.0).dtype == np.int64  # keys are relative to the cloud's own minimum
    assert iou(a + offset, b + offset, 0.01) == pytest.approx(iou(a, b, 0.01))
    big = np.array([[0.0, 0, 0], [1e7, 0, 0]])
    assert occupied_voxel_keys(big, 1.0).dtype.names is not None  # span > 2^21 voxels: structured rows


@pytest.mark.parametrize('gt, gen', [
    (np.zeros((0, 3)), np.zeros((3, 3))),
    (np.zeros((3, 3)), np.zeros((0, 3))),
    (np.zeros((3, 2)), np.zeros((3, 3))),
    (np.array([[0, 0, np.nan]]), np.zeros((3, 3))),
])
def test_empty_or_malformed_input_is_a_clear_error(gt, gen):
    with pytest.raises(PointCloudError):
        evaluate(gt, gen)


def test_bad_voxel_size():
    with pytest.raises(PointCloudError, match='voxel'):
        iou(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)


@pytest.mark.slow
def test_large_clouds():
    rng = np.random.default_rng(3)
    gt = rng.uniform(0, 1000, (400_000, 3)) * [1, 1, 0.02]
    gen = gt + [0.05, 0.0, 0.0]
    out = evaluate(gt, gen)
    assert out['cd'] <= 0.05 + 1e-9 and out['cd'] > 0.02
    assert out['iou_2'] > 0.9
    d = nearest_distances(gt, gen[:10])
    assert d.shape == (10,) and (d <= 0.05 + 1e-9).all()
