"""The benchmark: run bookkeeping on a hand-made sequence, and the --quick pipeline end to end."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.evaluation.report import results_table
from gdm_ros.evaluation.runs import RunSpec, fingerprint, generate, ground_truth_row, run
from gdm_ros.evaluation.sequences import Sequence
from gdm_ros.config import GdmConfig
from gdm_ros.metrics import evaluate


def _street(length: float = 200.0) -> Sequence:
    """A straight street: road out to 8 m each side, facades 8 m high at +-12 m, path frame 2 m above the road."""
    rng = np.random.default_rng(5)
    n = 20000
    x = rng.uniform(0, length, n)
    road = np.stack([x, rng.uniform(-8, 8, n), np.zeros(n)], axis=1)
    side = np.where(rng.random(n) < 0.5, -12.0, 12.0)
    wall = np.stack([x, side, rng.uniform(0, 8, n)], axis=1)
    gt = np.concatenate([road, wall])
    blocks = [gt[(gt[:, 0] >= a) & (gt[:, 0] < a + 100)] for a in (0.0, 100.0)]
    s = np.arange(0.0, length, 0.5)
    positions = np.stack([s, np.zeros_like(s), np.full_like(s, 2.0)], axis=1)
    return Sequence('quick', 'hand_made', positions, 2.0, gt, blocks)


def test_sparse_draw_is_seeded_and_from_the_ground_truth():
    seq = _street()
    a, b = seq.sparse(50, 3), seq.sparse(50, 3)
    assert len(a) == 100 and np.array_equal(a, b)
    assert not np.array_equal(a, seq.sparse(50, 4))
    gt_rows = {tuple(p) for p in seq.gt}
    assert all(tuple(p) in gt_rows for p in a)


def test_run_scores_the_generated_map_and_caches_it(tmp_path):
    seq = _street()
    spec = RunSpec(seq, 'extrusion', 3, GdmConfig())
    first = run(spec, None, 'none', tmp_path)
    expected = evaluate(seq.gt, generate(spec, None).points)
    assert first['cd'] == pytest.approx(expected['cd'])
    assert first['iou_2'] == pytest.approx(expected['iou_2'])
    assert first['s_per_km'] == pytest.approx(first['seconds'] / 0.1995, rel=0.01)
    assert first['swept_volume'] == 0.0  # the extrusion's ground band lies at road height, its walls at +-w
    assert 0.0 < first['road_share'] <= 1.0 and first['height_w1'] > 0.0
    again = run(spec, None, 'none', tmp_path)
    assert again == first  # served from the cache
    other = RunSpec(seq, 'extrusion', 1, GdmConfig())
    assert fingerprint(other, 'none') != fingerprint(spec, 'none')


def test_mode3_widths_follow_the_walls_and_beat_mode1():
    """On a 12 m wide street the Mode 3 widths find the facades and the extrusion scores better than Mode 1."""
    seq = _street()
    m1 = run(RunSpec(seq, 'extrusion', 1, GdmConfig()), None, 'none', None)
    m3 = run(RunSpec(seq, 'extrusion', 3, GdmConfig()), None, 'none', None)
    assert m3['cd'] < m1['cd']
    table = results_table([m1, m3])
    assert table.count('corridor extrusion') == 2


def test_ground_truth_row_holds_its_own_plausibility_and_heads_the_table():
    seq = _street()
    gt = ground_truth_row(seq, GdmConfig())
    road = np.abs(seq.gt[:, 2]) <= 0.5
    assert gt['swept_volume'] == 0.0 and gt['height_w1'] == 0.0
    assert gt['road_share'] == 1.0  # within 3 m of the path there is only road
    assert gt['above_3m'] == pytest.approx(float(np.mean(seq.gt[:, 2] >= 3.0)))
    assert gt['height_band_1'] == pytest.approx(float(np.mean(road)))
    m3 = run(RunSpec(seq, 'extrusion', 3, GdmConfig()), None, 'none', None)
    lines = results_table([m3, gt]).splitlines()
    assert 'swept volume [%]' in lines[0] and 'height W1 [m]' in lines[0]
    assert '| - | ground truth (its own values) | n/a |' in lines[2] and '| 0.00 | 100.0 |' in lines[2]
    assert 'corridor extrusion' in lines[3]


def test_quick_benchmark_end_to_end(tmp_path, capsys):
    from gdm_ros.training.checkpoints import default_checkpoint_path
    from gdm_ros.cli.benchmark import main

    if not default_checkpoint_path().is_file():
        pytest.fail('the shipped checkpoint is missing')
    assert main(['--quick', '--steps', '2', '--out', str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith('|') and 'km' not in line[:3]]
    assert 'swept volume [%]' in rows[0] and 'road at path [%]' in rows[0] and 'height bands [%]' in rows[0]
    for mode in (1, 2, 3):
        for label in ('GDM (ours, fast sampler)', 'stage-1 centroids only', 'corridor extrusion'):
            assert any(f'| {mode} | {label} |' in r for r in rows), (mode, label)
    truth = [r for r in rows if 'ground truth (its own values)' in r]
    assert len(truth) == 1 and '| 0.00 |' in truth[0]  # no ground-truth point inside the driven volume
    cells = [r.split('|') for r in rows[2:]]
    assert all(len(c) == len(rows[0].split('|')) and 'n/a' not in c[11] for c in cells)  # every swept value


def _node_result(**changes) -> dict:
    base = {'command': '.venv/bin/python benchmarks/node/bench_node.py --length 10000', 'length_km': 10.0,
            'speed': 10.0, 'rate': 20.0, 'window': 100, 'wall_s': 1000.0, 'model': 'checkpoint',
            'checkpoint': 'gdm_default.pt', 'mode': 1, 'sampler': 'ddim', 'steps': 10, 'tile_length': 30.0,
            'points_per_meter': 333.3, 'tiles': 333, 'tiles_expected': 333, 'points': 3_300_000, 'poses': 20001,
            'merged': 20001, 'track_m': 10000.0, 'latency_s': {'p50': 0.2, 'p95': 0.4, 'max': 0.9, 'n': 333},
            'node_latency_s': None, 'generation_s': None, 'warnings': 0, 'rss_mib': 700.0, 'exit_s': 0.6,
            'exit_code': 0, 'cpus': 2, 'load_before': [0.1, 0.2, 0.3], 'load_after': [0.5, 0.6, 0.7]}
    return {**base, **changes}


def test_node_table_states_each_goal(tmp_path):
    from gdm_ros.evaluation.report import node_section, node_table

    good = node_table(_node_result())
    assert good.count('met') == 4 and 'not met' not in good and '0.20 / 0.40 / 0.90 s' in good
    bad = node_table(_node_result(latency_s={'p50': 0.5, 'p95': 3.0, 'max': 9.0, 'n': 333}, merged=19000,
                                  rss_mib=1500.0, exit_s=5.0))
    assert bad.count('**not met**') == 4
    assert node_section(tmp_path) == []
    import json
    (tmp_path / 'results.json').write_text(json.dumps(_node_result()))
    (tmp_path / 'results_20mps.json').write_text(json.dumps(_node_result(speed=20.0, command='bench 20 m/s')))
    section = '\n'.join(node_section(tmp_path))
    assert section.startswith('## imagine_node') and 'bench_node.py --length 10000' in section
    assert 'bench 20 m/s' in section and section.count('| measure | result | goal |') == 2


def test_soak_section_copies_the_goals_and_rows_of_the_soak_results(tmp_path):
    from gdm_ros.evaluation.report import soak_section

    assert soak_section(tmp_path) == []
    (tmp_path / 'RESULTS.md').write_text('\n'.join([
        '# imagine_node soak: a 100 km run', '', '```bash',
        '.venv/bin/python benchmarks/soak/bench_soak.py --length 100000', '```', '', 'Node: ...', 'Code: abc1234.', '',
        '## Goals (issue 15, item 4), judged on this run', '', '| goal | measured | verdict |', '|---|---|---|',
        '| 0 tiles lost | 0 | met |', '', '## Per 10 km', '', '| km | VmRSS |', '|---|---|', '| 0-10 | 500 |', '',
        '## Totals', '', '- tiles: 3300', '']))
    section = '\n'.join(soak_section(tmp_path))
    assert section.startswith('## imagine_node soak: a 100 km run (issue 15)')
    assert '`.venv/bin/python benchmarks/soak/bench_soak.py --length 100000`' in section
    assert '### Goals' in section and '| 0 tiles lost | 0 | met |' in section and '| 0-10 | 500 |' in section
    assert 'Totals' not in section and 'tiles: 3300' not in section
    assert 'Code: abc1234.' in section  # the node code the soak ran, which may be older than the report


def test_long_path_section_states_the_peak_rss_ratio_of_each_results_file(tmp_path):
    import json

    from gdm_ros.evaluation.report import long_path_section

    assert long_path_section(tmp_path) == []

    def result(cmd: str, peaks: tuple[float, float]) -> str:
        runs = [{'km': km, 'command': cmd, 'peak_rss_mb': peak, 's_per_km': 3.0} for km, peak in zip((20, 200), peaks)]
        return json.dumps({'runs': runs, 'peak_rss_ratio': {'short_km': 20, 'long_km': 200,
                                                            'ratio': round(peaks[1] / peaks[0], 3)}})

    (tmp_path / 'results.json').write_text(result('-m gdm_ros.cli.imagine p.npy --stage1-only', (70.0, 95.0)))
    (tmp_path / 'results_model.json').write_text(result('-m gdm_ros.cli.imagine p.npy', (390.0, 400.0)))
    (tmp_path / 'results_big.json').write_text(result('-m gdm_ros.cli.imagine p.npy', (300.0, 400.0)))
    section = '\n'.join(long_path_section(tmp_path))
    assert section.startswith('## gdm_imagine on long paths (issue 15)')
    assert 'stage 1 only' in section and '1.36 (no goal: a stress case' in section
    assert 'the shipped model' in section and '1.03 (goal <= 1.2: met)' in section
    assert '| 200 km | 400.0 MB | 3.00 s/km |' in section and '1.33 (goal <= 1.2: **not met**)' in section


def test_cross_section_picture(tmp_path):
    from gdm_ros.evaluation.figures import cross_section

    seq = _street()
    png = cross_section(tmp_path / 'section.png', seq.gt, seq.gt[::3] + [0.0, 0.0, 1.0], seq.positions,
                        seq.ground_offset, 'hand-made street')
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000
