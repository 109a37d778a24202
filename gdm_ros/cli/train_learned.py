"""``python -m gdm_ros.cli.train_learned``: train the learned variant (centroid stage and/or height-cluster denoiser).

Example (what the shipped files were made with, see benchmarks/learned/README.md)::

    python -m gdm_ros.cli.train_learned --blocks /work/data/blocks/2013_05_28_drive_0000_sync \\
        --config config/learned.yaml --which both --threads 2
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')  # spinning OpenMP threads slow a shared machine 10x

import torch  # noqa: E402

from gdm_ros.errors import GdmError  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    from gdm_ros.centroid_stage import default_centroid_checkpoint_path, default_learned_checkpoint_path
    p = argparse.ArgumentParser(prog='gdm_train_learned', description=__doc__.split('\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--blocks', required=True, type=Path, help='folder of training block maps')
    p.add_argument('--config', type=Path, default=None, help='YAML config of the stage-2 training')
    p.add_argument('--which', choices=('centroid', 'denoiser', 'both'), default='both')
    p.add_argument('--centroid-out', type=Path, default=default_centroid_checkpoint_path())
    p.add_argument('--denoiser-out', type=Path, default=default_learned_checkpoint_path())
    p.add_argument('--centroid-iterations', type=int, default=2000)
    p.add_argument('--centroid-seconds', type=float, default=900.0, help='time guard of the centroid training')
    p.add_argument('--centroid-init', type=Path, default=None, help='fine-tune from this centroid-stage file')
    p.add_argument('--centroid-lr', type=float, default=2e-3, help='peak learning rate of the centroid stage')
    p.add_argument('--threads', type=int, default=0, help='torch CPU threads (0: torch default)')
    p.add_argument('--quiet', action='store_true', help='no progress bar (stage 2)')
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.threads > 0:
            torch.set_num_threads(args.threads)
        from gdm_ros.centroid_training import CentroidTrainSettings, ClusterTrainingData, train_centroid_stage
        from gdm_ros.cli.train import load_training_blocks
        from gdm_ros.config import load_config
        from gdm_ros.training import train
        cfg = load_config(args.config)
        blocks, recipe = load_training_blocks(args.blocks)
        if args.which in ('centroid', 'both'):
            settings = CentroidTrainSettings(iterations=args.centroid_iterations, max_seconds=args.centroid_seconds,
                                             learning_rate=args.centroid_lr)
            summary = train_centroid_stage(blocks, cfg, args.centroid_out, settings=settings,
                                           init=args.centroid_init)
            print(f"centroid stage: {summary['iterations']} iterations in {summary['seconds']:.0f} s "
                  f"(+{summary['prepare_seconds']:.0f} s preparing), final loss {summary['loss']:.4f} "
                  f'-> {args.centroid_out}')
        if args.which in ('denoiser', 'both'):
            cfg = cfg.replace(imagine=dataclasses.replace(cfg.imagine, centroid_stage='learned'))
            recipe['config_file'] = str(args.config) if args.config else None
            recipe['grouping'] = 'height clusters (gdm_ros.centroid_training.cluster_groups)'
            data = ClusterTrainingData(blocks, cfg, seed=cfg.train.seed)
            result = train(cfg, data, args.denoiser_out, recipe=recipe, progress=not args.quiet)
            print(f'height-cluster denoiser: {result.iterations} iterations in {result.seconds:.0f} s, final loss '
                  f'{result.loss:.4f} -> {result.checkpoint}')
    except GdmError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
