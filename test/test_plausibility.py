"""Plausibility metrics (swept volume, road share at the path, height profile) on clouds with known answers."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import PathError, PointCloudError
from gdm_ros.metrics import HEIGHT_BAND_NAMES, height_above_road, path_frame, plausibility

OFFSET = 2.0  # pose frame above the road
PATH = np.stack([np.linspace(0.0, 100.0, 101), np.zeros(101), np.full(101, OFFSET)], axis=1)  # road at z = 0


def _plane(x=(10.0, 90.0), y=(-10.0, 10.0), step=0.5, z=0.0) -> np.ndarray:
    xs, ys = np.arange(*x, step), np.arange(y[0], y[1] + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys, indexing='ij')
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)


def _box(lo, hi, step=0.25) -> np.ndarray:
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)


def test_flat_road_is_free_and_on_the_road():
    road = _plane()
    p = plausibility(road, PATH, OFFSET, reference=road)
    assert p.swept_volume == 0.0
    assert p.road_share == 1.0
    assert p.height_bands == (0.0, 1.0, 0.0, 0.0, 0.0)
    assert p.above_3m == 0.0 and p.height_w1 == 0.0
    assert len(p.height_bands) == len(HEIGHT_BAND_NAMES)


def test_box_inside_the_swept_volume_is_counted_and_one_beside_it_is_not():
    road = _plane()
    inside = _box((40.0, -1.0, 0.75), (44.0, 1.0, 2.0))   # a car-sized box on the lane
    beside = _box((40.0, 2.0, 0.75), (44.0, 2.75, 2.0))   # a parked car beyond 1.5 m, still within 3 m
    above = _box((40.0, -1.0, 3.0), (44.0, 1.0, 3.5))     # a crown over the lane, above the vehicle
    cloud = np.concatenate([road, inside, beside, above])
    p = plausibility(cloud, PATH, OFFSET)
    assert p.swept_volume == pytest.approx(len(inside) / len(cloud))
    near_road = int((np.abs(road[:, 1]) <= 3.0).sum())
    assert p.road_share == pytest.approx(near_road / (near_road + len(inside) + len(beside) + len(above)))
    assert p.height_w1 is None
    # A narrower, lower vehicle leaves the same box partly outside its volume.
    q = plausibility(cloud, PATH, OFFSET, half_width=0.5, height=1.0)
    part = (np.abs(inside[:, 1]) <= 0.5) & (inside[:, 2] <= 1.0)
    assert q.swept_volume == pytest.approx(part.sum() / len(cloud))


def test_height_bands_and_wasserstein_of_known_mixtures():
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(10, 90, 4000), rng.uniform(5, 20, 4000)])
    flat = np.column_stack([xy, np.zeros(4000)])
    # Reference: half of the points on the road, half 10 m up. Map: all on the road -> W1 = 0.5 * 10 m.
    half = np.column_stack([xy, np.where(np.arange(4000) % 2 == 0, 0.0, 10.0)])
    p = plausibility(flat, PATH, OFFSET, reference=half)
    assert p.height_w1 == pytest.approx(5.0)
    # A quarter of the points in each of four bands: heights -1, 1, 5, 12 m.
    mix = np.column_stack([xy, np.array([-1.0, 1.0, 5.0, 12.0])[np.arange(4000) % 4]])
    q = plausibility(mix, PATH, OFFSET, reference=flat)
    assert q.height_bands == pytest.approx((0.25, 0.0, 0.25, 0.25, 0.25))
    assert q.above_3m == pytest.approx(0.5)
    assert q.height_w1 == pytest.approx((1.0 + 1.0 + 5.0 + 12.0) / 4)  # every point moves to 0
    assert np.isnan(q.road_share)  # no point within 3 m of the path
    d = q.as_dict()
    assert d['above_3m'] == pytest.approx(0.5) and d['height_band_0'] == pytest.approx(0.25)


def test_heights_follow_a_hilly_road_and_lateral_is_signed():
    s = np.linspace(0.0, 100.0, 201)
    path = np.stack([s, np.zeros_like(s), 0.06 * s + OFFSET], axis=1)  # a 6 % grade
    pts = np.array([[50.0, 4.0, 0.06 * 50.0 + 1.0], [80.0, -6.0, 0.06 * 80.0 - 0.5]])
    frame = path_frame(pts, path, OFFSET)
    np.testing.assert_allclose(frame.height, [1.0, -0.5], atol=0.02)
    np.testing.assert_allclose(frame.lateral, [4.0, -6.0], atol=1e-9)  # left of travel is positive
    np.testing.assert_allclose(frame.distance, [4.0, 6.0], atol=0.01)
    np.testing.assert_allclose(height_above_road(pts, path, OFFSET), frame.height)


def test_bad_input_is_a_clear_error():
    with pytest.raises(PointCloudError):
        plausibility(np.zeros((0, 3)), PATH, OFFSET)
    with pytest.raises(PointCloudError):
        plausibility(_plane(), PATH, OFFSET, height=0.2)
    with pytest.raises(PathError):
        plausibility(_plane(), PATH[:1], OFFSET)
