"""Noise schedules and samplers (paper eq. 1-2, 6-10) checked against closed forms, and frame restoration."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from gdm_ros.config import CorridorConfig, ModelConfig, SamplingConfig, ScheduleConfig
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage2.denoising import denoise_groups
from gdm_ros.stage2.denoiser import Denoiser, TrainedDenoiser
from gdm_ros.stage2.schedulers import (DDIMSampler, DDPMSampler, DPMSolverSampler, NoiseSchedule, SampleBounds,
                               make_betas, make_sampler)
from gdm_ros.errors import Cancelled, ConfigError, GdmError
from gdm_ros.stage2.network import build_model
from gdm_ros.stage1.paths import resample_path


def _tiny_network(**fields):
    """An untrained network of the paper's kind (eps from x_t, no cell prior); the defaults are the shipped recipe's."""
    return build_model(ModelConfig(preconditioning='none', height_bands=(), return_reach=0, **fields))


def oracle_eps(sampler, x0: torch.Tensor, t: int, x_t: torch.Tensor) -> torch.Tensor:
    """The exact noise that takes x0 to x_t at step t (eq. 6 solved for eps)."""
    a = sampler.abar(t)
    return (x_t - math.sqrt(a) * x0) / math.sqrt(1.0 - a)


@pytest.mark.parametrize('schedule', ['linear', 'scaled_linear', 'cosine'])
def test_schedules_are_valid(schedule):
    betas = make_betas(schedule, 1000, 1e-4, 0.02)
    assert betas.shape == (1000,)
    assert np.all(betas > 0) and np.all(betas < 1)
    abar = NoiseSchedule(ScheduleConfig(beta_schedule=schedule)).alphas_cumprod
    assert np.all(np.diff(abar) < 0)
    assert abar[0] > 0.99 and abar[-1] < 0.01


def test_cosine_schedule_matches_its_closed_form():
    abar = NoiseSchedule(ScheduleConfig(beta_schedule='cosine')).alphas_cumprod
    f = lambda t: math.cos((t / 1000 + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    for t in (0, 100, 500, 900):
        assert abar[t] == pytest.approx(f(t + 1) / f(0), rel=1e-9)


def test_forward_marginals_have_the_stated_mean_and_variance():
    sched = NoiseSchedule(ScheduleConfig())
    gen = torch.Generator().manual_seed(0)
    x0 = torch.tensor([[3.0, -1.0, 0.5]], dtype=torch.float64).expand(200_000, 3)
    for t in (10, 300, 999):
        eps = torch.randn(x0.shape, generator=gen, dtype=torch.float64)
        xt = sched.add_noise(x0, eps, t)
        a = sched.alphas_cumprod[t]
        np.testing.assert_allclose(xt.mean(0).numpy(), math.sqrt(a) * x0[0].numpy(), atol=0.01)
        np.testing.assert_allclose(xt.var(0).numpy(), np.full(3, 1 - a), rtol=0.02)


def test_add_noise_per_row_timesteps_match_scalar_ones():
    sched = NoiseSchedule(ScheduleConfig())
    x0, eps = torch.randn(4, 3), torch.randn(4, 3)
    t = torch.tensor([0, 10, 500, 999])
    rows = sched.add_noise(x0, eps, t)
    for k in range(4):
        torch.testing.assert_close(rows[k], sched.add_noise(x0[k:k + 1], eps[k:k + 1], int(t[k]))[0])


@pytest.mark.parametrize('cls', [DDIMSampler, DPMSolverSampler])
@pytest.mark.parametrize('steps', [1, 2, 10, 50])
def test_true_noise_oracle_recovers_x0_exactly(cls, steps):
    sampler = cls(ScheduleConfig(), eta=0.0)
    sampler.set_timesteps(steps)
    gen = torch.Generator().manual_seed(1)
    x0 = torch.randn(500, 3, dtype=torch.float64, generator=gen) * 5
    x = torch.randn(500, 3, dtype=torch.float64, generator=gen)
    for t in sampler.timesteps:
        out = sampler.step(oracle_eps(sampler, x0, int(t), x), int(t), x, gen)
        torch.testing.assert_close(out.pred_original_sample, x0, atol=1e-9, rtol=1e-9)  # the oracle's estimate
        x = out.prev_sample
    torch.testing.assert_close(x, x0, atol=1e-9, rtol=1e-9)


def test_ddpm_step_is_paper_eq_9_10():
    sampler = DDPMSampler(ScheduleConfig())
    sampler.set_timesteps(1000)
    t = 417
    x, eps = torch.randn(10, 3, dtype=torch.float64), torch.randn(10, 3, dtype=torch.float64)
    beta, alpha, abar = sampler.betas[t], sampler.alphas[t], sampler.alphas_cumprod[t]
    out = sampler.step(eps, t, x, torch.Generator().manual_seed(5)).prev_sample
    z = torch.randn(x.shape, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    expected = (x - beta / math.sqrt(1 - abar) * eps) / math.sqrt(alpha) + math.sqrt(beta) * z
    torch.testing.assert_close(out, expected, atol=1e-12, rtol=1e-12)
    assert sampler.prev_timestep(t) == t - 1


def test_ddpm_last_step_with_the_oracle_lands_on_x0_without_noise():
    sampler = DDPMSampler(ScheduleConfig())
    sampler.set_timesteps(1000)
    x0 = torch.randn(50, 3, dtype=torch.float64)
    x1 = sampler.add_noise(x0, torch.randn(50, 3, dtype=torch.float64), 0)
    out = sampler.step(oracle_eps(sampler, x0, 0, x1), 0, x1, torch.Generator().manual_seed(0)).prev_sample
    torch.testing.assert_close(out, x0, atol=1e-10, rtol=1e-10)


def test_timesteps_are_trailing_and_descending():
    sampler = make_sampler(ScheduleConfig(), SamplingConfig(sampler='ddim', steps=10))
    assert sampler.timesteps.tolist() == [999, 899, 799, 699, 599, 499, 399, 299, 199, 99]
    assert len(make_sampler(ScheduleConfig(), SamplingConfig(sampler='ddpm', steps=10)).timesteps) == 1000
    with pytest.raises(ConfigError):
        sampler.set_timesteps(0)
    with pytest.raises(ConfigError):
        sampler.set_timesteps(1001)


def test_ddim_eta_one_adds_seeded_noise():
    x, eps = torch.randn(20, 3), torch.randn(20, 3)
    outs = []
    for seed in (0, 0, 1):
        s = DDIMSampler(ScheduleConfig(), eta=1.0)
        s.set_timesteps(10)
        outs.append(s.step(eps, 999, x, torch.Generator().manual_seed(seed)).prev_sample)
    torch.testing.assert_close(outs[0], outs[1])
    assert not torch.allclose(outs[0], outs[2])


@pytest.mark.parametrize('cls', [DDPMSampler, DDIMSampler, DPMSolverSampler])
def test_bounds_clip_the_estimate_and_the_step_follows_the_implied_noise(cls):
    bounds = SampleBounds(low=torch.tensor([-math.inf, -1.0], dtype=torch.float64),
                          high=torch.tensor([math.inf, 2.0], dtype=torch.float64))
    clipped, free = cls(ScheduleConfig(), bounds=bounds), cls(ScheduleConfig())
    for s in (clipped, free):
        s.set_timesteps(10)
    t = 499
    x = torch.tensor([[0.3, 0.1], [-0.2, 0.4]], dtype=torch.float64)
    x0 = torch.tensor([[7.0, -4.0], [-9.0, 5.0]], dtype=torch.float64)  # heights outside [-1, 2]
    out = clipped.step(oracle_eps(clipped, x0, t, x), t, x, torch.Generator().manual_seed(0))
    expected_x0 = torch.tensor([[7.0, -1.0], [-9.0, 2.0]], dtype=torch.float64)
    torch.testing.assert_close(out.pred_original_sample, expected_x0, atol=1e-9, rtol=0)
    # the same step as an unclipped sampler given the noise of the clipped estimate
    ref = free.step(oracle_eps(free, expected_x0, t, x), t, x, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out.prev_sample, ref.prev_sample, atol=1e-9, rtol=0)


def test_per_point_bounds_broadcast():
    bounds = SampleBounds(low=torch.tensor([[0.0], [-5.0]]), high=torch.tensor([[1.0], [5.0]]))
    x0 = torch.tensor([[3.0, -3.0], [3.0, -3.0]])
    torch.testing.assert_close(bounds.clip(x0), torch.tensor([[1.0, 0.0], [3.0, -3.0]]))


# --- group frames, through denoise_groups -------------------------------------------------------------------


class ConstantTargetOracle:
    """A Denoiser that predicts the exact noise towards x0 = (0.3, -0.2, 1 + 20 * lateral feature) in every group
    frame."""

    schedule = ScheduleConfig()
    receptive_field = 0
    device = torch.device('cpu')

    def __init__(self):
        self.process = NoiseSchedule(self.schedule)

    @staticmethod
    def target(features: torch.Tensor) -> torch.Tensor:
        lat = features[:, 0] * 20.0
        return torch.stack([torch.full_like(lat, 0.3), torch.full_like(lat, -0.2), 1.0 + lat], dim=1)

    def predict_noise(self, batch):
        x0 = self.target(batch.features)[batch.group]
        a = self.process.abar(int(batch.t[0]))
        return (batch.x - math.sqrt(a) * x0) / math.sqrt(1 - a)


def _corridor(heading_deg: float = 37.0, length: float = 30.0, curve: float = 0.0):
    s = np.linspace(0, length, int(length) + 1)
    h = math.radians(heading_deg)
    y = curve * np.sin(s / 10.0)
    pos = np.stack([100 + s * math.cos(h) - y * math.sin(h), -50 + s * math.sin(h) + y * math.cos(h),
                    5.0 + 0.05 * s], axis=1)
    path = resample_path(pos)
    cfg = CorridorConfig(mode=1, width=6.0, ground_offset=1.5)
    return build_corridor(path, cfg, None, np.random.default_rng(0))


@pytest.mark.parametrize('sampler', ['ddim', 'dpmsolver'])
def test_group_frames_are_restored_exactly(sampler):
    cfg = SamplingConfig(sampler=sampler, steps=8, clip_heights=False)  # targets reach 5 m below
    corridor = _corridor()
    counts = np.full(len(corridor), 3)
    pts, conf, group = denoise_groups(corridor, counts, ConstantTargetOracle(), cfg, np.random.default_rng(0))
    i = corridor.cell[group, 0]
    t, n = corridor.path.tangents[i], corridor.path.normals[i]
    lat = corridor.lateral[group][:, None]
    expected = corridor.centroids[group] + 0.3 * t - 0.2 * n + (1.0 + lat) * np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(pts, expected, atol=2e-5)
    assert pts.dtype == np.float64 and conf.dtype == np.float32 and group.dtype == np.int64
    assert np.all((conf >= 0) & (conf <= 1))
    np.testing.assert_array_equal(np.bincount(group, minlength=len(corridor)), counts)


def test_known_points_are_kept_exactly():
    cfg = SamplingConfig(sampler='ddim', steps=5)
    corridor = _corridor()
    known = corridor.centroids[[10, 40]] + np.array([[0.1, -0.2, 3.0], [0.0, 0.3, 7.5]])
    counts = np.full(len(corridor), 4)
    pts, conf, group = denoise_groups(corridor, counts, ConstantTargetOracle(), cfg, np.random.default_rng(0),
                                      known=known)
    for k in known:
        d = np.linalg.norm(pts - k, axis=1)
        assert d.min() == 0.0
        assert conf[np.argmin(d)] == 1.0
    assert len(pts) == counts.sum()



def test_every_known_point_is_kept_where_its_cell_had_too_few_points():
    # a cell given no point holds a return, another one point and holds three: each return is a point of the map
    cfg = SamplingConfig(sampler='ddim', steps=3)
    corridor = _corridor()
    lift = np.array([[0.0, 0.0, 2.0], [0.1, 0.1, 4.0], [-0.1, 0.2, 6.0], [0.2, -0.1, 8.0]])
    known = np.concatenate([corridor.centroids[[5]] + lift[:1], corridor.centroids[[30]] + lift[1:]])
    counts = np.full(len(corridor), 2)
    counts[5], counts[30] = 0, 1
    pts, conf, group = denoise_groups(corridor, counts, ConstantTargetOracle(), cfg, np.random.default_rng(0),
                                      known=known)
    for k in known:
        d = np.linalg.norm(pts - k, axis=1)
        assert d.min() == 0.0 and conf[np.argmin(d)] == 1.0
    held = np.bincount(group, minlength=len(corridor))
    assert held[5] == 1 and held[30] == 3 and len(pts) == counts.sum() + 1 + 2

@pytest.mark.slow
def test_denoising_is_seeded_and_independent_of_batching():
    cfg = SamplingConfig(sampler='ddim', steps=4, eta=0.5)
    corridor = _corridor(curve=3.0)
    model = TrainedDenoiser(_tiny_network(hidden=8, grid_channels=8, grid_layers=3), ScheduleConfig())
    counts = np.random.default_rng(3).integers(0, 6, len(corridor))
    a = denoise_groups(corridor, counts, model, cfg, np.random.default_rng(7))
    b = denoise_groups(corridor, counts, model, cfg, np.random.default_rng(7))
    c = denoise_groups(corridor, counts, model, dataclasses.replace(cfg, batch_points=60),
                       np.random.default_rng(7))
    np.testing.assert_array_equal(a[0], b[0])
    scale = np.abs(a[0] - corridor.centroids[a[2]]).max()
    np.testing.assert_allclose(c[0], a[0], atol=1e-5 * max(scale, 1.0))
    np.testing.assert_array_equal(c[2], a[2])


def test_bad_points_per_group_are_rejected():
    corridor = _corridor()
    cfg = SamplingConfig(sampler='ddim', steps=2)
    model = TrainedDenoiser(_tiny_network(hidden=8, grid_channels=8, grid_layers=1), ScheduleConfig())
    with pytest.raises(GdmError):
        denoise_groups(corridor, np.ones(len(corridor) - 1, int), model, cfg, np.random.default_rng(0))
    with pytest.raises(GdmError):
        denoise_groups(corridor, -np.ones(len(corridor), int), model, cfg, np.random.default_rng(0))


class WildModel(ConstantTargetOracle):
    """An untrained-looking network: huge noise predictions."""

    def predict_noise(self, batch):
        return torch.full_like(batch.x, 300.0) * torch.tensor([1.0, -1.0, 1.0])


def test_height_clipping_bounds_only_the_height():
    corridor = _corridor()
    counts = np.full(len(corridor), 2)
    cfg = SamplingConfig(sampler='ddim', steps=10, clip_heights=True, clip_vertical=(-1.0, 30.0), isolated_radius=0.0)
    pts, _, group = denoise_groups(corridor, counts, WildModel(), cfg, np.random.default_rng(0))
    d = pts - corridor.centroids[group]
    assert d[:, 2].min() >= -1.0 - 1e-4 and d[:, 2].max() <= 30.0 + 1e-4
    assert np.abs(d[:, :2]).max() > 100.0  # the wild horizontal estimates are left alone
    unclipped, _, _ = denoise_groups(corridor, counts, WildModel(), dataclasses.replace(cfg, clip_heights=False),
                                     np.random.default_rng(0))
    assert np.abs(unclipped[:, 2] - corridor.centroids[group, 2]).max() > 100.0


class CountingStop:
    """should_stop that says yes from its ``after``-th question on."""

    def __init__(self, after: int):
        self.after, self.asked = after, 0

    def __call__(self) -> bool:
        self.asked += 1
        return self.asked > self.after


def test_should_stop_is_asked_before_every_step_and_cancels():
    corridor = _corridor()
    counts = np.full(len(corridor), 2)
    cfg = SamplingConfig(sampler='ddim', steps=5)
    never = CountingStop(after=10 ** 6)
    denoise_groups(corridor, counts, ConstantTargetOracle(), cfg, np.random.default_rng(0), should_stop=never)
    assert never.asked == 5
    stop = CountingStop(after=2)
    with pytest.raises(Cancelled):
        denoise_groups(corridor, counts, ConstantTargetOracle(), cfg, np.random.default_rng(0), should_stop=stop)
    assert stop.asked == 3  # two steps ran, the third was refused


def test_the_oracle_and_the_trained_denoiser_meet_the_contract():
    net = _tiny_network(hidden=8, grid_channels=8, grid_layers=2).train()
    trained = TrainedDenoiser(net, ScheduleConfig())
    assert isinstance(trained, Denoiser) and isinstance(ConstantTargetOracle(), Denoiser)
    assert trained.receptive_field == net.receptive_field and not net.training
    assert not isinstance(net, Denoiser)  # a bare module carries no schedule
