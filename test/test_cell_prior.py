"""The cell prior (model.height_bands): closed-form checks of its parts, its training data and the sampler's use."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gdm_ros.stage2.cell_prior import (CellEstimate, PriorBatch, PriorOutput, band_bounds, band_labels, draw_labels,
                                       gather, prior_loss, reallocate_points, scatter_mean, sparse_hints)
from gdm_ros.training.checkpoints import load_checkpoint, save_checkpoint
from gdm_ros.config import SamplingConfig, config_from_dict
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage2.denoising import denoise_groups
from gdm_ros.stage2.denoiser import BandedDenoiser, TrainedDenoiser
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.errors import CheckpointError, ConfigError, GdmError
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.stage2.network import GroupBatch, build_model
from gdm_ros.stage1.paths import resample_path
from gdm_ros.training.crops import TrainingData
from gdm_ros.training.loop import train

from test_training import synth_block, tiny_config

EDGES = (0.5, 3.0)


def test_band_labels_follow_the_edges_half_open():
    h = np.array([-2.0, 0.0, 0.4999, 0.5, 2.9, 3.0, 35.0])
    assert band_labels(h, EDGES).tolist() == [0, 0, 0, 1, 1, 2, 2]
    assert band_labels(torch.tensor(h), EDGES).tolist() == [0, 0, 0, 1, 1, 2, 2]


def test_sparse_hints_mark_the_band_of_each_return_in_its_cell():
    hints = sparse_hints(np.array([2, 0, -1, 2]), np.array([0.1, 5.0, 9.0, 1.0]), 3, EDGES)
    assert hints.shape == (3, 3)
    expected = np.zeros((3, 3), dtype=np.float32)
    expected[2, 0] = expected[0, 2] = expected[2, 1] = 1.0
    np.testing.assert_array_equal(hints, expected)


def test_scatter_mean_averages_shared_cells_and_gather_reads_them_back():
    values = torch.tensor([[1.0], [3.0], [5.0]])
    cell = torch.tensor([[0, 1], [0, 1], [1, 0]])
    sample = torch.tensor([0, 0, 1])
    grid, flat = scatter_mean(values, cell, sample, 2, (2, 2))
    assert grid.shape == (2, 1, 2, 2)
    assert grid[0, 0, 0, 1] == 2.0 and grid[1, 0, 1, 0] == 5.0 and float(grid.sum()) == 7.0
    assert gather(grid, flat).flatten().tolist() == [2.0, 2.0, 5.0]


def test_prior_loss_is_smallest_at_the_count_weighted_shares_and_the_mean_count():
    # two identical cells (same logits and rate): counts per band (3, 1, 0) and (1, 1, 4)
    counts = torch.tensor([[3.0, 1.0, 0.0], [1.0, 1.0, 4.0]])
    best_shares = counts.sum(0) / counts.sum()           # (4, 2, 4) / 10
    best_rate = counts.sum(1).mean()                     # (4 + 6) / 2 = 5

    def loss(shares: torch.Tensor, rate: float) -> float:
        logits = torch.log(shares).expand(2, 3)
        return float(prior_loss(PriorOutput(logits, torch.full((2,), float(np.log(rate)))), counts))

    best = loss(best_shares, float(best_rate))
    assert best < loss(torch.tensor([0.5, 0.2, 0.3]), float(best_rate))
    assert best < loss(best_shares, 4.5) and best < loss(best_shares, 5.5)
    # closed form at the optimum: cross-entropy of the shares plus mean(5 - n log 5)
    ce = -float((best_shares * torch.log(best_shares)).sum())
    assert best == pytest.approx(ce + 5.0 - 5.0 * np.log(5.0), rel=1e-6)


def test_structure_latent_loss_is_smallest_at_the_share_of_structure_cells_and_their_own_rates():
    # three identical cells: one ground-only (2 points), two with structure (band counts (1, 3, 0) and (1, 1, 2))
    counts = torch.tensor([[2.0, 0.0, 0.0], [1.0, 3.0, 0.0], [1.0, 1.0, 2.0]])
    shares = torch.tensor([2.0, 4.0, 2.0]) / 8.0                       # bands of the structure cells' points

    def loss(p_structure: float, rate_ground: float, rate_structure: float, band: torch.Tensor = shares) -> float:
        out = PriorOutput(torch.log(band).expand(3, 3), torch.full((3,), float(np.log(rate_ground))),
                          torch.full((3,), float(np.log(p_structure / (1 - p_structure)))),
                          torch.full((3,), float(np.log(rate_structure))))
        return float(prior_loss(out, counts))

    best = loss(2 / 3, 2.0, 4.0)
    for worse in (loss(0.5, 2.0, 4.0), loss(0.8, 2.0, 4.0), loss(2 / 3, 2.5, 4.0), loss(2 / 3, 2.0, 3.5),
                  loss(2 / 3, 2.0, 4.0, torch.tensor([0.4, 0.4, 0.2]))):
        assert best < worse
    ce = -float((shares * torch.log(shares)).sum())
    bce = -(2 / 3 * np.log(2 / 3) + 1 / 3 * np.log(1 / 3))
    poisson = ((2 - 2 * np.log(2)) + 2 * (4 - 4 * np.log(4))) / 3
    assert best == pytest.approx(ce + bce + poisson, rel=1e-6)


def test_cell_kinds_are_drawn_once_per_cell():
    estimate = CellEstimate(band_probs=np.tile([0.2, 0.3, 0.5], (4000, 1)), rate=np.full(4000, 2.0),
                            structure=np.full(4000, 0.25), rate_structure=np.full(4000, 9.0))
    probs, rates = estimate.decide(np.random.default_rng(0))
    holds = rates == 9.0
    assert holds.mean() == pytest.approx(0.25, abs=0.03)
    np.testing.assert_array_equal(probs[~holds], np.tile([1.0, 0.0, 0.0], ((~holds).sum(), 1)))
    np.testing.assert_array_equal(probs[holds], np.tile([0.2, 0.3, 0.5], (holds.sum(), 1)))
    plain = CellEstimate(band_probs=estimate.band_probs, rate=estimate.rate)
    rng = np.random.default_rng(0)
    assert plain.decide(rng)[1] is plain.rate and rng.random() == np.random.default_rng(0).random()


def test_the_returns_near_a_cell_move_its_structure_shares_as_a_dirichlet_update():
    prior = CellEstimate(band_probs=np.array([[0.2, 0.4, 0.3, 0.1]] * 3), rate=np.ones(3),
                         structure=np.full(3, 0.6), rate_structure=np.full(3, 5.0))
    counts = np.array([[5.0, 0.0, 10.0, 0.0],       # ten 3-10 m returns (road returns do not count)
                       [0.0, 0.0, 0.0, 0.0],        # none: the prior alone
                       [0.0, 0.0, 0.0, 1e9]])       # a crowd above 10 m: the returns decide
    out = prior.observed(counts, pseudocount=10.0)
    # structure shares 0.5 / 0.375 / 0.125 worth 10 returns, plus ten of band 2: (5, 13.75, 1.25) / 20 of 0.8
    np.testing.assert_allclose(out.band_probs[0], [0.2, 0.8 * 5 / 20, 0.8 * 13.75 / 20, 0.8 * 1.25 / 20])
    np.testing.assert_allclose(out.band_probs[1], prior.band_probs[1])
    np.testing.assert_allclose(out.band_probs[2], [0.2, 0, 0, 0.8], atol=1e-7)
    np.testing.assert_allclose(out.band_probs.sum(axis=1), 1.0)
    np.testing.assert_array_equal(out.structure, prior.structure)
    np.testing.assert_array_equal(out.rate_structure, prior.rate_structure)


def test_the_returns_near_a_cell_set_its_ground_share_through_its_kind():
    prior = CellEstimate(band_probs=np.array([[0.2, 0.4, 0.3, 0.1]] * 4), rate=np.full(4, 2.0),
                         structure=np.full(4, 0.5), rate_structure=np.full(4, 6.0))
    # expected ground share: (0.5 * 2 + 0.5 * 6 * 0.2) / (0.5 * 2 + 0.5 * 6) = 0.4
    counts = np.array([[0.0, 0.0, 0.0, 0.0],        # none: the prior alone
                       [8.0, 0.0, 0.0, 0.0],        # road returns: q = (2 * 0.4 + 8) / 10 = 0.88
                       [0.0, 1e9, 0.0, 0.0],        # a crowd of structure: q = 0, below even a structure cell's
                       [0.4, 0.3, 0.2, 0.1]])       # returns that agree with the prior
    out = prior.observed_ground(counts, pseudocount=2.0)
    a, b, s, p0 = out.rate, out.rate_structure, out.structure, out.band_probs[:, 0]
    ground = ((1 - s) * a + s * b * p0) / ((1 - s) * a + s * b)
    np.testing.assert_allclose(ground, [0.4, 0.88, 0.0, 0.4], atol=1e-7)
    np.testing.assert_allclose(s[[0, 3]], 0.5)
    assert s[1] < 0.5 and s[2] == 1.0
    np.testing.assert_allclose(out.band_probs[[0, 1, 3]], prior.band_probs[[0, 1, 3]])    # a structure cell's own
    np.testing.assert_allclose(out.band_probs[2], [0.0, 0.5, 0.375, 0.125], atol=1e-7)
    np.testing.assert_array_equal(out.rate, prior.rate)
    plain = CellEstimate(band_probs=prior.band_probs, rate=prior.rate).observed_ground(counts, pseudocount=2.0)
    np.testing.assert_allclose(plain.band_probs[:, 0], [0.2, (0.4 + 8) / 10, 0.0, (0.4 + 0.4) / 3], atol=1e-7)
    np.testing.assert_allclose(plain.band_probs.sum(axis=1), 1.0)


def test_the_density_of_the_returns_moves_each_cells_count_as_a_gamma_poisson_update():
    prior = CellEstimate(band_probs=np.array([[0.5, 0.5]] * 3), rate=np.full(3, 2.0),
                         structure=np.array([0.0, 0.5, 1.0]), rate_structure=np.full(3, 6.0))
    expected = np.array([2.0, 4.0, 6.0])                        # 12 points expected in all
    counts = np.array([[6.0, 0.0], [0.0, 0.0], [0.0, 0.0]])     # 6 returns, all at the first cell: c = 0.5
    out = prior.observed_rates(counts, pseudocount=1.0)
    factor = (1.0 + np.array([6.0, 0.0, 0.0])) / (1.0 + 0.5 * expected)
    np.testing.assert_allclose(out.rate, 2.0 * factor)
    np.testing.assert_allclose(out.rate_structure, 6.0 * factor)
    assert out.rate[0] > prior.rate[0] and (out.rate[1:] < prior.rate[1:]).all()
    np.testing.assert_array_equal(out.band_probs, prior.band_probs)
    assert prior.observed_rates(np.zeros((3, 2)), pseudocount=1.0) is prior
    heard = prior.observed_rates(counts * 1e6, pseudocount=1.0)
    np.testing.assert_allclose(heard.rate[1:] / heard.rate[0], 0.0, atol=1e-5)   # many returns decide


def test_reallocation_keeps_station_totals_and_follows_the_rates():
    counts = np.array([4, 4, 4, 5, 5])
    station = np.array([0, 0, 0, 1, 1])
    out = reallocate_points(counts, station, np.array([1.0, 1.0, 2.0, 1.0, 9.0]))
    assert out.tolist() == [3, 3, 6, 1, 9]
    # stations in any order, totals kept exactly with fractions carried
    rng = np.random.default_rng(3)
    station = rng.integers(0, 20, 300)
    counts = rng.integers(0, 12, 300)
    out = reallocate_points(counts, station, rng.uniform(0.1, 30, 300))
    np.testing.assert_array_equal(np.bincount(station, out, 20), np.bincount(station, counts, 20))
    assert (out >= 0).all()


def test_labels_are_drawn_with_the_cell_shares():
    probs = np.array([[1.0, 0.0, 0.0], [0.2, 0.3, 0.5]])
    labels = draw_labels(probs, np.array([50, 20000]), np.random.default_rng(0))
    assert (labels[:50] == 0).all()
    share = np.bincount(labels[50:], minlength=3) / 20000
    np.testing.assert_allclose(share, [0.2, 0.3, 0.5], atol=0.015)
    again = draw_labels(probs, np.array([50, 20000]), np.random.default_rng(0))
    np.testing.assert_array_equal(labels, again)


def test_band_bounds_stay_within_the_sampler_clip():
    lo, hi = band_bounds(np.array([0, 1, 2]), EDGES, -0.25, 40.0)
    assert lo.tolist() == [-0.25, 0.5, 3.0] and hi.tolist() == [0.5, 3.0, 40.0]


def test_height_bands_must_increase():
    with pytest.raises(ConfigError, match='height_bands'):
        config_from_dict({'model': {'height_bands': [3.0, 0.5]}})


def banded_config(**train):
    cfg = tiny_config(**train)
    return cfg.replace(model=dataclasses.replace(cfg.model, height_bands=EDGES, prior_channels=8, prior_layers=2))


def test_network_without_bands_keeps_its_parameters_and_a_banded_one_needs_bands():
    plain = build_model(tiny_config().model)
    assert not any(k.startswith('prior.') for k in plain.state_dict())
    assert plain.point_in.in_features == 3
    banded = build_model(banded_config().model)
    assert banded.point_in.in_features == 3 + len(EDGES) + 1
    batch = GroupBatch(x=torch.zeros(2, 3), group=torch.tensor([0, 0]), features=torch.zeros(1, 3),
                       cell=torch.zeros(1, 2, dtype=torch.int64), sample=torch.zeros(1, dtype=torch.int64),
                       t=torch.tensor([5]), grid_size=(1, 1))
    with pytest.raises(GdmError, match='height bands'):
        banded(batch)
    assert banded(dataclasses.replace(batch, band=torch.tensor([0, 2]))).shape == (2, 3)


def test_training_data_labels_points_and_counts_every_cell():
    data = TrainingData([synth_block(0)], banded_config())
    batch, _, x0 = data.sample(np.random.default_rng(1), 2, NoiseSchedule(banded_config().schedule),
                               torch.Generator().manual_seed(1))
    assert batch.band is not None and batch.prior is not None and batch.prior.class_counts is not None
    np.testing.assert_array_equal(batch.band.numpy(), band_labels(x0[:, 2], EDGES))
    # the prior sees every cell of the crops, and its counts are the points of the denoiser's groups
    assert len(batch.prior.cell) >= len(batch.features)
    assert float(batch.prior.class_counts.sum()) == len(batch.x)
    for k in range(3):
        assert float(batch.prior.class_counts[:, k].sum()) == int((batch.band == k).sum())


class _BandOracle:
    """A banded denoiser that predicts zero noise, gives every cell the shares (0.5, 0, 0.5) and rates rising with
    the lateral index: the band clip alone must then put every point in its band."""

    def __init__(self, schedule):
        self.schedule = schedule
        self.receptive_field = 0
        self.device = torch.device('cpu')
        self.height_bands = EDGES

    def predict_noise(self, batch: GroupBatch) -> torch.Tensor:
        assert batch.band is not None
        return torch.zeros_like(batch.x)

    def cell_prior(self, batch: PriorBatch) -> CellEstimate:
        g = len(batch.features)
        return CellEstimate(band_probs=np.tile([0.5, 0.0, 0.5], (g, 1)), rate=1.0 + batch.cell[:, 1].double().numpy())


def test_sampler_reallocates_points_and_keeps_each_in_its_band():
    cfg = banded_config()
    oracle = _BandOracle(cfg.schedule)
    assert isinstance(oracle, BandedDenoiser)
    path = resample_path(np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], 1), spacing=1.0)
    corridor = build_corridor(path, dataclasses.replace(cfg.corridor, mode=1, width=3.0, ground_offset=0.0), None,
                              np.random.default_rng(0))
    counts = np.full(len(corridor.centroids), 6)
    sampling = SamplingConfig(sampler='ddim', free_driven_volume=False, isolated_radius=0.0)
    points, _, group = denoise_groups(corridor, counts, oracle, sampling, np.random.default_rng(0))
    per_group = np.bincount(group, minlength=len(counts))
    stations = corridor.cell[:, 0]
    np.testing.assert_array_equal(np.bincount(stations, per_group), np.bincount(stations, counts))
    assert per_group[corridor.cell[:, 1] == corridor.cell[:, 1].max()].mean() > \
        per_group[corridor.cell[:, 1] == corridor.cell[:, 1].min()].mean()
    z = points[:, 2] - (np.asarray(corridor.centroids)[group, 2] - np.asarray(corridor.height)[group])
    assert ((z <= 0.5 + 1e-5) | (z >= 3.0 - 1e-5)).all() and (z > 2.0).mean() == pytest.approx(0.5, abs=0.1)
    even = denoise_groups(corridor, counts, oracle, SamplingConfig(sampler='ddim', free_driven_volume=False,
                                                                   rate_power=0.0, isolated_radius=0.0),
                          np.random.default_rng(0))[2]
    np.testing.assert_array_equal(np.bincount(even, minlength=len(counts)), counts)
    # rate_power p shares by rate ** p: the outer/inner contrast grows with p
    contrast = []
    for power in (0.5, 1.0, 2.0):
        sampling = SamplingConfig(sampler='ddim', free_driven_volume=False, isolated_radius=0.0, rate_power=power)
        made = denoise_groups(corridor, counts, oracle, sampling, np.random.default_rng(0))[2]
        per = np.bincount(made, minlength=len(counts))
        col = corridor.cell[:, 1]
        contrast.append(per[col == col.max()].sum() / max(per[col == col.min()].sum(), 1))
    assert contrast[0] < contrast[1] < contrast[2]


@pytest.mark.parametrize('structure', [False, True])
def test_banded_training_saves_a_checkpoint_whose_prior_samples(tmp_path, one_thread, structure):
    cfg = banded_config(iterations=4, checkpoint_every=4)
    cfg = cfg.replace(model=dataclasses.replace(cfg.model, structure_latent=structure))
    data = TrainingData([synth_block(0)], cfg)
    widths = {c.hints.shape[1] for c in data.prior.values()}
    assert widths == {3}     # one hint per band
    result = train(cfg, data, tmp_path / 'b.pt', progress=False, log=lambda _: None)
    assert np.isfinite(result.loss)
    loaded = load_checkpoint(tmp_path / 'b.pt')
    assert isinstance(loaded.model, TrainedDenoiser) and loaded.model.height_bands == EDGES
    g = 5
    estimate = loaded.model.cell_prior(PriorBatch(features=torch.zeros(g, 3), hints=torch.zeros(g, widths.pop()),
                                                  cell=torch.stack([torch.arange(g), torch.zeros(g).long()], 1),
                                                  sample=torch.zeros(g, dtype=torch.int64), num_grids=1,
                                                  grid_size=(g, 1)))
    np.testing.assert_allclose(estimate.band_probs.sum(1), np.ones(g), rtol=1e-6)
    assert (estimate.rate > 0).all() and (estimate.structure is not None) == structure
    path = np.stack([np.arange(10.0), np.zeros(10), np.full(10, 1.7)], 1)
    made = imagine(path, None, cfg.replace(corridor=dataclasses.replace(cfg.corridor, ground_offset=1.7)),
                   loaded.model)
    assert len(made.points) == pytest.approx(10 * cfg.imagine.points_per_meter, rel=0.02)
    sparse = np.array([[3.0, 0.5, 5.0], [6.0, -1.0, 0.0], [4.0, 2.5, 1.0]])   # an overhead return beside the path
    mode3 = imagine(path, sparse, cfg.replace(corridor=dataclasses.replace(cfg.corridor, ground_offset=1.7, mode=3)),
                    loaded.model)
    assert len(mode3.points) == pytest.approx(10 * cfg.imagine.points_per_meter, rel=0.02)


def test_a_checkpoint_without_a_cell_prior_loads_without_one(tmp_path):
    cfg = tiny_config()      # model.height_bands: ()
    path = save_checkpoint(tmp_path / 'plain.pt', build_model(cfg.model, cfg.schedule), cfg, {})
    loaded = load_checkpoint(path)
    assert loaded.model.height_bands == () and loaded.model.network.prior is None
    assert not isinstance(loaded.model, BandedDenoiser) or not loaded.model.height_bands
    # its stored config says so: without the key it would take the defaults' prior, whose weights the file lacks
    payload = torch.load(path, weights_only=True)
    del payload['config']['model']['height_bands']
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match='weights do not match'):
        load_checkpoint(path)


class _MidOracle(_BandOracle):
    """:class:`_BandOracle` whose noise estimate makes every clean-point estimate the group origin, so the band clip
    puts each point on its band's lower bound: band 0 at the road, band 1 at 0.5 m, band 2 at 3 m."""

    def predict_noise(self, batch: GroupBatch) -> torch.Tensor:
        table = torch.as_tensor(NoiseSchedule(self.schedule).alphas_cumprod, dtype=torch.float32)
        abar = table[batch.t][batch.sample][batch.group]
        return batch.x / torch.sqrt(1.0 - abar)[:, None]


