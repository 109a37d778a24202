"""The generation pipeline: tiling, density, determinism, input checks, and stage 2 through a real denoiser."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gdm_ros.config import CorridorConfig, GdmConfig, ImagineConfig, ModelConfig, SamplingConfig, ScheduleConfig
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.errors import Cancelled, GdmError, PathError, PointCloudError
from gdm_ros.pipeline.imagine import imagine, points_per_group
from gdm_ros.pipeline.chunks import iter_chunks
from gdm_ros.stage1.paths import resample_path


def _s_curve(length=400.0):
    x = np.arange(0.0, length, 0.5)
    return np.stack([x, 25.0 * np.sin(x / 40.0), 0.02 * x], axis=1)


def _cfg(mode=1, tile=60.0, ppm=40.0, **imagine_kw):
    return GdmConfig(corridor=CorridorConfig(mode=mode),
                     imagine=ImagineConfig(chunk_length=tile, points_per_meter=ppm, **imagine_kw),
                     # an untrained net: count every point
                     sampling=SamplingConfig(sampler='ddim', steps=2, isolated_radius=0.0))


@pytest.mark.parametrize('mode', [1, 2, 3])
def test_stage1_baseline_tiles_equal_one_corridor(mode):
    pos = _s_curve()
    rng = np.random.default_rng(0)
    sparse = pos[::4] + np.c_[rng.normal(0, 12, (len(pos[::4]), 2)), np.full(len(pos[::4]), 1.0)]
    cfg = _cfg(mode)
    m = imagine(pos, sparse, cfg, None, seed=4)
    assert len(np.unique(m.keys)) == len(m.keys)               # tiles never map a cell twice
    assert np.array_equal(m.points, m.centroids)               # model=None: the centroids themselves
    assert m.confidence.dtype == np.float32 and np.all(m.confidence == 0)
    assert m.points.dtype == np.float64 and m.points.shape[1] == 3
    # the tiles together are exactly the corridor of the whole path built in one go
    path = resample_path(pos)
    whole = build_corridor(path, cfg.corridor, sparse, np.random.default_rng([4, 0]))
    assert np.array_equal(m.centroids, whole.centroids)
    assert np.array_equal(m.stations, path.s) and len(m.width_left) == len(path)
    assert m.seconds > 0


def test_s_range_calls_with_skip_keys_join_like_one_call():
    pos = _s_curve(300.0)
    cfg = _cfg(1)
    whole = imagine(pos, None, cfg, None)
    first = imagine(pos, None, cfg, None, s_range=(0.0, 95.0))
    second = imagine(pos, None, cfg, None, s_range=(95.0, 1e9), skip_keys=first.keys)
    assert not np.isin(second.keys, first.keys).any()
    assert np.array_equal(np.sort(np.concatenate([first.keys, second.keys])), np.sort(whole.keys))
    assert first.stations.max() < 95.0 <= second.stations.min()
    assert len(imagine(pos, None, cfg, None, s_range=(0.0, 95.0), skip_keys=whole.keys).points) == 0


def test_points_per_group_preserves_density_per_metre():
    path = resample_path(_s_curve(200.0))
    c = build_corridor(path, dataclasses.replace(CorridorConfig(), mode=2), None, np.random.default_rng(1))
    counts = points_per_group(c, 333.3)
    assert counts.min() >= 0 and abs(counts.sum() - 333.3 * len(path)) < 0.005 * 333.3 * len(path)
    # wide stations spread their share over more groups
    i = c.cell[:, 0]
    total = c.width_left[i] + c.width_right[i]
    wide, narrow = total > np.percentile(total, 75), total < np.percentile(total, 25)
    assert total.max() - total.min() > 10
    assert counts[wide].mean() < counts[narrow].mean()


def test_tiles_pass_each_sparse_return_in_their_cells_exactly_once():
    pos = _s_curve(300.0)
    rng = np.random.default_rng(5)
    sparse = pos[::3] + np.c_[rng.uniform(-25, 25, (len(pos[::3]), 2)), np.full(len(pos[::3]), 2.0)]
    tiles = list(iter_chunks(pos, sparse, _cfg(3), seed=0))
    known = np.concatenate([t.known for t in tiles])
    keys = np.concatenate([t.corridor.keys for t in tiles])
    from gdm_ros.voxels import cell_keys
    inside = np.isin(cell_keys(sparse), keys)
    assert 0 < inside.sum() < len(sparse)
    assert len(known) == inside.sum() == len(np.unique(known, axis=0))


def test_a_cell_at_a_chunk_end_hears_the_returns_one_in_the_middle_does():
    from gdm_ros.stage2.conditioning import band_densities
    pos = np.stack([np.arange(0.0, 400.0, 0.5), np.zeros(800), np.zeros(800)], axis=1)
    rng = np.random.default_rng(3)
    sparse = np.c_[rng.uniform(0, 400, 160), rng.uniform(-20, 20, 160), rng.uniform(0, 15, 160)]
    edges = ModelConfig().height_bands

    def heard(chunk_length):
        cfg = _cfg(3, tile=chunk_length)
        rows = {}
        for chunk in iter_chunks(pos, sparse, cfg, seed=0):
            seen = band_densities(chunk.corridor, chunk.near, edges, cfg.sampling.kind_reach)
            rows.update(zip(chunk.corridor.keys.tolist(), seen))
        return rows

    chunked, whole = heard(100.0), heard(1000.0)
    assert len(chunked) == len(whole) > 0
    gap = max(float(np.abs(chunked[k] - whole[k]).max()) for k in whole)
    assert gap < 1e-9 and sum(float(v.sum()) for v in whole.values()) > 0


@pytest.mark.parametrize('bad, err', [
    (np.zeros((10, 2)), PathError),
    (np.array([[0, 0, 0], [np.inf, 0, 0], [3, 0, 0.0]]), PathError),
    (np.zeros((3, 3)), PathError),   # no extent at all
])
def test_bad_paths_raise_path_error(bad, err):
    with pytest.raises(err):
        imagine(bad, None, _cfg(), None)


def test_bad_sparse_and_seed_raise_clear_errors():
    pos = _s_curve(50.0)
    with pytest.raises(PointCloudError, match='shape'):
        imagine(pos, np.zeros((5, 4)), _cfg(3), None)
    with pytest.raises(PointCloudError, match='not finite'):
        imagine(pos, np.array([[0.0, np.nan, 0.0]]), _cfg(3), None)
    with pytest.raises(GdmError, match='seed'):
        imagine(pos, None, _cfg(), None, seed=-1)
    with pytest.raises(GdmError, match='model'):
        imagine(pos, None, _cfg(), model='not a model')


def _tiny_model():
    """A real (untrained, tiny) GroupDenoiser from gdm_ros.stage2.network with the default schedule."""
    torch = pytest.importorskip('torch')
    from gdm_ros.stage2.denoiser import TrainedDenoiser
    from gdm_ros.stage2.network import build_model
    torch.manual_seed(0)
    return TrainedDenoiser(build_model(ModelConfig(hidden=8, grid_channels=4, grid_layers=1, time_embed=8,
                                                   preconditioning='none', height_bands=(), return_reach=0)),
                           ScheduleConfig())


def test_a_bare_network_is_refused_and_should_stop_cancels():
    model = _tiny_model()
    pos = _s_curve(60.0)
    with pytest.raises(GdmError, match='Denoiser'):
        imagine(pos, None, _cfg(), model.network)
    with pytest.raises(Cancelled):
        imagine(pos, None, _cfg(), model, should_stop=lambda: True)


def test_stage2_density_determinism_and_confidence():
    model = _tiny_model()
    pos = _s_curve(150.0)
    cfg = _cfg(1, tile=50.0, ppm=30.0)
    a = imagine(pos, None, cfg, model, seed=11)
    b = imagine(pos, None, cfg, model, seed=11)
    c = imagine(pos, None, cfg, model, seed=12)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.confidence, b.confidence)
    assert not np.array_equal(a.points, c.points)
    per_metre = len(a.points) / len(a.stations)
    assert abs(per_metre - 30.0) < 0.03 * 30.0
    assert a.confidence.dtype == np.float32 and a.confidence.min() >= 0 and a.confidence.max() <= 1
    assert a.group.min() >= 0 and a.group.max() < len(a.centroids) and (np.diff(a.group) >= 0).all()
    assert np.isfinite(a.points).all()


def test_stage2_loop_costs_no_extra_points():
    model = _tiny_model()
    th = np.linspace(0, 4 * np.pi, 1200)
    lap2 = np.stack([50 * np.cos(th), 50 * np.sin(th), np.zeros_like(th)], axis=1)
    lap1 = lap2[:600]
    cfg = _cfg(1, tile=100.0, ppm=10.0)
    one, two = imagine(lap1, None, cfg, model), imagine(lap2, None, cfg, model)
    assert len(two.points) < 1.05 * len(one.points)


def test_stage2_mode3_passes_known_returns_through():
    model = _tiny_model()
    x = np.arange(0.0, 120.0, 0.5)
    pos = np.stack([x, np.full_like(x, 0.3), np.zeros_like(x)], axis=1)
    rng = np.random.default_rng(2)
    idx = rng.choice(len(pos), 25, replace=False)
    sparse = pos[idx] + np.c_[np.zeros(25), rng.uniform(-9, 9, 25), np.full(25, 1.0)]
    cfg = _cfg(3, tile=60.0, ppm=30.0)
    m = imagine(pos, sparse, cfg, model, seed=0)
    hit = np.isin(m.points.view([('', m.points.dtype)] * 3).ravel(), sparse.view([('', sparse.dtype)] * 3).ravel())
    from gdm_ros.voxels import cell_keys
    inside = np.isin(cell_keys(sparse), m.keys)   # returns beyond the estimated widths lie in no group
    assert inside.sum() >= 5 and hit.sum() == inside.sum()
    assert np.all(m.confidence[hit] == 1.0)
    off = dataclasses.replace(cfg, imagine=dataclasses.replace(cfg.imagine, sparse_constraint=False))
    m2 = imagine(pos, sparse, off, model, seed=0)
    assert not np.isin(m2.points.view([('', m2.points.dtype)] * 3).ravel(),
                       sparse.view([('', sparse.dtype)] * 3).ravel()).any()
