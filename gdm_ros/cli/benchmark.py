"""gdm_benchmark: the paper's Table I on our data, with baselines, pictures and benchmarks/RESULTS.md.

Runs Modes 1, 2, 3 of the shipped model (fast sampler) and the baselines (stage-1 centroids alone, corridor
extrusion) on test sequences I, II, III; on the first ``--ddpm-blocks`` blocks of the ``--ddpm`` sequences every
sampler (DDPM-1000, DDIM 10/4/2/1, the distilled students) over ``--sampler-seeds`` (evaluation/samplers.py); the
any-shape experiment and Mode 1 on the real KITTI odometry paths, and, after Table I, Modes 1 and 3 of every method on
the held-out validation and IV drives block by block, per street style and per sensor profile, Mode 3 over
several sparse draws (``--held-out-seeds``; skipped with one line where ``--root``/``--blocks`` lack those
drives); each run is cached under ``--cache`` so that rerunning one row is cheap. Every run is scored by CD
and IoU and by the plausibility metrics (swept volume, road share at the path, height profile), next to the
ground truth's own values. ``--quick`` makes a 300 m synthetic drive in a temporary folder and runs the pipeline
end to end on it (a check of correctness, not of speed); it prints the table and writes nothing.

RESULTS.md, its pictures and the cache go to ``--out`` (default ./benchmark_results, relative to the current
folder); where ``--out`` holds the component benchmarks' pages (node/, soak/, imagine/ RESULTS.md, as the
checkout's benchmarks/ does), RESULTS.md copies their current tables and lists them.

Example (``make benchmark``, what benchmarks/RESULTS.md was made with, from the repository root):
    gdm_benchmark --out benchmarks --root data/kitti360_synth --blocks data/blocks --real-dir ../shared/data/real
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from gdm_ros.cli.common import report_user_error
from gdm_ros.errors import GdmError
from gdm_ros.evaluation.report import SEQUENCE_METHODS

QUICK_LENGTH = 300.0
#: Real-path pictures shown in RESULTS.md (the first sequences); the others are drawn in a temporary folder.
REAL_PATH_PICTURES = 3


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='gdm_benchmark', description=__doc__.split('\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument('--root', type=Path, default=Path('data') / 'kitti360_synth',
                   help='KITTI-360-layout root of the test drives (gdm_synth; default: data/kitti360_synth)')
    p.add_argument('--blocks', type=Path, default=Path('data') / 'blocks',
                   help='block maps (gdm_blocks; default: data/blocks)')
    p.add_argument('--checkpoint', type=Path, default=None, help='denoiser checkpoint (default: the shipped one)')
    p.add_argument('--config', type=Path, default=None, help='YAML config overriding the checkpoint config')
    p.add_argument('--sequences', nargs='+', default=['I', 'II', 'III'], choices=['I', 'II', 'III'])
    p.add_argument('--modes', nargs='+', type=int, default=[1, 2, 3], choices=[1, 2, 3])
    p.add_argument('--methods', nargs='+', default=list(SEQUENCE_METHODS), choices=SEQUENCE_METHODS,
                   help='methods run on every sequence and mode')
    p.add_argument('--ddpm', nargs='*', default=['I', 'II', 'III'], choices=['I', 'II', 'III'],
                   help='sequences on whose first --ddpm-blocks blocks every sampler runs (Modes 1 and 3) against '
                        'the 1000-step DDPM: steps vs accuracy, plausibility and time')
    p.add_argument('--ddpm-blocks', type=int, default=1, help='150 m blocks used for the sampler comparison')
    p.add_argument('--sampler-seeds', nargs='+', type=int, default=[0, 1, 2],
                   help='noise seeds of every sampler in that comparison (the spread is DDPM\'s over them)')
    p.add_argument('--sparse-per-block', type=int, default=50, help='Mode 3 sparse returns per 150 m block')
    p.add_argument('--seed', type=int, default=0, help='seed of the sparse draw and of generation')
    p.add_argument('--steps', type=int, default=None, help='fast-sampler steps (default: the config\'s)')
    p.add_argument('--out', type=Path, default=Path('benchmark_results'),
                   help='where RESULTS.md and its PNGs go (default: ./benchmark_results)')
    p.add_argument('--cache', type=Path, default=None, help='per-run cache (default: OUT/cache)')
    p.add_argument('--real-dir', type=Path, default=None,
                   help='real trajectories (Mode 1 on KITTI odometry paths; skipped when not given or absent)')
    p.add_argument('--no-anyshape', action='store_true', help='skip the any-shape experiment')
    p.add_argument('--held-out-seeds', nargs='+', type=int, default=[0, 1, 2],
                   help='Mode 3 sparse draws of the per-style and per-profile section on the validation and IV '
                        'drives (default: 0 1 2)')
    p.add_argument('--no-held-out', action='store_true',
                   help='skip the per-style and per-profile section (validation and IV drives)')
    p.add_argument('--quick', action='store_true', help='a 300 m synthetic drive, end to end (< 2 minutes)')
    return p


def _quick_sequence(tmp: Path):
    """A short synthetic drive with its block maps, made from scratch (the --quick benchmark)."""
    from gdm_ros.evaluation.sequences import load_sequence
    from gdm_ros.config import BlocksConfig
    from gdm_ros.datasets.blocks import build_blocks
    from gdm_ros.datasets.kitti360 import Kitti360Drive
    from gdm_ros.datasets.synth.lidar import LidarModel
    from gdm_ros.datasets.synth.world import DriveRecipe, write_drive

    recipe = DriveRecipe(99, 'quick', (('procedural', 7, QUICK_LENGTH),), scene_seed=7, scan_spacing=4.0)
    root, blocks = tmp / 'root', tmp / 'blocks'
    write_drive(root, recipe, lidar=LidarModel(beams=32, azimuth_step_deg=0.8), pushbroom=None, progress=True)
    drive = Kitti360Drive(root, 99)
    build_blocks(drive, blocks / drive.name, BlocksConfig(num_points=20000), progress=True)
    return load_sequence('quick', root, blocks, 99)


def _specs(args, sequences, config) -> list:
    from gdm_ros.evaluation.runs import RunSpec

    specs = []
    for seq in sequences:
        for mode in args.modes:
            for method in args.methods:
                specs.append(RunSpec(seq, method, mode, config, args.sparse_per_block, args.seed))
    return specs


def run_benchmark(args) -> list[dict[str, Any]]:
    """Everything the CLI does; returns the result rows (also written to RESULTS.md)."""
    import dataclasses

    import torch

    from gdm_ros.evaluation import figures, report, runs
    from gdm_ros.evaluation.sequences import TEST_SEQUENCES, load_sequence
    from gdm_ros.config import SamplingConfig, load_config
    from gdm_ros.provenance import git_commit
    from gdm_ros.training.checkpoints import default_checkpoint_path, load_checkpoint

    if torch.get_num_threads() > 2:
        torch.set_num_threads(2)  # the budget is stated for 2 cores
    commit = git_commit(short=True)  # before the run's own pictures change the tree
    ckpt_path = args.checkpoint or default_checkpoint_path()
    loaded = load_checkpoint(ckpt_path)
    # the sampling section is run time: the product's defaults, not those the checkpoint was trained beside
    config = load_config(args.config) if args.config else loaded.config.replace(sampling=SamplingConfig())
    config = config.replace(imagine=dataclasses.replace(config.imagine, seed=args.seed))
    if args.steps is not None:
        config = config.replace(sampling=dataclasses.replace(config.sampling, steps=args.steps))
    digest = runs.file_digest(Path(ckpt_path))
    legend = report.plausibility_legend(config.vehicle.half_width, config.vehicle.height)
    if args.quick:
        with tempfile.TemporaryDirectory(prefix='gdm_quick_') as tmp:
            args.ddpm = []
            _, results = _score(args, [_quick_sequence(Path(tmp))], config, loaded.model, digest, None, runs)
        print(report.results_table(results))
        print(legend)
        return results
    sequences = [load_sequence(name, args.root, args.blocks, TEST_SEQUENCES[name]) for name in args.sequences]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache) if args.cache is not None else out / 'cache'
    specs, results = _score(args, sequences, config, loaded.model, digest, cache, runs)
    extra = _samplers(args, out, sequences, config, loaded.model, digest, cache, runs)
    extra += _figures(out, sequences, specs, cache, figures, runs)
    if not args.no_held_out:
        extra += _held_out(args, out, config, loaded.model, digest, cache, figures, runs)
    if not args.no_anyshape:
        extra += _anyshape(out, config, loaded.model)
    extra += _real_paths(out, config, loaded.model, args.real_dir)
    report.write_results(out / 'RESULTS.md', results, command='make benchmark', commit=commit,
                         checkpoint=f'{Path(ckpt_path).name} (sha256 {digest[:12]})',
                         data_note=_data_note(sequences), legend=legend, extra_sections=extra)
    return results


def _score(args, sequences, config, model, digest: str, cache: Path | None, runs) -> tuple[list, list[dict[str, Any]]]:
    """Run (or read from the cache) every run of ``sequences``; the ground truth's own row per scored sequence."""
    specs = _specs(args, sequences, config)
    results = [runs.run(spec, model, digest, cache) for spec in tqdm(specs, desc='benchmark', unit='run')]
    scored = list({id(spec.sequence): spec.sequence for spec in specs}.values())
    return specs, results + [runs.ground_truth_row(seq, config) for seq in scored]


