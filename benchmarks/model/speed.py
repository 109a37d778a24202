"""Seconds per denoising step of candidate denoisers over 333k points (1 km at 333 pts/m), 2 threads.

Run: OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/model/speed.py
"""
from __future__ import annotations

import time

import torch

from gdm_ros.config import ModelConfig
from gdm_ros.stage2.network import GroupBatch, build_model, count_parameters

CANDIDATES = {
    'A pointnet h32, no grid': ModelConfig(hidden=32, grid_channels=32, grid_layers=0),
    'B pointnet h32 + grid c32 x4': ModelConfig(hidden=32, grid_channels=32, grid_layers=4),
    'C pointnet h32 + grid c48 x8': ModelConfig(hidden=32, grid_channels=48, grid_layers=8),
    'D pointnet h32 + grid c32 x8': ModelConfig(hidden=32, grid_channels=32, grid_layers=8),
}


def corridor_batch(stations: int = 1000, half: int = 20, per_group: int = 8) -> GroupBatch:
    cols = 2 * half + 1
    st, lat = torch.meshgrid(torch.arange(stations), torch.arange(cols), indexing='ij')
    cell = torch.stack([st.reshape(-1), lat.reshape(-1)], 1)
    g = len(cell)
    group = torch.arange(g).repeat_interleave(per_group)
    return GroupBatch(x=torch.randn(len(group), 3), group=group, features=torch.randn(g, 3), cell=cell,
                      sample=torch.zeros(g, dtype=torch.long), t=torch.tensor([500]), grid_size=(stations, cols))


def main() -> None:
    torch.set_num_threads(2)
    batch = corridor_batch()
    print(f'points {batch.x.shape[0]}, groups {batch.features.shape[0]}')
    for name, cfg in CANDIDATES.items():
        model = build_model(cfg).eval()
        with torch.inference_mode():
            model(batch)
            t0 = time.perf_counter()
            reps = 3
            for _ in range(reps):
                model(batch)
            dt = (time.perf_counter() - t0) / reps
        print(f'{name:36s} params {count_parameters(model):7d}  {dt:.3f} s/step')


if __name__ == '__main__':
    main()
