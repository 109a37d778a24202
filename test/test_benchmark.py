"""The benchmark: run bookkeeping on a hand-made sequence, and the --quick pipeline end to end."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gdm_ros.evaluation.report import results_table
from gdm_ros.evaluation import runs
from gdm_ros.evaluation.runs import RunSpec, fingerprint, generate, ground_truth_row, load_cached_map, run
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
    assert not list(tmp_path.rglob('*.part'))     # written beside and moved in whole: no half-written file is read
    other = RunSpec(seq, 'extrusion', 1, GdmConfig())
    assert fingerprint(other, 'none') != fingerprint(spec, 'none')


def test_a_block_imagined_past_its_ends_is_scored_within_its_radius_of_its_own_path(tmp_path):
    street = _street()
    own = street.positions[(street.positions[:, 0] >= 60.0) & (street.positions[:, 0] <= 140.0)]
    seq = dataclasses.replace(street, radius=10.0, scored_path=own)
    spec = RunSpec(seq, 'extrusion', 3, GdmConfig())
    result = run(spec, None, 'none', tmp_path)
    made = generate(spec, None).points
    inside = made[cKDTree(own[:, :2]).query(made[:, :2])[0] <= 10.0]
    assert 0 < len(inside) < len(made) and result['points'] == len(inside)
    assert result['cd'] == pytest.approx(evaluate(seq.gt, inside)['cd'])
    assert len(load_cached_map(tmp_path, spec)) == len(inside)
    assert fingerprint(spec, 'none') != fingerprint(RunSpec(street, 'extrusion', 3, GdmConfig()), 'none')


def test_a_head_runs_on_past_its_end_and_is_scored_around_its_own_path():
    head = _street().head(1, block_length=100.0)
    assert head.positions[-1, 0] == pytest.approx(140.0) and head.scored_path[-1, 0] == pytest.approx(100.0)
    assert len(head.gt) == len(head.block_points[0])
    beyond = np.array([[100.0, 39.0, 0.0], [141.0, 0.0, 0.0], [139.0, 0.0, 0.0], [50.0, -41.0, 0.0]])
    assert head.scored(beyond).tolist() == [True, False, True, False]


def test_a_run_cached_by_an_older_scores_version_is_scored_again_from_its_map(tmp_path, monkeypatch):
    seq = _street()
    spec = RunSpec(seq, 'extrusion', 3, GdmConfig())
    new_keys = ('lateral_w1', 'towers_share', 'isolated_share')
    scores = runs.score_plausibility
    with monkeypatch.context() as m:  # the run as the previous scores version cached it
        m.setattr(runs, 'SCORES_VERSION', runs.SCORES_VERSION - 1)
        m.setattr(runs, 'score_plausibility',
                  lambda *a: {k: v for k, v in scores(*a).items() if k not in new_keys})
        old = run(spec, None, 'none', tmp_path)
    assert not set(new_keys) & set(old)

    def no_generation(*_):
        raise AssertionError('a cached map was generated again')

    monkeypatch.setattr(runs, 'generate', no_generation)
    again = run(spec, None, 'none', tmp_path)
    assert again['fingerprint'] == fingerprint(spec, 'none') != old['fingerprint']
    for k in ('cd', 'cd_gt_to_gen', 'iou_6', 'iou_2', 'seconds', 's_per_km', 'points'):
        assert again[k] == old[k], k  # the run's own measurements stay
    fresh = scores(seq, runs.load_cached_map(tmp_path, spec), spec.config)
    assert {k: again[k] for k in new_keys} == pytest.approx({k: fresh[k] for k in new_keys}, nan_ok=True)
    # the scores the run had came from the float64 map: kept exactly, not recomputed from the float32 copy
    assert {k: again[k] for k in fresh if k in old} == {k: old[k] for k in fresh if k in old}
    assert run(spec, None, 'none', tmp_path) == again  # rewritten in the cache: served as it is now
    # A run that differs in anything but the scores version is generated again.
    monkeypatch.setattr(runs, 'GENERATION_VERSION', runs.GENERATION_VERSION + 1)
    with pytest.raises(AssertionError, match='generated again'):
        run(spec, None, 'none', tmp_path)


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


def test_layout_columns_hold_each_row_and_the_truth_its_own_values():
    seq = _street()
    gt = ground_truth_row(seq, GdmConfig())
    assert gt['lateral_w1'] == 0.0 and gt['towers_share'] == 0.0  # facades 8 m high, 12 m from the path
    assert 0.0 <= gt['isolated_share'] < 0.01
    m1 = run(RunSpec(seq, 'extrusion', 1, GdmConfig()), None, 'none', None)
    m3 = run(RunSpec(seq, 'extrusion', 3, GdmConfig()), None, 'none', None)
    assert m1['lateral_w1'] > m3['lateral_w1'] >= 0.0  # Mode 3 finds the facades, Mode 1 keeps its width
    lines = results_table([m3, gt, m1]).splitlines()
    header = [c.strip() for c in lines[0].split('|')[1:-1]]
    assert header[-4:] == ['lateral W1 [m]', 'towers [%]', 'isolated [%]', 'CD Mode 3 / Mode 1']
    assert all(len(line.split('|')) == len(lines[0].split('|')) for line in lines)
    truth, one, three = ([c.strip() for c in line.split('|')[1:-1]] for line in lines[2:])  # GT, Mode 1, Mode 3
    assert (truth[3], one[2:4], three[2:4]) == ('ground truth (its own values)', ['1', 'corridor extrusion'],
                                                ['3', 'corridor extrusion'])
    assert truth[-4:] == ['0.00', '0.00', f"{100 * gt['isolated_share']:.2f}", '-']
    assert one[-1] == '-' and three[-1] == f"{m3['cd'] / m1['cd']:.2f}"
    assert three[-4] == f"{m3['lateral_w1']:.2f}"
    assert results_table([m3]).splitlines()[2].endswith('| n/a |')  # no Mode 1 run to compare with


@pytest.mark.slow
def test_quick_benchmark_end_to_end(tmp_path, capsys):
    from gdm_ros.training.checkpoints import default_checkpoint_path
    from gdm_ros.cli.benchmark import main

    if not default_checkpoint_path().is_file():
        pytest.fail('the shipped checkpoint is missing')
    assert main(['--quick', '--steps', '2', '--out', str(tmp_path / 'out')]) == 0
    assert not (tmp_path / 'out').exists()  # --quick prints its table and writes nothing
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


def test_node_table_states_each_goal():
    from gdm_ros.evaluation.report import node_table

    good = node_table(_node_result())
    assert good.count('met') == 4 and 'not met' not in good and '0.20 / 0.40 / 0.90 s' in good
    bad = node_table(_node_result(latency_s={'p50': 0.5, 'p95': 3.0, 'max': 9.0, 'n': 333}, merged=19000,
                                  rss_mib=1500.0, exit_s=5.0))
    assert bad.count('**not met**') == 4


def test_node_section_copies_the_current_runs_of_the_node_page(tmp_path):
    from gdm_ros.evaluation.report import node_section, node_table

    assert node_section(tmp_path) == []
    (tmp_path / 'RESULTS.md').write_text('\n'.join([
        '# imagine_node on a simulated drive', '', 'How it is made.', '', '## Current runs', '',
        'Made by `.venv/bin/python benchmarks/node/bench_node.py --length 10000`:', '', node_table(_node_result()),
        '', '', 'Made by `bench 20 m/s`:', '', node_table(_node_result(speed=20.0)), '',
        '## Earlier runs', '', 'not copied', '']))
    section = '\n'.join(node_section(tmp_path))
    assert section.startswith('## imagine_node online on a simulated drive')
    assert '`.venv/bin/python benchmarks/node/bench_node.py --length 10000`' in section and 'bench 20 m/s' in section
    assert section.count('| measure | result | goal |') == 2 and '\n\n\n' not in section
    assert 'Current runs' not in section and 'not copied' not in section


def test_soak_section_copies_the_goals_and_rows_of_the_soak_results(tmp_path):
    from gdm_ros.evaluation.report import soak_section

    assert soak_section(tmp_path) == []
    (tmp_path / 'RESULTS.md').write_text('\n'.join([
        '# imagine_node soak: a 100 km run', '', '```bash',
        '.venv/bin/python benchmarks/soak/bench_soak.py --length 100000', '```', '', 'Node: ...', 'Code: abc1234.', '',
        '## Goals, judged on this run', '', '| goal | measured | verdict |', '|---|---|---|',
        '| 0 tiles lost | 0 | met |', '', '## Per 10 km', '', '| km | VmRSS |', '|---|---|', '| 0-10 | 500 |', '',
        '## Totals', '', '- tiles: 3300', '']))
    section = '\n'.join(soak_section(tmp_path))
    assert section.startswith('## imagine_node soak: a 100 km run')
    assert '`.venv/bin/python benchmarks/soak/bench_soak.py --length 100000`' in section
    assert '### Goals' in section and '| 0 tiles lost | 0 | met |' in section and '| 0-10 | 500 |' in section
    assert 'Totals' not in section and 'tiles: 3300' not in section
    assert 'Code: abc1234.' in section  # the node code the soak ran, which may be older than the report


def test_long_path_section_copies_the_peak_rss_sections_of_the_imagine_page(tmp_path):
    from gdm_ros.evaluation.report import long_path_section

    assert long_path_section(tmp_path) == []
    (tmp_path / 'RESULTS.md').write_text('\n'.join([
        '# gdm_imagine on long paths', '', '```bash', 'long_path.py --km 20 200', '```', '',
        '## Peak RSS, stage 1 only', '', '| path | peak RSS |', '|---|---|', '| 200 km | 101.0 MB |', '',
        'Peak RSS 200 km / 20 km: 1.35 (no goal).', '', '## Peak RSS, the shipped model', '', '| 200 km | 422.3 MB |',
        '', '## Reading it', '', '- why', '']))
    section = '\n'.join(long_path_section(tmp_path))
    assert section.startswith('## gdm_imagine on long paths')
    assert '### Peak RSS, stage 1 only' in section and '### Peak RSS, the shipped model' in section
    assert '| 200 km | 101.0 MB |' in section and '1.35 (no goal)' in section and '| 200 km | 422.3 MB |' in section
    assert 'Reading it' not in section and 'why' not in section


def _results_rows() -> list[dict]:
    seq = _street()
    return [run(RunSpec(seq, 'extrusion', 3, GdmConfig()), None, 'none', None), ground_truth_row(seq, GdmConfig())]


def test_write_results_beside_no_component_pages_has_the_tables_only(tmp_path):
    from gdm_ros.evaluation.report import write_results

    path = tmp_path / 'RESULTS.md'
    write_results(path, _results_rows(), command='make benchmark', checkpoint='none', data_note='hand-made',
                  legend='LEGEND', extra_sections=['## Pictures', '', 'x', ''])
    text = path.read_text()
    assert text.startswith('# Benchmark results\n\nRegenerate everything in this file (numbers and pictures): '
                           '`make benchmark`')
    for heading in ('## Table I layout, our data, with plausibility',
                    "## The paper's Table I (KITTI-360, RTX 3060 Ti), for reference", '## Pictures'):
        assert f'\n{heading}\n' in text
    assert 'LEGEND' in text and 'corridor extrusion' in text
    assert 'imagine_node' not in text and 'Component benchmarks' not in text


def test_write_results_copies_and_lists_the_component_pages_beside_it(tmp_path):
    from gdm_ros.evaluation.report import node_table, write_results

    (tmp_path / 'node').mkdir()
    (tmp_path / 'node' / 'RESULTS.md').write_text(
        '# node\n\n## Current runs\n\nMade by `bench_node.py`:\n\n' + node_table(_node_result()) + '\n')
    (tmp_path / 'imagine').mkdir()
    (tmp_path / 'imagine' / 'RESULTS.md').write_text('# long\n\n## Peak RSS, the shipped model\n\n| 20 km | 1 MB |\n')
    (tmp_path / 'drift').mkdir()
    (tmp_path / 'drift' / 'RESULTS.md').write_text('# drift\n')
    path = tmp_path / 'RESULTS.md'
    write_results(path, _results_rows(), command='make benchmark', checkpoint='none', data_note='hand-made')
    text = path.read_text()
    assert '## imagine_node online on a simulated drive' in text and 'Made by `bench_node.py`:' in text
    assert '## gdm_imagine on long paths' in text and '| 20 km | 1 MB |' in text
    assert 'soak' not in text  # no soak page beside it
    index = text[text.index('## Component benchmarks'):]
    assert '[`node/RESULTS.md`](node/RESULTS.md)' in index and '[`drift/RESULTS.md`](drift/RESULTS.md)' in index
    assert 'imagine/RESULTS.md' in index and 'model/README.md' not in index


def test_benchmark_cli_defaults_are_relative_to_the_current_folder():
    """The installed package never reads or writes a checkout's benchmarks/: every default path is relative."""
    from gdm_ros.cli.benchmark import _parser

    args = _parser().parse_args([])
    assert args.out == Path('benchmark_results') and args.cache is None and args.real_dir is None
    assert not args.root.is_absolute() and not args.blocks.is_absolute()


