"""benchmarks/RESULTS.md: the paper's Table I layout filled with our measured runs, plus the paper's numbers."""
from __future__ import annotations

import json
import os
import platform
import subprocess
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

#: Table I of the paper (KITTI-360, RTX 3060 Ti): (sequence, km, mode) -> (CD, IoU 6, IoU 4, IoU 2, seconds).
PAPER_TABLE = {
    ('I', 6.4, 1): (3.5, 61.3, 50.5, 36.6, 886), ('I', 6.4, 2): (3.3, 64.5, 51.9, 37.4, 884),
    ('I', 6.4, 3): (2.4, 66.3, 53.8, 38.9, 878),
    ('II', 4.7, 1): (6.8, 47.5, 38.2, 24.8, 565), ('II', 4.7, 2): (5.9, 49.9, 40.8, 23.7, 570),
    ('II', 4.7, 3): (3.5, 63.0, 52.9, 30.9, 581),
    ('III', 1.2, 1): (5.2, 42.4, 34.0, 17.0, 176), ('III', 1.2, 2): (4.7, 45.3, 39.2, 23.5, 159),
    ('III', 1.2, 3): (3.6, 51.2, 48.5, 28.9, 179),
}

METHOD_LABELS = {
    'gdm': 'GDM (ours, fast sampler)', 'gdm_learned': 'GDM, learned centroid stage (gdm_learned.pt)',
    'gdm_ddpm': 'GDM, DDPM 1000 steps', 'centroids': 'stage-1 centroids only',
    'extrusion': 'corridor extrusion',
}


def machine() -> str:
    """CPU model and the threads torch uses, for the report header."""
    model = platform.processor() or 'unknown CPU'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return f'{model}, {os.cpu_count()} logical cores, torch threads {torch.get_num_threads()}, no GPU used'


def git_commit(repo: Path) -> str:
    """The commit of the code that ran (with '+dirty' when the work tree has changes)."""
    try:
        sha = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=repo, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'], cwd=repo,
                               capture_output=True, text=True).stdout.strip()
        return sha + ('+dirty' if dirty else '')
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def _row(r: dict[str, Any], first: bool) -> str:
    label = METHOD_LABELS.get(r['method'], r['method'])
    seq = f"{r['sequence']} | {r['length_km']:.2f} km" if first else ' | '
    return (f"| {seq} | {r['mode']} | {label} | {r['cd']:.2f} | {100 * r['iou_6']:.1f} | {100 * r['iou_4']:.1f} | "
            f"{100 * r['iou_2']:.1f} | {r['seconds']:.1f} | {r['s_per_km']:.2f} |")


def results_table(results: Iterable[dict[str, Any]]) -> str:
    """Our Table I: one block of rows per sequence, modes in order, methods in :data:`METHOD_LABELS` order."""
    order = {m: i for i, m in enumerate(METHOD_LABELS)}
    names = ['I', 'II', 'III', 'quick']
    rows = sorted(results, key=lambda r: (names.index(r['sequence']) if r['sequence'] in names else 9,
                                          r['sequence'], r['mode'], order.get(r['method'], 9)))
    lines = ['| Seq. | Path distance | Mode | Method | CD avg. [m] | IoU 6 m [%] | IoU 4 m [%] | IoU 2 m [%] '
             '| Completion time [s] | s/km |',
             '|---|---|---|---|---|---|---|---|---|---|']
    seen = set()
    for r in rows:
        lines.append(_row(r, r['sequence'] not in seen))
        seen.add(r['sequence'])
    return '\n'.join(lines)


def paper_table() -> str:
    """The paper's Table I, for reference only."""
    lines = ['| Seq. | Path distance | Mode | CD avg. [m] | IoU 6 m [%] | IoU 4 m [%] | IoU 2 m [%] | Completion time [s] |',
             '|---|---|---|---|---|---|---|---|']
    for (seq, km, mode), (cd, i6, i4, i2, t) in PAPER_TABLE.items():
        lines.append(f'| {seq} | {km} km | {mode} | {cd} | {i6} | {i4} | {i2} | {t} |')
    return '\n'.join(lines)