def test_the_sampler_lets_the_returns_near_a_cell_share_its_structure_bands():
    cfg = banded_config()
    oracle = _MidOracle(cfg.schedule)        # shares (0.5, 0, 0.5): nothing in the 0.5-3 m band
    path = resample_path(np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], 1), spacing=1.0)
    corridor = build_corridor(path, dataclasses.replace(cfg.corridor, mode=1, width=3.0, ground_offset=0.0), None,
                              np.random.default_rng(0))
    counts = np.full(len(corridor.centroids), 6)
    hedge = np.array([[x, side * 1.5, 1.5] for x in range(1, 11) for side in (-1, 1)])   # 1.5 m high both sides

    def shares(pseudocount: float) -> np.ndarray:
        sampling = SamplingConfig(sampler='ddim', free_driven_volume=False, isolated_radius=0.0,
                                  band_pseudocount=pseudocount, ground_pseudocount=0.0, rate_pseudocount=0.0)
        points, _, group = denoise_groups(corridor, counts, oracle, sampling, np.random.default_rng(0),
                                          returns=hedge)
        z = points[:, 2] - (np.asarray(corridor.centroids)[group, 2] - np.asarray(corridor.height)[group])
        return np.array([np.isclose(z, level, atol=1e-3).mean() for level in (0.0, 0.5, 3.0)])

    alone = shares(0.0)
    np.testing.assert_allclose(alone, [0.5, 0.0, 0.5], atol=0.1)      # the field's returns do not touch the shares
    heard, decided = shares(100.0), shares(0.1)
    assert 0.0 < heard[1] < decided[1] and decided[1] > 0.4            # the hedge takes the 3 m band's points
    assert abs(heard[0] - alone[0]) < 0.1 and abs(decided[0] - alone[0]) < 0.1   # the road keeps its share