def test_cross_section_picture(tmp_path):
    from gdm_ros.evaluation.figures import cross_section

    seq = _street()
    png = cross_section(tmp_path / 'section.png', seq.gt, seq.gt[::3] + [0.0, 0.0, 1.0], seq.positions,
                        seq.ground_offset, 'hand-made street')
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000


# --- the held-out drives per style and per profile (gdm_ros/evaluation/styles.py) ---

_STRETCHES = [{'s_start': 0.0, 's_end': 399.0, 'style': 'parkside'},
              {'s_start': 400.0, 's_end': 700.0, 'style': 'hillside'}]


def test_blocks_are_attributed_to_the_style_of_their_larger_share():
    from gdm_ros.evaluation.styles import STRADDLE_SHARE, attribute_block, style_shares

    assert attribute_block((0.0, 150.0), _STRETCHES) == ('parkside', 1.0)
    style, share = attribute_block((300.0, 450.0), _STRETCHES)  # 99 m parkside, 50 m hillside
    assert style == 'parkside' and share == pytest.approx(99 / 149) and share < STRADDLE_SHARE
    assert attribute_block((360.0, 510.0), _STRETCHES)[0] == 'hillside'  # 39 m against 110 m
    assert attribute_block((450.0, 600.0), _STRETCHES) == ('hillside', 1.0)
    assert style_shares((325.0, 475.0), _STRETCHES) == pytest.approx({'parkside': 74 / 149, 'hillside': 75 / 149})
    assert attribute_block((0.0, 150.0), [], 'classic') == ('classic', 1.0)  # a drive without a style mix
    assert attribute_block((800.0, 950.0), _STRETCHES, 'classic') == ('classic', 1.0)


