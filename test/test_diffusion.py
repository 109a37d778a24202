"""Noise schedules and samplers (paper eq. 1-2, 6-10) checked against closed forms, and frame restoration."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from gdm_ros.config import CorridorConfig, DiffusionConfig, ModelConfig
from gdm_ros.corridor import build_corridor
from gdm_ros.denoise import denoise_groups
from gdm_ros.diffusion import (DDIMSampler, DDPMSampler, DPMSolverSampler, NoiseSchedule, make_betas,
                               make_sampler)
from gdm_ros.errors import ConfigError, GdmError
from gdm_ros.model import build_model
from gdm_ros.paths import resample_path


def oracle_eps(sampler, x0: torch.Tensor, t: int, x_t: torch.Tensor) -> torch.Tensor:
    """The exact noise that takes x0 to x_t at step t (eq. 6 solved for eps)."""
    a = sampler.abar(t)
    return (x_t - math.sqrt(a) * x0) / math.sqrt(1.0 - a)


@pytest.mark.parametrize('schedule', ['linear', 'scaled_linear', 'cosine'])
def test_schedules_are_valid(schedule):
    betas = make_betas(schedule, 1000, 1e-4, 0.02)
    assert betas.shape == (1000,)
    assert np.all(betas > 0) and np.all(betas < 1)
    abar = NoiseSchedule(DiffusionConfig(beta_schedule=schedule)).alphas_cumprod
    assert np.all(np.diff(abar) < 0)
    assert abar[0] > 0.99 and abar[-1] < 0.01


def test_cosine_schedule_matches_its_closed_form():
    abar = NoiseSchedule(DiffusionConfig(beta_schedule='cosine')).alphas_cumprod
    f = lambda t: math.cos((t / 1000 + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    for t in (0, 100, 500, 900):
        assert abar[t] == pytest.approx(f(t + 1) / f(0), rel=1e-9)


def test_forward_marginals_have_the_stated_mean_and_variance():
    sched = NoiseSchedule(DiffusionConfig())
    gen = torch.Generator().manual_seed(0)
    x0 = torch.tensor([[3.0, -1.0, 0.5]], dtype=torch.float64).expand(200_000, 3)
    for t in (10, 300, 999):
        eps = torch.randn(x0.shape, generator=gen, dtype=torch.float64)
        xt = sched.add_noise(x0, eps, t)
        a = sched.alphas_cumprod[t]
        np.testing.assert_allclose(xt.mean(0).numpy(), math.sqrt(a) * x0[0].numpy(), atol=0.01)
        np.testing.assert_allclose(xt.var(0).numpy(), np.full(3, 1 - a), rtol=0.02)


def test_add_noise_per_row_timesteps_match_scalar_ones():
    sched = NoiseSchedule(DiffusionConfig())
    x0, eps = torch.randn(4, 3), torch.randn(4, 3)
    t = torch.tensor([0, 10, 500, 999])
    rows = sched.add_noise(x0, eps, t)
    for k in range(4):
        torch.testing.assert_close(rows[k], sched.add_noise(x0[k:k + 1], eps[k:k + 1], int(t[k]))[0])


@pytest.mark.parametrize('cls', [DDIMSampler, DPMSolverSampler])
@pytest.mark.parametrize('steps', [1, 2, 10, 50])
def test_true_noise_oracle_recovers_x0_exactly(cls, steps):
    sampler = cls(DiffusionConfig(eta=0.0))
    sampler.set_timesteps(steps)
    gen = torch.Generator().manual_seed(1)
    x0 = torch.randn(500, 3, dtype=torch.float64, generator=gen) * 5
    x = torch.randn(500, 3, dtype=torch.float64, generator=gen)
    for t in sampler.timesteps:
        x = sampler.step(oracle_eps(sampler, x0, int(t), x), int(t), x, gen)
    torch.testing.assert_close(x, x0, atol=1e-9, rtol=1e-9)


def test_ddpm_step_is_paper_eq_9_10():
    sampler = DDPMSampler(DiffusionConfig())
    sampler.set_timesteps(1000)
    t = 417
    x, eps = torch.randn(10, 3, dtype=torch.float64), torch.randn(10, 3, dtype=torch.float64)
    beta, alpha, abar = sampler.betas[t], sampler.alphas[t], sampler.alphas_cumprod[t]
    out = sampler.step(eps, t, x, torch.Generator().manual_seed(5))
    z = torch.randn(x.shape, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    expected = (x - beta / math.sqrt(1 - abar) * eps) / math.sqrt(alpha) + math.sqrt(beta) * z
    torch.testing.assert_close(out, expected, atol=1e-12, rtol=1e-12)
    assert sampler.prev_timestep(t) == t - 1


def test_ddpm_last_step_with_the_oracle_lands_on_x0_without_noise():
    sampler = DDPMSampler(DiffusionConfig())
    sampler.set_timesteps(1000)
    x0 = torch.randn(50, 3, dtype=torch.float64)
    x1 = sampler.add_noise(x0, torch.randn(50, 3, dtype=torch.float64), 0)
    out = sampler.step(oracle_eps(sampler, x0, 0, x1), 0, x1, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, x0, atol=1e-10, rtol=1e-10)


def test_timesteps_are_trailing_and_descending():
    sampler = make_sampler(DiffusionConfig(sampler='ddim', steps=10))
    assert sampler.timesteps.tolist() == [999, 899, 799, 699, 599, 499, 399, 299, 199, 99]
    assert len(make_sampler(DiffusionConfig(sampler='ddpm', steps=10)).timesteps) == 1000
    with pytest.raises(ConfigError):
        sampler.set_timesteps(0)
    with pytest.raises(ConfigError):
        sampler.set_timesteps(1001)


def test_ddim_eta_one_adds_seeded_noise():
    cfg = DiffusionConfig(eta=1.0)
    x, eps = torch.randn(20, 3), torch.randn(20, 3)
    outs = []
    for seed in (0, 0, 1):
        s = DDIMSampler(cfg)
        s.set_timesteps(10)
        outs.append(s.step(eps, 999, x, torch.Generator().manual_seed(seed)))
    torch.testing.assert_close(outs[0], outs[1])
    assert not torch.allclose(outs[0], outs[2])


# --- group frames, through denoise_groups -------------------------------------------------------------------


class ConstantTargetOracle(torch.nn.Module):
    """Predicts the exact noise towards x0 = (0.3, -0.2, 1 + 20 * lateral feature) in every group frame."""

    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.schedule = NoiseSchedule(cfg)

    @staticmethod
    def target(features: torch.Tensor) -> torch.Tensor:
        lat = features[:, 0] * 20.0
        return torch.stack([torch.full_like(lat, 0.3), torch.full_like(lat, -0.2), 1.0 + lat], dim=1)

    def forward(self, batch):
        x0 = self.target(batch.features)[batch.group]
        a = self.schedule.abar(int(batch.t[0]))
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
    cfg = DiffusionConfig(sampler=sampler, steps=8, clip_heights=False)  # targets reach 5 m below
    corridor = _corridor()
    counts = np.full(len(corridor), 3)
    pts, conf, group = denoise_groups(corridor, counts, ConstantTargetOracle(cfg), cfg, np.random.default_rng(0))
    i = corridor.cell[group, 0]
    t, n = corridor.path.tangents[i], corridor.path.normals[i]
    lat = corridor.lateral[group][:, None]
    expected = corridor.centroids[group] + 0.3 * t - 0.2 * n + (1.0 + lat) * np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(pts, expected, atol=2e-5)
    assert pts.dtype == np.float64 and conf.dtype == np.float32 and group.dtype == np.int64
    assert np.all((conf >= 0) & (conf <= 1))
    np.testing.assert_array_equal(np.bincount(group, minlength=len(corridor)), counts)


def test_known_points_are_kept_exactly():
    cfg = DiffusionConfig(steps=5)
    corridor = _corridor()
    known = corridor.centroids[[10, 40]] + np.array([[0.1, -0.2, 3.0], [0.0, 0.3, 7.5]])
    counts = np.full(len(corridor), 4)
    pts, conf, group = denoise_groups(corridor, counts, ConstantTargetOracle(cfg), cfg, np.random.default_rng(0),
                                      known=known)
    for k in known:
        d = np.linalg.norm(pts - k, axis=1)
        assert d.min() == 0.0
        assert conf[np.argmin(d)] == 1.0
    assert len(pts) == counts.sum()


def test_denoising_is_seeded_and_independent_of_batching():
    cfg = DiffusionConfig(steps=4, eta=0.5)
    corridor = _corridor(curve=3.0)
    model = build_model(ModelConfig(hidden=8, grid_channels=8, grid_layers=3))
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
    cfg = DiffusionConfig(steps=2)
    model = build_model(ModelConfig(hidden=8, grid_channels=8, grid_layers=1))
    with pytest.raises(GdmError):
        denoise_groups(corridor, np.ones(len(corridor) - 1, int), model, cfg, np.random.default_rng(0))
    with pytest.raises(GdmError):
        denoise_groups(corridor, -np.ones(len(corridor), int), model, cfg, np.random.default_rng(0))


class WildModel(torch.nn.Module):
    """An untrained-looking network: huge noise predictions."""

    def forward(self, batch):
        return torch.full_like(batch.x, 300.0) * torch.tensor([1.0, -1.0, 1.0])


def test_x0_clipping_keeps_points_inside_their_group():
    corridor = _corridor()
    counts = np.full(len(corridor), 2)
    cfg = DiffusionConfig(steps=10, clip_horizontal=1.5, clip_vertical=(-5.0, 40.0))
    pts, _, group = denoise_groups(corridor, counts, WildModel(), cfg, np.random.default_rng(0))
    i = corridor.cell[group, 0]
    d = pts - corridor.centroids[group]
    along = np.einsum('ij,ij->i', d, corridor.path.tangents[i])
    left = np.einsum('ij,ij->i', d, corridor.path.normals[i])
    assert np.abs(along).max() <= 1.5 + 1e-4 and np.abs(left).max() <= 1.5 + 1e-4
    assert d[:, 2].min() >= -5.0 - 1e-4 and d[:, 2].max() <= 40.0 + 1e-4
    unclipped, _, _ = denoise_groups(corridor, counts, WildModel(), dataclasses.replace(cfg, clip_horizontal=0.0),
                                     np.random.default_rng(0))
    assert np.abs(unclipped - corridor.centroids[group]).max() > 100.0


def test_height_clipping_alone_bounds_only_the_height():
    corridor = _corridor()
    counts = np.full(len(corridor), 2)
    cfg = DiffusionConfig(steps=10, clip_heights=True, clip_vertical=(-1.0, 30.0))
    pts, _, group = denoise_groups(corridor, counts, WildModel(), cfg, np.random.default_rng(0))
    d = pts - corridor.centroids[group]
    assert d[:, 2].min() >= -1.0 - 1e-4 and d[:, 2].max() <= 30.0 + 1e-4
    assert np.abs(d[:, :2]).max() > 100.0  # the wild horizontal estimates are left alone
