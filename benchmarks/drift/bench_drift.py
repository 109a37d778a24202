#!/usr/bin/env python3
"""The real drift benchmark (issue 15, item 6): KITTI 00, both SLAM estimates, the whole drive (not a test).

Each estimate (ORB-SLAM, S-PTAM) is replayed as the online path into :class:`gdm_ros.online.session.OnlineSession`
(path messages of 1 s of poses, tiles imagined as they fall due), then the ground truth comes in at the same stamps
as one full-history path (a loop closure) and the map follows it. Three Chamfer distances per estimate (Mode 1,
the shipped checkpoint): two ground-truth imaginings with different seeds (the seed-to-seed figure), the
uncorrected map and the corrected map, each against the ground-truth reference. The acceptance rule: corrected
within 0.2 m of seed to seed. How the frames are aligned, and why the seeds differ: see :mod:`gdm_ros.evaluation.drift`.

Writes ``RESULTS.md`` and ``drift_top_view.png`` into ``--out`` (default: this folder). The committed ones come
from the default command::

    .venv/bin/python benchmarks/drift/bench_drift.py

``--frames 0:500`` runs the cut of ``test/test_drift_kitti00.py`` instead (write it elsewhere with ``--out``).
"""
from __future__ import annotations

import argparse
import datetime
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.evaluation import drift as dr
from gdm_ros.provenance import git_commit, machine
from gdm_ros.metrics import nearest_distances
from gdm_ros.stage1.paths import arc_length

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
PNG = 'drift_top_view.png'


def _frames(text: str) -> slice:
    start, _, stop = text.partition(':')
    return slice(int(start) if start else None, int(stop) if stop else None)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--data', type=Path, default=REPO.parent / dr.DATA, help='the kitti00_slam_estimates folder')
    p.add_argument('--frames', type=_frames, default=slice(None), help='a cut of the drive, e.g. 0:500 (default: all)')
    p.add_argument('--out', type=Path, default=HERE, help='folder of RESULTS.md and the PNG')
    p.add_argument('--estimates', nargs='+', default=list(dr.ESTIMATES), choices=list(dr.ESTIMATES))
    p.add_argument('--threads', type=int, default=1,
                   help='torch threads (1, as the node\'s model_threads: two threads on a shared 2-core machine '
                        'ran ten times slower)')
    return p


def _row(name: str, km: float, r: dr.DriftResult) -> str:
    verdict = 'yes' if r.accepted() else '**no**'
    return (f'| {name} | {km:.2f} | {r.seed_to_seed:.3f} | {r.uncorrected:.3f} | {r.corrected:.3f} | '
            f'{r.corrected - r.seed_to_seed:+.3f} | {verdict} | {r.max_shift:.1f} | {r.moved} / {r.reimagined} | '
            f'{r.replay_seconds:.0f} | {r.correction_seconds:.1f} |')


def _alignment_lines(truth: dr.Drive, estimates: dict[str, dr.Drive]) -> list[str]:
    lines = ['How the estimates relate to the ground truth (measured on the replayed frames; nothing of this is '
             'applied: each estimate is replayed as it is, in the world frame of its first pose, which is the '
             'ground truth\'s):', '']
    for name, est in estimates.items():
        scale, rotation, shift = dr.similarity_fit(est.positions, truth.positions)
        aligned = scale * est.positions @ rotation.T + shift
        raw = np.linalg.norm(est.positions - truth.positions, axis=1)
        fit = np.linalg.norm(aligned - truth.positions, axis=1)
        lines.append(f'- {name}: as replayed, {raw.mean():.2f} m mean / {raw.max():.2f} m largest distance from the '
                     f'ground truth at the same stamp; the least-squares similarity (Umeyama) has scale {scale:.4f}, '
                     f'and after it {fit.mean():.2f} m mean / {fit.max():.2f} m largest. A scale that close to 1 '
                     f'says the estimate is metric (no monocular scale to recover).')
    return lines + ['']