def _tiny_styled_root(tmp_path: Path) -> tuple[Path, Path]:
    """A KITTI-360-layout root holding drive val3 (4 blocks of 150 m on a straight 600 m path, the stretch table
    above) and a folder with its block maps; no scans (the held-out section reads poses and blocks only)."""
    import yaml

    from gdm_ros.datasets.blocks import BlockMap, save_block
    from gdm_ros.datasets.kitti360 import PoseTable, drive_name, write_poses_txt
    from gdm_ros.datasets.synth.world import RECIPES, T_POSE_CAM0, T_VELO_CAM0
    from gdm_ros.datasets.kitti360 import write_calibration

    name = drive_name(RECIPES['val3'].drive)
    root, blocks = tmp_path / 'root', tmp_path / 'blocks' / name
    (root / 'data_poses' / name).mkdir(parents=True)
    blocks.mkdir(parents=True)
    write_calibration(root / 'calibration', T_POSE_CAM0, T_VELO_CAM0)
    s = np.arange(0.0, 600.5, 1.0)
    poses = np.tile(np.eye(4), (len(s), 1, 1))
    poses[:, 0, 3], poses[:, 2, 3] = s, 2.0
    write_poses_txt(root / 'data_poses' / name / 'poses.txt', PoseTable(np.arange(len(s)), poses))
    world = {'ground_offset': 2.0, 'drives': {name: {'sequence': 'val3', 'sensor': {'profile': 'os1_64'},
                                                     'stretches': _STRETCHES}}}
    (root / 'gdm_world.yaml').write_text(yaml.safe_dump(world))
    rng = np.random.default_rng(1)
    for b in range(4):
        pts = np.stack([rng.uniform(150 * b, 150 * (b + 1), 3000), rng.uniform(-12, 12, 3000),
                        rng.uniform(0, 6, 3000)], axis=1)
        save_block(blocks / f'block_{b:05d}.npz', BlockMap(points=pts.astype(np.float32), origin=np.zeros(3),
                                                           path=poses[150 * b:150 * (b + 1), :3, 3],
                                                           frames=np.arange(1), ground_offset=2.0,
                                                           s_range=np.array([150.0 * b, 150.0 * (b + 1)])))
    return root, tmp_path / 'blocks'


