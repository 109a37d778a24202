"""Benchmark the learned centroid stage against the paper variant on sequences I, II, III (benchmarks/learned/).

Runs ``gdm_learned`` through :func:`gdm_ros.evaluation.runs.run` (same sequences, sparse draws, seed and cache as
``gdm_benchmark``) and compares it with the cached ``gdm`` (paper variant) rows of the same cache.

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benchmarks/learned/run_learned.py --modes 3 1 2
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')

import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--root', type=Path, default=REPO / 'data' / 'kitti360_synth')
    p.add_argument('--blocks', type=Path, default=REPO / 'data' / 'blocks')
    p.add_argument('--cache', type=Path, default=REPO / 'benchmarks' / 'cache')
    p.add_argument('--sequences', nargs='+', default=['I', 'II', 'III'])
    p.add_argument('--modes', nargs='+', type=int, default=[3, 1, 2])
    p.add_argument('--learned-checkpoint', type=Path, default=None)
    p.add_argument('--centroid-checkpoint', type=Path, default=None)
    p.add_argument('--out', type=Path, default=REPO / 'benchmarks' / 'learned' / 'results.json')
    args = p.parse_args()
    torch.set_num_threads(2)
    from gdm_ros.evaluation import runs
    from gdm_ros.evaluation.sequences import TEST_SEQUENCES, load_sequence
    from gdm_ros.centroid_stage import default_centroid_checkpoint_path, default_learned_checkpoint_path
    from gdm_ros.checkpoints import load_checkpoint

    paper = load_checkpoint(None)
    learned_path = args.learned_checkpoint or default_learned_checkpoint_path()
    stage_path = args.centroid_checkpoint or default_centroid_checkpoint_path()
    learned = load_checkpoint(learned_path)
    config = paper.config.replace(imagine=dataclasses.replace(paper.config.imagine, seed=0))
    if args.centroid_checkpoint is not None:
        config = config.replace(imagine=dataclasses.replace(config.imagine, centroid_checkpoint=str(stage_path)))
    digest = runs.file_digest(Path(learned_path)) + runs.file_digest(Path(stage_path))[:16]
    rows = []
    for mode in args.modes:
        for name in args.sequences:
            seq = load_sequence(name, args.root, args.blocks, TEST_SEQUENCES[name])
            spec = runs.RunSpec(seq, 'gdm_learned', mode, config, 50, 0)
            r = runs.run(spec, learned.model, digest, args.cache)
            ref_path = args.cache / name / f'gdm_mode{mode}.json'
            ref = json.loads(ref_path.read_text()) if ref_path.is_file() else None
            rows.append({'learned': r, 'paper': ref})
            msg = (f"{name} mode {mode}: learned cd {r['cd']:.3f} iou2 {r['iou_2']:.3f} {r['s_per_km']:.2f} s/km")
            if ref:
                msg += f" | paper cd {ref['cd']:.3f} iou2 {ref['iou_2']:.3f} {ref['s_per_km']:.2f} s/km"
            print(msg, flush=True)
            args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
