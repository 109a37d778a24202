"""The benchmark's sampler comparison: rows per sampler over seeds, DDPM's spread as the yardstick, the picture."""
from __future__ import annotations

from dataclasses import dataclass

from gdm_ros.config import GdmConfig
from gdm_ros.evaluation.samplers import ACCURACY, PLAUSIBILITY, SamplerRow, picture, run_samplers, samplers_for, \
    section


@dataclass
class _Head:
    name: str = 'III (first 150 m)'
    length_km: float = 0.15


class _WithStudents:
    students = {2: object()}


def _figures(cd: float, towers: float) -> dict[str, float]:
    values = {k: 0.5 for k, *_ in ACCURACY + PLAUSIBILITY}
    values.update(cd=cd, towers_share=towers)
    return values


def test_rows_are_means_over_the_seeds_and_name_only_the_students_a_model_has():
    assert [s[0] for s in samplers_for(object())] == ['DDPM 1000', 'DDIM 10', 'DDIM 4', 'DDIM 2', 'DDIM 1']
    assert [s[0] for s in samplers_for(_WithStudents())][-1] == 'distilled 2'
    seen = []

    def run(seq, mode, seed, cfg, tag):
        seen.append((mode, seed, cfg.sampling.sampler, cfg.sampling.steps, cfg.imagine.seed, tag))
        return {**_figures(2.0 + seed / 10, 0.01), 'seconds': cfg.sampling.steps / 100}

    rows = run_samplers([_Head()], [1, 3], [0, 2], GdmConfig(), _WithStudents(), run)
    assert len(rows) == 2 * 6 and rows[0].label == 'DDPM 1000'
    assert rows[0].mean['cd'] == 2.1 and abs(rows[0].spread['cd'] - 0.2) < 1e-12 and rows[0].seconds == 10.0
    assert ('distilled', 2, 2, 'distilled2_seed2') in {(s[2], s[3], s[4], s[5]) for s in seen}


def test_the_section_counts_the_figures_within_ddpms_spread():
    def row(label, steps, cd, towers, seconds):
        mean = _figures(cd, towers)
        spread = {k: 0.0 for k in mean}
        spread.update(cd=0.1, towers_share=0.002)
        return SamplerRow('II (first 150 m)', 3, label, steps, mean, spread, seconds, 0.15)

    rows = [row('DDPM 1000', 1000, 2.0, 0.010, 60.0), row('distilled 2', 2, 2.03, 0.011, 0.2),
            row('DDIM 1', 1, 2.2, 0.030, 0.15)]
    text = '\n'.join(section(rows, 'samplers.png'))
    assert '### II (first 150 m), Mode 3 (150 m)' in text
    distilled = next(line for line in text.splitlines() if line.startswith('| distilled 2 |'))
    assert '| 300x | +1.5 % | 7 / 7 |' in distilled
    one = next(line for line in text.splitlines() if line.startswith('| DDIM 1 |'))
    assert '| 400x | +10.0 % | 6 / 7 |' in one  # towers 3.00 % against 1.00 +- 0.20
    assert '![CD and time per sampler](samplers.png)' in text


def test_the_picture_is_written(tmp_path):
    rows = [SamplerRow('I', mode, label, steps, _figures(cd, 0.0), _figures(0.0, 0.0), s, 0.15)
            for mode in (1, 3) for label, steps, cd, s in (('DDPM 1000', 1000, 2.0, 60.0), ('DDIM 10', 10, 2.01, 1.0),
                                                           ('distilled 1', 1, 2.02, 0.1))]
    out = picture(tmp_path / 'samplers.png', rows)
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and out.stat().st_size > 10_000