def test_held_out_blocks_of_a_tiny_styled_drive_and_the_skip_without_them(tmp_path):
    from gdm_ros.datasets.synth.world import SPLITS
    from gdm_ros.evaluation.styles import load_held_out

    root, blocks = _tiny_styled_root(tmp_path)
    found, missing = load_held_out(root, blocks, 'validation')
    assert missing == [d for d in SPLITS['validation'] if d != 'val3']
    assert [(b.sequence.name, b.style, b.profile) for b in found] == [
        ('val3 b000', 'parkside', 'os1_64'), ('val3 b001', 'parkside', 'os1_64'),
        ('val3 b002', 'parkside', 'os1_64'), ('val3 b003', 'hillside', 'os1_64')]
    assert found[2].share == pytest.approx(99 / 149) and found[3].share == 1.0
    b = found[1]
    assert b.s_range == (150.0, 300.0) and b.length_km == pytest.approx(0.15)
    # the drive's path 40 m (the blocks' radius) past both ends; the block's own path is what is scored around
    assert b.sequence.positions[0, 0] == 110.0 and b.sequence.positions[-1, 0] == 340.0
    assert found[0].sequence.positions[0, 0] == 0.0  # the drive starts there
    assert np.array_equal(b.sequence.scored_path[[0, -1], 0], [150.0, 299.0]) and b.sequence.radius == 40.0
    assert len(b.sequence.gt) == 3000 and len(b.sequence.block_points) == 1
    assert load_held_out(root, blocks, 'test_iv') == ([], list(SPLITS['test_iv']))
    assert load_held_out(tmp_path / 'none', tmp_path / 'none', 'validation')[0] == []


