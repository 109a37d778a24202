"""Does a checkpoint's denoising move points toward the real structure? Chamfer distance on one block.

Mode 3 corridor from 50 sparse returns of the block; compares the stage-1 centroids alone with the DDIM-10 map,
the DDIM-10 map with the sparse returns as RePaint constraints, and optionally DDPM-1000.

Run: OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/model/sanity.py BLOCK.npz [--checkpoint P]
     [--ddpm]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.datasets.blocks import load_block
from gdm_ros.stage2.denoising import denoise_groups
from gdm_ros.stage1.paths import resample_path


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('blocks', type=Path, nargs='+')
    ap.add_argument('--checkpoint', type=Path, default=None)
    ap.add_argument('--ddpm', action='store_true')
    ap.add_argument('--seed', type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(2)
    loaded = load_checkpoint(args.checkpoint)
    cfg = loaded.config
    for f in args.blocks:
        block = load_block(f)
        pts_gt = block.points_world()
        rng = np.random.default_rng(args.seed)
        path = resample_path(block.path)
        sparse = pts_gt[rng.choice(len(pts_gt), 50, replace=False)]
        ccfg = dataclasses.replace(cfg.corridor, mode=3, ground_offset=block.ground_offset)
        cor = build_corridor(path, ccfg, sparse, rng)
        ppg = np.full(len(cor), max(1, int(round(333.3 * path.length / len(cor)))))
        near = cKDTree(path.points[:, :2]).query(pts_gt[:, :2])[0] <= 40.0
        gt = pts_gt[near]
        row = {'block': f.name, 'groups': len(cor), 'points_per_group': int(ppg[0]),
               'cd_centroids': chamfer(gt, cor.centroids)}
        runs = [('ddim10', 'ddim', 10, None), ('ddim10_known', 'ddim', 10, sparse),
                ('dpm10', 'dpmsolver', 10, None)]
        if args.ddpm:
            runs.append(('ddpm1000', 'ddpm', 1000, None))
        for name, sampler, steps, known in runs:
            d = dataclasses.replace(cfg.sampling, sampler=sampler, steps=steps)
            t0 = time.perf_counter()
            pts, conf, _ = denoise_groups(cor, ppg, loaded.model, d, np.random.default_rng(args.seed), known=known)
            row[f'cd_{name}'] = chamfer(gt, pts)
            row[f's_{name}'] = time.perf_counter() - t0
            row[f'conf_{name}'] = float(conf.mean())
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)


if __name__ == '__main__':
    sys.exit(main())
