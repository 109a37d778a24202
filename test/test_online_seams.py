"""Seams after a correction: tiles that a correction moves by different rigid motions still meet.

A correction that varies along the track (heading drift taken out bit by bit, a scale error of the odometry) fits
each tile with a different rigid motion. Moved rigidly, two neighbours part at their seam: by the fits' residual
along the road and by their difference in turn at the edge of a bend. The map must stay closed across them.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gdm_ros.config import CorridorConfig
from gdm_ros.online.corrections import rigid_fit, tile_motion
from gdm_ros.online.map_store import MapStore
from gdm_ros.online.tile_records import TileRecord
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage1.paths import resample_path

RADIUS, LENGTH, HALF_WIDTH = 80.0, 30.0, 20.0


def on_bend(s: np.ndarray) -> np.ndarray:
    """(N, 3) the old track: an arc of ``RADIUS``, arc length ``s``."""
    a = s / RADIUS
    return np.column_stack([RADIUS * np.sin(a), RADIUS * (1.0 - np.cos(a)), np.zeros_like(s)])


def drift_removed(kappa: float):
    """The corrected track when a heading drift of ``kappa`` rad/m from 30 m on is taken out (integrated finely)."""
    fine = np.arange(0.0, 400.0, 0.01)
    heading = fine / RADIUS + kappa * np.clip(fine - 30.0, 0.0, None)
    step = np.column_stack([np.cos(heading), np.sin(heading)])
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (step[1:] + step[:-1]) * 0.01, axis=0)])

    def corrected(s: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(s, fine, xy[:, 0]), np.interp(s, fine, xy[:, 1]), np.zeros_like(s)])
    return corrected


def scale_removed(eps: float):
    """The corrected track when the odometry measured the arc from 30 m on ``eps`` too short."""
    return lambda s: on_bend(np.where(s > 30.0, 30.0 + (s - 30.0) * (1.0 + eps), s))


def bend_tile(index: int, rng, skip: np.ndarray | None = None) -> tuple:
    """A tile as the node makes it: stage 1's centroids for its 30 m of the bend (band 20 m either side, the cells
    of the tiles before it skipped), eight points around each."""
    s = np.arange(0.0, 6 * LENGTH + 1.0, 0.5)
    path = resample_path(on_bend(s), spacing=1.0, tangent_window=3.0)
    corridor = build_corridor(path, CorridorConfig(width=HALF_WIDTH), None, rng,
                              s_range=(LENGTH * index, LENGTH * (index + 1)), skip_keys=skip)
    stations = np.flatnonzero(corridor.emitted)
    group = np.repeat(np.arange(len(corridor)), 8)
    points = corridor.centroids[group] + rng.uniform(-0.5, 0.5, (len(group), 3)) * [1.0, 1.0, 0.2]
    record = TileRecord(index, 1000 + index, LENGTH * index, LENGTH * (index + 1), path.s[stations],
                        path.points[stations], corridor.centroids, group)
    return points, np.ones(len(points), np.float32), corridor.keys, record


def bend_map(rng) -> MapStore:
    """Six tiles along the bend, each skipping the cells of those before it."""
    store = MapStore(max_points=10**7, voxel=0.5)
    for i in range(6):
        store.add_tile(*bend_tile(i, rng, store.keys))
    return store


def widest_hole(store: MapStore, corrected) -> float:
    """The farthest any place of the corrected street (its road and out to 19 m either side) lies from a map
    point, in x-y [m]; the untouched map's is about 1.15 m (at the edge of the outer side, where the rays fan out)."""
    tree = cKDTree(store.full()[0][:, :2])
    s = np.arange(0.5, 6 * LENGTH, 0.25)
    road = corrected(s)[:, :2]
    tangent = np.gradient(road, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return max(float(tree.query(road + off * normal)[0].max()) for off in np.arange(-19.0, 19.5, 0.5))


@pytest.mark.parametrize('corrected', [drift_removed(0.005), scale_removed(0.03)], ids=['heading', 'scale'])
def test_tiles_a_varying_correction_fits_apart_still_meet_at_their_seams(corrected):
    store = bend_map(np.random.default_rng(21))
    untouched = widest_hole(store, on_bend)
    followed = store.follow(corrected, bend=0.5)
    # every fit within the bend: the five corrected tiles moved (and the first republished for cells it gave up to
    # them), none redone
    assert {m.record.index for m in followed.moved} >= {1, 2, 3, 4, 5} and not followed.removed
    # blended: 1.23 m (heading) and 1.18 m (scale); moved rigidly, the seams opened to 2.29 m and 1.63 m
    assert widest_hole(store, corrected) < untouched + 0.1


def rows_tile(index: int) -> TileRecord:
    """A tile whose centroids stand in one row across each station, a metre apart (to read the motion row by row)."""
    s = LENGTH * index + np.arange(LENGTH) + 0.5
    stations = on_bend(s)
    normal = np.column_stack([-np.sin(s / RADIUS), np.cos(s / RADIUS), np.zeros_like(s)])
    across = np.arange(-HALF_WIDTH, HALF_WIDTH + 1.0)
    centroids = (stations[:, None] + across[None, :, None] * normal[:, None]).reshape(-1, 3)
    group = np.repeat(np.arange(len(centroids)), 8)
    return TileRecord(index, 1000 + index, LENGTH * index, LENGTH * (index + 1), s, stations, centroids, group)


def test_a_tile_moves_rigidly_in_its_body_and_by_the_track_s_correction_at_its_ends():
    record = rows_tile(2)
    corrected = drift_removed(0.005)
    new = corrected(record.station_s)
    fit = rigid_fit(record.stations, new)
    motion = tile_motion(fit, record.station_s, record.stations, new, record.centroids, blend=6.0)
    moved = motion.centroids(record.centroids)
    per_station = moved.reshape(len(new), -1, 3)
    # the road's centroid at each end station lands on the corrected end station, the row across stays straight
    middle = per_station.shape[1] // 2
    np.testing.assert_allclose(per_station[[0, -1], middle], new[[0, -1]], atol=1e-9)
    body = slice(7, -7)  # more than 6 m of arc from both ends: the fit itself
    np.testing.assert_allclose(per_station[body].reshape(-1, 3),
                               fit.apply(record.centroids.reshape(len(new), -1, 3)[body].reshape(-1, 3)), atol=1e-9)
    assert fit.residual > 0.05  # a correction no rigid motion follows exactly: the ends differ from the fit
    rows = per_station[[0, -1]]
    spread = np.linalg.norm(np.diff(rows, axis=1), axis=2)
    np.testing.assert_allclose(spread, 1.0, atol=1e-9)  # a turned row, not a sheared one
    # the points follow their centroids
    points = record.centroids[record.group] + 0.1
    np.testing.assert_allclose(motion.apply(points, record.group), moved[record.group] + np.einsum(
        'pij,j->pi', motion.rotations[record.group], np.full(3, 0.1)), atol=1e-9)


def test_a_strip_narrower_than_a_cell_s_neighbourhood_but_bare_of_points_is_a_hole():
    """Two passes of a street that a correction moved apart leave a strip of cells between them: at its edges a
    mapped cell lies within one cell of each lane point, so only the points show it (the 100 km soak's gaps)."""
    from gdm_ros.online.corrections import bare_lanes
    from gdm_ros.voxels import cell_keys as keys_of

    stations = [np.column_stack([np.arange(10.0) + 0.5, np.full(10, 3.0), np.zeros(10)])]  # a lane along y = 3
    xs = np.arange(0.0, 10.0) + 0.5
    held = np.concatenate([np.column_stack([xs, np.full(10, y)]) for y in (0.5, 1.5, 4.5, 5.5)])  # strip y 2..4
    keys = np.sort(keys_of(held, 1.0))

    def holds(k: np.ndarray) -> np.ndarray:
        return np.isin(k, keys)

    def ground(near_strip: float):
        rng = np.random.default_rng(3)
        points = np.concatenate([c + rng.uniform(-0.5, 0.5, (20, 2)) for c in held])
        points = np.concatenate([points, np.column_stack([xs, np.full(10, near_strip)])])
        return lambda xy: points

    assert not bare_lanes(stations, 1.5, holds, 1.0)[0]  # the cells alone see no hole
    assert bare_lanes(stations, 1.5, holds, 1.0, ground(near_strip=0.0))[0]
    assert not bare_lanes(stations, 1.5, holds, 1.0, ground(near_strip=3.0))[0]  # ground shows in the strip