def _fake_result(seq: Sequence, method: str, mode: int, seed: int, _tag: str) -> dict:
    """A run's result whose figures say what they came from: CD = 1 + mode + seed / 10 (+1 for the centroids)."""
    cd = 1.0 + mode + seed / 10 + (method == 'centroids')
    keys = ('iou_6', 'iou_4', 'iou_2', 's_per_km', 'swept_volume', 'road_share', 'above_3m', 'height_w1',
            'lateral_w1', 'towers_share', 'isolated_share', *(f'height_band_{k}' for k in range(5)))
    return {'sequence': seq.name, 'method': method, 'mode': mode, 'cd': cd, **{k: 0.2 for k in keys}}


def test_held_out_tables_have_a_row_per_style_mode_and_method_with_the_spread(tmp_path):
    from gdm_ros.evaluation.styles import load_held_out, picture_blocks, run_blocks, held_out_table

    root, blocks = _tiny_styled_root(tmp_path)
    found, _ = load_held_out(root, blocks, 'validation')

    def truth(seq):
        return {'sequence': seq.name, 'method': 'ground_truth', 'mode': None, 'isolated_share': 0.01}

    rows = run_blocks(found, ['gdm', 'centroids'], [0, 1, 2], 0, _fake_result, truth)
    assert len(rows) == 4 * (1 + 2 * (1 + 3))
    lines = held_out_table(rows, 'style', 'Style').splitlines()
    header = [c.strip() for c in lines[0].split('|')[1:-1]]
    assert header[:4] == ['Style', 'km (blocks, straddling)', 'Mode', 'Method']
    assert header[4:8] == ['CD avg. [m]', 'IoU 6 m [%]', 'IoU 4 m [%]', 'IoU 2 m [%]']
    assert header[-4:] == ['lateral W1 [m]', 'towers [%]', 'isolated [%]', 'CD Mode 3 / Mode 1']
    assert all(len(line.split('|')) == len(lines[0].split('|')) for line in lines)
    cells = [[c.strip() for c in line.split('|')[1:-1]] for line in lines[2:]]
    assert [(c[0], c[2], c[3]) for c in cells] == [
        ('hillside', '-', 'ground truth (its own values)'), ('', '1', 'GDM (ours, fast sampler)'),
        ('', '1', 'stage-1 centroids only'), ('', '3', 'GDM (ours, fast sampler)'), ('', '3', 'stage-1 centroids only'),
        ('parkside', '-', 'ground truth (its own values)'), ('', '1', 'GDM (ours, fast sampler)'),
        ('', '1', 'stage-1 centroids only'), ('', '3', 'GDM (ours, fast sampler)'), ('', '3', 'stage-1 centroids only')]
    assert cells[0][1] == '0.15 km (1, 0)' and cells[5][1] == '0.45 km (3, 1)'  # block 2 straddles: parkside
    assert cells[0][4] == 'n/a' and cells[0][-2] == '1.00' and cells[0][-1] == '-'
    assert cells[1][4] == '2.00' and cells[1][-1] == '-'  # Mode 1: one draw, no spread
    assert cells[3][4] == '4.10 (4.00-4.20)' and cells[4][4] == '5.10 (5.00-5.20)'  # Mode 3: mean (min-max)
    assert cells[3][5] == '20.0' and cells[3][13] == '20 / 20 / 20 / 20 / 20'  # equal draws: no bracket
    assert cells[3][-1] == '2.05 (2.00-2.10)'  # per draw, Mode 3 CD over Mode 1 CD
    profile = held_out_table(rows, 'profile', 'Profile').splitlines()
    assert len(profile) == 2 + 5 and profile[2].startswith('| os1_64 | 0.60 km (4, 1) | - |')
    assert {k: b.sequence.name for k, b in picture_blocks(found).items()} == {'parkside': 'val3 b000',
                                                                             'hillside': 'val3 b003'}


def test_tests_benchmarks_and_the_probe_use_dds_domains_that_cannot_collide():
    import sys as _sys
    from pathlib import Path as _Path

    import conftest
    _sys.path.insert(0, str(_Path(__file__).resolve().parents[1] / 'benchmarks'))
    import harness

    ranges = [set(conftest.TEST_DOMAINS), set(harness.BENCH_DOMAINS), set(harness.PROBE_DOMAINS)]
    assert all(not (a & b) for i, a in enumerate(ranges) for b in ranges[i + 1:])
    assert min(map(min, ranges)) >= 1 and max(map(max, ranges)) <= 232  # 0 is every ROS default; 233 fails here
    assert {harness.domain_for(pid, harness.BENCH_DOMAINS) for pid in range(1000)} == set(harness.BENCH_DOMAINS)


def test_a_cache_write_that_fails_leaves_the_cached_file_as_it_was(tmp_path):
    target = tmp_path / 'r.json'
    target.write_text('{"kept": 1}')
    with pytest.raises(OSError):
        with runs._replaced(target) as f:
            f.write(b'{"half')
            raise OSError('disk full')
    assert target.read_text() == '{"kept": 1}' and not list(tmp_path.glob('*.part'))
