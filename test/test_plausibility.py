"""Plausibility metrics (swept volume, road share at the path, height profile, layout) on clouds with known
answers."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import PathError, PointCloudError
from gdm_ros.metrics import (HEIGHT_BAND_NAMES, ISOLATED_DISTANCE, TOWER_HEIGHT, TOWER_RADIUS, LayoutTally,
                             height_above_road, isolated_points, path_frame, plausibility)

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


def _wall(y: float, x=(10.0, 90.0), z=(0.0, 8.0), step=0.5) -> np.ndarray:
    """A vertical wall at lateral offset ``y`` along the straight path, from ``z[0]`` to ``z[1]`` above the road."""
    xs, zs = np.arange(*x, step), np.arange(z[0], z[1] + 1e-9, step)
    gx, gz = np.meshgrid(xs, zs, indexing='ij')
    return np.stack([gx.ravel(), np.full(gx.size, y), gz.ravel()], axis=1)


@pytest.mark.parametrize('d, d2', [(4.0, 14.0), (-6.0, 6.0), (20.0, 7.5)])
def test_lateral_w1_of_a_wall_against_a_wall_at_another_offset(d, d2):
    road = _plane()
    ours, truth = np.concatenate([road, _wall(d)]), np.concatenate([road, _wall(d2)])
    p = plausibility(ours, PATH, OFFSET, reference=truth)
    assert p.lateral_w1 == pytest.approx(abs(abs(d) - abs(d2)), abs=1e-9)  # the road (below 1 m) takes no part
    same = plausibility(truth, PATH, OFFSET, reference=truth)
    assert same.lateral_w1 == 0.0 and same.height_w1 == 0.0
    assert plausibility(ours, PATH, OFFSET).lateral_w1 is None  # no reference


def test_lateral_w1_is_nan_when_a_side_has_nothing_above_the_road():
    road, wall = _plane(), _wall(8.0)
    assert np.isnan(plausibility(road, PATH, OFFSET, reference=wall).lateral_w1)
    assert np.isnan(plausibility(wall, PATH, OFFSET, reference=road).lateral_w1)
    assert np.isnan(plausibility(road, PATH, OFFSET, reference=road).as_dict()['lateral_w1'])


def test_a_point_high_over_the_path_is_a_tower_and_a_lower_or_farther_one_is_not():
    road = _plane()
    tower = np.array([[50.0, 3.0, 15.0]])
    low = np.array([[50.0, 3.0, 11.0]])                   # under the tower height
    far = np.array([[60.0, 12.0, 15.0]])                  # beyond the tower radius
    edge = np.array([[70.0, -TOWER_RADIUS, TOWER_HEIGHT + 0.5]])  # on the radius: within it
    assert TOWER_HEIGHT == 12.0 and TOWER_RADIUS == 10.0
    p = plausibility(np.concatenate([road, tower, low, far, edge]), PATH, OFFSET)
    assert p.towers_share == pytest.approx(2 / (len(road) + 4))
    assert plausibility(np.concatenate([road, low, far]), PATH, OFFSET).towers_share == 0.0
    assert plausibility(road, PATH, OFFSET).as_dict()['towers_share'] == 0.0


def test_an_isolated_point_counts_and_one_with_a_neighbour_at_1_9_m_does_not():
    road = _plane()                                       # 0.5 m grid: every point has neighbours
    alone = np.array([[50.0, 0.0, 20.0]])
    pair = np.array([[30.0, 30.0, 5.0], [30.0, 31.9, 5.0]])
    twin = np.array([[70.0, -30.0, 5.0], [70.0, -30.0, 5.0]])  # a duplicate is a neighbour at 0 m
    cloud = np.concatenate([road, alone, pair, twin])
    p = plausibility(cloud, PATH, OFFSET, reference=cloud)
    assert ISOLATED_DISTANCE == 2.0
    assert p.isolated_share == pytest.approx(1 / len(cloud))
    assert isolated_points(cloud)[len(road)] and not isolated_points(cloud)[len(road) + 1:].any()
    assert plausibility(np.concatenate([road, pair]), PATH, OFFSET).isolated_share == 0.0
    # At exactly the distance the neighbour still counts; just beyond it does not.
    assert not isolated_points(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])).any()
    assert isolated_points(np.array([[0.0, 0.0, 0.0], [2.001, 0.0, 0.0]])).all()
    assert plausibility(alone, PATH, OFFSET).isolated_share == 1.0  # one point has no other point at all


def test_layout_tally_over_chunks_matches_the_whole_map():
    rng = np.random.default_rng(3)
    n = 6000
    x = rng.uniform(0.0, 100.0, n)
    cloud = np.stack([x, rng.uniform(-20.0, 20.0, n), rng.uniform(-1.0, 20.0, n)], axis=1)  # sparse: floaters
    whole = plausibility(cloud, PATH, OFFSET)
    assert 0.0 < whole.isolated_share < 1.0 and 0.0 < whole.towers_share < 1.0
    tally = LayoutTally(OFFSET)
    for a in range(0, 100, 25):
        inside = (x >= a) & (x < a + 25)
        tally.add(cloud[inside], PATH[max(a - 20, 0): a + 46])  # the chunk's stretch of path with a margin
    tally.add(np.zeros((0, 3)), PATH)  # an empty chunk changes nothing
    assert tally.points == n
    towers, isolated = tally.shares()
    assert towers == pytest.approx(whole.towers_share) and isolated == pytest.approx(whole.isolated_share)
    assert all(np.isnan(v) for v in LayoutTally(OFFSET).shares())


def test_the_demo_prints_the_layout_metrics_beside_the_ground_truths():
    from gdm_ros.ros.demo import plausibility_lines

    road, truth_wall = _plane(), _wall(12.0)
    truth = np.concatenate([road, truth_wall])
    ours = np.concatenate([road, _wall(5.0), [[50.0, 2.0, 15.0]]])  # nearer facades, one floating tower point
    scores = {name: plausibility(cloud, PATH, OFFSET, truth) for name, cloud in (('imagined', ours), ('truth', truth))}
    lines = plausibility_lines(scores)
    by_name = {line.split(':')[0]: line for line in lines}
    towers = by_name['more than 12 m above the road within 10 m of the path (towers)']
    assert towers.endswith(f"{100 / len(ours):.2f} % (ground truth 0.00 %)")
    isolated = by_name['isolated']
    assert isolated.endswith(f"no other point within 2 m: {100 / len(ours):.2f} % (ground truth 0.00 %)")
    lateral = [line for line in lines if line.startswith('lateral distance to the ground truth')][0]
    assert lateral.endswith(f"{scores['imagined'].lateral_w1:.2f} m (ground truth 0.00 m)")
    assert 6.9 < scores['imagined'].lateral_w1 < 7.1  # the walls' 7 m, moved by the one tower point