def test_the_sampler_lets_the_returns_near_a_cell_set_its_kind_and_its_count():
    cfg = banded_config()
    oracle = _MidOracle(cfg.schedule)        # shares (0.5, 0, 0.5), rates rising outward
    path = resample_path(np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], 1), spacing=1.0)
    corridor = build_corridor(path, dataclasses.replace(cfg.corridor, mode=1, width=3.0, ground_offset=0.0), None,
                              np.random.default_rng(0))
    counts = np.full(len(corridor.centroids), 6)
    road = np.array([[x, side * 0.5, 0.0] for x in range(1, 11) for side in (-1, 1)])   # the road beside the path
    wall = np.array([[x, side * 3.0, 4.0] for x in range(1, 11) for side in (-1, 1)])   # a wall 3 m out, 4 m up

    def made(returns: np.ndarray, **pseudocounts: float) -> tuple[np.ndarray, np.ndarray]:
        sampling = SamplingConfig(sampler='ddim', free_driven_volume=False, isolated_radius=0.0,
                                  **{'band_pseudocount': 0.0, 'ground_pseudocount': 0.0, 'rate_pseudocount': 0.0,
                                     **pseudocounts})
        points, _, group = denoise_groups(corridor, counts, oracle, sampling, np.random.default_rng(0),
                                          returns=returns)
        z = points[:, 2] - (np.asarray(corridor.centroids)[group, 2] - np.asarray(corridor.height)[group])
        return np.abs(np.asarray(corridor.lateral)[group]), np.isclose(z, 0.0, atol=1e-3)

    both = np.concatenate([road, wall])
    lateral, on_road = made(both)
    inner, outer = lateral <= 1.0, lateral >= 2.5
    assert abs(on_road[inner].mean() - 0.5) < 0.1 and abs(on_road[outer].mean() - 0.5) < 0.1   # the prior alone
    lateral, on_road = made(both, ground_pseudocount=1.0)
    # the 1.5 m spread of a return's density blurs road and wall: 0.68 of the points at 0-1 m heard, 0.22-0.31 at 2.5-3
    assert on_road[lateral <= 1.0].mean() > 0.62 and on_road[lateral >= 2.5].mean() < 0.38
    before, _ = made(wall)
    after, _ = made(wall, rate_pseudocount=1.0)
    assert len(after) == len(before)                 # a station keeps its points; they move to where the returns are
    assert np.mean(after <= 1.0) < 0.7 * np.mean(before <= 1.0) and np.mean(after >= 2.5) > np.mean(before >= 2.5)