def _samplers(args, out: Path, sequences, config, model, digest: str, cache: Path, runs) -> list[str]:
    """Every sampler against DDPM-1000 on the heads of the ``--ddpm`` sequences (:mod:`gdm_ros.evaluation.samplers`)."""
    from gdm_ros.evaluation import samplers

    heads = [seq.head(args.ddpm_blocks) for seq in sequences if seq.name in args.ddpm]
    if not heads:
        return []
    total = len(heads) * 2 * len(samplers.samplers_for(model)) * len(args.sampler_seeds)
    bar = tqdm(total=total, desc='samplers', unit='run')

    def run_one(seq, mode, seed, cfg, tag):
        bar.update(1)
        spec = runs.RunSpec(seq, 'gdm', mode, cfg, args.sparse_per_block, args.seed)
        return runs.run(spec, model, digest, cache / 'samplers' / tag)

    rows = samplers.run_samplers(heads, [1, 3], list(args.sampler_seeds), config, model, run_one)
    bar.close()
    picture = samplers.picture(out / 'samplers.png', rows)
    return samplers.section(rows, picture.name)


def _data_note(sequences) -> str:
    parts = [f'{s.name}: {s.drive}, {s.length_km:.2f} km, {len(s.block_points)} blocks, {len(s.gt):,} GT points'
             for s in sequences]
    return ('synthetic street worlds in KITTI-360 layout (gdm_synth, see benchmarks/synth/), block maps by '
            'gdm_blocks; ' + '; '.join(parts))


