"""imagine_node in-process: real rclpy nodes and an executor on a private context (no mocks).

Most tests run the stage-1 baseline (``model: none``), which exercises every ROS mechanism in milliseconds per
tile; one test runs a real (small, untrained) checkpoint through the node.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2, Range
from std_srvs.srv import Trigger

from conftest import wait_for
from gdm_ros.voxels import cell_keys
from gdm_ros.errors import CheckpointError, ConfigError
from gdm_ros.ros.node import qos
from gdm_ros.ros.messages.pointcloud2 import stamp_from_ns, to_pointcloud2
from node_helpers import Harness, cloud_points, straight_track


@pytest.mark.slow
def test_growing_path_gives_ordered_tiles_that_cover_it(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor)
    positions, quats, stamps = straight_track(100.0, step=1.0)
    h.drive(positions, quats, stamps, every=10)
    assert h.wait_tiles(3) and len(h.tiles) == 3
    starts = []
    for k, msg in enumerate(h.tiles):
        assert msg.header.frame_id == 'map' and [f.name for f in msg.fields] == ['x', 'y', 'z', 'confidence']
        pts, conf = cloud_points(msg)
        assert len(pts) > 1000 and conf.shape == (len(pts),)
        assert 30 * k - 1.0 <= np.median(pts[:, 0]) <= 30 * k + 30
        starts.append(pts[:, 0].min())
        # Mode 1: 20 m to each side of the path.
        assert pts[:, 1].max() == pytest.approx(20, abs=1.0) and pts[:, 1].min() == pytest.approx(-20, abs=1.0)
    assert starts == sorted(starts)
    allx = np.concatenate([cloud_points(m)[0][:, 0] for m in h.tiles])
    covered = np.unique(np.floor(allx[(allx >= 0) & (allx < 90)]).astype(int))
    assert covered.tolist() == list(range(90))
    # Tiles never overlap: every 1 m cell holds points of one tile only.
    cells = [set(map(tuple, np.floor(cloud_points(m)[0][:, :2]).astype(int).tolist())) for m in h.tiles]
    assert not (cells[0] & cells[1]) and not (cells[1] & cells[2])
    assert wait_for(lambda: len(h.maps) >= 1 and h.maps[-1].width == sum(m.width for m in h.tiles))
    assert len(h.node.tile_latencies) == 3


@pytest.mark.slow
def test_finish_imagines_the_rest_of_the_drive(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor)
    positions, quats, stamps = straight_track(75.0, step=1.0)
    h.drive(positions, quats, stamps, every=10)
    assert h.wait_tiles(2)  # 75 m of track, 10 m lookahead: two full tiles, the last 15 m wait
    assert not h.wait_tiles(3, timeout=0.5)
    client = h.client.create_client(Trigger, '/imagine_node/finish')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, 5.0) and future.result().success
    assert h.wait_tiles(3)
    assert h.node.finish(timeout=10.0)
    allx = np.concatenate([cloud_points(m)[0][:, 0] for m in h.tiles])
    covered = np.unique(np.floor(allx[(allx >= 0) & (allx < 75)]).astype(int))
    assert covered.tolist() == list(range(75))


def _left_right(msgs) -> tuple[float, float]:
    pts = np.concatenate([cloud_points(m)[0] for m in msgs])
    mid = (pts[:, 0] > 5) & (pts[:, 0] < 55)  # away from the ends of the sparse data
    return float(pts[mid, 1].max()), float(pts[mid, 1].min())


@pytest.mark.slow
def test_sparse_points_in_map_frame_set_the_width_on_their_side(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor, mode=3, sparse_margin=0.0)
    xs = np.arange(-10.0, 90.0, 2.0)
    wall = np.stack([xs, np.full_like(xs, 8.0), np.full_like(xs, 1.0)], axis=1)
    h.sparse_pub.publish(to_pointcloud2(wall, frame_id='map'))
    assert wait_for(lambda: h.node.session.sparse_status()[1] == len(wall), 5.0)
    positions, quats, stamps = straight_track(80.0, step=1.0)
    h.drive(positions, quats, stamps, every=10)
    assert h.wait_tiles(2)
    left, right = _left_right(h.tiles)
    assert 6.0 <= left <= 9.0, left  # the wall at 8 m bounds the left side
    assert right == pytest.approx(-20.0, abs=1.0)  # no returns on the right: the fallback width


@pytest.mark.slow
def test_sensor_frame_cloud_is_placed_by_pose_and_mounting(ros_context, ros_executor):
    """A backward-facing sensor (yaw 180 deg) 1 m behind base_link sees a wall 8 m to its left = robot's right."""
    h = Harness(ros_context, ros_executor, mode=3, sparse_margin=0.0, sensor_frames=['rear_lidar'],
                sensor_mountings=[-1.0, 0.0, 0.5, 0.0, 0.0, math.pi])
    positions, quats, stamps = straight_track(80.0, step=1.0)
    for n, k in enumerate(range(0, len(stamps), 2)):
        # In the sensor frame: 8 m to the sensor's left; the robot is at x = positions[k, 0].
        pts = np.array([[0.0, 8.0, 0.5], [2.0, 8.0, 0.5], [-2.0, 8.0, 0.5]])
        h.sparse_pub.publish(to_pointcloud2(pts, frame_id='rear_lidar', stamp=int(stamps[k])))
        # Sensor-data QoS is best effort, keep last 5: pace the messages as a driver would.
        assert wait_for(lambda: h.node.session.sparse_status()[0] == n + 1, 5.0)
    h.drive(positions, quats, stamps, every=10)
    assert h.wait_tiles(2)
    # The worker places waiting returns when it next looks at the track, not synchronously with the last pose.
    # 41 scans 2 m apart of three points 2 m apart: 43 distinct places, each kept once (re-observing adds nothing)
    assert wait_for(lambda: h.node.session.sparse_status() == (0, 43), 5.0), h.node.session.sparse_status()
    left, right = _left_right(h.tiles)
    assert left == pytest.approx(20.0, abs=1.0)
    assert -9.0 <= right <= -6.0, right


