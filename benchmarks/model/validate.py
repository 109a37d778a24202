"""Choose a model on the held-out validation drives (styles and a sensor profile held out of training), never on test.

For every ``--checkpoint`` (default: the shipped one) it runs Modes 1 and 3 of GDM block by block on the drives of
``SPLITS['validation']`` (:mod:`gdm_ros.evaluation.styles`, as the benchmark's held-out section does), Mode 3 over
several sparse draws (from the ground-truth map, or with ``--sparse-from scans`` from the drive's own scans as
a bag's sparse topic carries them), and prints per checkpoint one table per style and per profile and a last line
of means over every block, with the ground truth's own values beside them. ``--every N`` keeps every N-th block of
each drive (quicker, for a first cut); ``--variant`` applies ``[section.]key=value,...`` overrides as in
tune_sampler.py. Runs are cached per checkpoint under ``--cache`` (default ``out/validate``), so adding a
checkpoint reruns only that one.

Run (after ``make data``)::

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/model/validate.py \\
        --checkpoint gdm_ros/resources/gdm_default.pt --checkpoint out/candidate.pt --every 2
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from model.tune_sampler import parse_variant  # noqa: E402

from gdm_ros.config import section_from_dict  # noqa: E402
from gdm_ros.datasets.scan_draws import ScanDraw  # noqa: E402
from gdm_ros.evaluation import runs, styles  # noqa: E402
from gdm_ros.evaluation.sequences import SPARSE_SOURCES  # noqa: E402
from gdm_ros.training.checkpoints import default_checkpoint_path, load_checkpoint  # noqa: E402

#: The figures of the last line: (key, label, scale).
SUMMARY = (('cd', 'CD', 1.0), ('iou_6', 'IoU6', 100.0), ('iou_2', 'IoU2', 100.0), ('road_share', 'road', 100.0),
           ('above_3m', '>3m', 100.0), ('height_w1', 'hW1', 1.0), ('lateral_w1', 'latW1', 1.0),
           ('towers_share', 'towers', 100.0), ('isolated_share', 'isol', 100.0), ('swept_volume', 'swept', 100.0))


def summary_line(label: str, rows: list[dict], mode: int | None, method: str) -> str:
    """Means over every block (and draw) of one mode and method, and the Mode 3 / Mode 1 CD ratio."""
    mine = [r for r in rows if r.get('mode') == mode and r['method'] == method]
    parts = []
    for key, name, scale in SUMMARY:
        vals = [r.get(key) for r in mine if r.get(key) is not None]
        parts.append(f'{name} {scale * float(np.mean(vals)):.2f}' if vals else f'{name} n/a')
    if mode == 3:
        cd1 = [r['cd'] for r in rows if r.get('mode') == 1 and r['method'] == method]
        cd3 = [r['cd'] for r in mine]
        parts.append(f'm3/m1 {np.mean(cd3) / np.mean(cd1):.3f}')
    return f'{label:28s} ' + '  '.join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--root', default='data/kitti360_synth')
    ap.add_argument('--blocks', default='data/blocks')
    ap.add_argument('--checkpoint', action='append', default=None, help='repeat to compare several')
    ap.add_argument('--variant', default='default=', help='[section.]key=value,... config overrides')
    ap.add_argument('--split', default='validation', choices=['validation'],
                    help='only the validation split: test drives are never chosen on')
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2], help='Mode 3 sparse draws')
    ap.add_argument('--every', type=int, default=1, help='keep every N-th block of each drive')
    ap.add_argument('--sparse-per-block', type=int, default=50)
    ap.add_argument('--sparse-from', default='map', choices=SPARSE_SOURCES,
                    help="Mode 3's returns drawn from the ground-truth map (the paper's draw) or from the drive's "
                         'scans as kitti360_to_bag --scans draws them (reads every scan once a run)')
    ap.add_argument('--cache', default='out/validate')
    ap.add_argument('--tables', action='store_true', help='also print the per-style and per-profile tables')
    args = ap.parse_args(argv)

    scans = ScanDraw(per_block=args.sparse_per_block) if args.sparse_from == 'scans' else None
    blocks, missing = styles.load_held_out(args.root, args.blocks, args.split, scans, progress=True)
    if missing:
        print(f'drives without poses or block maps, left out: {", ".join(missing)}', file=sys.stderr)
    if not blocks:
        print('no validation block maps: run `make data` first', file=sys.stderr)
        return 1
    by_drive: dict[str, int] = {}
    kept = []
    for b in blocks:
        k = by_drive.get(b.drive_sequence, 0)
        by_drive[b.drive_sequence] = k + 1
        if k % args.every == 0:
            kept.append(b)
    print(f'{len(kept)} of {len(blocks)} validation blocks, {sum(b.length_km for b in kept):.1f} km')
    label, overrides = parse_variant(args.variant)
    lines = []
    for ckpt in args.checkpoint or [str(default_checkpoint_path())]:
        loaded = load_checkpoint(ckpt)
        config = loaded.config
        config = config.replace(**{name: section_from_dict(type(getattr(config, name)),
                                                           {**dataclasses.asdict(getattr(config, name)), **values},
                                                           name) for name, values in overrides.items()})
        digest = runs.file_digest(Path(ckpt))
        cache = Path(args.cache) / digest[:12]
        bar = tqdm(total=len(kept) * (1 + 1 + len(args.seeds)), desc=Path(ckpt).name, unit='run')

        def run_one(seq, method, mode, seed, tag, config=config, cache=cache, loaded=loaded, digest=digest):
            bar.update(1)
            spec = runs.RunSpec(seq, method, mode, config, args.sparse_per_block, seed, args.sparse_from)
            folder = tag if mode == 1 or args.sparse_from == 'map' else f'{tag}_{args.sparse_from}'
            return runs.run(spec, loaded.model, digest, cache / folder)

        def truth(seq, config=config):
            bar.update(1)
            return runs.ground_truth_row(seq, config)

        rows = styles.run_blocks(kept, ['gdm'], args.seeds, args.seeds[0], run_one, truth)
        bar.close()
        name = f'{Path(ckpt).name} {digest[:8]} {label}' + ('' if args.sparse_from == 'map' else ' (scans)')
        if args.tables:
            print(styles.held_out_table(rows, 'style', 'Style'))
            print(styles.held_out_table(rows, 'profile', 'Profile'))
        lines += [summary_line('ground truth', rows, None, 'ground_truth'),
                  summary_line(f'{name} Mode 1', rows, 1, 'gdm'), summary_line(f'{name} Mode 3', rows, 3, 'gdm')]
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
