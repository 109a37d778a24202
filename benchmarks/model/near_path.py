"""Where the road share at the path is lost (issue 13): heights of the points near the path, by distance from it.

For each validation drive (``val``, ``val2``; never a test sequence), the ground truth and the shipped model's Mode 3
map: of the points 0-1, 1-2, 2-3 and 3-5 m from the path (horizontally, to the nearest path station), how many per
metre of path, and the shares within 0.5 m of the road, more than 0.5 m below it, 0.5-3 m above and 3 m or more
above. The road share at the path (:func:`gdm_ros.metrics.plausibility`) is the first three bins together.

Run (after ``make data``)::

    PYTHONPATH=. .venv/bin/python benchmarks/model/near_path.py
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gdm_ros.checkpoints import load_checkpoint
from gdm_ros.config import GdmConfig
from gdm_ros.evaluation.runs import RunSpec, generate
from gdm_ros.evaluation.sequences import VALIDATION_SEQUENCES, load_sequence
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--root', type=Path, default=Path('data/kitti360_synth'))
    parser.add_argument('--blocks', type=Path, default=Path('data/blocks'))
    args = parser.parse_args()
    loaded = load_checkpoint(None)
    print('each cell: points per metre of path / % on the road / % below it / % 0.5-3 m up / % 3 m or more up')
    print('| drive | map | ' + ' | '.join(f'{lo:g}-{hi:g} m' for lo, hi in BINS) + ' |')
    print('|---|---|' + '---|' * len(BINS))
    for drive in VALIDATION_SEQUENCES:
        seq = load_sequence(drive, args.root, args.blocks, VALIDATION_SEQUENCES[drive])
        made = generate(RunSpec(seq, 'gdm', 3, GdmConfig()), loaded.model)
        for name, points in (('ground truth', seq.gt), ('GDM, Mode 3', made.points)):
            cells = profile(points, seq.positions, seq.ground_offset, seq.length_km * 1000.0)
            print(f'| {drive} | {name} | ' + ' | '.join(cells) + ' |')


if __name__ == '__main__':
    main()
