"""``gdm_synth``: generate synthetic street worlds in KITTI-360 layout (training, validation, test I-III, IV).

Examples::

    gdm_synth /work/data/kitti360_synth --all              # every drive (regenerates the whole data set)
    gdm_synth /work/data/kitti360_synth --sequence 00      # the classic training drive only
    gdm_synth /work/data/kitti360_synth --split validation # the held-out styles and profile
    gdm_synth /tmp/preview --sequence III --max-length 300

Each drive is scanned with its recipe's sensor profile (kitti360: Velodyne + pushbroom; os1_64: a 64-beam roof
LiDAR alone) and built from its recipe's street styles; --beams, --azimuth-step and --no-pushbroom replace the
profile's settings.

Generation is resumable: scans already on disk are kept (each scan has its own seeded random stream).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from gdm_ros.cli.common import console_main
from gdm_ros.errors import GdmError


def _parser() -> argparse.ArgumentParser:
    from gdm_ros.datasets.synth.world import RECIPES, SPLITS

    p = argparse.ArgumentParser(prog='gdm_synth', description=__doc__.split('\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument('root', type=Path, help='dataset root to write (created if needed)')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--all', action='store_true', help=f'all splits: {", ".join(RECIPES)}')
    g.add_argument('--sequence', nargs='+', choices=list(RECIPES), help='drives to generate')
    g.add_argument('--split', nargs='+', choices=list(SPLITS),
                   help='; '.join(f'{k}: {" ".join(v)}' for k, v in SPLITS.items()))
    p.add_argument('--max-length', type=float, default=None, help='cut each drive after this many metres')
    p.add_argument('--real-dir', type=Path, default=None,
                   help='KITTI odometry ground-truth poses (default ../shared/data/real/kitti_odometry_gt_poses; '
                        'procedural drives when absent)')
    p.add_argument('--azimuth-step', type=float, default=None, help="LiDAR azimuth step [deg] (the profile's)")
    p.add_argument('--beams', type=int, default=None, help="LiDAR beams (the profile's)")
    p.add_argument('--no-pushbroom', action='store_true', help='spinning LiDAR only')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


@console_main('gdm_synth')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gdm_synth``; returns the exit status (2 on a user error)."""
    args = _parser().parse_args(argv)
    from gdm_ros.datasets.synth.world import RECIPES, SPLITS, recipe_profile, write_drive

    if (args.beams is not None and args.beams < 1) or (args.azimuth_step is not None
                                                        and not 0.01 <= args.azimuth_step <= 45):
        raise GdmError('--beams must be >= 1 and --azimuth-step in [0.01, 45] degrees')
    if args.all:
        names = list(RECIPES)
    elif args.split:
        names = [seq for split in args.split for seq in SPLITS[split]]
    else:
        names = args.sequence
    t0 = time.perf_counter()
    for seq in names:
        lidar = recipe_profile(RECIPES[seq]).lidar
        if args.beams is not None:
            lidar = dataclasses.replace(lidar, beams=args.beams)
        if args.azimuth_step is not None:
            lidar = dataclasses.replace(lidar, azimuth_step_deg=args.azimuth_step)
        entry = write_drive(args.root, RECIPES[seq], lidar=lidar, pushbroom=None if args.no_pushbroom else 'profile',
                            real_dir=args.real_dir, max_length=args.max_length, progress=not args.quiet)
        km = entry['length_m'] / 1000.0
        print(f'{seq}: {entry["length_m"]:.0f} m, {entry["scans"]} scans, {entry["seconds_total"]:.0f} s '
              f'({entry["seconds_total"] / max(km, 1e-9):.0f} s/km), profile {entry["sensor"]["profile"]}, '
              f'path {entry["path_source"]}')
    print(f'total {time.perf_counter() - t0:.0f} s -> {args.root}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
