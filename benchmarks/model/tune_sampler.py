"""Choose sampler, stage and training settings on the validation drives (never on a test sequence): Mode 3 maps.

For each variant (``section.key=value`` overrides of the config, several separated by commas; the section defaults
to ``sampling``) it generates the Mode 3 map of each validation drive (``val``, ``val2``) with the shipped
denoiser (or the ``--checkpoint`` files), and prints Chamfer
distance, IoU at 6/4/2 m, how the points sit relative to the road (share more than 1 m below it, share within
0.5 m of it) and the plausibility metrics of issue 13 (:func:`gdm_ros.metrics.plausibility`: share inside the
driven volume, road share within 3 m of the path, share 3 m or more above the road, height Wasserstein distance to
the ground truth), with the generation time in s/km, next to the stage-1 centroids, the corridor extrusion and the
ground truth itself; then the mean of every row over the drives.

Run (after ``make data``)::

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/model/tune_sampler.py \\
        --variant default= --variant clip_heights=true,clip_vertical=-1:40

Snapshots of one training run (``train.snapshot_every``) are compared by passing ``--checkpoint`` once per file;
``--trained`` adds, for a run with a weight average (``train.ema_decay``), the trained weights kept in each file.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from gdm_ros.metrics import height_above_road
from gdm_ros.evaluation.runs import RunSpec, generate, score_plausibility
from gdm_ros.evaluation.sequences import VALIDATION_SEQUENCES, load_sequence
from gdm_ros.training.checkpoints import default_checkpoint_path, load_checkpoint
from gdm_ros.config import GdmConfig, section_from_dict
from gdm_ros.datasets.synth.world import RECIPES
from gdm_ros.metrics import evaluate
from gdm_ros.stage1.paths import resample_path


def parse_variant(text: str) -> tuple[str, dict[str, dict]]:
    """``name=`` or ``[section.]key=value,...`` (tuples as ``a:b``) -> (label, {section: overrides})."""
    if text.endswith('=') and ',' not in text:
        return text[:-1], {}
    overrides: dict[str, dict] = {}
    for part in text.split(','):
        key, value = part.split('=', 1)
        section, _, key = key.rpartition('.')
        if ':' in value:
            parsed = [float(v) for v in value.split(':')]
        elif value in ('true', 'false'):
            parsed = value == 'true'
        else:
            try:
                parsed = int(value)
            except ValueError:
                try:
                    parsed = float(value)
                except ValueError:
                    parsed = value
        overrides.setdefault(section or 'sampling', {})[key] = parsed
    return text, overrides


_MEASURES = ('cd', 'iou_6', 'iou_4', 'iou_2', 'below_1m', 'road_0.5m', 'swept_volume', 'road_share', 'above_3m',
             'height_w1', 's_per_km')


def _print(r: dict) -> None:
    w1 = r['height_w1']
    print(f'{r["variant"]:45s} CD {r["cd"]:.3f}  IoU6 {r["iou_6"] * 100:.1f} IoU4 {r["iou_4"] * 100:.1f} '
          f'IoU2 {r["iou_2"] * 100:.1f}  below-1m {r["below_1m"] * 100:.1f} %  road {r["road_0.5m"] * 100:.1f} %  '
          f'swept {r["swept_volume"] * 100:.2f} %  road@path {r["road_share"] * 100:.1f} %  '
          f'>3m {r["above_3m"] * 100:.1f} %  W1 {w1:.2f} m  {r["s_per_km"]:.1f} s/km', flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--root', type=Path, default=Path('data/kitti360_synth'))
    parser.add_argument('--blocks', type=Path, default=Path('data/blocks'))
    parser.add_argument('--checkpoint', type=Path, action='append', default=[],
                        help="the method's denoiser (repeat to compare files); default: shipped")
    parser.add_argument('--trained', action='store_true',
                        help='also the trained weights of a file whose weights are an average')
    parser.add_argument('--variant', action='append', default=[],
                        help='config overrides, e.g. steps=20 or imagine.seed=1')
    parser.add_argument('--sequence', nargs='+', choices=[*VALIDATION_SEQUENCES, 'train'],
                        default=list(VALIDATION_SEQUENCES),
                        help='validation drives (rows per drive, then their mean); train: the first 6 blocks of '
                             'the training drive, to tell overfitting from other changes')
    parser.add_argument('--json', type=Path, default=None, help='also write the rows here')
    args = parser.parse_args(argv)

    files = args.checkpoint or [default_checkpoint_path()]
    models = []
    for file in files:
        loaded = load_checkpoint(file)
        models.append((file.stem if len(files) > 1 else '', loaded.model))
        trained = loaded.trained_model() if args.trained else None
        if trained is not None:
            models.append((f'{file.stem} trained', trained))
    base = GdmConfig()
    runs = [('centroids', 'centroids', base, None), ('extrusion', 'extrusion', base, None)]
    for text in args.variant or ['default=']:
        label, overrides = parse_variant(text)
        sections = {name: section_from_dict(type(getattr(base, name)),
                                            {**dataclasses.asdict(getattr(base, name)), **values}, name)
                    for name, values in overrides.items()}
        runs += [(f'{name} {label}'.strip(), 'gdm', base.replace(**sections), model) for name, model in models]

    rows = []
    for drive in args.sequence:
        if drive == 'train':
            seq = load_sequence(drive, args.root, args.blocks, RECIPES['00'].drive).head(6)
        else:
            seq = load_sequence(drive, args.root, args.blocks, VALIDATION_SEQUENCES[drive])
        stations = resample_path(seq.positions, spacing=1.0).points  # the road under every metre of path
        print(f'--- {drive} ({seq.length_km:.2f} km)')
        for label, method, cfg, model in [('ground truth', None, base, None)] + runs:
            made = None if method is None else generate(RunSpec(seq, method, 3, cfg), model)
            points = seq.gt if made is None else made.points
            h = height_above_road(points, stations, seq.ground_offset)
            seconds = 0.0 if made is None else made.seconds
            rows.append({'sequence': drive, 'variant': label, **evaluate(seq.gt, points),
                         'below_1m': float(np.mean(h < -1.0)), 'road_0.5m': float(np.mean(np.abs(h) < 0.5)),
                         **score_plausibility(seq, points, cfg), 's_per_km': seconds / seq.length_km,
                         'points': int(len(points))})
            _print(rows[-1])
    if len(args.sequence) > 1:
        print(f'--- mean of {", ".join(args.sequence)}')
        for label in dict.fromkeys(r['variant'] for r in rows):
            mine = [r for r in rows if r['variant'] == label]
            _print({'variant': label, **{k: float(np.mean([r[k] for r in mine])) for k in _MEASURES}})
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
