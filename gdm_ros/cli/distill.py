"""``gdm_distill``: few-step students of a trained checkpoint (``make distill`` makes the shipped ones).

The students are written beside the checkpoint (``NAME.students.pt``) and run with ``--sampler distilled --steps
N`` (gdm_ros/training/distillation.py). Example::

    gdm_distill --checkpoint gdm_ros/resources/gdm_default.pt --blocks data/blocks/2013_05_28_drive_0000_sync \\
        --config config/train.yaml
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

# as in gdm_train: spinning OpenMP threads make a shared machine many times slower (set before torch loads)
os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')

import torch  # noqa: E402

from gdm_ros.cli.common import console_main  # noqa: E402
from gdm_ros.config import load_config, validate  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='gdm_distill', description=__doc__.split('\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--checkpoint', type=Path, default=None, help='the teacher (default: the shipped checkpoint)')
    p.add_argument('--blocks', required=True, type=Path, nargs='+',
                   help='folder(s) of block_%%05d.npz maps, one per drive (the teacher\'s training split)')
    p.add_argument('--config', type=Path, default=None, help='YAML whose distill section drives the run '
                                                             '(the network and schedule are the teacher\'s)')
    p.add_argument('--scans', type=Path, default=None,
                   help="KITTI-360 root of the blocks' drives, for a teacher trained with train.scan_draw_fraction")
    p.add_argument('--threads', type=int, default=0, help='torch CPU threads (0: torch default)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


@console_main('gdm_distill')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gdm_distill``; returns the exit status (2 on a user error)."""
    args = _parser().parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    from gdm_ros.cli.train import load_training_drives, scan_source
    from gdm_ros.provenance import git_commit
    from gdm_ros.training.checkpoints import default_checkpoint_path, load_checkpoint, save_students
    from gdm_ros.training.crops import TrainingData
    from gdm_ros.training.distillation import DistillResult, distill

    checkpoint = args.checkpoint or default_checkpoint_path()
    loaded = load_checkpoint(checkpoint)
    wanted = validate(load_config(args.config).distill, 'distill')
    cfg = loaded.config.replace(distill=wanted)
    blocks, recipe = load_training_drives(args.blocks, scan_source(cfg, args.scans))  # the teacher's draws
    data = TrainingData(blocks, cfg, seed=cfg.train.seed)
    def save(result: DistillResult) -> Path:
        meta = {'distill': dataclasses.asdict(wanted), 'history': result.history,
                'seconds': round(result.seconds, 1), 'git_commit': git_commit(), 'blocks': len(data),
                'recipe': recipe}
        return save_students(checkpoint, result.students, meta)

    result = distill(loaded.model, cfg, data, progress=not args.quiet, on_round=save)
    out = save(result)
    steps = ', '.join(str(n) for n in sorted(result.students))
    print(f'distilled students for {steps} steps in {result.seconds:.0f} s -> {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
