"""Few-step students of a trained denoiser by progressive distillation (Salimans & Ho 2022).

A round teaches a student (initialised with its teacher's weights) to go in one deterministic DDIM step where the
teacher takes two: at a student timestep ``t`` a batch of training crops is noised to ``x_t``, the teacher takes
its two DDIM steps ``t -> t' -> t''`` (its clean-sample estimates kept in each point's height band and the
height clip, the rules the sampler applies at generation), and the student is trained so that one DDIM step from
``x_t`` lands on the same ``x_t''``. That step lands there exactly when the student's clean estimate is::

    x0~ = (x_t'' - (s'' / s) x_t) / (a'' - (s'' / s) a)       a = sqrt(abar_t), s = sqrt(1 - abar_t)

(``x0~ = x_t''`` on the last step, where ``abar = 1``), which the student regresses with the network's own
preconditioned loss (:meth:`gdm_ros.stage2.network.GroupDenoiser.loss_weight`, the MSE of its output). Rounds go
``distill.teacher_steps -> /2 -> ... -> distill.fewest_steps``; the student of one round teaches the next, so
each is kept: a student for every step count on the way.

Only the point denoiser learns; the cell prior, which runs once before the first step, stays the teacher's. The
crops, their timesteps and the noise come from ``distill.seed``; on one CPU thread a run is bitwise repeatable.
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from gdm_ros.config import DistillConfig, GdmConfig, validate
from gdm_ros.errors import ConfigError
from gdm_ros.stage2.denoiser import TrainedDenoiser
from gdm_ros.stage2.denoising import clean_sample_rules
from gdm_ros.stage2.losses import diffusion_loss
from gdm_ros.stage2.network import GroupBatch, GroupDenoiser
from gdm_ros.stage2.schedulers import CleanSampleRule, DDIMSampler, NoiseSchedule, Sampler, chained
from gdm_ros.training.crops import TrainingData
from gdm_ros.training.loop import cosine_learning_rate


@dataclass
class DistillResult:
    """What :func:`distill` made: a student per step count and the log of every round."""

    students: dict[int, GroupDenoiser]
    history: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0


def round_steps(cfg: DistillConfig) -> list[int]:
    """The student step counts of the rounds, in order: teacher_steps / 2, / 4, ..., fewest_steps."""
    steps, out = cfg.teacher_steps, []
    while steps > cfg.fewest_steps:
        steps //= 2
        out.append(steps)
    return out


def ddim_sampler(cfg: GdmConfig, steps: int) -> DDIMSampler:
    """Deterministic DDIM on the checkpoint's schedule with ``steps`` timesteps (no clip: rules are per batch)."""
    sampler = DDIMSampler(cfg.schedule, eta=0.0)
    sampler.set_timesteps(steps)
    return sampler


def nested_targets(teacher: Sampler, student: Sampler) -> dict[int, tuple[int, int]]:
    """For each student timestep t: the teacher's two steps ``(t', t'')``, where ``t''`` is the student's next.

    Raises:
        ConfigError: the teacher's timesteps do not hold the student's as every other one (the schedule's length
            is not divisible so; choose distill.teacher_steps that divide num_train_timesteps).
    """
    out = {}
    own = {int(v) for v in teacher.timesteps}
    for t in (int(v) for v in student.timesteps):
        mid = teacher.prev_timestep(t) if t in own else None
        end = student.prev_timestep(t)
        if mid is None or teacher.prev_timestep(mid) != end:
            raise ConfigError('distill.teacher_steps', f'the teacher\'s {len(teacher.timesteps)} timesteps do not '
                                                       f'nest the student\'s {len(student.timesteps)} at t = {t}')
        out[t] = (mid, end)
    return out


def student_x0(x_t: torch.Tensor, x_end: torch.Tensor, abar_t: float, abar_end: float) -> torch.Tensor:
    """The clean estimate whose deterministic DDIM step from ``x_t`` (at abar_t) lands on ``x_end`` (at abar_end).

    DDIM: ``x_end = a' x0 + s' (x_t - a x0) / s``; solved for x0 (module docstring). With ``abar_end = 1`` it is
    ``x_end`` itself.
    """
    a, s = math.sqrt(abar_t), math.sqrt(1.0 - abar_t)
    a_end, s_end = math.sqrt(abar_end), math.sqrt(max(1.0 - abar_end, 0.0))
    ratio = s_end / s
    return (x_end - ratio * x_t) / (a_end - ratio * a)


def teacher_steps(teacher: torch.nn.Module, sampler: Sampler, batch: GroupBatch, t: int, mid: int,
                  rule: CleanSampleRule | None) -> torch.Tensor:
    """``x`` after the teacher's two deterministic steps from ``batch.x`` at ``t`` (through ``mid``), its clean
    estimates moved by ``rule`` as the sampler moves them at generation."""
    sampler.bounds = rule
    x = batch.x
    with torch.no_grad():
        for step_t in (t, mid):
            eps = teacher(_at(batch, x, step_t))
            x = sampler.step(eps, step_t, x).prev_sample
    return x


