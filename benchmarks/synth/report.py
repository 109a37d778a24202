"""Statistics and pictures of the generated synthetic world (writes benchmarks/synth/STATS.md and its PNGs).

Usage (after ``make data``, i.e. ``gdm_synth data/kitti360_synth --all`` and ``gdm_blocks data/kitti360_synth
--out data/blocks``)::

    .venv/bin/python benchmarks/synth/report.py --root data/kitti360_synth --blocks data/blocks

``--json FILE`` also writes the statistics as JSON; ``--out FOLDER`` puts STATS.md and the PNGs elsewhere.

Optionally ``--time-km`` generates a fresh 1 km drive (the test-III recipe cut at 1000 m) into a temporary
folder and times it: the generation benchmark of the issue (<= 10 min per km on 2 cores).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from gdm_ros.datasets.blocks import list_blocks, load_block
from gdm_ros.datasets.kitti360 import Kitti360Drive
from gdm_ros.datasets.synth.plots import top_view
from gdm_ros.datasets.synth.stats import TARGETS, height_and_lateral, statistics_from_arrays
from gdm_ros.provenance import git_commit, machine

HERE = Path(__file__).resolve().parent
#: The realism figures of the worlds before issue 13 made the streets taller (STATS.md at commit 26c0d9e):
#: sequence -> (share > 3 m above the road, share within 0.5 m of it, median lateral distance [m]).
BEFORE_ISSUE_13 = {'00': (0.305, 0.354, 12.28), 'I': (0.304, 0.36, 11.61), 'II': (0.3, 0.378, 12.99),
                   'III': (0.27, 0.308, 16.28)}


def drive_statistics(folder: Path) -> tuple[dict, list]:
    heights, laterals, labels, blocks = [], [], [], []
    length = 0.0
    for f in list_blocks(folder):
        b = load_block(f)
        h, lat = height_and_lateral(b.points_world(), b.path, b.ground_offset)
        heights.append(h)
        laterals.append(lat)
        if b.labels is not None:
            labels.append(b.labels)
        length += float(np.linalg.norm(np.diff(b.path, axis=0), axis=1).sum())
        blocks.append(b)
    lab = np.concatenate(labels) if len(labels) == len(heights) else None
    stats = statistics_from_arrays(np.concatenate(heights), np.concatenate(laterals), length, lab)
    stats['blocks'] = len(blocks)
    per_block = [float((h > 3.0).mean()) for h in heights]
    stats['share_above_3m_per_block'] = {'min': round(min(per_block), 3),
                                         'median': round(float(np.median(per_block)), 3),
                                         'max': round(max(per_block), 3)}
    return stats, blocks


def time_one_km() -> dict:
    from gdm_ros.datasets.synth.world import RECIPES, write_drive

    tmp = Path(tempfile.mkdtemp(prefix='gdm_synth_bench_'))
    try:
        t0 = time.perf_counter()
        entry = write_drive(tmp, RECIPES['III'], max_length=1000.0)
        seconds = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {'length_m': round(entry['length_m'], 1), 'scans': entry['scans'], 'seconds': round(seconds, 1),
            'seconds_per_km': round(seconds / (entry['length_m'] / 1000.0), 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--root', type=Path, required=True)
    p.add_argument('--blocks', type=Path, required=True)
    p.add_argument('--out', type=Path, default=HERE)
    p.add_argument('--time-km', action='store_true')
    p.add_argument('--json', type=Path, default=None, help='also write the statistics here')
    args = p.parse_args()
    world = yaml.safe_load((args.root / 'gdm_world.yaml').read_text())
    seq_of = {v: k for k, v in world['sequences'].items()}
    results: dict = {'machine': f'{machine()} (load average {os.getloadavg()[0]:.1f} at report time)',
                     'commit': git_commit(HERE.parents[1], short=True), 'drives': {}}
    first_blocks = None
    for name, entry in sorted(world['drives'].items()):
        folder = args.blocks / name
        if not list_blocks(folder):
            continue
        stats, blocks = drive_statistics(folder)
        km = entry['length_m'] / 1000.0
        results['drives'][name] = {'sequence': seq_of.get(name, entry.get('sequence')), 'length_km': round(km, 3),
                                   'scans': entry['scans'], 'generation_s': entry['seconds_total'],
                                   'generation_s_per_km': round(entry['seconds_total'] / km, 1),
                                   'path_source': entry['path_source'], 'pieces': entry['pieces'],
                                   'objects': entry['objects'], 'stats': stats}
        if first_blocks is None:
            first_blocks = (name, blocks)
    if args.time_km:
        results['one_km_benchmark'] = time_one_km()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))

    # pictures: a block, a whole sequence, a scan (of the first drive, i.e. training 00)
    name, blocks = first_blocks
    b = blocks[min(5, len(blocks) - 1)]
    top_view(args.out / 'block.png', b.points_world(), b.path, b.ground_offset, side=True,
             title=f'{name} block {min(5, len(blocks) - 1)}: 50,000 FPS points, height above road')
    pts = np.concatenate([x.points_world()[::4] for x in blocks])
    path = np.concatenate([x.path for x in blocks])
    top_view(args.out / 'sequence.png', pts, path, blocks[0].ground_offset, point_size=0.15,
             title=f'{name}: all {len(blocks)} blocks (every 4th point)')
    drive = Kitti360Drive(args.root, name)
    frame = int(drive.frames_with_scans[len(drive.frames_with_scans) // 7])
    scan = drive.scan_world(frame)
    near = np.linalg.norm(drive.poses.positions[:, :2] - drive.velo_to_world(frame)[:2, 3], axis=1) < 80
    top_view(args.out / 'scan.png', scan, drive.poses.positions[near], drive.ground_offset, point_size=0.6,
             title=f'{name} frame {frame}: one Velodyne scan ({len(scan)} returns)')
    _write_markdown(args.out / 'STATS.md', results)


def _write_markdown(path: Path, results: dict) -> None:
    lines = ['# Synthetic world: statistics', '',
             'Made by `.venv/bin/python benchmarks/synth/report.py --root data/kitti360_synth --blocks data/blocks'
             '` after `make data`', f'(commit `{results["commit"]}`; machine: {results["machine"]}).', '',
             '## Realism check (block maps, 50,000 FPS points per 150 m, within 40 m of the path)', '',
             '| drive | seq | km | blocks | > 3 m above road | within 0.5 m of road | median lateral [m] | '
             'ground / facades / vegetation / objects |', '|---|---|---|---|---|---|---|---|']
    for name, d in results['drives'].items():
        s = d['stats']
        g = s.get('label_groups', {})
        lines.append(f'| {name} | {d["sequence"]} | {d["length_km"]} | {s["blocks"]} | {s["share_above_3m"]} '
                     f'(blocks {s["share_above_3m_per_block"]["min"]}-{s["share_above_3m_per_block"]["max"]}) | '
                     f'{s["share_within_0.5m"]} | {s["median_lateral_m"]} | '
                     f'{g.get("ground", "-")} / {g.get("facades", "-")} / {g.get("vegetation", "-")} / '
                     f'{g.get("objects", "-")} |')
    lines.append(f'| target (real tree-lined street, DESIGN.md) | | | | {TARGETS["share_above_3m"]} | '
                 f'{TARGETS["share_within_0.5m"]} | {TARGETS["median_lateral_m"]} | |')
    lines += ['', '## Height above the road (share of points)', '']
    names = list(results['drives'])
    if names:
        bins = list(results['drives'][names[0]]['stats']['height_histogram'])
        lines.append('| drive | ' + ' | '.join(bins) + ' |')
        lines.append('|---|' + '---|' * len(bins))
        for n in names:
            h = results['drives'][n]['stats']['height_histogram']
            lines.append(f'| {n} | ' + ' | '.join(str(h[b]) for b in bins) + ' |')
        lines += ['', '## Density vs lateral distance from the path (points per m², both sides)', '']
        bins = list(results['drives'][names[0]]['stats']['density_per_m2'])
        lines.append('| drive | ' + ' | '.join(bins) + ' |')
        lines.append('|---|' + '---|' * len(bins))
        for n in names:
            h = results['drives'][n]['stats']['density_per_m2']
            lines.append(f'| {n} | ' + ' | '.join(str(h[b]) for b in bins) + ' |')
    lines += _before_after(results)
    lines += ['', '## Generation time', '', '| drive | km | scans | seconds | s/km | path shapes |',
              '|---|---|---|---|---|---|']
    for n, d in results['drives'].items():
        lines.append(f'| {n} | {d["length_km"]} | {d["scans"]} | {d["generation_s"]} | {d["generation_s_per_km"]} | '
                     f'{"+".join(str(p[1]) for p in d["pieces"])} ({d["path_source"]}) |')
    if 'one_km_benchmark' in results:
        b = results['one_km_benchmark']
        lines += ['', f'1 km benchmark (test-III recipe cut at 1 km, one process): {b["seconds"]} s for '
                      f'{b["length_m"]} m, {b["scans"]} scans = {b["seconds_per_km"]} s/km.']
    lines += ['', 'Pictures, coloured by height above the road: one block, top and side view; every block of the '
                  'training drive; one Velodyne scan in the world.', '', '![one block](block.png)',
              '![every block of the training drive](sequence.png)', '![one Velodyne scan](scan.png)', '']
    path.write_text('\n'.join(lines))


def _before_after(results: dict) -> list[str]:
    """How the realism figures moved when issue 13 made the streets taller (before -> after, per split)."""
    lines = ['', '## How the figures moved (issue 13: taller, more continuous streets)', '',
             'Before: the worlds of commit 26c0d9e; after: these. What changed (gdm_ros/datasets/synth/placer.py): '
             'facade rows with fewer gaps, 15-35 m tall on urban streets, shortened or made shallower where a full '
             'box would touch a road instead of left out, and lining the side streets too (a look down a side '
             'street used to end at open land behind the facades); street trees at the curb with crowns over the '
             'sidewalk and the parked cars, trunks 3-5 m, crowns that let 35 % of the rays through to the facades '
             '(the pushbroom scanner saw almost no upper facade behind them before); lamp posts every 18-28 m; '
             'hedges on more property lines; smaller set-backs; fewer open and green sides, somewhat wider roads.',
             '', '| seq | > 3 m above road | within 0.5 m of road | median lateral [m] |', '|---|---|---|---|']
    for d in results['drives'].values():
        before = BEFORE_ISSUE_13.get(str(d['sequence']))
        if before is None:
            continue
        s = d['stats']
        lines.append(f'| {d["sequence"]} | {before[0]} -> {s["share_above_3m"]} | {before[1]} -> '
                     f'{s["share_within_0.5m"]} | {before[2]} -> {s["median_lateral_m"]} |')
    lines.append(f'| target | {TARGETS["share_above_3m"]} | {TARGETS["share_within_0.5m"]} | '
                 f'{TARGETS["median_lateral_m"]} |')
    lines += ['', 'Still short of a real street: about 40 % of the points stand above 3 m (real: half) and 28-35 % '
                  'lie on the road (real: a quarter); road and sidewalks alone are a quarter of the points, so more '
                  'high structure, not less ground, has to close the rest. The median lateral distance fell by 1-2 m '
                  'because the crowns over the sidewalk are near the path. Generation times below were measured '
                  'with the test and training drives in two parallel processes on a machine at load 7-9, and the '
                  'scene now holds about twice as many primitives: compare s/km with `--time-km` on an idle '
                  'machine, not with older tables.']
    return lines


if __name__ == '__main__':
    main()
