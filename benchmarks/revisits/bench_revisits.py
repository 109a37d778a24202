#!/usr/bin/env python3
"""Streets driven twice (issue 13): does the map stand on the road the robot drove, offline and online? (not a test)

On the real KITTI odometry ground-truth paths (``../shared/data/real``; skipped when absent), for each path:

* *offline stage 1*: ``imagine(model=None)`` on the whole path, which knows every pass in advance
  (:func:`gdm_ros.stage1.corridor.build_corridor`'s ``road``);
* *online stage 1*: the path fed to :class:`~gdm_ros.online.session.OnlineSession` 20 poses at a time and every due
  tile imagined as it falls due, the way imagine_node's worker does, with the revisit rule
  (:meth:`~gdm_ros.online.session.OnlineSession.give_way`), and *without* it (the node before the rule);
* *GDM offline*: the shipped checkpoint, Mode 1, on the whole path.

Each is scored by the plausibility metrics of :func:`gdm_ros.metrics.plausibility`: the share of the points in the
volume the car swept and, of the points within 3 m of the path, the share within 0.5 m of the road under their
nearest path station. The stage-1 points are the centroids themselves, so stage 1 alone should reach 100 %: what
falls short is a cell of one pass standing beside another pass's road at the first pass's height. Mode 1 (the real
paths have no scans); the cells of online and offline maps are compared too.

Run::

    .venv/bin/python benchmarks/revisits/bench_revisits.py            # writes benchmarks/revisits/RESULTS.md
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.config import GdmConfig
from gdm_ros.voxels import cell_keys
from gdm_ros.datasets.synth.path_shapes import DEFAULT_REAL_DIR, real_shape, real_shapes_available
from gdm_ros.provenance import git_commit, machine
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.metrics import plausibility
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.worker import imagine_due

HERE = Path(__file__).resolve().parent
_T0 = 1_700_000_000 * 1_000_000_000
_DT = 100_000_000


def online_points(path: np.ndarray, config: GdmConfig, revisits: bool) -> tuple[np.ndarray, int]:
    """Stage 1 of ``path`` imagined online (20 poses a message); the points and the number of revisits."""
    node = dataclasses.replace(config.node, map_frame='map', max_tiles_per_run=1)
    session = OnlineSession(config.replace(node=node))
    stamps = _T0 + _DT * np.arange(len(path), dtype=np.int64)
    made: list = []
    for k in range(0, len(path), 20):
        session.add_poses(stamps[k:k + 20], path[k:k + 20], None, 'map', 'path')
        imagine_due(session, None, made.append, revisits)
    session.finish()
    imagine_due(session, None, made.append, revisits)
    return np.asarray(session.snapshot()[0]), len(made)


def _cells(points: np.ndarray, config: GdmConfig) -> set[int]:
    return set(np.unique(cell_keys(points, config.corridor.spacing)).tolist())


def measure(sequence: str, config: GdmConfig, model) -> dict:
    path = real_shape(sequence)[:, :3, 3]
    offset = config.corridor.ground_offset
    row: dict = {'sequence': sequence, 'km': float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() / 1000)}
    offline = np.asarray(imagine(path, None, config, None).points)
    online, row['revisits'] = online_points(path, config, revisits=True)
    before, _ = online_points(path, config, revisits=False)
    for name, points in (('offline', offline), ('online', online), ('online_without', before)):
        p = plausibility(points, path, offset)
        row[name] = {'swept': 100 * p.swept_volume, 'road': 100 * p.road_share}
    cells_off, cells_on = _cells(offline, config), _cells(online, config)
    row['cells_differ'] = 100 * len(cells_off ^ cells_on) / max(len(cells_off), 1)
    gdm = plausibility(np.asarray(imagine(path, None, config, model).points), path, offset)
    row['gdm'] = {'swept': 100 * gdm.swept_volume, 'road': 100 * gdm.road_share, 'above_3m': 100 * gdm.above_3m}
    return row


def markdown(rows: list[dict], command: str) -> str:
    lines = ['# Streets driven twice: the map on the road the robot drove', '',
             f'Made by `{command}` (commit `{git_commit(HERE.parents[1], short=True)}`; {machine()}).', '',
             'Real KITTI odometry ground-truth paths, Mode 1 (w = 20 m), heights above the road under the nearest '
             'path station. *swept*: share of the points in the volume the car swept; *road*: of the points '
             'within 3 m of the path, the share within 0.5 m of the road. Stage-1 points are the centroids '
             'themselves (a perfect stage 1: 0 % / 100 %). *online*: fed to the session 20 poses at a time, as '
             'imagine_node is; *without revisits*: the same without `OnlineSession.give_way` (the node before it); '
             '*cells differ*: cells held by only one of the online and offline stage-1 maps.', '',
             '| path | km | offline stage 1 swept / road [%] | online stage 1 | online, without revisits | '
             'revisits | cells differ [%] | GDM offline swept / road / > 3 m [%] |',
             '|---|---|---|---|---|---|---|---|']
    for r in rows:
        def pair(d: dict) -> str:
            return f"{d['swept']:.2f} / {d['road']:.1f}"
        g = r['gdm']
        lines.append(f"| {r['sequence']} | {r['km']:.2f} | {pair(r['offline'])} | {pair(r['online'])} | "
                     f"{pair(r['online_without'])} | {r['revisits']} | {r['cells_differ']:.2f} | "
                     f"{g['swept']:.2f} / {g['road']:.1f} / {g['above_3m']:.1f} |")
    return '\n'.join(lines) + '\n'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--sequences', nargs='+', default=[f'{k:02d}' for k in range(11)])
    parser.add_argument('--out', type=Path, default=HERE / 'RESULTS.md')
    args = parser.parse_args(argv)
    if not real_shapes_available():
        print(f'skipped: no real KITTI paths in {DEFAULT_REAL_DIR}', file=sys.stderr)
        return 0
    loaded = load_checkpoint(None)
    rows = [measure(s, loaded.config, loaded.model) for s in tqdm(args.sequences, desc='paths', unit='path')]
    text = markdown(rows, ' '.join(['.venv/bin/python benchmarks/revisits/bench_revisits.py',
                                    *(argv if argv is not None else sys.argv[1:])]))
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