def _top_view(path: Path, truth: dr.Drive, ref: np.ndarray,
              maps: dict[str, tuple[dr.Drive, np.ndarray, np.ndarray]]) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    def thin(points: np.ndarray, n: int = 150_000) -> np.ndarray:
        return points[np.linspace(0, len(points) - 1, min(n, len(points))).astype(np.int64)]

    fig, axes = plt.subplots(len(maps), 3, figsize=(18, 6 * len(maps)), squeeze=False)
    for row, (name, (est, uncorrected, corrected)) in zip(axes, maps.items()):
        for ax, points, title in ((row[0], uncorrected, f'{name}: uncorrected'),
                                  (row[1], corrected, f'{name}: corrected by the ground truth')):
            p = thin(points)
            sc = ax.scatter(p[:, 0], p[:, 1], c=nearest_distances(ref, p), s=0.4, cmap='turbo', vmin=0, vmax=5,
                            linewidths=0, rasterized=True)
            ax.plot(est.positions[:, 0], est.positions[:, 1], color='tab:blue', lw=0.5, label=f'{name} path')
            fig.colorbar(sc, ax=ax, shrink=0.7, label='distance to the ground-truth map [m]')
            ax.set_title(title, fontsize=10)
        p = thin(ref)
        lo, hi = np.percentile(p[:, 2], [2, 98])
        sc = row[2].scatter(p[:, 0], p[:, 1], c=p[:, 2], s=0.4, cmap='viridis', vmin=lo, vmax=hi, linewidths=0,
                            rasterized=True)
        fig.colorbar(sc, ax=row[2], shrink=0.7, label='height z [m]')
        row[2].set_title('imagined on the ground truth (reference)', fontsize=10)
        for ax in row:
            ax.plot(truth.positions[:, 0], truth.positions[:, 1], color='tab:red', lw=0.5, label='ground truth')
            ax.set_aspect('equal')
            ax.legend(fontsize=7, loc='upper right')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    command = shlex.join(['.venv/bin/python', 'benchmarks/drift/bench_drift.py',
                          *(sys.argv[1:] if argv is None else argv)])
    if not args.data.is_dir():
        print(f'bench_drift: {args.data} is absent; nothing to do', file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    loaded = load_checkpoint(None, num_threads=args.threads)
    drives = {name: dr.load_drive(args.data, name) for name in args.estimates}
    truth = next(iter(drives.values()))[0].cut(args.frames)
    estimates = {name: est.cut(args.frames) for name, (_, est) in drives.items()}
    km = float(arc_length(truth.positions)[-1]) / 1000.0
    print(f'ground truth: {len(truth)} poses, {km:.2f} km', flush=True)
    ref = dr.reference(truth, loaded.config, loaded.model)
    print(f'reference and seed-to-seed maps in {ref.seconds:.0f} s: {ref.seed_to_seed:.3f} m', flush=True)
    rows, maps = [], {}
    for name, est in estimates.items():
        result, uncorrected, corrected = dr.run_estimate(truth, est, ref, loaded.config, loaded.model)
        print(f'{name}: {result}', flush=True)
        rows.append(_row(name, float(arc_length(est.positions)[-1]) / 1000.0, result))
        maps[name] = (est, uncorrected, corrected)
    args.out.mkdir(parents=True, exist_ok=True)
    _top_view(args.out / PNG, truth, ref.points, maps)
    seconds = time.perf_counter() - t0
    lines = [
        '# Real drift: KITTI 00 SLAM estimates replayed online, then corrected by the ground truth', '',
        f'Regenerate (numbers and picture): `{command}`', '',
        f'- Commit: `{git_commit(REPO, short=True)}`; '
        f'finished {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC '
        f'in {seconds:.0f} s',
        f'- Machine: {machine()}; load average at the end (1/5/15 min): '
        + ' / '.join(f'{x:.1f}' for x in os.getloadavg()) + ' (above 2 means other jobs shared the cores)',
        '- Checkpoint: the shipped `gdm_ros/resources/gdm_default.pt`; Mode 1 (path only), width 20 m, '
        'ground offset 1.65 m (KITTI\'s camera height), DDIM 10 steps, node tiles of 30 m',
        f'- Frames: {len(truth)} of KITTI 00 ({km:.2f} km of ground truth), stamps from `KITTI_00_gt_times.txt`, '
        'one to one with every pose file; the estimates in messages of 10 poses (1 s)', '',
        'Chamfer distances [m] to the map imagined on the ground-truth path (seed 1000). Seed to seed: the same path '
        'imagined with seed 2000. The estimate is imagined with seed 0. Acceptance: corrected <= seed to seed + '
        '0.2 m.', '',
        '| estimate | km | seed to seed | uncorrected | corrected | corrected - seed to seed | accepted | largest '
        'pose correction [m] | tiles moved / imagined again | replay [s] | correction [s] |',
        '|---|---|---|---|---|---|---|---|---|---|---|',
        *rows, '',
        'Correction [s]: from the ground-truth path entering the session to the corrected map (the rigid moves '
        'and the tiles imagined again); replay [s]: the whole estimate imagined online. Times are wall times on '
        'the shared machine.', '',
        *_alignment_lines(truth, estimates),
        f'![uncorrected, corrected and ground-truth maps]({PNG})', '',
        'Left: the uncorrected map, coloured by the distance of each point to the nearest point of the '
        'ground-truth map; middle: the same after the correction; right: the ground-truth map by height.', '']
    (args.out / 'RESULTS.md').write_text('\n'.join(lines))
    print(f'wrote {args.out / "RESULTS.md"} and {args.out / PNG} in {seconds:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
