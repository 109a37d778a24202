"""Regenerate the shipped demo data: ``bags/demo/bag`` (a rosbag2 bag) and ``bags/demo/ground_truth.npz``.

One command (``make demo-bag``, i.e. ``python -m gdm_ros.ros.bags.demo_bag``) makes a held-out synthetic drive (a
procedural path and scene seed that neither training nor the test sequences use), its block maps, converts the
drive with ``kitti360_to_bag --scans`` (sliding-window /path, zstd) and stores the ground truth compactly:
world points quantised to 1 cm as uint16 offsets from a float64 origin (6 bytes a point).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from gdm_ros.errors import DataFormatError, GdmError

DEMO_DRIVE = 42
DEMO_LENGTH = 470.0  # three full 150 m blocks of ground truth
DEMO_SEED = 4242
QUANTUM = 0.01  # ground-truth quantisation [m]


def save_ground_truth(path: Path, points: np.ndarray, ground_offset: float) -> None:
    """Store world points as 1 cm uint16 offsets from their minimum corner.

    Raises:
        GdmError: the cloud spans more than 655 m on an axis (does not fit 16 bits at 1 cm).
    """
    origin = points.min(axis=0)
    q = np.round((points - origin) / QUANTUM)
    if q.max() > np.iinfo(np.uint16).max:
        raise GdmError(f'ground truth spans {q.max() * QUANTUM:.0f} m: too large for the compact demo format')
    np.savez_compressed(path, origin=origin, quantum=QUANTUM, points=q.astype(np.uint16),
                        ground_offset=ground_offset)


def load_ground_truth(path: str | Path) -> np.ndarray:
    """(P, 3) float64 world points of a compact ground-truth file.

    Raises:
        DataFormatError: missing or malformed file.
    """
    try:
        with np.load(path) as data:
            return data['points'].astype(np.float64) * float(data['quantum']) + data['origin']
    except (OSError, KeyError, ValueError) as exc:
        raise DataFormatError(path, f'not a gdm_ros ground-truth file ({exc})') from exc


def make_demo(out: Path, work: Path) -> None:
    """Generate the demo drive in ``work`` and write ``out/bag`` and ``out/ground_truth.npz``."""
    from gdm_ros.config import BlocksConfig
    from gdm_ros.datasets.blocks import build_blocks, list_blocks, load_block
    from gdm_ros.datasets.kitti360 import Kitti360Drive
    from gdm_ros.datasets.synth.world import DriveRecipe, write_drive
    from gdm_ros.ros.bags import kitti360_to_bag

    recipe = DriveRecipe(DEMO_DRIVE, 'demo', (('procedural', DEMO_SEED, DEMO_LENGTH),), scene_seed=DEMO_SEED)
    root = work / 'root'
    write_drive(root, recipe, progress=True)
    drive = Kitti360Drive(root, DEMO_DRIVE)
    blocks = work / 'blocks'
    build_blocks(drive, blocks, BlocksConfig(), progress=True)
    gt = np.concatenate([load_block(f).points_world() for f in list_blocks(blocks)])
    out.mkdir(parents=True, exist_ok=True)
    bag = out / 'bag'
    if bag.exists():
        shutil.rmtree(bag)  # this command owns bags/demo: regenerating replaces it
    status = kitti360_to_bag.main([str(root), '--drive', str(DEMO_DRIVE), '--scans', '--window', '30',
                                   '--compress', 'zstd', '-o', str(bag)])
    if status != 0:
        raise GdmError('kitti360_to_bag failed on the demo drive')
    save_ground_truth(out / 'ground_truth.npz', gt, drive.ground_offset)
    size = sum(f.stat().st_size for f in out.rglob('*') if f.is_file())
    print(f'demo data in {out}: {len(gt):,} ground-truth points, {size / 1e6:.2f} MB in all')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='demo_bag', description=__doc__.split('\n')[0])
    p.add_argument('--out', type=Path, default=Path(__file__).resolve().parents[3] / 'bags' / 'demo')
    args = p.parse_args(argv)
    try:
        with tempfile.TemporaryDirectory(prefix='gdm_demo_') as work:
            make_demo(args.out, Path(work))
    except GdmError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
