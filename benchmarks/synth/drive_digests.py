"""One digest per drive of a data root (its scans, poses and block maps), to tell two `make data` runs apart.

The digest is the sha256 of the sorted ``path sha256`` lines of every file under ``kitti360_synth/data_3d_raw/
<drive>``, ``kitti360_synth/data_poses/<drive>`` and ``blocks/<drive>`` (``gdm_world.yaml`` and ``manifest.json``
left out: they hold timings and paths). test/test_synth_splits.py holds the first 100 m of the classic drives to
checksums on every test run; this covers the whole drives, for a clean clone's ``make data`` against another root.

Run::

    .venv/bin/python benchmarks/synth/drive_digests.py data            # the test drives I, II, III
    .venv/bin/python benchmarks/synth/drive_digests.py data --drives 0 1 2 3 4 5
"""
from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

from gdm_ros.datasets.kitti360 import drive_name
from gdm_ros.evaluation.sequences import TEST_SEQUENCES

SKIPPED = ('gdm_world.yaml', 'manifest.json')


def drive_digest(data: Path, drive: int) -> tuple[str, int]:
    """(digest, number of files) of one drive under the data root ``data``."""
    name = drive_name(drive)
    lines = []
    for sub in (f'kitti360_synth/data_3d_raw/{name}', f'kitti360_synth/data_poses/{name}', f'blocks/{name}'):
        for path in sorted((data / sub).rglob('*')):
            if path.is_file() and path.name not in SKIPPED:
                lines.append(f'{path.relative_to(data).as_posix()} {hashlib.sha256(path.read_bytes()).hexdigest()}\n')
    return hashlib.sha256(''.join(lines).encode()).hexdigest(), len(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('data', type=Path, help='the folder holding kitti360_synth/ and blocks/ (make data: data)')
    ap.add_argument('--drives', type=int, nargs='+', default=sorted(TEST_SEQUENCES.values()))
    args = ap.parse_args(argv)
    print('| drive | files | sha256 (first 16) |')
    print('|---|---|---|')
    for drive in args.drives:
        digest, count = drive_digest(args.data, drive)
        print(f'| {drive_name(drive)} | {count:,} | {digest[:16]} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
