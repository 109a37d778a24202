"""Architecture comparison of candidate denoisers (results in benchmarks/model/README.md).

For each candidate: parameters, seconds per denoising step over ~333k points (1 km at 333 points/m, a 41-cell
wide corridor, 8 points per group) on 2 threads, and the held-out noise MSE after the same training wall time on
the same blocks. Then a generation sanity check of the best one: Chamfer distance to a held-out block of the
DDIM-10 map versus the stage-1 centroids alone (both in its Mode 3 corridor).

Run: PYTHONPATH=. .venv/bin/python benchmarks/model/compare.py [--blocks DIR] [--seconds 120]
Without --blocks it builds simple synthetic streets (road, curbs, facades, street trees) itself.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from gdm_ros.config import GdmConfig, ModelConfig, config_from_dict
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage2.denoising import denoise_groups
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.stage2.losses import diffusion_loss
from gdm_ros.stage2.network import GroupBatch, build_model, count_parameters
from gdm_ros.stage1.paths import resample_path
from gdm_ros.training.crops import BlockArrays, TrainingData
from gdm_ros.training.loop import train

# The table in README.md was run with max pooling (removed since: it learned the point count) and the paper's
# r = 5; the script now trains with the shipped choices (mean + mean-square pooling, r = 0), so its numbers differ
# from that table; the ranking of the candidates is what it is for.
#: The candidates were compared as plain noise-predicting networks, without the cell prior or edm scaling that
#: the shipped recipe (the config defaults) adds on top of the chosen one.
_PLAIN = {'preconditioning': 'none', 'height_bands': (), 'structure_latent': False}
CANDIDATES = {
    'A pointnet h32, no grid': ModelConfig(hidden=32, grid_channels=32, grid_layers=0, **_PLAIN),
    'B pointnet h32 + grid c32 x4': ModelConfig(hidden=32, grid_channels=32, grid_layers=4, **_PLAIN),
    'C pointnet h32 + grid c48 x8': ModelConfig(hidden=32, grid_channels=48, grid_layers=8, **_PLAIN),
}


def synthetic_street(seed: int, length: float = 150.0, n: int = 50_000) -> BlockArrays:
    """A gently curved street: road, curbs and sidewalks, facades with gaps, street trees; 50k points."""
    rng = np.random.default_rng(seed)
    s = np.arange(0.0, length + 1.0)
    curv = rng.uniform(-0.004, 0.004)
    heading = curv * s
    xy = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1), axis=0)
    z = 1.73 + rng.uniform(-0.03, 0.03) * s
    path = np.concatenate([xy, z[:, None]], 1)
    rp = resample_path(path)
    road = {side: rng.uniform(3.0, 8.0) for side in (1, -1)}
    facade = {side: road[side] + rng.uniform(2.0, 12.0) for side in (1, -1)}
    height = {side: rng.uniform(6.0, 25.0) for side in (1, -1)}
    m = 4 * n
    k = rng.integers(0, len(rp), m)
    side = np.where(rng.random(m) < 0.5, 1, -1)
    kind = rng.random(m)
    lat = np.zeros(m)
    up = np.zeros(m)
    fac = np.array([facade[v] for v in side])
    rw = np.array([road[v] for v in side])
    hh = np.array([height[v] for v in side])
    gap = (np.sin(rp.s[k] / rng.uniform(8, 20) + side) > 0.7)
    ground = kind < 0.45
    lat[ground] = rng.uniform(0, 1, ground.sum()) * fac[ground]
    up[ground] = np.where(lat[ground] > rw[ground], 0.15, 0.0)
    wall = (kind >= 0.45) & (kind < 0.85)
    lat[wall] = fac[wall] + np.where(gap[wall], rng.uniform(0, 15, wall.sum()), 0.0)
    up[wall] = np.where(gap[wall], 0.15, rng.uniform(0, 1, wall.sum()) * hh[wall])
    tree = kind >= 0.85
    centre_s = np.round(rp.s[k[tree]] / 10.0) * 10.0
    d = rng.normal(size=(tree.sum(), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k[tree] = np.clip(np.round(centre_s + 2.5 * d[:, 0]).astype(int), 0, len(rp) - 1)
    lat[tree] = rw[tree] + 1.0 + 2.5 * d[:, 1]
    up[tree] = 5.0 + 2.0 * d[:, 2]
    lat *= side
    world = rp.points[k] + lat[:, None] * rp.normals[k] + rng.uniform(-0.5, 0.5, (m, 1)) * rp.tangents[k]
    world[:, 2] += up - 1.73
    world += rng.normal(0, 0.02, world.shape)
    keep = rng.choice(m, n, replace=False)
    return BlockArrays(points=world[keep], path=path, ground_offset=1.73, name=f'street{seed}')


def load_blocks(folder: Path) -> list[BlockArrays]:
    from gdm_ros.cli.train import load_training_blocks
    return load_training_blocks(folder)[0]


def seconds_per_step(cfg: ModelConfig) -> float:
    stations, cols, per = 1000, 41, 8
    r, c = torch.meshgrid(torch.arange(stations), torch.arange(cols), indexing='ij')
    cell = torch.stack([r.reshape(-1), c.reshape(-1)], 1)
    group = torch.arange(len(cell)).repeat_interleave(per)
    batch = GroupBatch(torch.randn(len(group), 3), group, torch.randn(len(cell), 3), cell,
                       torch.zeros(len(cell), dtype=torch.long), torch.tensor([500]), (stations, cols))
    model = build_model(cfg).eval()
    with torch.inference_mode():
        model(batch)
        t0 = time.perf_counter()
        for _ in range(3):
            model(batch)
    return (time.perf_counter() - t0) / 3


def held_out_mse(model, data: TrainingData, cfg: GdmConfig) -> float:
    sched = NoiseSchedule(cfg.schedule)
    rng, gen = np.random.default_rng(123), torch.Generator().manual_seed(123)
    values = []
    with torch.no_grad():
        for _ in range(16):
            batch, eps, _ = data.sample(rng, 4, sched, gen)
            values.append(diffusion_loss(model.eval()(batch), eps).mse)
    return float(np.mean(values))


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def generation_check(model, block: BlockArrays, cfg: GdmConfig, steps: int = 10) -> dict:
    rng = np.random.default_rng(5)
    path = resample_path(block.path)
    sparse = block.points[rng.choice(len(block.points), 50, replace=False)]
    ccfg = dataclasses.replace(cfg.corridor, mode=3, ground_offset=block.ground_offset)
    corridor = build_corridor(path, ccfg, sparse, rng)
    ppg = np.full(len(corridor), max(1, int(round(333.3 * path.length / max(len(corridor), 1)))))
    d = dataclasses.replace(cfg.sampling, sampler='ddim', steps=steps)
    t0 = time.perf_counter()
    pts, conf, _ = denoise_groups(corridor, ppg, model, d, rng)
    gen_s = time.perf_counter() - t0
    pts_k, _, _ = denoise_groups(corridor, ppg, model, d, np.random.default_rng(5), known=sparse)
    near = cKDTree(path.points[:, :2]).query(block.points[:, :2])[0] <= 40.0
    gt = block.points[near]
    return {'points': len(pts), 'groups': len(corridor), 'seconds': round(gen_s, 2),
            'cd_centroids': round(chamfer(gt, corridor.centroids), 3), 'cd_ddim': round(chamfer(gt, pts), 3),
            'cd_ddim_known': round(chamfer(gt, pts_k), 3), 'conf_mean': round(float(conf.mean()), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--blocks', type=Path, default=None)
    ap.add_argument('--seconds', type=float, default=120.0)
    ap.add_argument('--out', type=Path, default=Path('/tmp/gdm_compare'))
    args = ap.parse_args()
    torch.set_num_threads(2)
    blocks = load_blocks(args.blocks) if args.blocks else [synthetic_street(s) for s in range(8)]
    train_blocks, test_blocks = blocks[:-2], blocks[-2:]
    base = config_from_dict({'train': {'iterations': 100000, 'max_seconds': args.seconds, 'log_every': 100,
                                       'checkpoint_every': 100000, 'learning_rate': 2e-3}})
    t0 = time.perf_counter()
    data = TrainingData(train_blocks, base)
    test = TrainingData(test_blocks, base, seed=1)
    print(f'data: {len(train_blocks)} train / {len(test_blocks)} test blocks, prepared in '
          f'{time.perf_counter() - t0:.1f} s', flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, mcfg in CANDIDATES.items():
        cfg = base.replace(model=mcfg)
        sps = seconds_per_step(mcfg)
        ckpt = args.out / (name.split()[0] + '.pt')
        res = train(cfg, data, ckpt, progress=False, log=lambda line: None)
        from gdm_ros.training.checkpoints import load_checkpoint
        model = load_checkpoint(ckpt).model
        row = {'candidate': name, 'params': count_parameters(model.network), 's_per_step_333k': round(sps, 3),
               'iterations': res.iterations, 'train_s': round(res.seconds), 'train_loss': round(res.loss, 4),
               'held_out_mse': round(held_out_mse(model.network, test, cfg), 4)}
        row.update(generation_check(model, test_blocks[0], cfg))
        rows.append(row)
        print(json.dumps(row), flush=True)
    (args.out / 'results.json').write_text(json.dumps(rows, indent=1))


if __name__ == '__main__':
    main()
