"""The corridor-extrusion baseline: ground band plus walls at +-w, at the configured density."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.evaluation.baselines import extrude
from gdm_ros.config import CorridorConfig, GdmConfig, ImagineConfig


def _cfg(mode=1, ppm=100.0, **corridor):
    return GdmConfig(corridor=CorridorConfig(mode=mode, **corridor),
                     imagine=ImagineConfig(points_per_meter=ppm, chunk_length=50))


def test_band_and_walls_on_a_straight_path():
    x = np.arange(0, 200.0, 0.5)
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, 5.0)], axis=1)
    m = extrude(pos, None, _cfg(), wall_height=8.0, seed=1)
    road = 5.0 - 1.73
    per_metre = len(m.points) / len(m.stations)
    assert per_metre == pytest.approx(100.0, rel=0.01)
    band = np.abs(m.points[:, 2] - road) < 1e-9
    walls = ~band
    assert np.abs(m.points[band, 1]).max() <= 20.5
    assert np.allclose(np.abs(m.points[walls, 1]), 20.0)
    assert m.points[walls, 2].min() >= road and m.points[walls, 2].max() <= road + 8.0
    # band and walls share each station's points in proportion to their areas (40 m vs 2 x 8 m)
    assert band.mean() == pytest.approx(40 / 56, abs=0.02)
    assert np.array_equal(m.points, extrude(pos, None, _cfg(), wall_height=8.0, seed=1).points)


def test_mode3_widths_are_used_per_side():
    x = np.arange(0, 150.0, 0.5)
    pos = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    sparse = np.concatenate([np.c_[x[::4], np.full(len(x[::4]), 6.0), np.ones(len(x[::4]))],
                             np.c_[x[::4], np.full(len(x[::4]), -11.0), np.ones(len(x[::4]))]])
    m = extrude(pos, sparse, _cfg(mode=3, sparse_margin=0.0), seed=0)  # walls exactly at the farthest returns
    walls = m.points[:, 2] > -1.73 + 1e-9
    assert set(np.round(np.unique(m.points[walls, 1]), 6)) == {6.0, -11.0}


def test_loop_adds_no_second_band_or_wall():
    th = np.linspace(0, 4 * np.pi, 1600)
    lap2 = np.stack([45 * np.cos(th), 45 * np.sin(th), np.zeros_like(th)], axis=1)
    one, two = extrude(lap2[:800], None, _cfg()), extrude(lap2, None, _cfg())
    assert len(two.points) < 1.05 * len(one.points)


def test_baseline_and_stage1_maps_share_one_assembly():
    # imagine(model=None) and extrude() are joined by gdm_ros.pipeline.assembly: same per-tile bookkeeping, group rules
    # of their own (stage-1 points index the joined centroids; extrusion points belong to none).
    from gdm_ros.pipeline.imagine import imagine

    t = np.linspace(0.0, 2.0 * np.pi, 400)
    pos = np.stack([60.0 * np.cos(t), 40.0 * np.sin(t), np.zeros_like(t)], axis=1)  # several tiles, one loop
    cfg = _cfg()
    ext = extrude(pos, None, cfg, seed=2)
    cen = imagine(pos, None, cfg, None, seed=2)
    for name in ('keys', 'centroids', 'width_left', 'width_right', 'stations', 'path'):
        assert np.array_equal(getattr(ext, name), getattr(cen, name)), name
    assert len(np.unique(cen.keys)) == len(cen.keys)
    assert np.array_equal(cen.group, np.arange(len(cen.centroids)))
    assert np.array_equal(cen.points, cen.centroids)
    assert (ext.group == -1).all() and ext.confidence.dtype == np.float32 and not ext.confidence.any()
    empty = extrude(pos, None, cfg, s_range=(1e6, 2e6))
    assert empty.points.shape == (0, 3) and empty.keys.dtype == np.int64 and empty.group.dtype == np.int64
