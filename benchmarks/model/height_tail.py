"""Where a map's height distance comes from: the 1-D Wasserstein distance split by quantile of the heights.

W1 between the map's and the ground truth's heights above the road is the mean over u of |Q_map(u) - Q_gt(u)|;
this prints each quantile range's share of it and the mean height of both there, for the Mode 3 map of one
sequence. benchmarks/model/README.md (session 11) used it on test sequence II as a diagnosis (nothing was chosen
on it: settings are chosen on val/val2 with tune_sampler.py).

Run (after ``make data``)::

    PYTHONPATH=. .venv/bin/python benchmarks/model/height_tail.py --sequence val [--checkpoint FILE]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.config import GdmConfig
from gdm_ros.evaluation.runs import RunSpec, generate
from gdm_ros.evaluation.sequences import TEST_SEQUENCES, VALIDATION_SEQUENCES, load_sequence
from gdm_ros.metrics import path_frame

RANGES = ((0.0, 0.05), (0.05, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 0.9), (0.9, 0.95), (0.95, 1.0))


def main() -> None:
    drives = {**TEST_SEQUENCES, **VALIDATION_SEQUENCES}
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--root', type=Path, default=Path('data/kitti360_synth'))
    parser.add_argument('--blocks', type=Path, default=Path('data/blocks'))
    parser.add_argument('--sequence', choices=list(drives), default='val')
    parser.add_argument('--checkpoint', type=Path, default=None)
    args = parser.parse_args()
    seq = load_sequence(args.sequence, args.root, args.blocks, drives[args.sequence])
    made = generate(RunSpec(seq, 'gdm', 3, GdmConfig()), load_checkpoint(args.checkpoint).model)
    u = (np.arange(4000) + 0.5) / 4000
    q_gt = np.quantile(path_frame(seq.gt, seq.positions, seq.ground_offset).height, u)
    q_map = np.quantile(path_frame(made.points, seq.positions, seq.ground_offset).height, u)
    gap = np.abs(q_gt - q_map)
    print(f'{args.sequence}, Mode 3: height W1 {gap.mean():.2f} m')
    print('| quantiles | share of W1 [m] | mean height, ground truth [m] | mean height, map [m] |')
    print('|---|---|---|---|')
    for lo, hi in RANGES:
        m = (u >= lo) & (u < hi)
        print(f'| {lo:.2f}-{hi:.2f} | {gap[m].sum() / len(u):.3f} | {q_gt[m].mean():.2f} | {q_map[m].mean():.2f} |')


if __name__ == '__main__':
    main()