def _figures(out: Path, sequences, specs, cache: Path, figures, runs) -> list[str]:
    lines = ['## Pictures', '']
    for seq in sequences:
        mode_maps = {}
        for spec in specs:
            if spec.sequence is seq and spec.method == 'gdm':
                mode_maps[f'Mode {spec.mode}'] = runs.load_cached_map(cache, spec)
        top = figures.top_views(out / f'top_{seq.name}.png', seq.gt, mode_maps, seq.positions, seq.ground_offset,
                                f'Sequence {seq.name} ({seq.length_km:.1f} km): ground truth vs GDM per mode')
        lines.append(f'![top view {seq.name}]({top.name})')
        m3 = [s for s in specs if s.sequence is seq and s.method == 'gdm' and s.mode == 3]
        if m3:
            imagined = runs.load_cached_map(cache, m3[0])
            err = figures.error_map(out / f'error_{seq.name}_mode3.png', seq.gt, imagined, seq.positions,
                                    f'Sequence {seq.name}, Mode 3: distance to ground truth')
            vehicle = (m3[0].config.vehicle.half_width, m3[0].config.vehicle.height)
            section = figures.cross_section(out / f'section_{seq.name}_mode3.png', seq.gt, imagined, seq.positions,
                                            seq.ground_offset, f'Sequence {seq.name}, Mode 3: cross-section density '
                                            '(ground truth | imagined)', vehicle=vehicle)
            lines += [f'![error map {seq.name}]({err.name})', f'![cross-section {seq.name}]({section.name})']
        lines.append('')
    return lines


def _held_out(args, out: Path, config, model, digest: str, cache: Path, figures, runs) -> list[str]:
    """The validation and IV drives per street style and per sensor profile (:mod:`gdm_ros.evaluation.styles`):
    tables, and one picture per style."""
    from gdm_ros.evaluation import styles

    t0 = time.perf_counter()
    lines = ['## Held-out streets and sensors: per style and per sensor profile', '']
    found: dict[str, list] = {}
    missing: list[str] = []
    for split in styles.HELD_OUT_SPLITS:
        blocks, absent = styles.load_held_out(args.root, args.blocks, split)
        missing += absent
        if blocks:
            found[split] = blocks
    if not found:
        return lines + [f'Skipped: none of the validation and IV drives ({", ".join(missing)}) has poses and block '
                        f'maps in {args.root} and {args.blocks} (`make data` writes both).', '']
    held_cache = cache / 'held_out'

    def run_one(seq, method, mode, seed, tag):
        spec = runs.RunSpec(seq, method, mode, config, args.sparse_per_block, seed)
        return runs.run(spec, model, digest, held_cache / tag)

    def truth(seq):
        return runs.ground_truth_row(seq, config)

    every = [b for blocks in found.values() for b in blocks]
    total = len(every) * (1 + len(args.methods) * (1 + len(args.held_out_seeds)))
    bar = tqdm(total=total, desc='held-out blocks', unit='run')

    def counted(fn):
        def wrapped(*a):
            bar.update(1)
            return fn(*a)
        return wrapped

    rows = {split: styles.run_blocks(blocks, args.methods, args.held_out_seeds, args.seed, counted(run_one),
                                     counted(truth)) for split, blocks in found.items()}
    bar.close()
    lines += [styles.legend(args.held_out_seeds, args.sparse_per_block), '']
    if missing:
        lines += [f'Drives absent from {args.root} / {args.blocks}, left out: {", ".join(missing)}.', '']
    for split, title in styles.HELD_OUT_SPLITS.items():
        if split not in rows:
            continue
        drives = sorted({b.drive_sequence for b in found[split]}, key=list(styles.SPLITS[split]).index)
        lines += [f'### {title}', '', f'Drives: {", ".join(drives)}.', '',
                  styles.held_out_table(rows[split], 'style', 'Style'), '',
                  styles.held_out_table(rows[split], 'profile', 'Profile'), '']
    picture_method = 'gdm' if 'gdm' in args.methods else args.methods[0]
    seed = args.held_out_seeds[0]
    pictures = []
    for style, b in styles.picture_blocks(every).items():
        spec = runs.RunSpec(b.sequence, picture_method, 3, config, args.sparse_per_block, seed)
        imagined = runs.load_cached_map(held_cache / f'mode3_seed{seed}', spec)
        label = styles.METHOD_LABELS.get(picture_method, picture_method)
        png = figures.top_views(out / f'style_{style}.png', b.sequence.gt, {f'Mode 3, {label}': imagined},
                                b.sequence.positions, b.sequence.ground_offset,
                                f'{style} ({b.drive_sequence}, {b.s_range[0]:.0f}-{b.s_range[1]:.0f} m, '
                                f'{b.profile}): ground truth vs Mode 3 (draw {seed})',
                                sparse=b.sequence.sparse(args.sparse_per_block, seed))
        pictures.append(f'![{style}]({png.name})')
    lines += ['### One block per style: ground truth vs Mode 3', '', *pictures, '',
              f'This section took {time.perf_counter() - t0:.0f} s (cached runs are read, not run again).', '']
    return lines


