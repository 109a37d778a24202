"""gdm_imagine: pose formats, sparse returns, outputs, and one-line errors naming the file."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gdm_ros.cli.imagine import load_positions, main
from gdm_ros.io.ply import read_ply, write_ply


def _positions(n=120):
    x = np.arange(n, dtype=np.float64)
    return np.stack([x, 0.01 * x ** 1.5, 0.05 * x], axis=1)


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_npy_stage1_writes_ply_and_png(tmp_path, capsys):
    np.save(tmp_path / 'p.npy', _positions())
    out = tmp_path / 'out' / 'map.ply'
    rc, stdout, _ = _run(capsys, tmp_path / 'p.npy', '--stage1-only', '-o', out, '--quiet', '--ground-offset', 0)
    assert rc == 0 and 'points over' in stdout
    pts, fields = read_ply(out)
    assert len(pts) > 100 * 41 * 0.9 and set(fields) == {'confidence'} and np.all(fields['confidence'] == 0)
    assert _assert_layout_line(stdout, pts, _positions(), 0.0) == (0.0, 0.0)  # a dense band at road height
    assert (tmp_path / 'out' / 'map.png').stat().st_size > 10_000
    # band at the path's height with ground offset 0: every centroid within 0.06 m of a path height
    assert pts[:, 2].min() >= -1e-3 and pts[:, 2].max() <= 0.05 * 119 + 1e-3


def test_csv_with_header_mode2_seed_and_no_png(tmp_path, capsys):
    f = tmp_path / 'p.csv'
    f.write_text('x,y,z\n' + '\n'.join(','.join(f'{v:.3f}' for v in row) for row in _positions()))
    a, b = tmp_path / 'a.ply', tmp_path / 'b.ply'
    for out in (a, b):
        rc, _, _ = _run(capsys, f, '--stage1-only', '--mode', 2, '--seed', 5, '--no-png', '-o', out, '--quiet')
        assert rc == 0
    assert np.array_equal(read_ply(a)[0], read_ply(b)[0])
    assert not (tmp_path / 'a.png').exists()


def _camera_frame_lines(positions):
    """KITTI odometry lines (T_world_cam0, camera x right, y down, z forward) of z-up positions."""
    lines = []
    for p in positions:
        cam = np.array([-p[1], -p[2], p[0]])  # z-up (x fwd, y left, z up) -> camera axes
        rot = np.eye(3)
        lines.append(' '.join(f'{v:.6e}' for v in np.c_[rot, cam].ravel()))
    return '\n'.join(lines) + '\n'


def test_kitti_odometry_is_converted_to_z_up(tmp_path, capsys):
    f = tmp_path / '00.txt'
    f.write_text(_camera_frame_lines(_positions()))
    pos = load_positions(f, 'kitti-odometry')
    assert np.allclose(pos, _positions(), atol=1e-5)
    # never guessed: a z-up pose file has 12 numbers a line too
    rc, _, err = _run(capsys, f, '--stage1-only', '--no-png', '-o', tmp_path / 'm.ply', '--quiet')
    assert rc == 2 and '00.txt' in err and '--format kitti-odometry' in err and err.count('\n') == 1


def test_kitti360_formats(tmp_path):
    pos = _positions(10)
    poses = tmp_path / 'poses.txt'
    poses.write_text(''.join(f'{k + 3} ' + ' '.join(f'{v:.6f}' for v in np.c_[np.eye(3), p].ravel()) + '\n'
                             for k, p in enumerate(pos)))
    assert np.allclose(load_positions(poses), pos, atol=1e-5)
    cam = tmp_path / 'cam0_to_world.txt'
    cam.write_text(''.join(f'{k} ' + ' '.join(f'{v:.6f}' for v in np.r_[np.c_[np.eye(3), p], [[0, 0, 0, 1]]].ravel())
                           + '\n' for k, p in enumerate(pos)))
    assert np.allclose(load_positions(cam), pos, atol=1e-5)


def test_real_kitti_file(real_data, tmp_path, capsys):
    rc, stdout, _ = _run(capsys, real_data / 'kitti_odometry_gt_poses' / '04.txt', '--format', 'kitti-odometry',
                         '--stage1-only', '--no-png', '-o', tmp_path / 'm.ply', '--quiet')
    assert rc == 0 and '0.39' in stdout  # sequence 04 is 0.394 km


def test_mode3_with_sparse_pcd_and_ply(tmp_path, capsys):
    pos = _positions()
    np.save(tmp_path / 'p.npy', pos)
    walls = np.concatenate([pos + [0, 7.0, 1.0], pos + [0, -12.0, 1.0]])
    write_ply(tmp_path / 's.ply', walls)
    pcd = tmp_path / 's.pcd'
    pcd.write_bytes(b'VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH %d\nHEIGHT 1\n'
                    b'POINTS %d\nDATA binary\n' % (len(walls), len(walls)) + walls.astype('<f4').tobytes())
    results = []
    (tmp_path / 'c.yaml').write_text('corridor:\n  sparse_margin: 0.0\n')  # widths exactly at the walls
    for sparse in (tmp_path / 's.ply', pcd):
        out = tmp_path / (sparse.suffix[1:] + '.ply')
        rc, _, _ = _run(capsys, tmp_path / 'p.npy', '--sparse', sparse, '--mode', 3, '--stage1-only', '--no-png',
                        '-o', out, '--quiet', '--ground-offset', 0, '--config', tmp_path / 'c.yaml')
        assert rc == 0
        results.append(read_ply(out)[0])
    assert np.array_equal(results[0], results[1])
    y_rel = results[0][:, 1] - np.interp(results[0][:, 0], pos[:, 0], pos[:, 1])
    assert y_rel.max() < 7.5 and y_rel.min() > -12.5  # narrower than Mode 1's 20 m on both sides, per side


def test_with_a_checkpoint(tmp_path, capsys):
    torch = pytest.importorskip('torch')
    from gdm_ros.training.checkpoints import save_checkpoint
    from gdm_ros.config import GdmConfig, ModelConfig
    from gdm_ros.stage2.network import build_model
    torch.manual_seed(0)
    cfg = GdmConfig(model=ModelConfig(hidden=8, grid_channels=4, grid_layers=1, time_embed=8, height_bands=(),
                                      return_reach=0))
    ckpt = tmp_path / 'tiny.pt'
    save_checkpoint(ckpt, build_model(cfg.model, cfg.schedule), cfg, {'recipe': 'test'})
    np.save(tmp_path / 'p.npy', _positions(60))
    # an untrained net (no students): count every point
    (tmp_path / 'all.yaml').write_text('sampling:\n  isolated_radius: 0.0\n  sampler: ddim\n')
    rc, stdout, err = _run(capsys, tmp_path / 'p.npy', '--checkpoint', ckpt, '--steps', 2, '--points-per-meter', 20,
                           '--config', tmp_path / 'all.yaml', '--no-png', '-o', tmp_path / 'm.ply', '--quiet')
    assert rc == 0, err
    pts, fields = read_ply(tmp_path / 'm.ply')
    assert abs(len(pts) - 20 * 60) < 0.05 * 20 * 60
    assert fields['confidence'].min() >= 0 and fields['confidence'].max() <= 1
    _assert_layout_line(stdout, pts, _positions(60), 1.73)


def _assert_layout_line(stdout, pts, positions, ground_offset):
    """The summary's layout figures are the whole map's (one chunk: the tally is exact there)."""
    import re

    from gdm_ros.metrics import plausibility

    line = stdout.splitlines()[-1]
    assert line.startswith('layout: ') and 'not counted in the time above' in line
    towers, isolated = (float(v) for v in re.findall(r'([0-9.]+) %', line))
    whole = plausibility(pts, positions, ground_offset)
    assert towers == pytest.approx(100 * whole.towers_share, abs=0.006)
    assert isolated == pytest.approx(100 * whole.isolated_share, abs=0.006)
    return towers, isolated


@pytest.mark.parametrize('make, match', [
    (lambda d: d / 'missing.txt', 'no such file'),
    (lambda d: _write(d / 'bad.txt', '1 2 3 4 5\n'), 'cannot tell the format'),
    (lambda d: _write(d / 'bad.txt', '1 2 3\n1 2\n'), 'expected 3 numbers'),
    (lambda d: _write(d / 'bad.txt', '0 0 0\n0 0 0\n'), 'less than one spacing'),
    (lambda d: _write(d / 'bad.npy', 'garbage'), 'npy'),
    (lambda d: _write(d / 'bad.txt', ' '.join(['1'] * 12) + '\n'), 'bad.txt'),
])
def test_bad_path_files_give_one_line_errors(tmp_path, capsys, make, match):
    f = make(tmp_path)
    rc, _, err = _run(capsys, f, '--stage1-only', '--no-png', '-o', tmp_path / 'm.ply', '--quiet')
    assert rc == 2
    assert err.startswith('error: gdm_imagine: ') and err.count('\n') == 1 and f.name in err and match in err


def _write(path, text):
    path.write_text(text)
    return path


def test_bad_sparse_checkpoint_and_options(tmp_path, capsys):
    np.save(tmp_path / 'p.npy', _positions())
    bad = _write(tmp_path / 's.pcd', 'nonsense')
    rc, _, err = _run(capsys, tmp_path / 'p.npy', '--sparse', bad, '--mode', 3, '--stage1-only', '--quiet')
    assert rc == 2 and 's.pcd' in err
    rc, _, err = _run(capsys, tmp_path / 'p.npy', '--checkpoint', _write(tmp_path / 'c.pt', 'x'), '--quiet')
    assert rc == 2 and 'c.pt' in err and err.count('\n') == 1
    rc, _, err = _run(capsys, tmp_path / 'p.npy', '--steps', 0, '--stage1-only', '--quiet')
    assert rc == 2 and 'sampling.steps' in err
    with pytest.raises(SystemExit) as info:
        main(['--help'])
    assert info.value.code == 0


def test_streamed_ply_is_byte_identical_to_writing_the_whole_map(tmp_path, capsys):
    """The CLI writes tile by tile; a complete run gives the bytes write_ply gives for imagine()'s map."""
    from gdm_ros.config import GdmConfig
    from gdm_ros.pipeline.imagine import imagine
    pos = _positions(400)  # three 150 m chunks
    np.save(tmp_path / 'p.npy', pos)
    out = tmp_path / 'streamed.ply'
    rc, stdout, err = _run(capsys, tmp_path / 'p.npy', '--stage1-only', '--mode', 2, '--seed', 4, '-o', out,
                           '--quiet', '--ground-offset', 0)
    assert rc == 0, err
    cfg = GdmConfig()
    cfg = cfg.replace(corridor=dataclasses.replace(cfg.corridor, mode=2, ground_offset=0.0),
                      imagine=dataclasses.replace(cfg.imagine, seed=4))
    whole = imagine(pos, None, cfg, None)
    write_ply(tmp_path / 'whole.ply', whole.points, {'confidence': whole.confidence})
    assert out.read_bytes() == (tmp_path / 'whole.ply').read_bytes()
    assert f'{len(whole.points):,} points over' in stdout
    assert out.with_suffix('.png').stat().st_size > 10_000  # drawn from the streamed sample


def test_vehicle_options_reach_the_config(tmp_path):
    from gdm_ros.cli.imagine import _parser, build_config
    args = _parser().parse_args([str(tmp_path / 'p.npy'), '--vehicle-half-width', '1.1', '--vehicle-height', '3',
                                 '--no-free-driven-volume', '--stage1-only'])
    cfg = build_config(args)
    assert (cfg.vehicle.half_width, cfg.vehicle.height, cfg.sampling.free_driven_volume) == (1.1, 3.0, False)
    assert build_config(_parser().parse_args(['p.npy', '--stage1-only'])).sampling.free_driven_volume
