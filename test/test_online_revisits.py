"""A street driven again (ROS-free core): earlier tiles give way to the road driven now, online as offline."""
from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from conftest import wait_for
from gdm_ros.config import GdmConfig
from gdm_ros.voxels import cell_keys
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.metrics import path_frame
from gdm_ros.online.revisits import NewRoad
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.worker import TileWorker, imagine_due
from gdm_ros.stage1.driven_road import narrowest_width
from test_online_worker import Sink

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000


def out_and_back(gap: float = 8.0, rise: float = 1.0) -> np.ndarray:
    """East on y = 0, a U-turn, west on y = ``gap``, ``rise`` metres higher (a street beside the first one)."""
    out_x = np.arange(0.0, 90.0, 0.5)
    turn = np.linspace(-np.pi / 2, np.pi / 2, 26)[1:-1]
    back_x = out_x[::-1]
    radius = gap / 2
    return np.concatenate([
        np.stack([out_x, np.zeros_like(out_x), np.zeros_like(out_x)], axis=1),
        np.stack([90.0 + radius * np.cos(turn), radius + radius * np.sin(turn), rise * (turn + np.pi / 2) / np.pi],
                 axis=1),
        np.stack([back_x, np.full_like(back_x, gap), np.full_like(back_x, rise)], axis=1)])


def config(mode: int = 1) -> GdmConfig:
    base = GdmConfig()
    return base.replace(node=dataclasses.replace(base.node, map_frame='map', max_tiles_per_run=1),
                        corridor=dataclasses.replace(base.corridor, mode=mode))


def drive_online(session: OnlineSession, path: np.ndarray, revisits: list) -> None:
    """Feed ``path`` 20 poses at a time and imagine every due tile (stage 1), as the worker does."""
    stamps = T0 + DT * np.arange(len(path), dtype=np.int64)
    for k in range(0, len(path), 20):
        session.add_poses(stamps[k:k + 20], path[k:k + 20], None, 'map', 'path')
        imagine_due(session, None, revisits.append)
    session.finish()
    imagine_due(session, None, revisits.append)


def test_a_new_road_frees_the_cells_within_reach_and_lifts_those_beyond():
    road = np.stack([np.arange(0.0, 20.0, 0.25), np.full(80, 10.0), np.full(80, 1.0)], axis=1)  # y = 10, z = 1
    stations = np.stack([np.arange(20.0), np.zeros(20), np.zeros(20)], axis=1)  # the tile's own, y = 0, z = 0
    y = np.arange(0.0, 21.0)
    centroids = np.stack([np.full_like(y, 10.0), y, np.zeros_like(y)], axis=1)
    way = NewRoad(road, reach=2.5).give_way(centroids, stations)
    assert way is not None
    np.testing.assert_array_equal(way.keep, (y < 7.5) | (y > 12.5))  # within 2.5 m of the new road: freed
    nearer_beyond = ((y > 5.125) & (y < 7.5)) | (y > 12.5)  # nearer to it by 0.25 m, beyond the reach
    np.testing.assert_allclose(way.lift, np.where(nearer_beyond, 1.0, 0.0))  # onto its height
    past_the_end = centroids + [15.0, 0.0, 0.0]  # x = 25: nearest to the road's end, on none of its rays
    assert not (~NewRoad(road, 2.5).give_way(past_the_end, stations + [15.0, 0.0, 0.0]).keep).any()
    assert NewRoad(road + [0.0, 30.0, 0.0], 2.5).give_way(centroids, stations) is None  # too far away


