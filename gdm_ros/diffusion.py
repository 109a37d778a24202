"""Noise schedule and samplers of the group diffusion (paper Sec. III-A/B, eq. 1-2 and 6-10).

Every group is diffused in its own frame ``g = p - C`` (eq. 5-8), so the schedule math is the plain DDPM math on
per-point 3-vectors; :mod:`gdm_ros.denoise` does the frame changes. The samplers follow the shape of the
``diffusers`` schedulers so that they are familiar: ``set_timesteps(n)``, ``.timesteps`` (descending ints),
``step(eps, t, x_t, generator) -> x_prev`` and ``add_noise(x0, eps, t)``.

* :class:`DDPMSampler`: eq. 9-10 of the paper, ``x_{t-1} = (x_t - beta_t / sqrt(1 - abar_t) eps) / sqrt(alpha_t)
  + sqrt(beta_t) z``. With fewer than ``T`` steps the same formula is applied between the visited timesteps with
  ``alpha = abar_t / abar_prev``.
* :class:`DDIMSampler`: Song et al.'s implicit sampler, ``eta`` = 0 deterministic, 1 DDPM-like noise.
* :class:`DPMSolverSampler`: DPM-Solver++ (2M), a second-order multistep solver in the data-prediction form.

All samplers place their timesteps "trailing" (the first step is ``T - 1``), so that even a 5-step schedule
starts from (almost) pure noise, and the last step lands on ``t = -1`` (``abar = 1``, the clean data).
Tensors are torch tensors of any shape; schedule scalars are computed in float64 and applied in the tensor's dtype.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from gdm_ros.config import DiffusionConfig
from gdm_ros.errors import ConfigError


def make_betas(schedule: str, num_timesteps: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> np.ndarray:
    """The beta_t sequence (float64, length ``num_timesteps``).

    ``linear``: evenly spaced (Ho et al.); ``scaled_linear``: evenly spaced in sqrt(beta) (Stable Diffusion);
    ``cosine``: abar_t = cos^2((t/T + s) / (1 + s) * pi/2) with s = 0.008 (Nichol & Dhariwal), betas clipped to
    0.999 so the last step stays finite.

    Raises:
        ConfigError: unknown schedule name.
    """
    if schedule == 'linear':
        return np.linspace(beta_start, beta_end, num_timesteps, dtype=np.float64)
    if schedule == 'scaled_linear':
        return np.linspace(math.sqrt(beta_start), math.sqrt(beta_end), num_timesteps, dtype=np.float64) ** 2
    if schedule == 'cosine':
        s = 0.008
        steps = np.arange(num_timesteps + 1, dtype=np.float64) / num_timesteps
        abar = np.cos((steps + s) / (1 + s) * math.pi / 2) ** 2
        return np.clip(1.0 - abar[1:] / abar[:-1], 0.0, 0.999)
    raise ConfigError('diffusion.beta_schedule', f'unknown schedule {schedule!r}')


class NoiseSchedule:
    """betas, alphas and cumulative alphas of a T-step forward process.

    Attributes:
        betas, alphas, alphas_cumprod: (T,) float64 arrays; ``alphas_cumprod[t]`` is abar_t of eq. 1/6.
        num_train_timesteps: T.
    """

    def __init__(self, cfg: DiffusionConfig):
        self.num_train_timesteps = cfg.num_train_timesteps
        self.betas = make_betas(cfg.beta_schedule, cfg.num_train_timesteps, cfg.beta_start, cfg.beta_end)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = np.cumprod(self.alphas)

    def abar(self, t: int) -> float:
        """abar_t, with abar_{-1} = 1 (the clean data)."""
        return 1.0 if t < 0 else float(self.alphas_cumprod[t])

    def add_noise(self, x0: torch.Tensor, eps: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
        """Forward process eq. 6: ``x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps``.

        Args:
            x0: clean data in the group frame, shape (N, ...).
            eps: standard normal noise of the same shape.
            t: one timestep for all rows, or an (N,) integer tensor of per-row timesteps.
        """
        if isinstance(t, int):
            a = torch.tensor(self.abar(t), dtype=torch.float64)
        else:
            table = torch.as_tensor(self.alphas_cumprod, dtype=torch.float64, device=t.device)
            a = table[t.long()].reshape(-1, *([1] * (x0.dim() - 1)))
        a = a.to(device=x0.device, dtype=x0.dtype)
        return a.sqrt() * x0 + (1.0 - a).sqrt() * eps


class _Sampler(NoiseSchedule):
    """Shared timestep bookkeeping of the samplers."""

    def __init__(self, cfg: DiffusionConfig):
        super().__init__(cfg)
        self.eta = cfg.eta
        self.timesteps = np.arange(self.num_train_timesteps - 1, -1, -1, dtype=np.int64)
        self._prev = self._prev_table()

    def set_timesteps(self, num_inference_steps: int) -> None:
        """Choose ``num_inference_steps`` descending timesteps, trailing: T-1, ..., ending near T/n - 1.

        Raises:
            ConfigError: fewer than 1 or more than T steps.
        """
        T = self.num_train_timesteps
        if not 1 <= num_inference_steps <= T:
            raise ConfigError('diffusion.steps', f'{num_inference_steps} is outside [1, {T}]')
        ts = np.round(np.arange(T, 0, -T / num_inference_steps)).astype(np.int64) - 1
        self.timesteps = np.unique(ts)[::-1].copy()
        self._prev = self._prev_table()
        self.reset()

    def reset(self) -> None:
        """Forget multistep history (called by :meth:`set_timesteps`)."""

    def _prev_table(self) -> dict[int, int]:
        ts = [int(t) for t in self.timesteps]
        return {t: (ts[k + 1] if k + 1 < len(ts) else -1) for k, t in enumerate(ts)}

    def prev_timestep(self, t: int) -> int:
        """The timestep that :meth:`step` at ``t`` lands on (-1 after the last one)."""
        return self._prev[int(t)]

    def predict_x0(self, eps: torch.Tensor, t: int, x_t: torch.Tensor) -> torch.Tensor:
        """x0 implied by a noise prediction (eq. 6 solved for x0)."""
        a = self.abar(int(t))
        return (x_t - math.sqrt(1.0 - a) * eps) / math.sqrt(a)

    @staticmethod
    def _noise(like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        return torch.randn(like.shape, generator=generator, dtype=like.dtype, device=like.device)


class DDPMSampler(_Sampler):
    """Ancestral DDPM sampler, paper eq. 9-10 (variance sigma_t^2 = beta_t, as in the paper)."""

    def step(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """One reverse step from ``t`` to :meth:`prev_timestep`; no noise is added on the last step."""
        t = int(t)
        prev = self.prev_timestep(t)
        a_t, a_prev = self.abar(t), self.abar(prev)
        alpha = a_t / a_prev
        beta = 1.0 - alpha
        mean = (x_t - beta / math.sqrt(1.0 - a_t) * eps) / math.sqrt(alpha)
        if prev < 0:
            return mean
        return mean + math.sqrt(beta) * self._noise(x_t, generator)


class DDIMSampler(_Sampler):
    """DDIM (Song et al. 2021): deterministic for ``eta = 0``."""

    def step(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """One reverse step from ``t`` to :meth:`prev_timestep`."""
        t = int(t)
        prev = self.prev_timestep(t)
        a_t, a_prev = self.abar(t), self.abar(prev)
        x0 = self.predict_x0(eps, t, x_t)
        sigma = self.eta * math.sqrt((1.0 - a_prev) / (1.0 - a_t) * (1.0 - a_t / a_prev))
        out = math.sqrt(a_prev) * x0 + math.sqrt(max(1.0 - a_prev - sigma ** 2, 0.0)) * eps
        if sigma > 0.0:
            out = out + sigma * self._noise(x_t, generator)
        return out


class DPMSolverSampler(_Sampler):
    """DPM-Solver++ (2M) of Lu et al. 2022, data prediction, first order on the first and the last step."""

    def reset(self) -> None:
        self._last_x0: torch.Tensor | None = None
        self._last_h: float | None = None

    def __init__(self, cfg: DiffusionConfig):
        super().__init__(cfg)
        self.reset()

    def _lambda(self, t: int) -> float:
        a = self.abar(t)
        return 0.5 * math.log(a / (1.0 - a))

    def step(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """One multistep update from ``t`` to :meth:`prev_timestep` (``generator`` unused: deterministic)."""
        t = int(t)
        prev = self.prev_timestep(t)
        x0 = self.predict_x0(eps, t, x_t)
        if prev < 0:
            self.reset()
            return x0
        a_t, a_prev = self.abar(t), self.abar(prev)
        sig_t, sig_prev = math.sqrt(1.0 - a_t), math.sqrt(1.0 - a_prev)
        h = self._lambda(prev) - self._lambda(t)
        d = x0
        if self._last_x0 is not None and self._last_h is not None:
            r = self._last_h / h
            d = (1.0 + 0.5 / r) * x0 - (0.5 / r) * self._last_x0
        out = (sig_prev / sig_t) * x_t - math.sqrt(a_prev) * math.expm1(-h) * d
        self._last_x0, self._last_h = x0, h
        return out


def make_sampler(cfg: DiffusionConfig) -> _Sampler:
    """The sampler named by ``cfg.sampler`` with its timesteps set (ddpm: all T, others: ``cfg.steps``).

    Raises:
        ConfigError: unknown sampler or a step count outside [1, T].
    """
    classes = {'ddpm': DDPMSampler, 'ddim': DDIMSampler, 'dpmsolver': DPMSolverSampler}
    if cfg.sampler not in classes:
        raise ConfigError('diffusion.sampler', f'unknown sampler {cfg.sampler!r}')
    sampler = classes[cfg.sampler](cfg)
    sampler.set_timesteps(cfg.num_train_timesteps if cfg.sampler == 'ddpm' else cfg.steps)
    return sampler