def test_the_sampler_puts_the_ground_where_the_returns_say_it_falls_away():
    cfg = banded_config()
    oracle = _MidOracle(cfg.schedule)        # every clean estimate at the origin: a ground point at its top bound
    path = resample_path(np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], 1), spacing=1.0)
    corridor = build_corridor(path, dataclasses.replace(cfg.corridor, mode=1, width=3.0, ground_offset=0.0), None,
                              np.random.default_rng(0))
    counts = np.full(len(corridor.centroids), 6)
    slope = np.array([[x, 3.0, -3.0] for x in range(1, 11)])      # the ground 3 m left lies 3 m under the road

    def ground_heights(margin: float) -> tuple[np.ndarray, np.ndarray]:
        sampling = SamplingConfig(sampler='ddim', free_driven_volume=False, isolated_radius=0.0, ground_margin=margin)
        points, _, group = denoise_groups(corridor, counts, oracle, sampling, np.random.default_rng(0),
                                          returns=slope)
        z = points[:, 2] - (np.asarray(corridor.centroids)[group, 2] - np.asarray(corridor.height)[group])
        return np.asarray(corridor.lateral)[group], z

    lateral, z = ground_heights(0.0)
    assert z.min() >= -0.25 - 1e-4                                  # off: nothing under clip_vertical's floor
    lateral, z = ground_heights(0.5)
    low = z < 0.4
    # 3 m left the ground points stand within the margin of the returns' level; right of the path (no returns
    # there) and at the path (the level 3 m off is a weight of exp(-2) < 0.5 there) they stay on the road
    out_left = low & (lateral > 2.5)
    assert out_left.any() and np.all(np.abs(z[out_left] + 3.0) <= 0.5 + 1e-4)
    assert np.all(z[low & (lateral <= 0.0)] >= -0.25 - 1e-4)