@pytest.mark.slow
def test_range_sensor_returns_set_the_width(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor, mode=3, sparse_margin=0.0, sensor_frames=['us_left'],
                range_topics=['ultrasonic/left'], sensor_mountings=[0.0, 0.5, 0.0, 0.0, 0.0, math.pi / 2])
    pub = h.range_pub('ultrasonic/left')
    positions, quats, stamps = straight_track(80.0, step=1.0)
    sent = 0
    for k, t in enumerate(stamps):
        msg = Range()
        msg.header.frame_id = 'us_left'
        msg.header.stamp = stamp_from_ns(int(t))
        msg.min_range, msg.max_range = 0.2, 10.0
        # Every third reading is 'no echo' (inf), out of range or NaN: ignored.
        msg.range = [7.5, math.inf, 12.0, math.nan][k % 4] if k % 3 == 0 else 7.5
        sent += msg.range == 7.5
        pub.publish(msg)
        assert wait_for(lambda: h.node.session.sparse_status()[0] == sent, 5.0)
    h.drive(positions, quats, stamps, every=10)
    assert h.wait_tiles(2)
    assert wait_for(lambda: h.node.session.sparse_status()[1] == sent, 5.0), (h.node.session.sparse_status(), sent)
    left, right = _left_right(h.tiles)
    assert 6.0 <= left <= 9.0, left
    assert right == pytest.approx(-20.0, abs=1.0)


def _arc(n: int = 121):
    """A gentle left curve, 1 m steps, 20 Hz stamps."""
    from gdm_ros.online.transforms import heading_quaternions

    yaw = np.linspace(0.0, 1.0, n)
    positions = np.cumsum(np.stack([np.cos(yaw), np.sin(yaw), 0.01 * np.ones(n)], axis=1), axis=0)
    stamps = 1_700_000_000_000_000_000 + 50_000_000 * np.arange(n, dtype=np.int64)
    return positions, heading_quaternions(positions), stamps


@pytest.mark.slow
def test_sliding_window_path_gives_the_same_map_as_full_path(ros_context, ros_executor):
    positions, quats, stamps = _arc()
    maps = []
    for window in (None, 15):
        h = Harness(ros_context, ros_executor, mode=2)
        h.drive(positions, quats, stamps, every=5, window=window)
        assert h.wait_tiles(3)
        maps.append(h.node.session.snapshot())
        for node in (h.node, h.client):
            ros_executor.remove_node(node)
            node.destroy_node()
    np.testing.assert_array_equal(maps[0][0], maps[1][0])
    np.testing.assert_array_equal(maps[0][1], maps[1][1])
    assert len(maps[0][0]) > 3000


@pytest.mark.slow
def test_odometry_source(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor, path_source='odom', map_frame='')
    positions, quats, stamps = straight_track(75.0, step=1.0)
    for a in range(0, len(stamps), 10):
        h.publish_odometry(positions[a:a + 10], quats[a:a + 10], stamps[a:a + 10], frame='odom')
        assert h.wait_track(min(a + 10, len(stamps)))
    assert h.wait_tiles(2)
    assert h.tiles[0].header.frame_id == 'odom'  # map_frame '' adopted the odometry frame
    assert h.node.session.track.length == pytest.approx(75.0)