def speed_summary(results: list[dict[str, Any]]) -> str:
    """Fast sampler vs DDPM-1000 on every (sequence, mode) where both ran: s/km, speed-up, CD change."""
    by = {(r['sequence'], r['mode'], r['method']): r for r in results}
    lines = []
    for (seq, mode, method), r in sorted(by.items()):
        if method != 'gdm_ddpm' or (seq, mode, 'gdm') not in by:
            continue
        fast = by[(seq, mode, 'gdm')]
        lines.append(f"- Sequence {seq}, Mode {mode}: {fast['sampler']} {fast['steps']} steps "
                     f"{fast['s_per_km']:.2f} s/km vs DDPM 1000 steps {r['s_per_km']:.1f} s/km "
                     f"({r['seconds'] / fast['seconds']:.0f}x faster); CD {fast['cd']:.2f} m vs {r['cd']:.2f} m "
                     f"({100 * (fast['cd'] - r['cd']) / r['cd']:+.1f} %).")
    return '\n'.join(lines) or '- (no DDPM run in this report)'


def learned_summary(results: list[dict[str, Any]]) -> str:
    """The learned centroid stage against the paper variant, Mode 3, averaged over the main sequences (issue 8)."""
    by = {(r['sequence'], r['mode'], r['method']): r for r in results}
    seqs = [q for q in ('I', 'II', 'III') if (q, 3, 'gdm') in by and (q, 3, 'gdm_learned') in by]
    if not seqs:
        return '- (the learned centroid stage did not run in this report)'
    paper_cd = sum(by[(q, 3, 'gdm')]['cd'] for q in seqs) / len(seqs)
    learned_cd = sum(by[(q, 3, 'gdm_learned')]['cd'] for q in seqs) / len(seqs)
    paper_iou = sum(by[(q, 3, 'gdm')]['iou_2'] for q in seqs) / len(seqs)
    learned_iou = sum(by[(q, 3, 'gdm_learned')]['iou_2'] for q in seqs) / len(seqs)
    cut = 100.0 * (paper_cd - learned_cd) / paper_cd
    gain = 100.0 * (learned_iou - paper_iou)
    speed = max(by[(q, 3, 'gdm_learned')]['s_per_km'] for q in seqs)
    wins = cut >= 25.0 and gain >= 5.0 and speed <= 10.0
    lines = [f'- Mode 3, mean over sequences {", ".join(seqs)}: Chamfer {paper_cd:.2f} m (paper variant) vs '
             f'{learned_cd:.2f} m (learned), {cut:.1f} % lower; IoU 2 m {100 * paper_iou:.1f} % vs '
             f'{100 * learned_iou:.1f} %, {gain:+.1f} points; slowest learned run {speed:.1f} s/km.',
             f'- Goal (issue 8): >= 25 % lower Chamfer and >= 5 points more IoU at 2 m within 10 s/km: '
             + ('met.' if wins else f'not met (short by {max(0.0, 25.0 - cut):.1f} % of Chamfer and '
                                     f'{max(0.0, 5.0 - gain):.1f} points of IoU), so the paper variant stays the '
                                     'default.')]
    if not wins:
        lines.append('- Why (benchmarks/learned/README.md): the grid diffusion of height profiles was trained for '
                     'minutes on 29 blocks and samples too few points where no sparse return constrains it; its '
                     'height-cluster denoiser does not yet beat a uniform jitter around the raised centroids; '
                     'without sparse returns (Modes 1, 2) it imagines structures that are not there.')
    lines.append('- Its sampling temperature (0.8) was chosen on the validation drive `val`, not on these test '
                 'sequences (benchmarks/learned/README.md has the sweep).')
    return '\n'.join(lines)


