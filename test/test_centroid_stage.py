"""The learned centroid stage: profile raster, conditions, sampling, groups, imagine() integration."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gdm_ros.centroid_stage import (HEIGHT_EDGES, NUM_BINS, NUM_CONDITIONS, SPARSE_MIN_COUNT, CentroidNet,
                                    CentroidNetConfig, condition_grid, decode_profile, learned_stage,
                                    load_centroid_stage, rasterise_profile, save_centroid_stage, widen_corridor)
from gdm_ros.centroid_training import cluster_groups
from gdm_ros.config import CorridorConfig, DiffusionConfig, GdmConfig, ModelConfig
from gdm_ros.corridor import build_corridor
from gdm_ros.errors import CheckpointError
from gdm_ros.imagine import imagine
from gdm_ros.model import build_model
from gdm_ros.paths import resample_path

GROUND = 2.0
HALF = 12


def _straight(length: float = 30.0) -> np.ndarray:
    x = np.arange(0.0, length + 0.5, 0.5)
    return np.stack([x, np.zeros_like(x), np.full_like(x, GROUND)], axis=1)


@pytest.fixture()
def stage_file(tmp_path):
    torch.manual_seed(0)
    net = CentroidNet(CentroidNetConfig(channels=8, layers=2, time_embed=8, half_cols=HALF))
    return save_centroid_stage(tmp_path / 'centroid.pt', net, DiffusionConfig(), {'note': 'untrained, for tests'})


def _corridor(path, mode=1, sparse=None, width=8.0):
    cfg = CorridorConfig(mode=mode, width=width, width_max=float(HALF), ground_offset=GROUND)
    corr = build_corridor(path, cfg, sparse, np.random.default_rng(0))
    return widen_corridor(corr, path, cfg, None, None), cfg


def test_profile_raster_counts_and_heights_round_trip():
    path = resample_path(_straight(), spacing=1.0)
    # 10 points 12 m up, 5 m left of station 10; 3 road points 2 m right of station 4
    pts = np.array([[10.0, 5.0, 12.0]] * 10 + [[4.0, -2.0, 0.1]] * 3)
    prof = rasterise_profile(pts, path, GROUND, HALF)
    assert prof.shape == (len(path), 2 * HALF + 1, 2 * NUM_BINS) and prof.dtype == np.float32
    counts, heights = decode_profile(prof)
    b12 = int(np.searchsorted(HEIGHT_EDGES, 12.0, side='right') - 1)
    assert counts[10, HALF + 5, b12] == pytest.approx(10.0, rel=1e-4)
    assert heights[10, HALF + 5, b12] == pytest.approx(12.0, abs=1e-4)
    assert counts[4, HALF - 2].sum() == pytest.approx(3.0, rel=1e-4)
    assert counts.sum() == pytest.approx(13.0, rel=1e-4)
    assert np.all(heights >= HEIGHT_EDGES[0]) and np.all(heights <= HEIGHT_EDGES[-1])


def test_condition_grid_marks_sparse_return_in_its_cell_and_bin():
    path = resample_path(_straight(), spacing=1.0)
    wl, wr = np.full(len(path), 6.0), np.full(len(path), 3.0)
    cond = condition_grid(path, wl, wr, np.array([[15.0, 8.0, 12.0]]), GROUND, HALF)  # 12 m above the road
    assert cond.shape == (len(path), 2 * HALF + 1, NUM_CONDITIONS)
    sparse = cond[..., 4:]
    assert sparse.sum() == 1.0
    b = int(np.searchsorted(HEIGHT_EDGES, 12.0, side='right') - 1)
    assert sparse[15, HALF + 8, b] == 1.0
    assert cond[0, HALF + 6, 1] == 1.0 and cond[0, HALF + 7, 1] == 0.0 and cond[0, HALF - 4, 1] == 0.0


def test_learned_stage_shapes_ranges_and_sparse_return_above_ground(stage_file):
    stage = load_centroid_stage(stage_file)
    path = resample_path(_straight(), spacing=1.0)
    ret = np.array([[15.0, 8.0, 12.0]])  # the road is at z = 0 (path z - ground offset): 12 m up, 8 m left
    corr, _ = _corridor(path)
    raised, groups = learned_stage(corr, ret, stage, np.random.default_rng(3), 333.3, GROUND, steps=3)
    h = len(groups)
    assert groups.parent.shape == groups.bin.shape == groups.height.shape == groups.counts.shape == (h,)
    assert np.all((groups.parent >= 0) & (groups.parent < len(corr)))
    assert np.all((groups.bin >= 0) & (groups.bin < NUM_BINS))
    assert np.all((groups.height >= HEIGHT_EDGES[0]) & (groups.height <= HEIGHT_EDGES[-1]))
    lo, hi = HEIGHT_EDGES[groups.bin], HEIGHT_EDGES[groups.bin + 1]
    assert np.all((groups.height >= lo - 1e-9) & (groups.height <= hi + 1e-9))
    assert np.all(groups.counts >= 0)
    assert raised.centroids.shape == (h, 3) and np.all(raised.height == 0.0)
    np.testing.assert_allclose(raised.centroids[:, 2], corr.centroids[groups.parent, 2] + groups.height)
    # the return's cell holds a group within the return's bin, near the return
    d = np.linalg.norm(raised.centroids - ret[0], axis=1)
    near = int(np.argmin(d))
    assert d[near] < 4.0
    assert groups.bin[near] == int(np.searchsorted(HEIGHT_EDGES, 12.0, side='right') - 1)
    assert groups.counts[near] >= int(SPARSE_MIN_COUNT) - 1


def test_learned_stage_is_deterministic_for_a_seed(stage_file):
    stage = load_centroid_stage(stage_file)
    path = resample_path(_straight(), spacing=1.0)
    corr, _ = _corridor(path)
    a = learned_stage(corr, None, stage, np.random.default_rng(5), 333.3, GROUND, steps=3)[1]
    b = learned_stage(corr, None, stage, np.random.default_rng(5), 333.3, GROUND, steps=3)[1]
    c = learned_stage(corr, None, stage, np.random.default_rng(6), 333.3, GROUND, steps=3)[1]
    assert np.array_equal(a.parent, b.parent) and np.array_equal(a.height, b.height)
    assert np.array_equal(a.counts, b.counts)
    assert not (len(a) == len(c) and np.array_equal(a.height, c.height))


def test_missing_or_wrong_centroid_file_raises(tmp_path):
    with pytest.raises(CheckpointError):
        load_centroid_stage(tmp_path / 'absent.pt')
    bad = tmp_path / 'bad.pt'
    torch.save({'format': 'something else'}, bad)
    with pytest.raises(CheckpointError):
        load_centroid_stage(bad)


def test_cluster_groups_frame_groups_at_their_height():
    path = resample_path(_straight(), spacing=1.0)
    corr, _ = _corridor(path)
    rng = np.random.default_rng(0)
    wall = np.stack([rng.uniform(5, 25, 400), np.full(400, 6.0) + rng.uniform(-0.3, 0.3, 400),
                     rng.uniform(3.5, 7.5, 400)], axis=1)
    road = np.stack([rng.uniform(5, 25, 400), rng.uniform(-3, 3, 400), np.zeros(400)], axis=1)
    g = cluster_groups(np.concatenate([wall, road]), corr)
    assert g.counts.sum() == 800 and len(g.origin) == len(g)
    up = g.origin[:, 2] - corr.centroids[0, 2]
    assert np.all((up > 3.0) | (np.abs(up) < 1e-9))
    assert np.all(np.abs(g.local[:, 2]) < 4.5)  # within a bin of the group's origin


def test_imagine_learned_variant_end_to_end(stage_file):
    cfg = GdmConfig()
    cfg = cfg.replace(corridor=dataclasses.replace(cfg.corridor, mode=3, width_max=float(HALF), width=6.0,
                                                   ground_offset=GROUND),
                      imagine=dataclasses.replace(cfg.imagine, centroid_stage='learned', points_per_meter=30.0,
                                                  centroid_checkpoint=str(stage_file), centroid_steps=2),
                      diffusion=dataclasses.replace(cfg.diffusion, steps=2))
    model = build_model(ModelConfig(hidden=8, grid_channels=8, grid_layers=1, time_embed=8))
    sparse = np.array([[12.0, 5.0, 9.0], [20.0, -4.0, 0.2]])
    out = imagine(_straight(40.0), sparse, cfg, model, seed=1)
    again = imagine(_straight(40.0), sparse, cfg, model, seed=1)
    assert np.array_equal(out.points, again.points)
    assert out.points.shape[1] == 3 and np.isfinite(out.points).all()
    assert np.all((out.confidence >= 0) & (out.confidence <= 1))
    assert len(np.unique(out.keys)) == len(out.keys)
    assert np.all((out.group >= 0) & (out.group < len(out.keys)))
    for p in sparse:  # the returns are in the map
        assert np.min(np.linalg.norm(out.points - p, axis=1)) < 1e-9
    # the band reaches width_max although Mode 3 widths are smaller
    assert np.abs(out.centroids[:, 1]).max() >= HALF - 1
