"""Seconds per km of stage-2 denoising at 333 points/m on 2 threads, DDIM-10 and DDPM-1000, in one run.

Measured on a short Mode 1 corridor (w = 20 m, ~41 groups per metre, 8 points per group) and extrapolated
linearly per km (the work is linear in the number of groups). Uses the shipped checkpoint when it exists, else a
freshly initialised network of the default ModelConfig (the cost is the same).

Run: PYTHONPATH=. .venv/bin/python benchmarks/model/denoise_speed.py [--length 30] [--ddpm-length 10]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from gdm_ros.training.checkpoints import default_checkpoint_path, load_checkpoint
from gdm_ros.config import GdmConfig
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage2.denoising import denoise_groups
from gdm_ros.stage2.denoiser import TrainedDenoiser
from gdm_ros.stage2.network import build_model
from gdm_ros.stage1.paths import resample_path


def corridor(length: float, cfg: GdmConfig):
    s = np.arange(0.0, length + 1.0)
    pos = np.stack([s, 3.0 * np.sin(s / 25.0), np.full_like(s, 1.73)], 1)
    return build_corridor(resample_path(pos), cfg.corridor, None, np.random.default_rng(0))


def run(model, cfg: GdmConfig, length: float, sampler: str, steps: int) -> tuple[float, int]:
    cor = corridor(length, cfg)
    path_m = cor.path.length
    ppg = np.full(len(cor), 8)
    d = dataclasses.replace(cfg.sampling, sampler=sampler, steps=steps)
    t0 = time.perf_counter()
    pts, _, _ = denoise_groups(cor, ppg, model, d, np.random.default_rng(0))
    dt = time.perf_counter() - t0
    return dt * 1000.0 / path_m, int(len(pts) / path_m)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--length', type=float, default=60.0, help='corridor length for DDIM [m]')
    ap.add_argument('--ddpm-length', type=float, default=10.0, help='corridor length for DDPM-1000 [m]')
    args = ap.parse_args()
    torch.set_num_threads(2)
    if default_checkpoint_path().is_file():
        loaded = load_checkpoint(None)
        model, cfg, what = loaded.model, loaded.config, 'shipped checkpoint'
    else:
        cfg = GdmConfig()
        model = TrainedDenoiser(build_model(cfg.model, cfg.schedule), cfg.schedule)
        what = 'untrained default ModelConfig'
    print(f'model: {what} ({cfg.model.hidden=}, {cfg.model.grid_channels=}, {cfg.model.grid_layers=})')
    for sampler, steps, length in (('ddim', 10, args.length), ('dpmsolver', 10, args.length),
                                   ('ddim', 25, args.length), ('ddpm', 1000, args.ddpm_length)):
        spkm, density = run(model, cfg, length, sampler, steps)
        print(f'{sampler}-{steps}: {spkm:.1f} s/km at {density} points/m '
              f'(measured on {length:.0f} m, extrapolated to 1 km)', flush=True)


if __name__ == '__main__':
    main()
