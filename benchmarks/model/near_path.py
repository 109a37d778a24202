"""Where the road share at the path is lost (issue 13): heights of the points near the path, by distance from it.

For each validation drive (``val``, ``val2``; never a test sequence), the ground truth and the Mode 3 map of each
``--checkpoint`` (default: the shipped one): of the points 0-1, 1-2, 2-3 and 3-5 m from the path (horizontally, to
the nearest path station), how many per metre of path, and the shares within 0.5 m of the road, more than 0.5 m
below it, 0.5-3 m above and 3 m or more above. The road share at the path (:func:`gdm_ros.metrics.plausibility`) is
the first three bins together. Then, for these drives and the training drive, what the Mode 3 sparse returns
(50 per 150 m block, the benchmark's seeds 0 and 1) say near the path: how many per km lie within 2 and 3 m of
it, and how many of those 3 m or more above the road.

Run (after ``make data``)::

    PYTHONPATH=. .venv/bin/python benchmarks/model/near_path.py [--checkpoint FILE ...]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.config import GdmConfig
from gdm_ros.datasets.synth.world import RECIPES
from gdm_ros.evaluation.runs import RunSpec, generate
from gdm_ros.evaluation.sequences import VALIDATION_SEQUENCES, Sequence, load_sequence
from gdm_ros.metrics import path_frame

BINS = ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 5.0))


def profile(points: np.ndarray, positions: np.ndarray, ground_offset: float, length_m: float) -> list[str]:
    frame = path_frame(points, positions, ground_offset)
    cells = []
    for lo, hi in BINS:
        h = frame.height[(frame.distance >= lo) & (frame.distance < hi)]
        cells.append(f'{len(h) / length_m:.1f} / {100 * np.mean(np.abs(h) < 0.5):.0f} / {100 * np.mean(h < -0.5):.0f}'
                     f' / {100 * np.mean((h >= 0.5) & (h < 3.0)):.0f} / {100 * np.mean(h >= 3.0):.0f}')
    return cells


def sparse_near_path(seq: Sequence) -> str:
    """Per km: sparse returns within 2 / 3 m of the path, and of those 3 m or more up, for seeds 0 and 1."""
    parts = []
    for seed in (0, 1):
        frame = path_frame(seq.sparse(50, seed), seq.positions, seq.ground_offset)
        for reach in (2.0, 3.0):
            near = frame.distance < reach
            parts.append(f'{near.sum() / seq.length_km:.0f} ({np.sum(frame.height[near] >= 3.0) / seq.length_km:.0f})')
    return ' | '.join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--root', type=Path, default=Path('data/kitti360_synth'))
    parser.add_argument('--blocks', type=Path, default=Path('data/blocks'))
    parser.add_argument('--checkpoint', type=Path, action='append', default=[])
    args = parser.parse_args()
    models = [(f'GDM, Mode 3 ({file.name})' if file else 'GDM, Mode 3', load_checkpoint(file).model)
              for file in (args.checkpoint or [None])]
    print('each cell: points per metre of path / % on the road / % below it / % 0.5-3 m up / % 3 m or more up')
    print('| drive | map | ' + ' | '.join(f'{lo:g}-{hi:g} m' for lo, hi in BINS) + ' |')
    print('|---|---|' + '---|' * len(BINS))
    drives = {name: load_sequence(name, args.root, args.blocks, drive) for name, drive in VALIDATION_SEQUENCES.items()}
    for name, seq in drives.items():
        maps = [('ground truth', seq.gt)] + [(label, generate(RunSpec(seq, 'gdm', 3, GdmConfig()), model).points)
                                             for label, model in models]
        for label, points in maps:
            cells = profile(points, seq.positions, seq.ground_offset, seq.length_km * 1000.0)
            print(f'| {name} | {label} | ' + ' | '.join(cells) + ' |')
    drives['train'] = load_sequence('train', args.root, args.blocks, RECIPES['00'].drive)
    print('\nsparse returns per km within 2 m | 3 m of the path (of them 3 m or more up), seed 0, then seed 1')
    for name, seq in drives.items():
        print(f'| {name} | {sparse_near_path(seq)} |')


if __name__ == '__main__':
    main()