@pytest.mark.parametrize('mode', [1, 3])
def test_online_the_map_of_a_street_driven_beside_another_matches_the_offline_one(mode):
    path = out_and_back()
    cfg = config(mode)
    session, revisits = OnlineSession(cfg), []
    drive_online(session, path, revisits)
    points = np.asarray(session.snapshot()[0])
    offline = imagine(path, None, cfg, None)
    assert revisits and all(r.describe().startswith('revisit: ') for r in revisits)
    assert sum(r.revisit[0] for r in revisits) > 100  # cells the first street held on the second's road
    # the cells are those stage 1 gives when it knows the whole drive (less the few the online tiling leaves at
    # the end of the drive and a seam, 34 of 5365 before revisits were followed), each mapped once
    online_cells = set(np.unique(cell_keys(points, cfg.corridor.spacing)))
    offline_cells = set(np.unique(cell_keys(np.asarray(offline.points), cfg.corridor.spacing)))
    assert online_cells <= offline_cells and len(offline_cells - online_cells) < 0.01 * len(offline_cells)
    # every centroid (stage 1: the points) stands on the road under its nearest driven station (but inside the
    # rising U-turn, where the stations around a cell stand at every height of the turn, and in the last metre of
    # the drive, past the last whole metre that online tiles reach)
    frame = path_frame(points, path, cfg.corridor.ground_offset)
    assert np.abs(frame.height[(points[:, 0] > 1.0) & (points[:, 0] < 85.0)]).max() < 0.05
    # the replacements carry the stamps of the tiles they replace, and the cells they keep
    made = {r.stamp for r in session.records()}
    assert all(m.record.stamp in made for r in revisits for m in r.moved)


def test_the_worker_publishes_what_gave_way_as_replacements():
    path = out_and_back()
    session = OnlineSession(config())
    sink = Sink(session)
    worker = TileWorker(session, None, sink.tile, sink.correction, logging.getLogger('test_online_revisits'))
    worker.start()
    try:
        stamps = T0 + DT * np.arange(len(path), dtype=np.int64)
        for k in range(0, len(path), 40):  # as driven: the return street is not known when the first is imagined
            session.add_poses(stamps[k:k + 40], path[k:k + 40], None, 'map', 'path')
            worker.wake()
            assert wait_for(lambda: session.published_end >= session.track.length - 60.0, 20.0)
        session.finish()
        worker.wake()
        assert wait_for(session.nothing_left, 20.0)
    finally:
        worker.stop(5.0)
    assert any(c.revisit is not None and c.moved for c in sink.corrections)
    keys = session._store.keys
    assert len(keys) == len(np.unique(keys))


def test_after_a_correction_a_cell_goes_to_the_pass_it_is_nearer_to_now():
    # the return street is driven with a drift that puts it 3 m farther out (y = 11 instead of 8): the first street
    # gives way to it there; the correction then moves it 3 m in, over cells the first street kept. Those nearer
    # to the return street now must be its own, not the first's (a later re-imagining of the first street leaves
    # them to the return street, and a cell the return street does not hold is a hole in the map)
    truth = out_and_back(gap=8.0, rise=0.0)
    drift = 3.0 * np.clip((np.arange(len(truth)) - 180) / 24, 0.0, 1.0)  # grows over the U-turn
    drifted = truth + np.column_stack([np.zeros_like(drift), drift, np.zeros_like(drift)])
    cfg = config(mode=3)
    session, revisits = OnlineSession(cfg), []
    drive_online(session, drifted, revisits)
    assert sum(r.revisit[0] for r in revisits) > 100
    stamps = T0 + DT * np.arange(len(truth), dtype=np.int64)
    session.add_poses(stamps, truth, None, 'map', 'path')  # the loop closure: the drift taken out
    followed = session.follow_correction()
    assert followed is not None and followed.moved

    def owners(y_lo: float, y_hi: float) -> dict[str, int]:
        """How many centroids each street holds in the band y_lo..y_hi along the straight part (x 10-70 m)."""
        count = {'first': 0, 'return': 0}
        for record in session.records():
            c = record.centroids
            band = (c[:, 0] > 10.0) & (c[:, 0] < 70.0) & (c[:, 1] > y_lo) & (c[:, 1] < y_hi)
            count['first' if record.stations[:, 1].mean() < 4.0 else 'return'] += int(band.sum())
        return count

    reach = narrowest_width(cfg.corridor) - 0.5 * cfg.corridor.spacing
    within_reach = owners(8.0 - reach, 7.9)  # what the return street's own rays surely reach, beside it
    rows = len(np.arange(8.0 - cfg.corridor.spacing, 8.0 - reach, -cfg.corridor.spacing))  # centroid rows there
    assert within_reach['first'] == 0 and within_reach['return'] >= 0.95 * 60 * rows
    keys = np.concatenate([cell_keys(r.centroids, cfg.corridor.spacing) for r in session.records()])
    assert len(keys) == len(np.unique(keys))  # and no cell twice
