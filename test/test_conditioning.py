"""The return field (model.return_reach): closed-form values on a straight street, and one network through training
and sampling with it."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gdm_ros.config import CorridorConfig, ModelConfig, config_from_dict
from gdm_ros.errors import ConfigError
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage1.grouping import NUM_GROUP_FEATURES, station_road_heights
from gdm_ros.stage1.paths import resample_path
from gdm_ros.stage2.conditioning import (MOST_PER_METRE, _density, band_densities, field_channels, ground_levels,
                                         network_features, num_features, return_field)
from gdm_ros.stage2.network import build_model
from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.training.crops import TrainingData
from gdm_ros.training.loop import train

from test_training import synth_block

EDGES = (0.5, 3.0, 10.0)
ROAD_Z = 0.3    # the road lies 1.7 m under the poses at z = 2.0


def _street(length: float = 80.0, width: float = 20.0):
    k = int(length) + 1
    path = resample_path(np.stack([np.arange(k, dtype=float), np.zeros(k), np.full(k, ROAD_Z + 1.7)], 1))
    return build_corridor(path, CorridorConfig(mode=1, width=width, ground_offset=1.7), None,
                          np.random.default_rng(0))


def _cell(corridor, station: int, lateral: float) -> int:
    hit = np.flatnonzero((corridor.cell[:, 0] == station) & np.isclose(corridor.lateral, lateral))
    assert len(hit) == 1
    return int(hit[0])


def test_a_wall_return_tells_cells_on_its_side_how_far_outward_it_stands():
    corridor = _street()
    wall = [30.0, 12.0, ROAD_Z + 5.0]     # 12 m left, 5 m up: band 2 (3-10 m)
    road = [30.0, -4.0, ROAD_Z + 0.1]     # 4 m right, on the road: band 0
    field = return_field(corridor, np.array([wall, road]), EDGES, reach=20)
    assert field.shape == (len(corridor.centroids), field_channels(EDGES)) == (len(corridor.centroids), 12)
    left = field[_cell(corridor, 30, 6.0)]
    # per structure band (0.5-3, 3-10, > 10): (|l| - innermost |l|) / 10 and found; road: the same of the outermost
    np.testing.assert_allclose(left[:6], [0, 0, (6 - 12) / 10, 1, 0, 0], atol=1e-6)
    # no road return left; 5 m tall; 1 return; its density 6 m outward (sigma 1.5 m: 4 sigma), none of the road
    np.testing.assert_allclose(left[6:], [0, 0, 0.5, 0.1, np.exp(-8.0) / 2, 0], atol=1e-4)
    np.testing.assert_allclose(field[_cell(corridor, 30, 12.0)][10], 0.5, atol=1e-4)     # at the wall itself
    right = field[_cell(corridor, 30, -8.0)]
    road_density = np.exp(-0.5 * (4 / 1.5) ** 2) / 2
    np.testing.assert_allclose(right, [0, 0, 0, 0, 0, 0, (8 - 4) / 10, 1, 0.01, 0.1, 0, road_density], atol=1e-4)
    # 20 stations away it still counts, 21 away it does not
    assert field[_cell(corridor, 50, 6.0)][3] == 1.0
    np.testing.assert_array_equal(field[_cell(corridor, 51, 6.0)], np.zeros(12))


def test_no_returns_give_a_zero_field_and_reach_zero_gives_no_field():
    corridor = _street(30.0)
    assert not return_field(corridor, None, EDGES, 20).any()
    assert not return_field(corridor, np.zeros((0, 3)), EDGES, 20).any()
    beyond = np.array([[60.0, 2.0, 1.0]])   # past the path's end: belongs to no station
    assert not return_field(corridor, beyond, EDGES, 20).any()
    told = ModelConfig()
    assert told.return_reach == 20 and num_features(told) == NUM_GROUP_FEATURES + 12
    assert network_features(corridor, beyond, told).shape[1] == NUM_GROUP_FEATURES + 12
    plain = dataclasses.replace(told, return_reach=0)
    assert num_features(plain) == NUM_GROUP_FEATURES
    assert network_features(corridor, beyond, plain).shape[1] == NUM_GROUP_FEATURES


def test_the_field_needs_height_bands():
    with pytest.raises(ConfigError, match='return_reach'):
        build_model(ModelConfig(return_reach=20, height_bands=(), preconditioning='none'))


def test_a_network_told_of_the_returns_trains_saves_and_samples(tmp_path):
    torch.set_num_threads(1)
    cfg = config_from_dict({
        'model': {'hidden': 16, 'grid_channels': 8, 'grid_layers': 2, 'prior_channels': 8, 'prior_layers': 1,
                  'height_bands': [0.5, 3.0], 'return_reach': 10},
        'corridor': {'width': 8.0, 'width_max': 10.0}, 'sampling': {'sampler': 'ddim'},
        'train': {'iterations': 4, 'checkpoint_every': 4, 'batch_blocks': 2, 'crop_length': 8, 'width_variants': 3,
                  'sparse_per_block': 20, 'sparse_count_max': 4.0, 'ema_decay': 0.0, 'max_seconds': 0.0}})
    data = TrainingData([synth_block(0)], cfg)
    width = num_features(cfg.model)
    assert {g.features.shape[1] for v in data.mode3 for g in v} == {width}
    assert {c.features.shape[1] for c in data.prior.values()} == {width}
    # Mode 1 groups have a zero field, Mode 3 groups one that knows of their draw
    assert not data.mode1[0].features[:, NUM_GROUP_FEATURES:].any()
    assert all(g.features[:, NUM_GROUP_FEATURES:].any() for v in data.mode3 for g in v)
    train(cfg, data, tmp_path / 'r.pt', progress=False, log=lambda _: None)
    loaded = load_checkpoint(tmp_path / 'r.pt')
    assert loaded.config.model.return_reach == 10
    path = np.stack([np.arange(20.0), np.zeros(20), np.full(20, 1.7)], 1)
    sparse = np.array([[5.0, 4.0, 4.0], [12.0, -3.5, 1.0], [15.0, 2.0, 0.0]])
    mode3 = cfg.replace(corridor=dataclasses.replace(cfg.corridor, ground_offset=1.7, mode=3))
    made = imagine(path, sparse, mode3, loaded.model, seed=0)
    again = imagine(path, sparse, mode3, loaded.model, seed=0)
    np.testing.assert_array_equal(made.points, again.points)
    assert len(made.points) == pytest.approx(20 * cfg.imagine.points_per_meter, rel=0.02)


def test_a_full_rate_lidar_is_thinned_to_the_density_the_network_learnt():
    corridor = _street(60.0)
    rng = np.random.default_rng(0)
    many = np.stack([rng.uniform(0, 60, 20_000), rng.uniform(-15, 15, 20_000), rng.uniform(0, 8, 20_000)], 1)
    most = int(np.ceil(MOST_PER_METRE * len(corridor.path.points) * corridor.spacing))
    assert most < 200
    thinned = many[np.linspace(0, len(many) - 1, most).astype(np.int64)]
    np.testing.assert_array_equal(return_field(corridor, many, EDGES, 20), return_field(corridor, thinned, EDGES, 20))
    first = return_field(corridor, many[:most], EDGES, 20)
    assert not np.array_equal(first, return_field(corridor, thinned, EDGES, 20))


def test_band_densities_count_each_bands_returns_at_a_cells_distance_on_its_side():
    corridor = _street()
    returns = np.array([[30.0, 12.0, ROAD_Z + 5.0],     # band 2, 12 m left
                        [32.0, 12.0, ROAD_Z + 15.0],    # band 3, 12 m left, 2 stations on
                        [30.0, -4.0, ROAD_Z + 0.1]])    # road, 4 m right
    counts = band_densities(corridor, returns, EDGES, reach=20)
    assert counts.shape == (len(corridor.centroids), 4)
    # (the Gaussian is summed on a 0.25 m grid of distances: 1e-3 of its closed form)
    np.testing.assert_allclose(counts[_cell(corridor, 30, 12.0)], [0, 0, 1, 1], atol=1e-3)
    np.testing.assert_allclose(counts[_cell(corridor, 30, 9.0)], [0, 0, np.exp(-2), np.exp(-2)], atol=1e-3)
    np.testing.assert_allclose(counts[_cell(corridor, 30, -4.0)], [1, 0, 0, 0], atol=1e-3)
    np.testing.assert_allclose(counts[_cell(corridor, 51, 12.0)], [0, 0, 0, 1], atol=1e-3)   # only the later one
    assert not counts[_cell(corridor, 53, 12.0)].any()     # out of reach of both
    assert not band_densities(corridor, None, EDGES).any()


@pytest.mark.parametrize('sigma', [1.5, 10.0])
def test_a_density_is_the_sum_of_each_returns_gaussian_within_reach_even_at_the_paths_ends(sigma):
    rng = np.random.default_rng(4)
    stations, reach, bin_m = 120, 20, sigma / 6     # distances on the sums' own grid: no rounding in the test
    station, lateral = rng.integers(0, stations, 40), rng.integers(0, int(30 / bin_m), 40) * bin_m
    values = rng.normal(0.0, 2.0, 40)
    rows, dist = rng.integers(0, stations, 500), rng.integers(0, int(35 / bin_m), 500) * bin_m
    rows[:4] = [0, 3, stations - 1, stations - 4]    # windows cut by the first and last station
    within = np.abs(rows[:, None] - station[None, :]) <= reach
    apart = (dist[:, None] - lateral[None, :]) / sigma
    gauss = within * np.exp(-0.5 * apart ** 2) * (np.abs(apart) <= 4.0)    # the filter stops at 4 sigma
    np.testing.assert_allclose(_density(rows, dist, station, lateral, reach, sigma=sigma), gauss.sum(1), atol=1e-3)
    np.testing.assert_allclose(_density(rows, dist, station, lateral, reach, values, sigma=sigma), gauss @ values,
                               atol=1e-3)
    assert not _density(rows, dist, station[:0], lateral[:0], reach).any()


def test_ground_levels_are_the_ground_returns_mean_height_at_a_cells_distance_on_its_side():
    corridor = _street()
    returns = np.array([[30.0, 12.0, ROAD_Z - 2.0],     # ground 2 m under the road, 12 m left
                        [34.0, 12.0, ROAD_Z - 4.0],     # and 4 m under, 4 stations on
                        [32.0, 12.0, ROAD_Z + 5.0],     # a wall there: not ground
                        [30.0, -4.0, ROAD_Z + 0.1]])    # the road, 4 m right
    level = ground_levels(corridor, returns, EDGES[0], reach=20)
    assert level.shape == (len(corridor.centroids),)
    np.testing.assert_allclose(level[_cell(corridor, 32, 12.0)], -3.0, atol=1e-3)       # both, weighted alike
    np.testing.assert_allclose(level[_cell(corridor, 52, 12.0)], -4.0, atol=1e-3)       # only the later one
    np.testing.assert_allclose(level[_cell(corridor, 30, -4.0)], 0.1, atol=1e-3)
    # 2 m off the returns' distance the weight is 2 exp(-8/9) = 0.82, 3 m off 2 exp(-2) = 0.27: no level
    np.testing.assert_allclose(level[_cell(corridor, 32, 10.0)], -3.0, atol=1e-3)
    assert np.isnan(level[_cell(corridor, 32, 9.0)]) and np.isnan(level[_cell(corridor, 32, 4.0)])
    assert np.isnan(level[_cell(corridor, 55, 12.0)])                                  # out of reach of both
    assert np.isnan(ground_levels(corridor, None, EDGES[0])).all()


def test_a_cell_without_a_ground_return_at_its_distance_takes_the_level_of_those_a_few_metres_off():
    corridor = _street()
    returns = np.array([[30.0, 12.0, ROAD_Z - 2.0],     # ground 2 and 4 m under the road, 12 m left
                        [34.0, 12.0, ROAD_Z - 4.0],
                        [30.0, -4.0, ROAD_Z + 0.1]])    # the road, 4 m right
    narrow = ground_levels(corridor, returns, EDGES[0], reach=20)
    wide = ground_levels(corridor, returns, EDGES[0], reach=20, spread=10.0)
    # where the 1.5 m Gaussian gives a level the wide one changes nothing
    np.testing.assert_allclose(wide[np.isfinite(narrow)], narrow[np.isfinite(narrow)])
    for cell in ((32, 9.0), (32, 4.0)):          # 3 and 8 m inward of the returns: their mean
        assert np.isnan(narrow[_cell(corridor, *cell)])
        np.testing.assert_allclose(wide[_cell(corridor, *cell)], -3.0, atol=1e-3)
    np.testing.assert_allclose(wide[_cell(corridor, 30, -9.0)], 0.1, atol=1e-3)   # the road's, 5 m inward
    assert np.isnan(wide[_cell(corridor, 32, 2.0)])      # within ROAD_HALF_WIDTH of the path: the road's own
    assert np.isnan(wide[_cell(corridor, 55, 12.0)])     # out of reach along the path
    # with a 2 m spread the cell 8 m inward weighs the two returns 2 exp(-8): too little for a level
    assert np.isnan(ground_levels(corridor, returns, EDGES[0], reach=20, spread=2.0)[_cell(corridor, 32, 4.0)])


def test_returns_beyond_a_chunks_cells_are_measured_from_the_road_under_their_own_station():
    # a 5 % grade; the chunk's cells cover stations 40-79 only, its margins (as pipeline.chunks gives them) none
    k = 121
    x = np.arange(k, dtype=float)
    path = resample_path(np.stack([x, np.zeros(k), ROAD_Z + 1.7 + 0.05 * x], 1))
    corridor = build_corridor(path, CorridorConfig(mode=1, width=20.0, ground_offset=1.7), None,
                              np.random.default_rng(0), s_range=(40.0, 80.0))
    assert set(np.unique(corridor.cell[:, 0])) <= set(range(40, 80))
    road = path.points[:, 2] - 1.7
    np.testing.assert_allclose(station_road_heights(corridor), road, atol=1e-9)

    def beside(station: int, up: float) -> list[float]:
        return [path.points[station, 0], 4.0, road[station] + up]

    # road returns 10 and 30 stations before the first cell and 20 past the last, and one on a wall 5 m up
    returns = np.array([beside(30, 0.05), beside(10, 0.05), beside(99, 0.05), beside(45, 5.0)])
    counts = band_densities(corridor, returns, EDGES, reach=40)
    # every road return is heard as road (from a road held at the end cells' height the one 30 stations back
    # stood 1.5 m under it and the one 20 on 1 m over, in the band of hedges and cars)
    np.testing.assert_allclose(counts[_cell(corridor, 40, 4.0)], [2, 0, 1, 0], atol=1e-3)
    np.testing.assert_allclose(counts[_cell(corridor, 79, 4.0)], [1, 0, 1, 0], atol=1e-3)
    levels = ground_levels(corridor, returns, EDGES[0], reach=40)
    np.testing.assert_allclose(levels[_cell(corridor, 40, 4.0)], 0.05, atol=1e-3)
