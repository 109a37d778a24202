"""Fault corpus, offline part: path shapes that real drives produce and that once crashed stage 1."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gdm_ros.config import CorridorConfig
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage1.paths import resample_path


def _doubled_back(turn_at: float, step: float = 1.0) -> np.ndarray:
    """Drive east to ``turn_at`` and back west on the very same line (the turn lands on a station)."""
    x = np.concatenate([np.arange(0.0, turn_at + step / 2, step), np.arange(turn_at - step, -step / 2, -step)])
    return np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)


@pytest.mark.parametrize('turn_at', [50.0, 50.5, 7.0])
def test_path_that_doubles_back_on_itself_has_finite_normals(turn_at):
    path = resample_path(_doubled_back(turn_at))
    assert np.isfinite(path.tangents).all() and np.isfinite(path.normals).all()
    np.testing.assert_allclose(np.linalg.norm(path.tangents[:, :2], axis=1), 1.0)
    # Before the turn the path heads east, after it west.
    assert path.tangents[0, 0] > 0.99 and path.tangents[-1, 0] < -0.99


def test_corridor_of_a_doubled_back_path_is_finite_and_bounded():
    path = resample_path(_doubled_back(50.0))
    corridor = build_corridor(path, CorridorConfig(), None, np.random.default_rng(0))
    assert len(corridor.centroids) > 0
    assert np.isfinite(corridor.centroids).all()
    # Stage 1 stays within the corridor's width of the driven line.
    assert np.abs(corridor.centroids[:, 1]).max() <= CorridorConfig().width + 1.0


@pytest.mark.multiprocess
def test_gdm_imagine_on_a_doubled_back_path_exits_cleanly(tmp_path):
    """Once a segmentation fault (rc 139): the stage-1 CLI run must write a finite map and exit 0."""
    source = tmp_path / 'doubled_back.npy'
    np.save(source, _doubled_back(50.0))
    out = tmp_path / 'map.ply'
    proc = subprocess.run([sys.executable, '-m', 'gdm_ros.cli.imagine', str(source), '--stage1-only', '-o', str(out),
                           '--no-png', '--quiet'], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_size > 1000
