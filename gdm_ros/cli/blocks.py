"""``gdm_blocks``: build 150 m ground-truth block maps (FPS to 50,000 points) from a KITTI-360-layout root.

Examples::

    gdm_blocks /work/data/kitti360_synth --out /work/data/blocks            # every drive -> OUT/<drive>/
    gdm_blocks /path/to/KITTI-360 --drive 0 --out /work/data/blocks_real    # one drive of real KITTI-360

Resumable: blocks already in OUT/<drive>/ (same settings) are kept.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gdm_ros.cli.common import console_main
from gdm_ros.errors import GdmError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='gdm_blocks', description=__doc__.split('\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument('root', type=Path, help='KITTI-360 layout root (real or synthetic)')
    p.add_argument('--out', type=Path, required=True, help='output folder; blocks go to OUT/<drive>/')
    p.add_argument('--drive', nargs='+', default=None,
                   help='drive numbers or folder names (default: every drive under ROOT/data_poses)')
    p.add_argument('--config', type=Path, default=None, help='YAML config whose "blocks" section is used')
    p.add_argument('--limit', type=int, default=None, help='build only the first N blocks of each drive')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


@console_main('gdm_blocks')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gdm_blocks``; returns the exit status (2 on a user error)."""
    args = _parser().parse_args(argv)
    from gdm_ros.config import load_config
    from gdm_ros.datasets.blocks import build_blocks
    from gdm_ros.datasets.kitti360 import Kitti360Drive

    cfg = load_config(args.config).blocks
    if args.drive:
        drives = [int(d) if d.isdigit() else d for d in args.drive]
    else:
        poses_dir = args.root / 'data_poses'
        if not poses_dir.is_dir():
            raise GdmError(f'{poses_dir} does not exist: not a KITTI-360 layout root')
        drives = sorted(p.name for p in poses_dir.iterdir() if (p / 'poses.txt').is_file())
        if not drives:
            raise GdmError(f'no drive with poses.txt under {poses_dir}')
    for d in drives:
        t0 = time.perf_counter()
        drive = Kitti360Drive(args.root, d)
        files = build_blocks(drive, args.out / drive.name, cfg, progress=not args.quiet, limit=args.limit)
        print(f'{drive.name}: {len(files)} blocks in {time.perf_counter() - t0:.0f} s -> {args.out / drive.name}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