@pytest.mark.slow
def test_late_subscriber_gets_latched_map_and_view_is_downsampled(ros_context, ros_executor):
    import rclpy

    h = Harness(ros_context, ros_executor, max_map_points=1000, publish_voxel=2.0)
    positions, quats, stamps = straight_track(75.0, step=1.0)
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(2)
    full, _ = h.node.session.snapshot()
    late = rclpy.create_node('late_rviz', context=ros_context)
    got = []
    late.create_subscription(PointCloud2, 'imagined_map', got.append, qos.LATCHED_MAP)
    ros_executor.add_node(late)
    assert wait_for(lambda: len(got) == 1, 5.0)
    pts, conf = cloud_points(got[0])
    assert len(full) > 2000 and 100 < len(pts) <= 1000 and len(conf) == len(pts)
    assert pts[:, 0].max() > 55  # the view spans both tiles


@pytest.mark.slow
def test_whole_map_waits_for_map_period_but_finish_sends_every_tile(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor, map_period=60.0)
    positions, quats, stamps = straight_track(75.0, step=1.0)
    h.drive(positions, quats, stamps, every=10)
    assert h.wait_tiles(2)
    assert wait_for(lambda: len(h.maps) >= 1, 5.0)
    assert not wait_for(lambda: len(h.maps) >= 2, 1.0)  # the second tile is on the wire, its whole map held back
    assert h.maps[0].width == h.tiles[0].width
    assert h.node.finish(timeout=10.0)  # the drive ended: the held map goes out without waiting a minute
    assert wait_for(lambda: h.maps[-1].width == sum(m.width for m in h.tiles), 5.0) and len(h.tiles) == 3


@pytest.mark.slow
def test_save_map_service_writes_a_ply_that_reads_back(ros_context, ros_executor, tmp_path):
    from gdm_ros.io.ply import read_ply

    h = Harness(ros_context, ros_executor, output_dir=str(tmp_path / 'maps'))
    positions, quats, stamps = straight_track(45.0, step=1.0)
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(1)
    client = h.client.create_client(Trigger, '/imagine_node/save_map')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, 10.0)
    response = future.result()
    assert response.success, response.message
    points, fields = read_ply(response.message)
    full, conf = h.node.session.snapshot()
    assert response.message.startswith(str(tmp_path / 'maps'))
    np.testing.assert_allclose(points, full, atol=1e-3)
    np.testing.assert_array_equal(fields['confidence'], conf)


@pytest.mark.slow
def test_runtime_parameters_validated_by_the_config_model(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor)
    results = h.node.set_parameters([Parameter('mode', value=7)])
    assert not results[0].successful and 'mode' in results[0].reason and 'Max: 3' in results[0].reason
    results = h.node.set_parameters([Parameter('steps', value=0)])
    assert not results[0].successful and 'steps' in results[0].reason
    results = h.node.set_parameters([Parameter('width_min', value=50.0)])  # read-only
    assert not results[0].successful
    results = h.node.set_parameters([Parameter('tile_length', value=10.0)])
    assert not results[0].successful
    assert h.node.set_parameters([Parameter('width', value=10)])[0].successful  # an int for a float is fine
    positions, quats, stamps = straight_track(45.0, step=1.0)
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(1)
    pts, _ = cloud_points(h.tiles[0])
    assert pts[:, 1].max() == pytest.approx(10.0, abs=1.0)


def test_invalid_startup_parameters_and_checkpoints_raise(ros_context, tmp_path):
    from gdm_ros.ros.node.imagine_node import ImagineNode

    with pytest.raises(ConfigError, match="'width_range'"):
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('model', value='none'),
                                                              Parameter('width_range', value=[30.0, 10.0])])
    with pytest.raises(ConfigError, match="'sensor_mountings'"):
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('model', value='none'),
                                                              Parameter('sensor_frames', value=['a'])])
    with pytest.raises(CheckpointError, match='not found'):
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('checkpoint', value=str(tmp_path / 'x.pt'))])
    bad = tmp_path / 'corrupt.pt'
    bad.write_bytes(b'\x00not a checkpoint' * 10)
    with pytest.raises(CheckpointError, match='corrupt.pt'):
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('checkpoint', value=str(bad))])


def test_real_checkpoint_through_the_node(ros_context, ros_executor, tmp_path):
    import dataclasses

    from gdm_ros.training.checkpoints import save_checkpoint
    from gdm_ros.config import GdmConfig
    from gdm_ros.stage2.network import build_model

    cfg = GdmConfig()
    cfg = cfg.replace(model=dataclasses.replace(cfg.model, hidden=8, grid_channels=4, grid_layers=1, time_embed=4,
                                                height_bands=(), return_reach=0))
    path = save_checkpoint(tmp_path / 'tiny.pt', build_model(cfg.model, cfg.schedule), cfg,
                           {'note': 'untrained, test only'})
    h = Harness(ros_context, ros_executor, model='checkpoint', checkpoint=str(path), points_per_meter=40.0,
                sampler='ddim', steps=2)
    positions, quats, stamps = straight_track(45.0, step=1.0)
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(1, timeout=30.0)
    pts, conf = cloud_points(h.tiles[0])
    assert abs(len(pts) - 40 * 30) <= 40 and np.isfinite(pts).all()
    assert ((conf >= 0) & (conf <= 1)).all()


