"""The training loop of the group denoiser on ground-truth block maps (paper Sec. III-B, eq. 6-8 and 15).

A step takes a batch of ``train.batch_blocks`` noised crops (:mod:`gdm_ros.training.crops`) and regresses the
noise with the loss of eq. 15 (:func:`gdm_ros.stage2.losses.diffusion_loss`; with ``train.loss_weighting =
preconditioned`` weighted per value so that it is the MSE of the edm network's output,
:meth:`gdm_ros.stage2.network.GroupDenoiser.loss_weight`); a network with ``model.height_bands`` also trains its
cell prior on every cell of the same crops with :func:`gdm_ros.stage2.cell_prior.prior_loss`, weighted by
``train.prior_weight``. AdamW with a cosine decay from ``learning_rate`` to ``min_learning_rate`` and gradient
clipping; with ``train.ema_decay`` > 0 the checkpoint's weights are the moving average of the trained ones
(:mod:`gdm_ros.training.averaging`). The run is saved every ``train.checkpoint_every`` iterations and at the end
(:mod:`gdm_ros.training.state`), on several GPUs by rank 0 (:mod:`gdm_ros.training.distributed`).

Determinism: all randomness comes from ``train.seed``, and a run resumed from a checkpoint continues exactly as if
it had not stopped. On CPU with one thread two runs give bitwise identical weights; with several threads MKL may
regroup floating-point sums when the machine is busy, so weights can differ in the last bits (about 1e-8) while
the training is otherwise the same.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from tqdm import tqdm

from gdm_ros.config import GdmConfig, validate
from gdm_ros.provenance import git_commit
from gdm_ros.stage2.cell_prior import prior_loss
from gdm_ros.stage2.losses import diffusion_loss
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.training import distributed
from gdm_ros.training.crops import TrainingData
from gdm_ros.training.state import RunState


@dataclass
class TrainResult:
    """What :func:`train` did."""

    iterations: int
    seconds: float
    loss: float
    mse: float
    history: list[dict[str, float]]
    checkpoint: Path | None
    model: torch.nn.Module | None = None  # the network whose weights the checkpoint holds (the weight average
    #                                       where train.ema_decay > 0); on every rank, also where only rank 0 saves


def cosine_learning_rate(high: float, low: float, it: int, iterations: int) -> float:
    """The learning rate at iteration ``it`` of a cosine decay from ``high`` to ``low`` over ``iterations``."""
    frac = min(it / max(iterations, 1), 1.0)
    return low + 0.5 * (high - low) * (1 + math.cos(math.pi * frac))


def _learning_rate(cfg: GdmConfig, it: int) -> float:
    tc = cfg.train
    return cosine_learning_rate(tc.learning_rate, tc.min_learning_rate, it, tc.iterations)


def _step(run: RunState, net: torch.nn.Module, data: TrainingData, schedule: NoiseSchedule,
          device: torch.device) -> tuple[float, float]:
    """One optimiser step; (total loss, noise MSE)."""
    tc = run.cfg.train
    batch, eps, _ = data.sample(run.rng, tc.batch_blocks, schedule, run.gen)
    batch = batch.to(device)
    for group in run.opt.param_groups:
        group['lr'] = _learning_rate(run.cfg, run.iteration)
    eps_hat = net(batch)
    weight = run.model.loss_weight(batch) if tc.loss_weighting == 'preconditioned' else None
    parts = diffusion_loss(eps_hat, eps.to(device), weight=weight)
    total = parts.total
    prior = batch.prior
    if prior is not None and prior.class_counts is not None and run.model.prior is not None:
        total = total + tc.prior_weight * prior_loss(run.model.prior(prior), prior.class_counts)
    run.opt.zero_grad(set_to_none=True)
    total.backward()
    if tc.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), tc.grad_clip)
    run.opt.step()
    if run.average is not None:
        run.average.update(run.model)
    run.iteration += 1
    return float(total.detach()), parts.mse


def _means(window: list[tuple[float, float]]) -> tuple[float, float]:
    """Mean total loss and mean noise MSE of the iterations since the last log line."""
    return float(np.mean([w[0] for w in window])), float(np.mean([w[1] for w in window]))


def train(cfg: GdmConfig, data: TrainingData, out: str | Path | None, *, recipe: dict[str, Any] | None = None,
          resume: bool = False, progress: bool = True,
          log: Callable[[str], None] | None = None) -> TrainResult:
    """Train a denoiser (see the module docstring) and save it to ``out`` (None: do not save).

    Args:
        cfg: the full configuration; ``train`` and ``model`` drive this run, all of it goes in the checkpoint.
        data: the prepared groups.
        out: checkpoint path, written every ``train.checkpoint_every`` iterations and at the end.
        recipe: description of the training data stored in the checkpoint meta.
        resume: continue from ``out`` when it exists (its config must match ``cfg``).
        progress: tqdm bar.
        log: called with one line per ``train.log_every`` iterations (default: tqdm.write).

    Raises:
        CheckpointError: resuming from a file that is corrupt or was trained with another config, or the
            checkpoint cannot be written.
        ConfigError: ``cfg`` is invalid (it is checked again here: a config assembled with ``replace`` is not).
    """
    validate(cfg)
    tc = cfg.train
    world, rank, local_rank = distributed.ranks()
    device, own_group = torch.device(cfg.model.device), False
    if world > 1:
        device, own_group = distributed.join(device, local_rank)
    run = RunState.start(cfg, device, rank)
    if resume and out is not None and Path(out).exists():
        run.resume(Path(out))
    model, schedule = run.model, NoiseSchedule(cfg.schedule)
    net: torch.nn.Module = model
    if world > 1:
        net = distributed.wrap(model, device)
    writer = log or tqdm.write
    is_main = rank == 0
    meta_base = {'recipe': recipe or {}, 'git_commit': git_commit(), 'blocks': len(data)}
    t0 = time.perf_counter()
    loss_avg = mse_avg = float('nan')

    def save(seconds: float | None = None) -> None:
        if out is not None and is_main:
            seconds = run.seconds_before + time.perf_counter() - t0 if seconds is None else seconds
            meta = {**meta_base, 'iteration': run.iteration, 'loss': loss_avg, 'mse': mse_avg,
                    'seconds': round(seconds, 1)}
            run.save(Path(out), meta, seconds)

    window: list[tuple[float, float]] = []
    bar = tqdm(total=tc.iterations, initial=run.iteration, desc='training', unit='it',
               disable=not (progress and is_main))
    net.train()
    try:
        while run.iteration < tc.iterations:
            if tc.max_seconds > 0 and run.seconds_before + time.perf_counter() - t0 >= tc.max_seconds:
                break
            window.append(_step(run, net, data, schedule, device))
            it = run.iteration
            bar.update(1)
            if it % tc.log_every == 0 or it == tc.iterations:
                loss_avg, mse_avg = _means(window)
                window = []
                seconds = run.seconds_before + time.perf_counter() - t0
                run.history.append({'iteration': it, 'loss': loss_avg, 'mse': mse_avg,
                                    'seconds': round(seconds, 1)})
                bar.set_postfix(loss=f'{loss_avg:.4f}')
                if is_main:
                    writer(f'it {it} loss {loss_avg:.4f} mse {mse_avg:.4f} lr {_learning_rate(cfg, it):.2e} '
                           f'{seconds:.0f} s')
            if it % tc.checkpoint_every == 0 or (tc.snapshot_every > 0 and it % tc.snapshot_every == 0):
                save()
    finally:
        bar.close()
    if window:
        loss_avg, mse_avg = _means(window)
    seconds = run.seconds_before + time.perf_counter() - t0
    save(seconds)
    if world > 1:
        distributed.leave(own_group)
    return TrainResult(iterations=run.iteration, seconds=seconds, loss=loss_avg, mse=mse_avg, history=run.history,
                       checkpoint=Path(out) if out is not None else None, model=run.shipped)
