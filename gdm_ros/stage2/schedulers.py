"""Noise schedule and samplers of the group diffusion (paper Sec. III-A/B, eq. 1-2 and 6-10).

Every group is diffused in its own frame ``g = p - C`` (eq. 5-8), so the schedule math is the plain DDPM math on
per-point 3-vectors; :mod:`gdm_ros.stage2.denoising` does the frame changes. The samplers have the shape of the
``diffusers`` schedulers: ``set_timesteps(n)``, ``.timesteps`` (descending ints), ``add_noise(x0, eps, t)`` and
``step(eps, t, x_t, generator) -> SamplerOutput(prev_sample, pred_original_sample)``; like diffusers'
``clip_sample``, a sampler built with :class:`SampleBounds` clips its clean-sample estimate (here to bounds of any
shape, e.g. per axis or per point) and steps with the noise that the clipped estimate implies.

* :class:`DDPMSampler`: eq. 9-10 of the paper, ``x_{t-1} = (x_t - beta_t / sqrt(1 - abar_t) eps) / sqrt(alpha_t)
  + sqrt(beta_t) z``. With fewer than ``T`` steps the same formula is applied between the visited timesteps with
  ``alpha = abar_t / abar_prev``.
* :class:`DDIMSampler`: Song et al.'s implicit sampler, ``eta`` = 0 deterministic, 1 DDPM-like noise.
* :class:`DPMSolverSampler`: DPM-Solver++ (2M), a second-order multistep solver in the data-prediction form.
* ``distilled``: deterministic DDIM run by a student network distilled to take that few steps
  (:mod:`gdm_ros.training.distillation`).

All samplers place their timesteps "trailing" (the first step is ``T - 1``), so that even a 5-step schedule
starts from (almost) pure noise, and the last step lands on ``t = -1`` (``abar = 1``, the clean data).
Tensors are torch tensors of any shape; schedule scalars are computed in float64 and applied in the tensor's dtype.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np
import torch

from gdm_ros.config import SamplingConfig, ScheduleConfig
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
    raise ConfigError('schedule.beta_schedule', f'unknown schedule {schedule!r}')


@dataclass(frozen=True)
class SamplerOutput:
    """What one sampler step gives (the fields of diffusers' scheduler outputs).

    Attributes:
        prev_sample: x at the next (lower) timestep, :meth:`Sampler.prev_timestep`.
        pred_original_sample: the clean-sample estimate x0 of this step, clipped when the sampler has bounds.
    """

    prev_sample: torch.Tensor
    pred_original_sample: torch.Tensor


@dataclass(frozen=True)
class SampleBounds:
    """Bounds of the clean-sample estimate, broadcastable to the sample (per axis, per point, or both).

    Attributes:
        low, high: tensors in the sample's dtype and device; +-inf leaves a value unbounded.
    """

    low: torch.Tensor
    high: torch.Tensor

    def clip(self, x0: torch.Tensor) -> torch.Tensor:
        """``x0`` clamped into ``[low, high]``."""
        return torch.maximum(torch.minimum(x0, self.high), self.low)


class CleanSampleRule(Protocol):
    """What a sampler may apply to its clean-sample estimate before stepping: a clip or a projection."""

    def clip(self, x0: torch.Tensor) -> torch.Tensor:
        """``x0`` moved to where the rule allows it (the input may be modified and returned)."""
        ...


@dataclass(frozen=True)
class ChainedRules:
    """Several clean-sample rules applied in order (e.g. the height clip, then the driven-volume projection)."""

    rules: Sequence[CleanSampleRule]

    def clip(self, x0: torch.Tensor) -> torch.Tensor:
        """``x0`` after every rule in turn."""
        for rule in self.rules:
            x0 = rule.clip(x0)
        return x0


def chained(rules: Sequence[CleanSampleRule]) -> CleanSampleRule | None:
    """The one rule a sampler takes for ``rules`` applied in order: None for none, the rule itself for one."""
    if not rules:
        return None
    return rules[0] if len(rules) == 1 else ChainedRules(rules)


class NoiseSchedule:
    """betas, alphas and cumulative alphas of a T-step forward process.

    Attributes:
        betas, alphas, alphas_cumprod: (T,) float64 arrays; ``alphas_cumprod[t]`` is abar_t of eq. 1/6.
        num_train_timesteps: T.
    """

    def __init__(self, cfg: ScheduleConfig):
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


class Sampler(NoiseSchedule):
    """Shared timestep bookkeeping, x0 estimate and clipping of the samplers; subclasses give :meth:`_update`."""

    def __init__(self, schedule: ScheduleConfig, eta: float = 0.0, bounds: CleanSampleRule | None = None):
        super().__init__(schedule)
        self.eta = eta
        self.bounds = bounds
        self.timesteps = np.arange(self.num_train_timesteps - 1, -1, -1, dtype=np.int64)
        self._prev = self._prev_table()

    def set_timesteps(self, num_inference_steps: int) -> None:
        """Choose ``num_inference_steps`` descending timesteps, trailing: T-1, ..., ending near T/n - 1.

        Raises:
            ConfigError: fewer than 1 or more than T steps.
        """
        T = self.num_train_timesteps
        if not 1 <= num_inference_steps <= T:
            raise ConfigError('sampling.steps', f'{num_inference_steps} is outside [1, {T}]')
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

    def step(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
             generator: torch.Generator | None = None) -> SamplerOutput:
        """One reverse step from ``t`` to :meth:`prev_timestep` given the network's noise prediction ``eps``.

        With :attr:`bounds` the clean-sample estimate is clipped and the step follows the noise it implies, as
        diffusers' ``clip_sample`` does.
        """
        t = int(t)
        # The updates are written in the noise (DDIM and DPM-Solver recompute x0 from it): a few vector operations
        # that keep maps bit-identical to those made before the sampler returned its estimate.
        x0 = self.predict_x0(eps, t, x_t)
        if self.bounds is not None:
            x0 = self.bounds.clip(x0)
            a = self.abar(t)
            eps = (x_t - a ** 0.5 * x0) / (1.0 - a) ** 0.5
        return SamplerOutput(prev_sample=self._update(eps, t, x_t, generator), pred_original_sample=x0)

    def _update(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
                generator: torch.Generator | None) -> torch.Tensor:
        """x at :meth:`prev_timestep` from x at ``t`` and the (possibly clip-implied) noise ``eps``."""
        raise NotImplementedError

    @staticmethod
    def _noise(like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        return torch.randn(like.shape, generator=generator, dtype=like.dtype, device=like.device)


class DDPMSampler(Sampler):
    """Ancestral DDPM sampler, paper eq. 9-10 (variance sigma_t^2 = beta_t, as in the paper)."""

    def _update(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
                generator: torch.Generator | None) -> torch.Tensor:
        """Eq. 9-10 between the visited timesteps; no noise is added on the last step."""
        prev = self.prev_timestep(t)
        a_t, a_prev = self.abar(t), self.abar(prev)
        alpha = a_t / a_prev
        beta = 1.0 - alpha
        mean = (x_t - beta / math.sqrt(1.0 - a_t) * eps) / math.sqrt(alpha)
        if prev < 0:
            return mean
        return mean + math.sqrt(beta) * self._noise(x_t, generator)


class DDIMSampler(Sampler):
    """DDIM (Song et al. 2021): deterministic for ``eta = 0``."""

    def _update(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
                generator: torch.Generator | None) -> torch.Tensor:
        """Song et al.'s eq. 12 with sigma_t scaled by ``eta``."""
        prev = self.prev_timestep(t)
        a_t, a_prev = self.abar(t), self.abar(prev)
        x0 = self.predict_x0(eps, t, x_t)
        sigma = self.eta * math.sqrt((1.0 - a_prev) / (1.0 - a_t) * (1.0 - a_t / a_prev))
        out = math.sqrt(a_prev) * x0 + math.sqrt(max(1.0 - a_prev - sigma ** 2, 0.0)) * eps
        if sigma > 0.0:
            out = out + sigma * self._noise(x_t, generator)
        return out


class DPMSolverSampler(Sampler):
    """DPM-Solver++ (2M) of Lu et al. 2022, data prediction, first order on the first and the last step."""

    def __init__(self, schedule: ScheduleConfig, eta: float = 0.0, bounds: CleanSampleRule | None = None):
        self._last_x0: torch.Tensor | None = None
        self._last_h: float | None = None
        super().__init__(schedule, eta, bounds)

    def reset(self) -> None:
        """Forget the previous step's x0 estimate (a new trajectory starts)."""
        self._last_x0 = None
        self._last_h = None

    def _lambda(self, t: int) -> float:
        a = self.abar(t)
        return 0.5 * math.log(a / (1.0 - a))

    def _update(self, eps: torch.Tensor, t: int, x_t: torch.Tensor,
                generator: torch.Generator | None) -> torch.Tensor:
        """One multistep update (``generator`` unused: deterministic)."""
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


def make_sampler(schedule: ScheduleConfig, sampling: SamplingConfig,
                 bounds: CleanSampleRule | None = None) -> Sampler:
    """The sampler named by ``sampling.sampler`` with its timesteps set (ddpm: all T, others: ``sampling.steps``);
    ``distilled`` is deterministic DDIM on a student's timesteps (:func:`gdm_ros.stage2.denoiser.network_for`
    picks the student).

    Args:
        schedule: the noise process the network was trained on.
        sampling: the run-time sampler settings (``eta`` is used by DDIM only).
        bounds: clip range (or other rule) of the clean-sample estimate, or None.

    Raises:
        ConfigError: unknown sampler or a step count outside [1, T].
    """
    classes: dict[str, type[Sampler]] = {'ddpm': DDPMSampler, 'ddim': DDIMSampler, 'dpmsolver': DPMSolverSampler,
                                         'distilled': DDIMSampler}
    if sampling.sampler not in classes:
        raise ConfigError('sampling.sampler', f'unknown sampler {sampling.sampler!r}')
    # a student was distilled from deterministic teacher steps: it runs DDIM with eta 0 whatever eta says
    eta = 0.0 if sampling.sampler == 'distilled' else sampling.eta
    sampler = classes[sampling.sampler](schedule, eta, bounds)
    sampler.set_timesteps(schedule.num_train_timesteps if sampling.sampler == 'ddpm' else sampling.steps)
    return sampler
