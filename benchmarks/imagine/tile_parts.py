"""Where a map's time goes beside the network: stage 1, the conditioning, the cell prior, the network steps, the
clips and free space, the outlier filter and packing, in seconds per km and in network steps.

Runs ``imagine`` on the first blocks of a test drive under cProfile (after one warm-up run) and sums the cumulative
time of the functions that do each part; "network step" is the network's own time divided by the steps taken, so
the last column says how many network steps each part costs. Packing is the node's: the map's points into one
PointCloud2 of x, y, z, confidence (gdm_ros/io/pointcloud2_cdr.py), timed separately.

Run (after ``make data``)::

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/imagine/tile_parts.py --sampler distilled \\
        --steps 2 --blocks 4
"""
from __future__ import annotations

import argparse
import cProfile
import dataclasses
import pstats
import time

import numpy as np
import torch

from gdm_ros.evaluation import runs
from gdm_ros.evaluation.sequences import TEST_SEQUENCES, load_sequence
from gdm_ros.io.pointcloud2_cdr import packed_cloud, serialize
from gdm_ros.training.checkpoints import load_checkpoint

#: part -> (file suffix, function name) of the functions whose cumulative time it is.
PARTS = {
    'stage 1 (corridor, other passes)': [('pipeline/chunks.py', 'iter_chunks')],
    'conditioning (return field)': [('stage2/conditioning.py', 'network_features')],
    'cell prior': [('stage2/denoising.py', '_cell_prior')],
    'network': [('stage2/denoiser.py', 'predict_noise')],
    'sampler steps, clips, free space': [('stage2/schedulers.py', 'step')],
    'sparse-return constraint': [('stage2/denoising.py', '__call__')],
    'outlier filter': [('stage2/denoising.py', '_not_isolated')],
    'to world, assembly': [('pipeline/assembly.py', 'add'), ('pipeline/assembly.py', 'build')],
}


def part_seconds(stats: pstats.Stats) -> dict[str, float]:
    """Cumulative seconds of each part's functions."""
    table = stats.stats  # type: ignore[attr-defined]
    out = {}
    for part, functions in PARTS.items():
        total = 0.0
        for (file, _, name), (_, _, _, cumulative, _) in table.items():
            if any(file.endswith(suffix) and name == fn for suffix, fn in functions):
                total += cumulative
        out[part] = total
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--sequence', default='III', choices=list(TEST_SEQUENCES))
    ap.add_argument('--blocks', type=int, default=4, help='150 m blocks from the drive\'s start')
    ap.add_argument('--mode', type=int, default=3, choices=[1, 3])
    ap.add_argument('--sampler', default='distilled')
    ap.add_argument('--steps', type=int, default=2)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--root', default='data/kitti360_synth')
    ap.add_argument('--block-dir', default='data/blocks')
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    loaded = load_checkpoint()
    cfg = loaded.config
    cfg = cfg.replace(sampling=dataclasses.replace(cfg.sampling, sampler=args.sampler, steps=args.steps))
    seq = load_sequence(args.sequence, args.root, args.block_dir, TEST_SEQUENCES[args.sequence]).head(args.blocks)
    spec = runs.RunSpec(seq, 'gdm', args.mode, cfg, 50, 0)
    runs.generate(spec, loaded.model)  # warm-up: first-call costs (allocations, torch kernels) are not a tile's
    profile = cProfile.Profile()
    started = time.perf_counter()
    profile.enable()
    made = runs.generate(spec, loaded.model)
    profile.disable()
    total = time.perf_counter() - started
    parts = part_seconds(pstats.Stats(profile))
    t0 = time.perf_counter()
    pts = made.points.astype(np.float32)
    serialize(packed_cloud([('x', '<f4', 7, pts[:, 0]), ('y', '<f4', 7, pts[:, 1]), ('z', '<f4', 7, pts[:, 2]),
                            ('confidence', '<f4', 7, made.confidence)], 'map', 0))
    parts['packing (PointCloud2 bytes)'] = time.perf_counter() - t0
    # the network runs inside the sampler's loop, the clips inside step: report them apart
    steps = args.steps if args.sampler != 'ddpm' else cfg.schedule.num_train_timesteps
    step = parts['network'] / steps
    km = seq.length_km
    print(f'{seq.name}, first {args.blocks} blocks ({km:.2f} km), Mode {args.mode}, {args.sampler} {args.steps} '
          f'steps, {args.threads} threads: {total / km:.2f} s/km under the profiler ({len(made.points):,} points)')
    print('| part | s/km | network steps |')
    print('|---|---|---|')
    for part, seconds in parts.items():
        print(f'| {part} | {seconds / km:.3f} | {seconds / step:.2f} |')
    print(f'| one network step | {step / km:.3f} | 1 |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
