"""The radius outlier filter of stage 2 (sampling.isolated_radius): no point hangs alone, no sparse return is lost."""
from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.spatial import cKDTree

from gdm_ros.pipeline.imagine import imagine
from gdm_ros.stage2.denoising import _not_isolated
from gdm_ros.stage2.network import build_model
from gdm_ros.stage2.denoiser import TrainedDenoiser

from test_training import tiny_config


def test_a_point_alone_is_flagged_and_a_pair_is_not():
    pts = np.array([[0.0, 0, 0], [1.5, 0, 0], [10.0, 0, 0], [10.0, 0, 2.5]])
    np.testing.assert_array_equal(_not_isolated(pts, 2.0), [True, True, False, False])
    np.testing.assert_array_equal(_not_isolated(pts, 3.0), [True, True, True, True])
    assert _not_isolated(pts[:1], 2.0).tolist() == [False]


def test_the_filter_agrees_with_a_plain_radius_search_on_scattered_points():
    rng = np.random.default_rng(3)
    # dense clusters (most points share a cube with another) and a sparse haze of loners and near-pairs
    pts = np.concatenate([rng.normal(0, 0.4, (3000, 3)) + rng.uniform(-60, 60, (3000, 1)) * [1, 0.2, 0.05],
                          rng.uniform([-500, -30, -5], [500, 30, 40], (800, 3))]) + [3.1e5, 5.4e6, 80.0]
    for radius in (0.7, 2.0):
        dist, _ = cKDTree(pts).query(pts, k=2)
        np.testing.assert_array_equal(_not_isolated(pts, radius), dist[:, 1] < radius)


def test_imagined_maps_keep_no_isolated_point_but_every_return():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    cfg = tiny_config()
    model = TrainedDenoiser(build_model(cfg.model), cfg.schedule)   # untrained: wild points, many of them alone
    path = np.stack([np.arange(30.0), np.zeros(30), np.full(30, 1.7)], 1)
    sparse = np.array([[5.0, 3.0, 30.0], [12.0, -2.0, 0.5], [20.0, 2.5, 1.0]])  # one return 28 m up, alone
    base = cfg.replace(corridor=dataclasses.replace(cfg.corridor, ground_offset=1.7, mode=3))
    raw = imagine(path, sparse, base, model, seed=0)
    alone = ~_not_isolated(raw.points, 2.0)
    assert alone.sum() > 10
    kept = imagine(path, sparse, base.replace(sampling=dataclasses.replace(base.sampling, isolated_radius=2.0)),
                   model, seed=0)
    dist, _ = cKDTree(kept.points).query(sparse)
    assert np.all(dist == 0.0)                             # every return, even the lone one, is in the map
    others = np.ones(len(kept.points), dtype=bool)
    others[cKDTree(kept.points).query(sparse)[1]] = False
    assert _not_isolated(kept.points, 2.0)[others].all()
    assert len(kept.points) < len(raw.points)