def node_table(r: dict[str, Any]) -> str:
    """One run of benchmarks/node/bench_node.py (its ``--json``) as a markdown table, with the goals of issue 6."""
    def trio(stats: dict[str, float] | None, fmt: str = '{:.2f}') -> str:
        return 'n/a' if stats is None else ' / '.join(fmt.format(stats[k]) for k in ('p50', 'p95', 'max'))

    lat = r['latency_s']
    met = lat is not None and lat['p95'] <= 1.0
    complete = r['merged'] == r['poses'] and r['tiles'] >= r['tiles_expected']
    return '\n'.join([
        '| measure | result | goal |', '|---|---|---|',
        f"| drive | {r['length_km']:g} km at {r['speed']:g} m/s, nav_msgs/Path at {r['rate']:g} Hz "
        f"(sliding window of {r['window']} poses), {r['wall_s']:.0f} s wall | |",
        f"| node | `imagine_node` console script in its own process; {r['model']} ({r['checkpoint']}), "
        f"Mode {r['mode']}, {r['sampler']} {r['steps']} steps, {r['points_per_meter']:g} points/m, "
        f"{r['tile_length']:g} m tiles | |",
        f"| tiles received | {r['tiles']} (drive needs {r['tiles_expected']}), {r['points']:,} points | |",
        f"| tile latency (path message that completed the tile -> tile received), p50 / p95 / max | "
        f"{trio(lat)} s | p95 <= 1 s: {'met' if met else '**not met**'} |",
        f"| node log: tile due -> on the wire, p50 / p95 / max | {trio(r['node_latency_s'])} s | |",
        f"| node log: generation per tile, p50 / p95 / max | {trio(r['generation_s'])} s | |",
        f"| poses in the node's track at shutdown | {r['merged']:,} of {r['poses']:,} "
        f"({r['track_m']:.0f} m); {r['warnings']} warnings | input never backs up: "
        f"{'met' if complete else '**not met**'} |",
        f"| peak RSS of the node process (VmHWM) | {r['rss_mib']:.0f} MiB | <= 1 GiB: "
        f"{'met' if r['rss_mib'] <= 1024 else '**not met**'} |",
        f"| SIGINT -> exit | {r['exit_s']:.2f} s, exit code {r['exit_code']} | within 2 s: "
        f"{'met' if r['exit_s'] <= 2.0 and r['exit_code'] == 0 else '**not met**'} |",
        f"| machine | {r['cpus']} CPUs; load average (1/5/15 min) before "
        + ' / '.join(f'{x:.1f}' for x in r['load_before']) + ', after '
        + ' / '.join(f'{x:.1f}' for x in r['load_after']) + ' | |',
    ])


def node_section(path: Path) -> list[str]:
    """The imagine_node benchmark (issue 6) from the ``--json`` of benchmarks/node/bench_node.py, if it was run."""
    if not path.is_file():
        return []
    result = json.loads(path.read_text())
    return ['## imagine_node online on a simulated drive', '',
            f"Made by `{result['command']}` (this section is copied from its `--json`, "
            f"`benchmarks/node/{path.name}`); the load average says whether the machine was idle. The node's cost "
            'depends on the size of its network, not on its weights: the checkpoint named is the file that ran, '
            'which may be an earlier training of the same network than the one in the header.', '',
            node_table(result), '']


def write_results(path: Path, results: list[dict[str, Any]], *, command: str, repo: Path, checkpoint: str,
                  data_note: str, extra_sections: Iterable[str] = ()) -> None:
    """Write RESULTS.md."""
    stamp = datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    text = [
        '# Benchmark results', '',
        f'Regenerate everything in this file (numbers and pictures): `{command}`', '',
        f'- Commit: `{git_commit(repo)}`; run finished {stamp}',
        f'- Machine: {machine()}; load average when the report was written (1/5/15 min): '
        + ' / '.join(f'{x:.1f}' for x in os.getloadavg()) + ' (above 2 means other jobs shared the cores)',
        f'- Checkpoint: `{checkpoint}`',
        f'- Data: {data_note}',
        '- Completion time: wall time of the whole generation of the sequence, measured in this run. '
        'Times on this shared 2-core machine are noisy: compare ratios within one run, not across runs.', '',
        '## Table I layout, our data', '', results_table(results), '',
        '## Fast sampler vs the 1000-step DDPM', '', speed_summary(results), '',
        '## Beyond the paper: the learned centroid stage vs the paper variant', '', learned_summary(results), '',
        "## The paper's Table I (KITTI-360, RTX 3060 Ti), for reference", '',
        'Different data (real KITTI-360 vs our synthetic street worlds) and different hardware: the numbers are '
        'not comparable one to one; the layout is the same.', '', paper_table(), '',
    ]
    text.extend(extra_sections)
    text.extend(node_section(repo / 'benchmarks' / 'node' / 'results.json'))
    text += ['## Component benchmarks (each made by its own command, stated in its file)', '',
             '- `benchmarks/node/RESULTS.md`: earlier imagine_node runs and how to read them.',
             '- `benchmarks/model/README.md`: the denoiser candidates compared, sampler speed and quality.',
             '- `benchmarks/synth/STATS.md`: statistics and pictures of the synthetic street worlds.', '']
    path.write_text('\n'.join(text) + '\n')
