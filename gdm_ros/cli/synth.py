"""``gdm_synth``: generate synthetic street worlds in KITTI-360 layout (training "00", test I-III, validation).

Examples::

    gdm_synth /work/data/kitti360_synth --all          # every split (regenerates the whole data set)
    gdm_synth /work/data/kitti360_synth --sequence 00  # the training drive only
    gdm_synth /tmp/preview --sequence III --max-length 300

Generation is resumable: scans already on disk are kept (each scan has its own seeded random stream).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gdm_ros.cli.common import console_main
from gdm_ros.errors import GdmError


def _parser() -> argparse.ArgumentParser:
    from gdm_ros.datasets.synth.world import RECIPES

    p = argparse.ArgumentParser(prog='gdm_synth', description=__doc__.split('\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument('root', type=Path, help='dataset root to write (created if needed)')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--all', action='store_true', help=f'all splits: {", ".join(RECIPES)}')
    g.add_argument('--sequence', nargs='+', choices=list(RECIPES), help='splits to generate')
    p.add_argument('--max-length', type=float, default=None, help='cut each drive after this many metres')
    p.add_argument('--real-dir', type=Path, default=None,
                   help='KITTI odometry ground-truth poses (default ../shared/data/real/kitti_odometry_gt_poses; '
                        'procedural drives when absent)')
    p.add_argument('--azimuth-step', type=float, default=0.6, help='LiDAR azimuth step [deg]')
    p.add_argument('--beams', type=int, default=64, help='LiDAR beams')
    p.add_argument('--no-pushbroom', action='store_true', help='spinning LiDAR only')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


@console_main('gdm_synth')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gdm_synth``; returns the exit status (2 on a user error)."""
    args = _parser().parse_args(argv)
    from gdm_ros.datasets.synth.lidar import LidarModel, PushbroomModel
    from gdm_ros.datasets.synth.world import RECIPES, write_drive

    if not args.beams >= 1 or not 0.01 <= args.azimuth_step <= 45:
        raise GdmError('--beams must be >= 1 and --azimuth-step in [0.01, 45] degrees')
    lidar = LidarModel(beams=args.beams, azimuth_step_deg=args.azimuth_step)
    pushbroom = None if args.no_pushbroom else PushbroomModel()
    names = list(RECIPES) if args.all else args.sequence
    t0 = time.perf_counter()
    for seq in names:
        entry = write_drive(args.root, RECIPES[seq], lidar=lidar, pushbroom=pushbroom, real_dir=args.real_dir,
                            max_length=args.max_length, progress=not args.quiet)
        km = entry['length_m'] / 1000.0
        print(f'{seq}: {entry["length_m"]:.0f} m, {entry["scans"]} scans, {entry["seconds_total"]:.0f} s '
              f'({entry["seconds_total"] / max(km, 1e-9):.0f} s/km), path {entry["path_source"]}')
    print(f'total {time.perf_counter() - t0:.0f} s -> {args.root}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
