"""Is the cell prior calibrated, by distance from the path? Its expected points per band against the ground truth.

On the training corridors of the first 12 blocks of a drive (Mode 3 corridors, built as ``gdm_train`` builds them,
with the sparse returns that made them), every cell's expected point count per band (structure probability x
structure rate x band shares, plus the ground-only part) is summed by the cell's lateral index |j| and set beside
the ground truth's points; also the mean predicted probability that a cell holds structure (a point above the
first band edge) against the share of cells that do. benchmarks/model/README.md (session 11) used it on the
training drive.

Run (after ``make data``)::

    PYTHONPATH=. .venv/bin/python benchmarks/model/prior_calibration.py [--checkpoint FILE] [--blocks FOLDER]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from gdm_ros.stage2.cell_prior import CellEstimate, prior_crops
from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.cli.train import load_training_blocks
from gdm_ros.training.crops import TrainingData

LATERAL = ((0, 1), (1, 2), (2, 3), (3, 5), (5, 10), (10, 99))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--checkpoint', type=Path, default=None)
    parser.add_argument('--blocks', type=Path, default=Path('data/blocks/2013_05_28_drive_0000_sync'))
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint)
    prior = loaded.model.network.prior
    if prior is None:
        raise SystemExit('this checkpoint has no cell prior (model.height_bands is empty)')
    blocks, _ = load_training_blocks(args.blocks)
    data = TrainingData(blocks[:12], loaded.config, seed=3)
    bands = len(loaded.config.model.height_bands) + 1
    sums = {b: [np.zeros(bands), np.zeros(bands), 0, 0.0, 0] for b in LATERAL}
    for cells in data.prior.values():
        if not cells.hints.any():
            continue  # a Mode 1 corridor
        first, last = int(cells.cell[:, 0].min()), int(cells.cell[:, 0].max())
        batch = prior_crops([(cells, first)], last - first + 1)  # the whole corridor as one grid, cells in order
        with torch.inference_mode():
            est = CellEstimate.from_output(prior(batch))
        structure = est.structure if est.structure is not None else np.ones(len(cells.cell))
        rate_s = est.rate_structure if est.rate_structure is not None else est.rate
        expected = (structure * rate_s)[:, None] * est.band_probs
        expected[:, 0] += (1.0 - structure) * est.rate * (est.structure is not None)
        lateral = np.abs(cells.cell[:, 1])
        for (lo, hi), acc in sums.items():
            m = (lateral >= lo) & (lateral < hi)
            acc[0] += expected[m].sum(axis=0)
            acc[1] += cells.class_counts[m].sum(axis=0)
            acc[2] += int(m.sum())
            acc[3] += float(structure[m].sum())
            acc[4] += int((cells.class_counts[m, 1:].sum(axis=1) > 0).sum())
    print('| lateral index | cells | points per cell, predicted / true | P(structure), predicted / true '
          '| band shares, predicted | band shares, true |')
    print('|---|---|---|---|---|---|')
    for (lo, hi), (pred, true, n, p_s, n_s) in sums.items():
        n = max(n, 1)
        shares = [' / '.join(f'{x:.2f}' for x in v / max(v.sum(), 1e-12)) for v in (pred, true)]
        print(f'| {lo}-{hi} | {n} | {pred.sum() / n:.1f} / {true.sum() / n:.1f} | {p_s / n:.2f} / {n_s / n:.2f} '
              f'| {shares[0]} | {shares[1]} |')


if __name__ == '__main__':
    main()
