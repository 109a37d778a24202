"""Fault corpus, offline part: long paths and interrupted runs of gdm_imagine.

Once, ``gdm_imagine`` on a 200 km path held 1.35 GB at 72 km, growing with the path (the whole map and an int64
key per mapped cell), and wrote nothing until the end, so an interrupted run left no output. Now the tiles stream
into the PLY, the mapped cells are one bit each, and the file is a valid PLY of the tiles so far at every moment.
"""
from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gdm_ros.cli.top_view import TopViewSample
from gdm_ros.config import GdmConfig
from gdm_ros.voxels import CellSet, cell_keys, keys_to_cells
from gdm_ros.pipeline.imagine import imagine, imagine_chunks
from gdm_ros.io.ply import read_ply


def _random_keys(rng, n, spread=500):
    xy = rng.uniform(-spread, spread, (n, 2))
    return cell_keys(xy, 1.0)


def test_cell_set_holds_exactly_the_added_cells():
    rng = np.random.default_rng(0)
    cells = CellSet()
    added = np.concatenate([_random_keys(rng, 5000), _random_keys(rng, 5000)])
    cells.add(added[:7000])
    cells.add(added[3000:])  # overlaps: a set, not a list
    cells.add(np.zeros(0, dtype=np.int64))
    everything = cells.near(np.array([-600.0, -600.0]), np.array([600.0, 600.0]), 1.0)
    assert len(everything) == len(np.unique(everything)) == len(np.unique(added)) == len(cells)
    assert set(everything.tolist()) == set(added.tolist())


def test_cell_set_near_returns_the_cells_of_the_overlapping_blocks():
    rng = np.random.default_rng(1)
    spacing = 0.5
    keys = cell_keys(rng.uniform(-200, 200, (20000, 2)), spacing)
    cells = CellSet()
    cells.add(keys)
    lo, hi = np.array([-13.0, 40.0]), np.array([25.0, 71.0])
    got = cells.near(lo, hi, spacing)
    # brute force: the blocks of 64 x 64 cells that the box touches
    block = keys_to_cells(keys) // 64
    b0, b1 = np.floor(lo / (64 * spacing)), np.floor(hi / (64 * spacing))
    expected = keys[np.all((block >= b0) & (block <= b1), axis=1)]
    assert set(got.tolist()) == set(expected.tolist()) and len(got) == len(np.unique(expected))


def test_cell_set_costs_about_a_bit_per_cell():
    x = np.arange(0.0, 10_000.0, 1.0)
    across = np.arange(-20.0, 20.5, 1.0)
    xy = np.stack([np.repeat(x, len(across)), np.tile(across, len(x))], axis=1) + 0.5
    keys = cell_keys(xy, 1.0)
    cells = CellSet()
    for part in np.array_split(keys, 60):  # as tiles add them
        cells.add(part)
    assert len(cells) == len(keys)
    assert cells.nbytes < 1.0 * len(keys)  # an int64 key each was 8 bytes per cell


def _two_laps(radius=40.0):
    """A circle driven twice: the second lap maps no cell again (first made wins)."""
    t = np.arange(0.0, 4 * np.pi, 1.0 / radius)
    return np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros_like(t)], axis=1)


def test_streamed_tiles_join_to_the_map_of_imagine_and_first_made_wins():
    cfg = GdmConfig()
    cfg = cfg.replace(imagine=dataclasses.replace(cfg.imagine, chunk_length=50.0))
    positions = _two_laps()
    tiles = list(imagine_chunks(positions, None, cfg, None))
    whole = imagine(positions, None, cfg, None)
    assert len(tiles) > 6
    np.testing.assert_array_equal(np.concatenate([t.points for t in tiles]), whole.points)
    np.testing.assert_array_equal(np.concatenate([t.chunk.corridor.keys for t in tiles]), whole.keys)
    assert len(np.unique(whole.keys)) == len(whole.keys)
    lap = 2 * np.pi * 40.0
    second = [t for t in tiles if t.chunk.s_range[0] >= lap + 50.0]
    assert second and sum(len(t.points) for t in second) < 0.02 * len(whole.points)


def test_top_view_sample_is_a_bounded_regular_subsample():
    rng = np.random.default_rng(2)
    parts = [rng.normal(size=(int(k), 3)) for k in rng.integers(0, 5000, 40)]
    sample = TopViewSample(max_points=3000)
    for part in parts:
        sample.add(part)
    whole = np.concatenate(parts)
    assert sample.seen == len(whole) and len(sample.points) <= 3000
    assert len(sample.points) > 3000 // 2 - 1  # the bound is used, not a tenth of it
    np.testing.assert_array_equal(sample.points, whole[::sample.stride].astype(np.float32))


def _stage1_run(tmp_path, chunk_length=5.0, km=30.0):
    x = np.arange(0.0, km * 1000.0, 1.0)
    path = tmp_path / 'long.npy'
    np.save(path, np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1))
    cfg = tmp_path / 'short_tiles.yaml'
    cfg.write_text(f'imagine:\n  chunk_length: {chunk_length}\n')
    out = tmp_path / 'map.ply'
    proc = subprocess.Popen([sys.executable, '-m', 'gdm_ros.cli.imagine', str(path), '--stage1-only', '--config',
                             str(cfg), '-o', str(out), '--quiet', '--no-png'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if out.exists() and out.stat().st_size > 100_000:
            break
        time.sleep(0.05)
    assert proc.poll() is None, 'the run ended before it could be interrupted'
    return proc, out


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGKILL])
@pytest.mark.multiprocess
def test_an_interrupted_gdm_imagine_leaves_a_valid_ply(tmp_path, sig):
    proc, out = _stage1_run(tmp_path)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    points, fields = read_ply(out)
    assert len(points) > 1000 and len(fields['confidence']) == len(points)
    assert np.isfinite(points).all() and points[:, 0].min() >= -25.0
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        last = stderr.strip().splitlines()[-1]
        assert last.startswith(f'gdm_imagine: interrupted: {out} holds the {len(points):,} points of the first ')
        assert last.endswith(' km (a valid PLY)') and 'Traceback' not in stderr
    else:
        assert proc.returncode == -signal.SIGKILL
