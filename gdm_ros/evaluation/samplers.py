"""Few-step samplers against the same model's DDPM-1000: accuracy, every plausibility figure and time, per step.

On the first blocks of every test drive, Modes 1 and 3, each sampler runs over several noise seeds (the sparse
draw stays the benchmark's): DDPM with all 1000 steps, DDIM-10 (the sampler shipped before the students), plain
DDIM and the distilled students at 4, 2 and 1 steps. A row is the mean over the seeds; a figure counts as
*within the seed spread* when its mean differs from DDPM's by no more than DDPM's own range over the seeds (max -
min, at least its last printed digit). The speed-up is DDPM's seconds over the row's, both timed in the run that
made them (whole generation: stage 1, the prior, the network, the clips, the outlier filter).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

#: (label, sampler, steps) of the rows, DDPM first: it is every row's reference.
SAMPLERS = (('DDPM 1000', 'ddpm', 1000), ('DDIM 10', 'ddim', 10), ('DDIM 4', 'ddim', 4), ('DDIM 2', 'ddim', 2),
            ('DDIM 1', 'ddim', 1), ('distilled 4', 'distilled', 4), ('distilled 2', 'distilled', 2),
            ('distilled 1', 'distilled', 1))

#: The plausibility figures compared with DDPM's seed spread: (key, column, scale, digits).
PLAUSIBILITY = (('swept_volume', 'swept %', 100.0, 2), ('road_share', 'road %', 100.0, 1),
                ('above_3m', '>3 m %', 100.0, 1), ('height_w1', 'height W1', 1.0, 2),
                ('lateral_w1', 'lateral W1', 1.0, 2), ('towers_share', 'towers %', 100.0, 2),
                ('isolated_share', 'isolated %', 100.0, 2))
ACCURACY = (('cd', 'CD [m]', 1.0, 2), ('iou_6', 'IoU 6 %', 100.0, 1), ('iou_4', 'IoU 4 %', 100.0, 1),
            ('iou_2', 'IoU 2 %', 100.0, 1))


@dataclass(frozen=True)
class SamplerRow:
    """The mean (and range) over the seeds of one sampler on one drive head and mode."""

    sequence: str
    mode: int
    label: str
    steps: int
    mean: dict[str, float]
    spread: dict[str, float]
    seconds: float
    length_km: float


def samplers_for(model: Any) -> list[tuple[str, str, int]]:
    """The rows a model can run: the distilled ones only for the students it has."""
    students = set(getattr(model, 'students', {}) or {})
    return [s for s in SAMPLERS if s[1] != 'distilled' or s[2] in students]


def run_samplers(heads: list, modes: list[int], seeds: list[int], config, model: Any,
                 run: Callable[[Any, int, int, Any, str], dict[str, Any]]) -> list[SamplerRow]:
    """Every sampler on every head and mode over ``seeds``.

    Args:
        heads: the sequences (the first blocks of the test drives).
        run: ``(sequence, mode, seed, config, tag) -> result row`` (:func:`gdm_ros.evaluation.runs.run` with a
            cache folder per tag).
    """
    rows = []
    for seq in heads:
        for mode in modes:
            for label, sampler, steps in samplers_for(model):
                sampling = dataclasses.replace(config.sampling, sampler=sampler, steps=steps)
                results = []
                for seed in seeds:
                    cfg = config.replace(sampling=sampling,
                                         imagine=dataclasses.replace(config.imagine, seed=seed))
                    results.append(run(seq, mode, seed, cfg, f'{sampler}{steps}_seed{seed}'))
                keys = [k for k, *_ in ACCURACY + PLAUSIBILITY]
                values = {k: [r[k] for r in results if r.get(k) is not None] for k in keys}
                rows.append(SamplerRow(seq.name, mode, label, steps,
                                       {k: float(np.mean(v)) for k, v in values.items() if v},
                                       {k: float(np.ptp(v)) for k, v in values.items() if v},
                                       float(np.mean([r['seconds'] for r in results])), seq.length_km))
    return rows


def _within(row: SamplerRow, ref: SamplerRow, key: str, scale: float, digits: int) -> bool:
    if key not in row.mean or key not in ref.mean:
        return True
    return abs(row.mean[key] - ref.mean[key]) * scale <= max(ref.spread[key] * scale, 10.0 ** -digits) + 1e-12


def section(rows: list[SamplerRow], picture: str | None) -> list[str]:
    """The RESULTS.md section: one table per drive head and mode, and the picture."""
    lines = ['## Few-step samplers vs the 1000-step DDPM', '', __doc__.split('\n\n', 1)[1].strip(), '']
    groups: dict[tuple[str, int], list[SamplerRow]] = {}
    for r in rows:
        groups.setdefault((r.sequence, r.mode), []).append(r)
    columns = [c for _, c, _, _ in ACCURACY + PLAUSIBILITY]
    for (seq, mode), group in groups.items():
        ref = group[0]
        lines += [f'### {seq}, Mode {mode} ({ref.length_km * 1000:.0f} m)', '',
                  '| sampler | ' + ' | '.join(columns) + ' | s/km | speed-up | CD vs DDPM | within spread |',
                  '|' + '---|' * (len(columns) + 5)]
        for r in group:
            cells = [f'{r.mean[k] * s:.{d}f}' if k in r.mean else 'n/a' for k, _, s, d in ACCURACY + PLAUSIBILITY]
            within = sum(_within(r, ref, k, s, d) for k, _, s, d in PLAUSIBILITY)
            cd = 100.0 * (r.mean['cd'] - ref.mean['cd']) / ref.mean['cd']
            lines.append(f'| {r.label} | ' + ' | '.join(cells) + f' | {r.seconds / r.length_km:.2f} | '
                         f'{ref.seconds / r.seconds:.0f}x | {cd:+.1f} % | {within} / {len(PLAUSIBILITY)} |')
        lines.append('')
    if picture:
        lines += [f'![CD and time per sampler]({picture})', '']
    return lines


def picture(out: Path, rows: list[SamplerRow]) -> Path:
    """CD against seconds per km (log), one panel per mode, a line per drive head through its samplers."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    modes = sorted({r.mode for r in rows})
    fig, axes = plt.subplots(1, len(modes), figsize=(5.5 * len(modes), 4.2), squeeze=False)
    markers = {'DDPM': 'o', 'DDIM': 's', 'distilled': '*'}
    for ax, mode in zip(axes[0], modes):
        for seq in dict.fromkeys(r.sequence for r in rows if r.mode == mode):
            group = [r for r in rows if r.mode == mode and r.sequence == seq]
            line, = ax.plot([], [], '-', lw=0.6, label=seq)
            for family, marker in markers.items():
                pts = [r for r in group if r.label.startswith(family)]
                ax.plot([r.seconds / r.length_km for r in pts], [r.mean['cd'] for r in pts], marker,
                        color=line.get_color(), ms=7 if marker == '*' else 5, ls='none')
                for r in pts:
                    ax.annotate(str(r.steps), (r.seconds / r.length_km, r.mean['cd']), fontsize=6,
                                xytext=(3, 3), textcoords='offset points')
        ax.set_xscale('log')
        ax.set_xlabel('generation [s/km], log')
        ax.set_ylabel('CD [m]')
        ax.set_title(f'Mode {mode}: o DDPM, s DDIM, * distilled (label: steps)', fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, which='both')
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