def test_the_ground_stays_within_the_margin_of_the_level_the_returns_give_above_the_road_too():
    cfg = banded_config()
    oracle = _MidOracle(cfg.schedule)        # every clean estimate at the origin: the road's own height
    path = resample_path(np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], 1), spacing=1.0)
    corridor = build_corridor(path, dataclasses.replace(cfg.corridor, mode=1, width=3.0, ground_offset=0.0), None,
                              np.random.default_rng(0))
    counts = np.full(len(corridor.centroids), 6)
    kerb = np.array([[x, 3.0, 0.3] for x in range(1, 11)])        # a raised verge 3 m left, 0.3 m over the road
    sampling = SamplingConfig(sampler='ddim', free_driven_volume=False, isolated_radius=0.0, ground_margin=0.25)
    points, _, group = denoise_groups(corridor, counts, oracle, sampling, np.random.default_rng(0), returns=kerb)
    z = points[:, 2] - (np.asarray(corridor.centroids)[group, 2] - np.asarray(corridor.height)[group])
    lateral = np.asarray(corridor.lateral)[group]
    verge = (z < 0.4) & (lateral > 2.5)
    assert verge.any() and np.allclose(z[verge], 0.3 - 0.25, atol=1e-4)    # lifted to the margin under its level
    assert np.allclose(z[(z < 0.4) & (lateral <= 0.0)], 0.0, atol=1e-4)     # no returns heard: the road's height


