"""OnlineSession without ROS: what the node feeds in and what comes out, on the stage-1 baseline (no model)."""
from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pytest

from gdm_ros.config import CorridorConfig, GdmConfig, NodeConfig
from conftest import ManualClock
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.startup import warm_up

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000


Clock = ManualClock


def config(mode: int = 1, **node) -> GdmConfig:
    base = GdmConfig()
    return base.replace(corridor=dataclasses.replace(base.corridor, mode=mode, sparse_margin=0.0),
                        node=dataclasses.replace(base.node, **{'map_frame': 'map', **node}))


def straight(n: int, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    positions = np.stack([np.arange(n) * step, np.zeros(n), np.zeros(n)], axis=1)
    return T0 + DT * np.arange(n, dtype=np.int64), positions


def session_with(cfg: GdmConfig, warnings: list[str] | None = None) -> tuple[OnlineSession, Clock]:
    clock = Clock()
    return OnlineSession(cfg, (warnings.append if warnings is not None else None), clock), clock


def test_a_job_carries_the_window_the_stamp_of_the_completing_pose_and_the_seed():
    session, clock = session_with(config())
    stamps, positions = straight(60)
    assert session.add_poses(stamps[:35], positions[:35], None, 'map', 'path') == 35
    assert session.next_job() is None  # 34 m < 30 + 10
    clock.now = 3.0
    session.add_poses(stamps, positions, None, 'map', 'path')  # 59 m: tile 0 due (duplicates are dropped)
    clock.now = 4.0
    job = session.next_job()
    assert job is not None and (job.span.index, job.span.start, job.span.end) == (0, 0.0, 30.0)
    assert job.span.due_since == 3.0 and job.seed == 0 and job.window_start == 0.0
    assert job.positions[-1, 0] == pytest.approx(40.0)  # the window reaches lookahead past the tile end
    assert job.stamp == stamps[40]  # the pose at s = 40 m completed the tile
    assert job.s_range == (0.0, 30.0) and job.sparse is None and len(job.skip_keys) == 0
    # the whole track so far bounds the driven volume (a pass from long ago may lie beside this tile)
    assert job.driven is not None and np.array_equal(job.driven, positions)
    result = session.run(job, None)
    record = session.complete(job, result)
    assert record is not None and (record.index, record.stamp, record.start, record.end) == (0, stamps[40], 0.0, 30.0)
    view = session.map_view()
    assert view.total == len(view.points) == len(result.points) > 0
    session.published(job.span)
    assert session.published_end == 30.0 and session.map_points == len(result.points)
    later = session.next_job()
    assert later is None  # 59 m: the next tile needs 70 m


def test_tiles_match_one_imagine_call_over_the_whole_path():
    """Tile by tile through the session equals imagining the same stretches in one call (no seams, no overlap)."""
    cfg = config()
    session, _ = session_with(cfg)
    stamps, positions = straight(101)
    session.add_poses(stamps, positions, None, 'map', 'path')
    jobs = []
    while (job := session.next_job()) is not None:
        result = session.run(job, None)
        session.complete(job, result)
        session.published(job.span)
        jobs.append(job)
    assert [(j.span.start, j.span.end) for j in jobs] == [(0.0, 90.0)]  # three due tiles joined (max 4)
    whole = imagine(positions, None, cfg, None, s_range=(0.0, 90.0))
    # the store keeps float32 offsets from a float64 tile origin: equal to a few micrometres, not bit for bit
    np.testing.assert_allclose(session.snapshot()[0], whole.points, rtol=0, atol=1e-5)


def test_finish_reports_the_target_and_then_nothing_left():
    session, _ = session_with(config())
    stamps, positions = straight(76)
    session.add_poses(stamps, positions, None, 'map', 'path')
    job = session.next_job()
    assert job is not None and job.span.end == 60.0
    status = session.finish()
    assert status.target == 75.0 and not status.nothing_left
    session.complete(job, session.run(job, None))
    session.published(job.span)
    rest = session.next_job()
    assert rest is not None and (rest.span.start, rest.span.end) == (60.0, 75.0)
    assert not session.wait_until_published(0.01)
    waiter = threading.Thread(target=lambda: session.published(rest.span))
    waiter.start()
    assert session.wait_until_published(5.0)
    waiter.join()
    again = session.finish()
    assert again.target == 75.0 and again.nothing_left


def test_a_skipped_job_is_not_waited_for():
    session, _ = session_with(config())
    stamps, positions = straight(41)
    session.add_poses(stamps, positions, None, 'map', 'path')
    job = session.next_job()
    assert job is not None
    session.skip(job)
    assert session.nothing_left() and session.map_points == 0


def test_the_first_frame_is_adopted_and_other_frames_are_dropped_with_a_warning():
    warnings: list[str] = []
    session, _ = session_with(config(map_frame=''), warnings)
    stamps, positions = straight(5)
    assert session.frame == ''
    assert session.add_poses(stamps[:3], positions[:3], None, 'odom', 'odom') == 3
    assert session.frame == 'odom'
    assert session.add_poses(stamps[3:], positions[3:], None, 'map', 'path') == 0
    assert len(session.track) == 3 and "frame 'map' dropped" in warnings[-1]


def test_rejected_poses_are_warned_about_by_reason():
    warnings: list[str] = []
    session, _ = session_with(config(), warnings)
    stamps, positions = straight(5)
    session.add_poses(stamps, positions, None, 'map', 'path')
    bad = positions[-1:] + [[math.nan, 0.0, 0.0]]
    assert session.add_poses(stamps[-1:] + DT, bad, None, 'map', 'path') == 0
    assert session.add_poses(stamps[:1] - DT, positions[:1], None, 'map', 'path') == 0
    assert any('non-finite pose' in w for w in warnings) and any('back in time' in w for w in warnings)


def test_warnings_are_throttled_per_kind():
    warnings: list[str] = []
    session, clock = session_with(config(warn_period=5.0), warnings)
    for t in (0.0, 1.0, 4.9, 5.0, 6.0):
        clock.now = t
        session.warn('a', f'a at {t}')
        session.warn('b', f'b at {t}')
    assert warnings == ['a at 0.0', 'b at 0.0', 'a at 5.0', 'b at 5.0']


def test_sensor_returns_reach_the_job_in_mode_3_only():
    cfg = config(mode=3, sensor_frames=('lidar',), sensor_mountings=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    warnings: list[str] = []
    session, _ = session_with(cfg, warnings)
    stamps, positions = straight(60)
    for k in range(0, 60, 5):  # ahead of the poses: they wait
        session.add_sparse('lidar', int(stamps[k]), np.array([[0.0, 8.0, 0.0]]), 'sparse_points')
    session.add_sparse('camera', int(stamps[0]), np.ones((1, 3)), 'sparse_points')
    assert session.sparse_status() == (12, 0) and 'unknown frame' in warnings[-1]
    session.add_poses(stamps, positions, None, 'map', 'path')
    job = session.next_job()
    assert job is not None and job.sparse is not None
    assert session.sparse_status() == (0, 12)
    np.testing.assert_allclose(job.sparse[:, 1:], np.tile([8.0, 1.0], (len(job.sparse), 1)))
    result = session.run(job, None)
    assert 6.0 <= result.points[:, 1].max() <= 9.0  # the returns at 8 m bound the left side
    session.published(job.span)
    session.set_config(cfg.replace(corridor=CorridorConfig(mode=1)))  # a run-time change: from the next tile on
    later, more = straight(100)
    session.add_poses(later, more, None, 'map', 'path')
    job = session.next_job()
    assert job is not None and job.span.start == 30.0 and job.sparse is None and job.config.corridor.mode == 1


@pytest.mark.parametrize('mode, behind', [(1, 10.0), (3, 42.0)])
def test_a_mode_3_tile_reaches_back_as_far_as_its_cells_hear(mode, behind):
    cfg = config(mode=mode)              # lookahead 10 m; Mode 3 cells hear kind_reach 40 stations, 2 more kept
    session, _ = session_with(cfg)
    stamps, positions = straight(221)
    session.add_poses(stamps[:101], positions[:101], None, 'map', 'path')
    first = session.next_job()
    assert first is not None and (first.span.start, first.span.end) == (0.0, 90.0)
    session.complete(first, session.run(first, None))
    session.published(first.span)
    session.add_poses(stamps, positions, None, 'map', 'path')
    job = session.next_job()
    assert job is not None and job.span.start == 90.0
    # the track behind the tile is known: as much of it as a cell of the tile hears; ahead only the lookahead
    assert job.window_start == 90.0 - behind and job.positions[0, 0] == pytest.approx(90.0 - behind)
    assert job.positions[-1, 0] == pytest.approx(job.span.end + 10.0)


def test_sparse_returns_are_capped_per_tile_by_an_even_thinning():
    cfg = config(mode=3, sensor_frames=('lidar',), sensor_mountings=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
                 max_sparse_points=100)
    session, _ = session_with(cfg)
    stamps, positions = straight(60)
    session.add_poses(stamps, positions, None, 'map', 'path')
    along = np.linspace(-10.0, 10.0, 500)  # 500 returns per pose along 20 m, 8 m to the left: 30,000 in all
    for k in range(60):
        session.add_sparse('lidar', int(stamps[k]), np.stack([along, np.full(500, 8.0), np.zeros(500)], axis=1),
                           'sparse_points')
    job = session.next_job()
    assert job is not None and job.sparse is not None and len(job.sparse) == 100
    # an even thinning: the kept returns still cover the tile from end to end
    assert job.sparse[:, 0].min() < 2.0 and job.sparse[:, 0].max() > 28.0


def test_a_closed_session_takes_no_more_tiles():
    session, _ = session_with(config())
    stamps, positions = straight(41)
    session.add_poses(stamps, positions, None, 'map', 'path')
    job = session.next_job()
    assert job is not None
    result = session.run(job, None)
    session.close()
    assert session.complete(job, result) is None and session.map_points == 0


def test_save_map_writes_the_whole_map(tmp_path):
    from gdm_ros.io.ply import read_ply

    session, _ = session_with(config())
    stamps, positions = straight(41)
    session.add_poses(stamps, positions, None, 'map', 'path')
    job = session.next_job()
    assert job is not None
    session.complete(job, session.run(job, None))
    path = session.save_map(tmp_path / 'maps')
    points, fields = read_ply(path)
    np.testing.assert_allclose(points, session.snapshot()[0], atol=1e-3)
    assert fields['confidence'].shape == (len(points),)


def test_warm_up_without_a_model_is_a_tiny_generation(monkeypatch):
    import time

    from gdm_ros.errors import Cancelled
    from gdm_ros.online import startup

    calls, made = [], []

    def spy(positions, sparse, cfg, model, **kwargs):
        calls.append((positions, sparse, cfg, model, kwargs))
        made.append(imagine(positions, sparse, cfg, model, **kwargs))
        return made[-1]

    monkeypatch.setattr(startup, 'imagine', spy)
    cfg = config()
    t0 = time.perf_counter()
    seconds = warm_up(cfg, None)
    outer = time.perf_counter() - t0
    # one generation with the given config and model on a short straight path, one small tile of it
    assert len(calls) == 1
    positions, sparse, used, model, kwargs = calls[0]
    assert used is cfg and model is None and sparse is None
    assert positions.shape == (12, 3) and np.array_equal(positions[:, 0], np.arange(12.0))
    assert kwargs['s_range'] == (4.0, 6.0) and kwargs['seed'] == 0 and kwargs['should_stop'] is None
    assert len(made[0].points) > 0  # it generated a map (the stage-1 centroids of that tile)
    assert 0.0 < seconds <= outer  # the wall time of that generation, not a constant
    with pytest.raises(Cancelled):  # should_stop reaches the generation
        warm_up(cfg, None, lambda: True)
    assert len(calls) == 2


def test_node_config_defaults_are_what_the_session_uses():
    cfg = config()
    session, _ = session_with(cfg)
    assert session.config is cfg and isinstance(cfg.node, NodeConfig) and session.last_stamp is None


def test_save_map_refuses_an_empty_map_and_answers_absolute_paths(tmp_path, monkeypatch):
    from gdm_ros.errors import GdmError

    session, _ = session_with(config())
    with pytest.raises(GdmError, match='empty'):
        session.save_map(tmp_path)
    stamps, positions = straight(41)
    session.add_poses(stamps, positions, None, 'map', 'path')
    job = session.next_job()
    assert job is not None
    session.complete(job, session.run(job, None))
    monkeypatch.chdir(tmp_path)
    path = session.save_map('relative/maps')
    assert path.is_absolute() and path.parent == tmp_path / 'relative' / 'maps' and path.is_file()


def test_finish_status_messages():
    session, _ = session_with(config())
    assert session.finish().describe() == 'nothing to imagine: no poses received yet'
    stamps, positions = straight(46)
    session.add_poses(stamps, positions, None, 'map', 'path')
    assert session.finish().describe() == 'imagining the track up to 45 m'
    while (job := session.next_job()) is not None:
        session.published(job.span)
    assert session.finish().describe().startswith('nothing left to imagine: the map already reaches 45 m')


def test_a_density_that_does_not_fit_in_memory_is_refused_at_start_and_at_run_time():
    from gdm_ros.errors import ConfigError
    from gdm_ros.online.density import density_bound

    base = GdmConfig()
    assert density_bound(base) == pytest.approx(2 ** 31 / (600 * 120.0))  # 4 joined 30 m tiles, 600 B a point
    dense = base.replace(imagine=dataclasses.replace(base.imagine, points_per_meter=40000.0))
    with pytest.raises(ConfigError, match='points_per_meter.*40000 points per metre would need about 2.7 GiB'):
        OnlineSession(dense)
    session = OnlineSession(base)
    with pytest.raises(ConfigError, match='at most 29,826 fit'):
        session.set_config(dense)
    assert session.config.imagine.points_per_meter == base.imagine.points_per_meter  # the old config stays