def _anyshape(out: Path, config, model) -> list[str]:
    """The model on the four outlines of the paper's any-shape experiment."""
    from gdm_ros.evaluation.anyshape import run_anyshape

    rows = run_anyshape(out, config, model)
    lines = ['## Any-shape experiment (paper Sec. IV-C)', '',
             'Noisy maps P_T (centroids every 1 m + standard Gaussian noise) of four outlines, denoised by the model '
             '(Mode 1 sampler settings). Heights: 5th / 95th percentile of the denoised points.', '',
             '| shape | points | time [s] | z p5 [m] | z p95 [m] | picture |',
             '|---|---|---|---|---|---|']
    for r in rows:
        lines.append(f"| {r['shape']} | {r['points']:,} | {r['seconds']:.1f} | {r['z_p5']:.2f} "
                     f"| {r['z_p95']:.2f} | ![{r['shape']}]({r['png']}) |")
    return lines + ['']


def _real_paths(out: Path, config, model, real_dir: Path | None) -> list[str]:
    from gdm_ros.evaluation.real_paths import run_real_path

    if real_dir is None:
        return ['## Real paths', '', 'Skipped: no --real-dir given.', '']
    folder = Path(real_dir) / 'kitti_odometry_gt_poses'
    files = sorted(folder.glob('[0-9][0-9].txt')) if folder.is_dir() else []
    if not files:
        return ['## Real paths', '', f'Skipped: {folder} is absent.', '']
    with tempfile.TemporaryDirectory(prefix='gdm_real_paths_') as unshown:  # pictures the page does not show
        rows = [run_real_path(f, out if k < REAL_PATH_PICTURES else Path(unshown), config, model)
                for k, f in enumerate(tqdm(files, desc='real paths', unit='path'))]
    lines = ['## Mode 1 on real KITTI odometry paths (no ground truth map)', '',
             'Coverage: share of 1 m cells within 0.75 w of the path holding a centroid (holes at turns lower it); '
             'max centroids per cell > 1 would be a pile-up where the path revisits a place.', '',
             '| sequence | km | time [s] | s/km | points | coverage [%] | max centroids per cell | p99 lateral [m] |',
             '|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append(f"| {r['sequence']} | {r['km']:.2f} | {r['seconds']:.1f} | {r['s_per_km']:.2f} | "
                     f"{r['points']:,} | {100 * r['coverage']:.1f} | {r['max_centroids_per_cell']} | "
                     f"{r['p99_lateral']:.1f} |")
    total_km = sum(r['km'] for r in rows)
    total_s = sum(r['seconds'] for r in rows)
    lines += ['', f'All {len(rows)} paths: {total_km:.1f} km in {total_s:.0f} s ({total_s / total_km:.2f} s/km).', '']
    lines += [f'![{r["sequence"]}]({r["png"]})' for r in rows[:REAL_PATH_PICTURES]]
    return lines + ['']


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    t0 = time.perf_counter()
    try:
        run_benchmark(args)
    except GdmError as exc:
        return report_user_error('gdm_benchmark', exc)
    print(f'benchmark finished in {time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
