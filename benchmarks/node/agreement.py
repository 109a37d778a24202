"""How close imagine_node's map comes to gdm_imagine's on the same drive: the node's core, fed as a robot feeds it.

The node imagines tile by tile with only the track behind a tile and ``lookahead`` past it (returns arriving with
their poses), gdm_imagine the whole drive at once: in Mode 3 a tile's last cells hear fewer returns than the same
cells of the whole-drive map. This runs both on one drive of the data root with the same model, returns and seed
and scores each against the drive's ground truth (Chamfer distance, IoU, the plausibility figures), so that a change
to the node's tiling can be judged by what it does to the map, not only to its latency.

The node side is :class:`gdm_ros.online.session.OnlineSession` (what imagine_node runs, without ROS): the poses
go in ``--step`` at a time, each return stamped with the pose nearest to it (a sensor sees it as the vehicle passes),
and every due tile is imagined before the next poses arrive; at the end the rest is released as ``~/finish`` does.

Run (after ``make data``; a validation drive, as settings are chosen on those)::

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/node/agreement.py --drive 11
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from gdm_ros.config import GdmConfig
from gdm_ros.evaluation.runs import ground_truth_row, score_plausibility
from gdm_ros.evaluation.sequences import Sequence, load_sequence
from gdm_ros.metrics import evaluate
from gdm_ros.online.session import OnlineSession
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.training.checkpoints import load_checkpoint

#: stamps of the simulated drive [ns]: a pose every 50 ms
T0, DT = 1_700_000_000 * 1_000_000_000, 50_000_000
FIGURES = (('cd', 'CD [m]', 1.0), ('iou_6', 'IoU 6 %', 100.0), ('iou_4', 'IoU 4 %', 100.0),
           ('iou_2', 'IoU 2 %', 100.0), ('road_share', 'road %', 100.0), ('above_3m', '>3 m %', 100.0),
           ('height_w1', 'height W1', 1.0), ('lateral_w1', 'lateral W1', 1.0), ('towers_share', 'towers %', 100.0),
           ('isolated_share', 'isolated %', 100.0))


def node_map(seq: Sequence, sparse: np.ndarray, config: GdmConfig, model, step: int) -> np.ndarray:
    """The map the node's core makes of ``seq``: poses ``step`` at a time, each return sent with its nearest pose
    (as a sensor sees it while the vehicle passes: a message waits for the track only briefly)."""
    session = OnlineSession(config)
    stamps = T0 + DT * np.arange(len(seq.positions), dtype=np.int64)
    seen_at = cKDTree(seq.positions).query(sparse)[1]

    def drain() -> None:
        while (job := session.next_job()) is not None:
            session.complete(job, session.run(job, model))
            session.published(job.span)

    for start in tqdm(range(0, len(stamps), step), desc='node', unit='message', leave=False):
        end = min(start + step, len(stamps))
        session.add_poses(stamps[:end], seq.positions[:end], None, config.node.map_frame, 'path')
        for index in np.unique(seen_at[(seen_at >= start) & (seen_at < end)]):
            session.add_sparse(config.node.map_frame, int(stamps[index]), sparse[seen_at == index], 'sparse_points')
        drain()
    session.finish()
    drain()
    return session.snapshot()[0]


def scores(seq: Sequence, points: np.ndarray, config: GdmConfig) -> dict:
    """Accuracy and plausibility of a map of ``seq`` against its ground truth."""
    return {**evaluate(seq.gt, points), **score_plausibility(seq, points, config)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--root', default='data/kitti360_synth')
    ap.add_argument('--blocks', default='data/blocks')
    ap.add_argument('--drive', type=int, default=11, help='drive number (validation drives: 10-14)')
    ap.add_argument('--checkpoint', default=None, help='default: the shipped one')
    ap.add_argument('--sparse-per-block', type=int, default=50)
    ap.add_argument('--sparse-seed', type=int, default=0)
    ap.add_argument('--step', type=int, default=20, help='poses per path message')
    ap.add_argument('--mode', type=int, default=3, choices=(1, 2, 3))
    ap.add_argument('--lookahead', type=float, default=None, help='node.lookahead [m] (default: the config\'s)')
    args = ap.parse_args(argv)
    seq = load_sequence(f'drive {args.drive}', args.root, args.blocks, args.drive)
    sparse = seq.sparse(args.sparse_per_block, args.sparse_seed)
    loaded = load_checkpoint(args.checkpoint)
    base = GdmConfig()
    config = base.replace(corridor=dataclasses.replace(base.corridor, mode=args.mode, ground_offset=seq.ground_offset),
                          node=dataclasses.replace(base.node, map_frame='map',
                                                   lookahead=base.node.lookahead if args.lookahead is None
                                                   else args.lookahead))
    t0 = time.perf_counter()
    offline = imagine(seq.positions, sparse, config, loaded.model).points
    t1 = time.perf_counter()
    online = node_map(seq, sparse, config, loaded.model, args.step)
    t2 = time.perf_counter()
    rows = [('ground truth (its own values)', ground_truth_row(seq, config), len(seq.gt), None),
            ('gdm_imagine (whole drive)', scores(seq, offline, config), len(offline), t1 - t0),
            ('node core (tile by tile)', scores(seq, online, config), len(online), t2 - t1)]
    print(f'{seq.drive}, {seq.length_km:.2f} km, Mode {args.mode}, {len(sparse)} returns '
          f'({args.sparse_per_block} per block, seed {args.sparse_seed}), tiles of {config.node.tile_length:g} m, '
          f'lookahead {config.node.lookahead:g} m\n')
    print('| map | points | ' + ' | '.join(name for _, name, _ in FIGURES) + ' | seconds |')
    print('|---|---|' + '---|' * (len(FIGURES) + 1))
    for label, got, count, seconds in rows:
        cells = ['n/a' if got.get(key) is None else f'{scale * float(got[key]):.2f}' for key, _, scale in FIGURES]
        print(f'| {label} | {count:,} | ' + ' | '.join(cells) + f" | {'-' if seconds is None else f'{seconds:.0f}'} |")
    return 0


if __name__ == '__main__':
    sys.exit(main())