def test_a_cells_kind_hears_the_returns_within_the_kind_reach():
    cfg = banded_config()
    oracle = _MidOracle(cfg.schedule)        # shares (0.5, 0, 0.5)
    path = resample_path(np.stack([np.arange(60.0), np.zeros(60), np.zeros(60)], 1), spacing=1.0)
    corridor = build_corridor(path, dataclasses.replace(cfg.corridor, mode=1, width=3.0, ground_offset=0.0), None,
                              np.random.default_rng(0))
    counts = np.full(len(corridor.centroids), 6)
    road = np.array([[x, side * 0.5, 0.0] for x in range(0, 10) for side in (-1, 1)])   # road returns at the start

    def on_road_at(station: int, reach: int) -> float:
        sampling = SamplingConfig(sampler='ddim', free_driven_volume=False, isolated_radius=0.0, ground_margin=0.0,
                                  band_pseudocount=0.0, ground_pseudocount=1.0, rate_pseudocount=0.0,
                                  kind_reach=reach)
        points, _, group = denoise_groups(corridor, counts, oracle, sampling, np.random.default_rng(0),
                                          returns=road)
        z = points[:, 2] - (np.asarray(corridor.centroids)[group, 2] - np.asarray(corridor.height)[group])
        near = (corridor.cell[group, 0] >= station - 2) & (corridor.cell[group, 0] <= station + 2)
        return float(np.isclose(z[near], 0.0, atol=1e-3).mean())

    assert on_road_at(5, 20) > 0.7 and on_road_at(5, 40) > 0.7          # beside the returns: the road
    assert abs(on_road_at(40, 20) - 0.5) < 0.15                         # 31 stations on: the prior alone
    assert on_road_at(40, 40) > 0.7                                     # unless the reach takes them in