def test_shipped_params_file_is_valid(ros_context):
    """config/imagine_node.yaml: every key is a parameter of the node and every value passes the config model."""
    from pathlib import Path

    import yaml

    from gdm_ros.ros.node.imagine_node import ImagineNode

    path = Path(__file__).resolve().parents[1] / 'config' / 'imagine_node.yaml'
    given = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    node = ImagineNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(path), '-p', 'model:=none'])
    try:
        for name, value in given.items():
            if name != 'model':
                assert node.get_parameter(name).value == value, name
        assert node.session.config.node.tile_length == given['tile_length']
    finally:
        node.destroy_node()


@pytest.mark.slow
def test_revisited_place_keeps_the_existing_map_but_the_cells_nearer_to_the_way_back(ros_context, ros_executor):
    """Out 60 m, U-turn, back 4 m to the left: the way out keeps the cells nearer to it, the way back takes those
    nearer to itself (the earlier tiles give way: revisits) and adds what the way out did not cover; no cell is
    mapped twice."""
    out = np.stack([np.arange(61.0), np.zeros(61), np.zeros(61)], axis=1)
    a = np.linspace(-np.pi / 2, np.pi / 2, 8)[1:-1]
    turn = np.stack([60 + 2 * np.cos(a), 2 + 2 * np.sin(a), np.zeros(len(a))], axis=1)
    back = np.stack([np.arange(60.0, -11.0, -1.0), np.full(71, 4.0), np.zeros(71)], axis=1)
    positions = np.concatenate([out, turn, back])
    stamps = 1_700_000_000_000_000_000 + 50_000_000 * np.arange(len(positions), dtype=np.int64)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(positions), 1))
    h = Harness(ros_context, ros_executor)
    h.drive(positions[:62], quats[:62], stamps[:62], every=10)
    assert h.wait_tiles(1)
    first, _ = h.node.session.snapshot()
    h.drive(positions, quats, stamps, every=10)
    assert h.wait_tiles(4)
    full, _ = h.node.session.snapshot()
    keys = cell_keys(np.concatenate([r.centroids for r in h.node.session.records()]), 1.0)
    assert len(np.unique(keys)) == len(keys)  # no cell mapped twice
    along = (first[:, 0] > 8.0) & (first[:, 0] < 28.0)  # the first tile, where the way back (tile 3) came by
    out_side = first[along & (first[:, 1] < 1.5)]
    assert len(out_side) and np.isin(_row_keys(out_side), _row_keys(full)).all()  # nearer to the way out: kept
    back_side = first[along & (first[:, 1] > 2.5)]
    gone = ~np.isin(_row_keys(back_side), _row_keys(full))
    assert gone.all()  # the way out's points beside the way back gave way (its own points hold those cells now)
    back, _ = cloud_points(h.tiles[3])  # the way back, x from 36 to 6: its side of the street, and beyond y = 20
    assert len(back) > 0 and back[:, 1].min() > 2.0


def _row_keys(points: np.ndarray) -> np.ndarray:
    """One int64 per point of its (x, y, z) to the millimetre (to find points in another cloud)."""
    q = np.round(np.asarray(points, dtype=np.float64) * 1000).astype(np.int64)
    return (q[:, 0] * 1_000_003 + q[:, 1]) * 1_000_033 + q[:, 2]


@pytest.mark.slow
def test_old_sparse_returns_are_forgotten_but_a_prior_spanning_the_route_is_kept(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor, mode=3, sparse_margin=0.0, sensor_frames=['lidar'],
                sensor_mountings=[0.0] * 6)
    positions, quats, stamps = straight_track(400.0, step=1.0)
    xs = np.arange(0.0, 401.0, 5.0)
    prior = np.stack([xs, np.full_like(xs, 8.0), np.ones_like(xs)], axis=1)  # one message for the whole route
    h.sparse_pub.publish(to_pointcloud2(prior, frame_id='map'))
    assert wait_for(lambda: h.node.session.sparse_status()[1] == len(prior), 5.0)
    h.sparse_pub.publish(to_pointcloud2(np.array([[0.0, -8.0, 1.0]]), frame_id='lidar', stamp=int(stamps[0])))
    assert wait_for(lambda: h.node.session.sparse_status()[0] == 1, 5.0)
    h.drive(positions, quats, stamps, every=25)
    assert h.wait_tiles(13)
    assert h.node.session.sparse_status() == (0, len(prior))  # the early lidar return is gone, 300 m behind
    pts, _ = cloud_points(h.tiles[-1])
    assert 6.0 <= pts[:, 1].max() <= 9.0
