"""``gdm_train``: train the group denoiser on block maps (``make train`` reproduces the shipped checkpoint).

Example::

    gdm_train --blocks /work/data/blocks/2013_05_28_drive_0000_sync --config config/train.yaml \\
        --out gdm_ros/resources/gdm_default.pt
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

# OpenMP threads that spin while they wait make a shared, busy machine 10x slower (measured: a 3x3 conv step
# 160 ms with 2 spinning threads vs 10 ms passive); this must be set before torch loads its OpenMP runtime.
os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')

import torch  # noqa: E402

from gdm_ros.cli.common import console_main  # noqa: E402
from gdm_ros.config import GdmConfig, load_config  # noqa: E402
from gdm_ros.datasets.scan_draws import ScanDraw  # noqa: E402
from gdm_ros.errors import GdmError  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='gdm_train', description=__doc__.split('\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--blocks', required=True, type=Path, nargs='+',
                   help='folder(s) of block_%%05d.npz maps (+ manifest.json), one per drive')
    p.add_argument('--config', type=Path, default=None, help='YAML config (sections train, model, schedule, ...)')
    p.add_argument('--out', required=True, type=Path, help='checkpoint to write (periodically and at the end)')
    p.add_argument('--scans', type=Path, default=None,
                   help="KITTI-360 root of the blocks' drives: the maps of their own scans, which "
                        'train.scan_draw_fraction of the Mode 3 draws take their returns from (read only then)')
    p.add_argument('--resume', action='store_true', help='continue from --out if it exists')
    p.add_argument('--threads', type=int, default=0, help='torch CPU threads (0: torch default)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


def load_training_blocks(folder: Path, scans: tuple[Path, ScanDraw] | None = None) -> tuple[list, dict]:
    """Read every block of ``folder`` for training, and describe them for the checkpoint's data recipe.

    ``scans``: a KITTI-360 root holding the folder's drive (the folder's name) and how to draw from its scans;
    every block then carries the map of the drive's scans along it.

    Raises:
        GdmError: the folder holds no block or a block cannot be read; ``scans`` without the drive or its scans, or
            for a block that does not say where along the drive it lies.
    """
    from gdm_ros.datasets.blocks import list_blocks, load_block, read_manifest
    from gdm_ros.training.crops import BlockArrays

    files = list_blocks(folder)
    if not files:
        raise GdmError(f'{folder}: no block_*.npz files (make blocks first)')
    loaded = [load_block(f) for f in files]
    maps: list = [None] * len(loaded)
    if scans is not None:
        maps = _scan_maps(folder, loaded, *scans)
    blocks = [BlockArrays(points=b.points_world(), path=b.path, ground_offset=float(b.ground_offset),
                          name=Path(f).name, scan_points=m) for f, b, m in zip(files, loaded, maps)]
    recipe: dict = {'blocks_dir': str(folder), 'files': [Path(f).name for f in files]}
    if scans is not None:
        recipe['scans'] = {'root': str(scans[0]), **dataclasses.asdict(scans[1])}
    manifest: object
    try:
        manifest = read_manifest(folder)
    except (OSError, ValueError):  # not JSON (DataFormatError), not text, not readable: the recipe says so
        manifest = 'unreadable'
    if manifest is not None:
        recipe['manifest'] = manifest
    return blocks, recipe


def scan_source(cfg: GdmConfig, root: Path | None) -> tuple[Path, ScanDraw] | None:
    """Where the blocks' scan maps come from, when ``train.scan_draw_fraction`` wants them (else None).

    Raises:
        GdmError: the fraction is above 0 and no ``--scans`` root was given.
    """
    if cfg.train.scan_draw_fraction <= 0:
        return None
    if root is None:
        raise GdmError(f'train.scan_draw_fraction {cfg.train.scan_draw_fraction:g} draws returns from the scans: pass '
                       "--scans ROOT (the KITTI-360 root of the blocks' drives)")
    return root, ScanDraw(per_block=cfg.train.sparse_per_block)


def _scan_maps(folder: Path, loaded: list, root: Path, draw: ScanDraw) -> list:
    """The map of the drive's own scans along each block (:func:`gdm_ros.datasets.scan_draws.stretch_maps`)."""
    from gdm_ros.datasets.kitti360 import Kitti360Drive
    from gdm_ros.datasets.scan_draws import stretch_maps

    if any(b.s_range is None for b in loaded):
        raise GdmError(f'{folder}: a block without its s_range (built by an old gdm_blocks): rebuild the blocks')
    drive = Kitti360Drive(root, folder.name)
    ranges = [(float(b.s_range[0]), float(b.s_range[1])) for b in loaded]
    return stretch_maps(drive, drive.poses.frames, drive.poses.poses, ranges, draw, progress=True)


def load_training_drives(folders: list[Path], scans: tuple[Path, ScanDraw] | None = None) -> tuple[list, dict]:
    """The blocks of every folder (one per drive) and the data recipe: one folder's recipe as
    :func:`load_training_blocks` gives it, several under ``drives`` (block names then carry their folder, so the
    training log tells the drives apart).

    Raises:
        GdmError: a folder holds no block, a block cannot be read, or a folder is given twice.
    """
    if len(set(map(str, folders))) != len(folders):
        raise GdmError(f'--blocks names a folder twice: {[str(f) for f in folders]}')
    if len(folders) == 1:
        return load_training_blocks(folders[0], scans)
    blocks, recipes = [], []
    for folder in folders:
        part, recipe = load_training_blocks(folder, scans)
        blocks += [dataclasses.replace(block, name=f'{Path(folder).name}/{block.name}') for block in part]
        recipes.append(recipe)
    return blocks, {'drives': recipes}


@console_main('gdm_train')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gdm_train``; returns the exit status (2 on a user error)."""
    args = _parser().parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    from gdm_ros.training.crops import TrainingData
    from gdm_ros.training.loop import train
    blocks, recipe = load_training_drives(args.blocks, scan_source(cfg, args.scans))
    recipe['config_file'] = str(args.config) if args.config else None
    data = TrainingData(blocks, cfg, seed=cfg.train.seed)
    result = train(cfg, data, args.out, recipe=recipe, resume=args.resume, progress=not args.quiet)
    if os.environ.get('RANK', '0') != '0':  # under torchrun only rank 0 reports
        return 0
    print(f'trained {result.iterations} iterations in {result.seconds:.0f} s, final loss {result.loss:.4f} '
          f'(mse {result.mse:.4f}) -> {result.checkpoint}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
