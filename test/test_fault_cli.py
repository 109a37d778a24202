"""Fault corpus, offline part: bad numbers and devices given to gdm_imagine and to the config model.

Each case once got through: ``--ground-offset nan`` exited 0 with a PLY of NaN points, ``--width nan`` and
``--device cuda`` (no GPU) ended in a traceback, ``-p width:=.nan`` started the node and then killed its worker,
and ``--points-per-meter 1e5`` (inside the old range) took more than 14 GB for a 300 m path. Now each is one
``error: gdm_imagine: ...`` line with exit status 2 and nothing written.
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import typing

import numpy as np
import pytest

from gdm_ros.cli.imagine import main
from gdm_ros.pipeline.chunks import CHUNK_BYTES_PER_POINT, CHUNK_MEMORY_BUDGET, max_points_per_meter
from gdm_ros.config import GdmConfig, config_from_dict, load_config
from gdm_ros.errors import ConfigError


@pytest.fixture
def path_file(tmp_path):
    x = np.arange(60.0)
    f = tmp_path / 'path.npy'
    np.save(f, np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1))
    return f


def _cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'gdm_ros.cli.imagine', *argv], capture_output=True, text=True,
                          timeout=300)


def _assert_one_line_error(stderr: str, *needles: str) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith('error: gdm_imagine: ') and 'Traceback' not in stderr
    for needle in needles:
        assert needle in lines[0]


@pytest.mark.parametrize('option, value', [('--width', 'nan'), ('--ground-offset', 'nan'),
                                           ('--ground-offset', 'inf'), ('--points-per-meter', '-inf')])
@pytest.mark.multiprocess
def test_non_finite_numbers_are_one_line_errors_of_the_real_cli(tmp_path, path_file, option, value):
    out = tmp_path / 'map.ply'
    # '=' keeps argparse from reading '-inf' as an option
    proc = _cli(str(path_file), f'{option}={value}', '--stage1-only', '-o', str(out), '--quiet')
    assert proc.returncode == 2
    _assert_one_line_error(proc.stderr, option, 'not a finite number')
    assert not out.exists() and not out.with_suffix('.png').exists()


@pytest.mark.skipif(__import__('torch').cuda.is_available(), reason='this machine has CUDA: --device cuda is valid')
@pytest.mark.multiprocess
@pytest.mark.slow
def test_cuda_device_without_cuda_is_a_one_line_error(tmp_path, path_file):
    out = tmp_path / 'map.ply'
    proc = _cli(str(path_file), '--device', 'cuda', '-o', str(out), '--quiet', '--no-png')
    assert proc.returncode == 2
    _assert_one_line_error(proc.stderr, "'--device'", 'cuda', '--device cpu')
    assert not out.exists()


@pytest.mark.parametrize('device, match', [('cuda:7', 'cuda:7'), ('gpu', 'not a torch device'),
                                           ('meta', 'cpu, cuda or mps')])
def test_unusable_devices_are_refused_before_any_work(tmp_path, path_file, capsys, device, match):
    if device == 'cuda:7' and __import__('torch').cuda.device_count() > 7:
        pytest.skip('this machine has eight GPUs')
    out = tmp_path / 'map.ply'
    assert main([str(path_file), '--device', device, '-o', str(out), '--quiet']) == 2
    _assert_one_line_error(capsys.readouterr().err, match)
    assert not out.exists()


def test_device_of_a_config_file_is_checked_and_named(tmp_path, path_file, capsys):
    cfg = tmp_path / 'gpu.yaml'
    cfg.write_text('model:\n  device: cuda:7\n')
    if __import__('torch').cuda.device_count() > 7:
        pytest.skip('this machine has eight GPUs')
    assert main([str(path_file), '--config', str(cfg), '-o', str(tmp_path / 'm.ply'), '--quiet']) == 2
    _assert_one_line_error(capsys.readouterr().err, "'model.device'")


def test_density_bound_follows_the_tile_length(tmp_path, path_file, capsys):
    assert math.floor(max_points_per_meter(150.0)) == 23860  # the figure README and --help quote
    assert max_points_per_meter(30.0) == pytest.approx(5 * max_points_per_meter(150.0))
    out = tmp_path / 'map.ply'
    # the case: inside the config's range, but 8 GiB per tile
    assert main([str(path_file), '--points-per-meter', '1e5', '-o', str(out), '--quiet']) == 2
    _assert_one_line_error(capsys.readouterr().err, "'--points-per-meter'", 'GiB', 'imagine.chunk_length')
    assert not out.exists()
    # the same density on 20 m tiles fits: the bound comes from the tile, not from a fixed number
    cfg = tmp_path / 'short_tiles.yaml'
    cfg.write_text('imagine:\n  chunk_length: 20.0\n')
    assert 20.0 * 1e5 * CHUNK_BYTES_PER_POINT < CHUNK_MEMORY_BUDGET
    assert main([str(path_file), '--points-per-meter', '1e5', '--config', str(cfg), '--stage1-only',
                 '-o', str(out), '--quiet', '--no-png']) == 0
    assert out.exists()


def _ranged_float_fields() -> list[tuple[str, str]]:
    found = []
    for section in dataclasses.fields(GdmConfig):
        cls = typing.get_type_hints(GdmConfig)[section.name]
        hints = typing.get_type_hints(cls)
        found += [(section.name, f.name) for f in dataclasses.fields(cls)
                  if 'range' in f.metadata and hints[f.name] is float]
    return found


@pytest.mark.parametrize('section, name', _ranged_float_fields())
@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf])
def test_every_range_checked_float_refuses_non_finite_values(section, name, value):
    with pytest.raises(ConfigError, match='not a finite number') as info:
        config_from_dict({section: {name: value}})
    assert info.value.key == f'{section}.{name}'


def test_yaml_nan_is_refused(tmp_path):
    f = tmp_path / 'nan.yaml'
    f.write_text('corridor:\n  width: .nan\nimagine:\n  chunk_length: 150.0\n')
    with pytest.raises(ConfigError, match="corridor.width.*not a finite number"):
        load_config(f)


@pytest.mark.parametrize('param', ['width', 'tile_length', 'points_per_meter', 'ground_offset'])
def test_node_parameters_refuse_nan_at_start(param):
    """``-p width:=.nan`` and ``tile_length:=.nan`` once started the node and then killed its worker."""
    from gdm_ros.ros.node.params import build_config
    with pytest.raises(ConfigError, match='finite') as info:
        build_config({param: math.nan})
    assert info.value.key == param
