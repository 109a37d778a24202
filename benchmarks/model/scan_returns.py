"""Mode 3 given returns drawn from the LiDAR scans instead of the ground-truth map.

The benchmark, validation and training draw a block's sparse returns uniformly from its ground-truth map (the
paper's sparse mode). A bag made by ``kitti360_to_bag --scans`` draws them from the drive's scans
(:func:`gdm_ros.datasets.scan_draws.sample_sparse`): by default uniformly over the block's map of returns
(one per 0.5 m voxel), or with ``--sparse-draw returns`` uniformly over the returns themselves, most of them on
the ground near the vehicle and none higher than the beams reach. This runs Mode 3 on the first blocks of each
given drive with no returns (as Mode 1), with 50 returns per 150 m drawn from the ground-truth map
(``Sequence.sparse``) and with as many drawn by the converter both ways, and prints the returns' own share 3 m or
more above the road beside the map's scores and the ground truth's. A diagnosis: nothing is chosen on it.

Run (after ``make data``; validation drives by default)::

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/model/scan_returns.py [--drives 10 11] \\
        [--blocks 4] [--sparse-voxel 0.25 0.5] [--seed 0] [--checkpoint FILE]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gdm_ros.config import SamplingConfig
from gdm_ros.datasets.kitti360 import Kitti360Drive
from gdm_ros.datasets.scan_draws import ScanDraw, sample_sparse
from gdm_ros.evaluation.runs import RunSpec, run_config, score_plausibility
from gdm_ros.evaluation.sequences import load_sequence
from gdm_ros.stage1.paths import arc_length
from gdm_ros.metrics import evaluate, height_above_road
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.training.checkpoints import load_checkpoint

COLUMNS = ('cd', 'iou_6', 'iou_2', 'road_share', 'above_3m', 'height_w1', 'lateral_w1', 'towers_share')


def scan_draw(root: Path, drive: int, length: float, per_block: int, seed: int, draw: str,
              voxel: float) -> np.ndarray:
    """``per_block`` scan returns per 150 m of the drive's first ``length`` metres, as the bag converter draws them
    with ``--sparse-draw draw --sparse-voxel voxel`` (over the whole drive: its blocks are cut by arc length from
    the start, so the first ones are the same)."""
    d = Kitti360Drive(root, drive)
    s = dict(zip(d.poses.frames.tolist(), arc_length(d.poses.positions).tolist()))
    options = ScanDraw(per_block=per_block, draw=draw, voxel=voxel)
    drawn = sample_sparse(d, d.poses.frames, d.poses.poses, options, np.random.default_rng(seed))
    kept = [points for frame, points in drawn if s[frame] < length]  # blocks are cut by arc length from the start
    return np.concatenate(kept) if kept else np.zeros((0, 3))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--root', type=Path, default=Path('data/kitti360_synth'))
    ap.add_argument('--block-dir', type=Path, default=Path('data/blocks'))
    ap.add_argument('--drives', type=int, nargs='+', default=[10, 11, 12, 13, 14], help='drive numbers (validation)')
    ap.add_argument('--blocks', type=int, default=4, help="150 m blocks from each drive's start")
    ap.add_argument('--sparse-per-block', type=int, default=50)
    ap.add_argument('--sparse-voxel', type=float, nargs='+', default=[0.5],
                    help="voxels of the converter's map draw [m] (one row each; kitti360_to_bag's default 0.5)")
    ap.add_argument('--seed', type=int, default=0, help='seed of every draw of returns')
    ap.add_argument('--checkpoint', type=Path, default=None)
    args = ap.parse_args(argv)

    loaded = load_checkpoint(args.checkpoint)
    config = loaded.config.replace(sampling=SamplingConfig())  # run time: the product's defaults, as the benchmark
    print('| drive | returns from | returns > 3 m [%] | ' + ' | '.join(COLUMNS) + ' |')
    print('|---' * (len(COLUMNS) + 3) + '|')
    for drive in args.drives:
        seq = load_sequence(f'{drive:04d}', args.root, args.block_dir, drive).head(args.blocks)
        cfg = run_config(RunSpec(seq, 'gdm', 3, config))
        truth = score_plausibility(seq, seq.gt, cfg)
        print(f'| {seq.drive} | ground truth | | | | | {100 * truth["road_share"]:.1f} | '
              f'{100 * truth["above_3m"]:.1f} | | | {100 * truth["towers_share"]:.1f} |')
        length = 150.0 * args.blocks
        draws = {'none': np.zeros((0, 3)), 'map': seq.sparse(args.sparse_per_block, args.seed),
                 'scans, over the returns': scan_draw(args.root, drive, length, args.sparse_per_block, args.seed,
                                                      'returns', 0.0),
                 **{f'scans, over the map ({v:g} m)': scan_draw(args.root, drive, length, args.sparse_per_block,
                                                              args.seed, 'map', v) for v in args.sparse_voxel}}
        for name, sparse in draws.items():
            made = imagine(seq.positions, sparse, cfg, loaded.model)
            points = made.points[seq.scored(made.points)]
            scores = {**evaluate(seq.gt, points), **score_plausibility(seq, points, cfg)}
            tall = 100.0 * float(np.mean(height_above_road(sparse, seq.positions, seq.ground_offset) >= 3.0)) \
                if len(sparse) else float('nan')
            cells = ' | '.join(f'{scores[c]:.2f}' if c in ('cd', 'height_w1', 'lateral_w1') else
                               f'{100 * scores[c]:.1f}' for c in COLUMNS)
            print(f'| {seq.drive} | {name} ({len(sparse)}) | {tall:.1f} | {cells} |', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