def _at(batch: GroupBatch, x: torch.Tensor, t: int) -> GroupBatch:
    """``batch`` with sample ``x``, every grid at timestep ``t``."""
    return GroupBatch(x=x, group=batch.group, features=batch.features, cell=batch.cell, sample=batch.sample,
                      t=torch.full_like(batch.t, t), grid_size=batch.grid_size, band=batch.band)


def _rule(cfg: GdmConfig, batch: GroupBatch) -> CleanSampleRule | None:
    """The clean-sample rules of generation for this batch: the height clip and each point's own band."""
    labels = None if batch.band is None else batch.band.cpu().numpy()
    return chained(clean_sample_rules(cfg.sampling, labels, tuple(cfg.model.height_bands), batch.x.device))


def distill_round(teacher: GroupDenoiser, steps: int, cfg: GdmConfig, data: TrainingData,
                  rng: np.random.Generator, gen: torch.Generator, *, progress: bool = True,
                  log: Callable[[str], None] | None = None) -> tuple[GroupDenoiser, list[dict[str, float]]]:
    """One round: a student that takes ``steps`` DDIM steps where ``teacher`` takes twice as many.

    Returns:
        the student (eval mode) and one log entry per ``train.log_every`` iterations.
    """
    dc = cfg.distill
    schedule = NoiseSchedule(cfg.schedule)
    teacher_sampler, student_sampler = ddim_sampler(cfg, 2 * steps), ddim_sampler(cfg, steps)
    targets = nested_targets(teacher_sampler, student_sampler)
    timesteps = sorted(targets)
    teacher.eval()
    device = next(teacher.parameters()).device
    student = copy.deepcopy(teacher)
    student.train()
    params = [p for name, p in student.named_parameters() if not name.startswith('prior.')]
    opt = torch.optim.AdamW(params, lr=dc.learning_rate, weight_decay=1e-4)
    history: list[dict[str, float]] = []
    window: list[float] = []
    started = time.perf_counter()
    bar = tqdm(range(dc.iterations), desc=f'distilling {2 * steps} -> {steps} steps', unit='it',
               disable=not progress)
    for it in bar:
        t = timesteps[int(rng.integers(len(timesteps)))]
        mid, end = targets[t]
        batch, _, _ = data.sample(rng, dc.batch_blocks, schedule, gen, timestep=t)
        batch = batch.to(device)
        x_end = teacher_steps(teacher, teacher_sampler, batch, t, mid, _rule(cfg, batch))
        abar = schedule.abar(t)
        x0 = student_x0(batch.x, x_end, abar, schedule.abar(end))
        eps_target = (batch.x - math.sqrt(abar) * x0) / math.sqrt(1.0 - abar)
        for group in opt.param_groups:
            group['lr'] = cosine_learning_rate(dc.learning_rate, dc.min_learning_rate, it, dc.iterations)
        weight = student.loss_weight(batch) if cfg.model.preconditioning == 'edm' else None
        loss = diffusion_loss(student(batch), eps_target, weight=weight).total
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if dc.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, dc.grad_clip)
        opt.step()
        window.append(float(loss.detach()))
        if (it + 1) % cfg.train.log_every == 0 or it + 1 == dc.iterations:
            entry = {'steps': steps, 'iteration': it + 1, 'loss': float(np.mean(window)),
                     'seconds': round(time.perf_counter() - started, 1)}
            history.append(entry)
            window = []
            bar.set_postfix(loss=f'{entry["loss"]:.4f}')
            (log or tqdm.write)(f'{2 * steps} -> {steps} steps: it {it + 1} loss {entry["loss"]:.4f} '
                                f'{entry["seconds"]:.0f} s')
    bar.close()
    student.eval()
    return student, history


def distill(teacher: TrainedDenoiser, cfg: GdmConfig, data: TrainingData, *, progress: bool = True,
            log: Callable[[str], None] | None = None,
            on_round: Callable[[DistillResult], object] | None = None) -> DistillResult:
    """Every round of ``cfg.distill`` from ``teacher``: a student for each step count on the way.

    Args:
        teacher: the trained network (its config is ``cfg``'s model and schedule).
        cfg: the teacher's configuration with the ``distill`` section of this run.
        data: training crops (the blocks the teacher was trained on, or others).
        on_round: called with the students so far after every round (``gdm_distill`` saves them, so a run
            stopped in a later round keeps the earlier students).

    Raises:
        ConfigError: ``cfg`` is invalid or its schedule does not nest the rounds' timesteps.
    """
    validate(cfg)
    dc = cfg.distill
    rng = np.random.default_rng([dc.seed, 7])
    gen = torch.Generator().manual_seed(dc.seed)
    result = DistillResult(students={})
    started = time.perf_counter()
    current = teacher.network
    for steps in round_steps(dc):
        current, history = distill_round(current, steps, cfg, data, rng, gen, progress=progress, log=log)
        result.students[steps] = current
        result.history += history
        result.seconds = time.perf_counter() - started
        if on_round is not None:
            on_round(result)
    return result
