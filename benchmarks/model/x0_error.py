"""How far the clean-offset estimate of a denoiser is from the truth, per timestep, on validation blocks.

A DDIM step moves toward ``x0_hat = (x_t - sqrt(1 - abar) eps_hat) / sqrt(abar)``. With an eps network a tiny
noise error at high t becomes metres in x0_hat (the factor reaches 1 / sqrt(abar) ~ 100); this script shows it:
for each timestep it noises the groups of the validation blocks (stage-1 corridors as in training, fixed seeds),
asks each checkpoint for eps_hat and prints the noise MSE next to the rms and mean of the vertical x0_hat error,
for points on the road (|height| < 0.25 m) and points more than 3 m up.

Run (after ``make data``)::

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/model/x0_error.py \\
        gdm_ros/resources/gdm_default.pt other.pt [other.pt:trained]

``FILE:trained`` uses the trained weights of a file whose weights are an average (``train.ema_decay``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.cli.train import load_training_blocks
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.stage2.network import GroupBatch
from gdm_ros.training.crops import TrainingData

TIMESTEPS = (50, 200, 400, 600, 800, 950)


def _model(spec: str):
    path, _, which = spec.partition(':')
    loaded = load_checkpoint(path)
    model = loaded.trained_model() if which == 'trained' else loaded.model
    if model is None:
        raise SystemExit(f'{path}: holds no trained weights besides its average (no train.ema_decay)')
    return f'{Path(path).stem}{" trained" if which else ""}', model, loaded.config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('checkpoints', nargs='+', help='checkpoint files (FILE or FILE:trained)')
    parser.add_argument('--blocks', type=Path, default=Path('data/blocks/2013_05_28_drive_0004_sync'),
                        help='block maps to noise (default: the validation drive val)')
    parser.add_argument('--crops', type=int, default=16, help='40 m crops of stage-1 corridors to evaluate')
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    models = [_model(spec) for spec in args.checkpoints]
    blocks, _ = load_training_blocks(args.blocks)
    cfg = models[0][2]  # corridors and crops as the first checkpoint was trained
    data = TrainingData(blocks, cfg, seed=5)
    schedule = NoiseSchedule(cfg.schedule)
    batch, eps, x0 = data.sample(np.random.default_rng(1), args.crops, schedule, torch.Generator().manual_seed(1))
    road, high = x0[:, 2].abs() < 0.25, x0[:, 2] > 3.0
    print(f'{len(x0):,} points: {road.float().mean() * 100:.0f} % on the road, {high.float().mean() * 100:.0f} % '
          'more than 3 m up; vertical x0_hat error [m]')
    print(f'{"checkpoint":28s} {"t":>4s}  noise MSE  road rms  road mean  >3m rms  >3m mean')
    for name, model, _ in models:
        for t in TIMESTEPS:
            xt = schedule.add_noise(x0, eps, t)
            at_t = GroupBatch(xt, batch.group, batch.features, batch.cell, batch.sample,
                              torch.full_like(batch.t, t), batch.grid_size)
            with torch.no_grad():
                eps_hat = model.predict_noise(at_t)
            a = schedule.abar(t)
            dz = ((xt - (1 - a) ** 0.5 * eps_hat) / a ** 0.5 - x0)[:, 2]
            print(f'{name:28s} {t:4d}  {float(((eps_hat - eps) ** 2).mean()):9.4f}  '
                  f'{float(dz[road].pow(2).mean().sqrt()):8.2f}  {float(dz[road].mean()):+9.2f}  '
                  f'{float(dz[high].pow(2).mean().sqrt()):7.2f}  {float(dz[high].mean()):+8.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
