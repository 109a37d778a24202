"""imagine_node under track faults, through a real rclpy executor: teleports, relocalisation, clock resets,
corrections (a corrected path moves the published map)."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2

from conftest import wait_for
from gdm_ros.ros.node import qos
from node_helpers import DT, Harness, cloud_points, straight_track

# real rclpy nodes in-process driven along whole tracks: seconds a test here
pytestmark = pytest.mark.slow

SEC = 1_000_000_000


def _made_first_tile(h):
    positions, quats, stamps = straight_track(100.0, step=1.0)
    h.drive(positions[:46], quats[:46], stamps[:46], every=15)
    assert h.wait_tiles(1) and len(h.tiles) == 1
    return positions, quats, stamps


def test_a_teleport_after_a_pause_is_rejected_then_the_new_place_is_imagined(ros_context, ros_executor, capfd):
    h = Harness(ros_context, ros_executor, max_tiles_per_run=1)
    positions, quats, stamps = _made_first_tile(h)
    before = np.array(h.node.session.snapshot()[0])
    # 26 s later, 1 km away: max_speed * dt alone would allow it; the max_gap cap does not
    t1 = int(stamps[45]) + 26 * SEC
    there = positions[:80] + [1000.0, 500.0, 0.0]
    new_stamps = t1 + DT * np.arange(80, dtype=np.int64)
    h.publish_path(there[:5], quats[:5], new_stamps[:5])
    seen: list[str] = []  # readouterr() takes what came so far: keep it all (a line may come in two reads)
    assert wait_for(lambda: seen.append(capfd.readouterr().err) or 'max_gap 5 s' in ''.join(seen), 10.0)
    assert len(h.node.session.track) == 46
    for end in range(10, 81, 10):  # the robot goes on at the new place: after reanchor_distance it is trusted
        h.publish_path(there[:end], quats[:end], new_stamps[:end])
        assert wait_for(lambda: len(h.node.session.track) >= 46 + end or h.node.session.track.segments < 2
                        and end < 31, 5.0)
    err = capfd.readouterr().err
    assert err.count('relocalised: the pose jumped') == 1 and 'segment 2 of the track starts at' in err
    assert h.node.session.track.segments == 2
    assert h.wait_tiles(2), 'no tile at the new place'
    np.testing.assert_array_equal(h.node.session.snapshot()[0][:len(before)], before)  # the old tile stays
    new_points, _ = cloud_points(h.tiles[-1])
    assert new_points[:, 0].min() > 990.0  # no phantom road between the two places


def test_a_clock_reset_starts_a_new_segment_with_one_warning(ros_context, ros_executor, capfd):
    h = Harness(ros_context, ros_executor, max_tiles_per_run=1, reanchor_distance=20.0)
    positions, quats, stamps = _made_first_tile(h)
    reset = SEC + DT * np.arange(100, dtype=np.int64)  # the pose source restarted: its clock begins at 1 s
    for end in range(46, 101, 6):
        h.publish_path(positions[46:end], quats[46:end], reset[46:end])
        wait_for(lambda: h.node.session.track.last_stamp == reset[end - 1] or h.node.session.track.segments < 2,
                 2.0)
    assert wait_for(lambda: len(h.node.session.track) == 100, 5.0)
    err = capfd.readouterr().err
    assert err.count('clock reset: stamps went back by') == 1
    assert h.wait_tiles(2), 'no tile after the clock reset'


def test_a_corrected_path_moves_the_published_map(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor, max_tiles_per_run=1)
    replaced: list[PointCloud2] = []
    h.client.create_subscription(PointCloud2, 'imagined_map/tile_replaced', replaced.append, qos.TILE)
    positions, quats, stamps = straight_track(100.0, step=1.0)
    h.drive(positions, quats, stamps, every=20)
    assert h.wait_tiles(3)
    first_tiles = {(t.header.stamp.sec, t.header.stamp.nanosec) for t in h.tiles}
    before = np.array(h.node.session.snapshot()[0])
    c, s = np.cos(0.04), np.sin(0.04)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    corrected = positions @ rot.T + [2.0, -1.5, 0.0]
    expect = before @ rot.T + [2.0, -1.5, 0.0]

    def moved_map_on_the_wire() -> bool:
        # a whole-map message held back by map_period before the correction may still arrive after it: wait for
        # the one that carries the corrected tiles
        if not h.maps:
            return False
        points, _ = cloud_points(h.maps[-1])
        return len(points) == len(expect) and np.allclose(np.sort(points[:, 0]), np.sort(expect[:, 0]), atol=1e-3)

    h.publish_path(corrected, quats, stamps)  # the loop closure: same stamps, every pose moved
    assert wait_for(lambda: len(replaced) >= 3, 10.0), 'no replaced tiles on the wire'
    assert wait_for(moved_map_on_the_wire, 10.0), 'the published map did not follow the correction'
    assert {(t.header.stamp.sec, t.header.stamp.nanosec) for t in replaced} == first_tiles
    assert len(h.tiles) == 3  # replacements are not new tiles
    map_points, _ = cloud_points(h.maps[-1])
    assert len(map_points) == len(expect)
    np.testing.assert_allclose(np.sort(map_points[:, 0]), np.sort(expect[:, 0]), atol=1e-3)
    np.testing.assert_allclose(np.sort(map_points[:, 1]), np.sort(expect[:, 1]), atol=1e-3)
    # the drive goes on on the corrected track
    more, mq, ms = straight_track(160.0, step=1.0)
    h.publish_path(more @ rot.T + [2.0, -1.5, 0.0], mq, ms)
    assert h.wait_tiles(4)



def test_a_correction_that_moves_many_tiles_republishes_each_of_them(ros_context, ros_executor):
    """Twenty tiles moved by one correction: each goes out once on tile_replaced, keyed by its stamp.

    (The 10 km soak lost up to half of a closure's 100 replaced tiles of 160 kB each while the topic was
    keep-last-10; these small stage-1 tiles do not overflow even that, so the QoS itself is argued in qos.py.)"""
    h = Harness(ros_context, ros_executor, tile_length=8.0, lookahead=2.0, max_tiles_per_run=1)
    replaced: list[PointCloud2] = []
    h.client.create_subscription(PointCloud2, 'imagined_map/tile_replaced', replaced.append, qos.TILE_REPLACED)
    positions, quats, stamps = straight_track(200.0, step=1.0)
    h.drive(positions, quats, stamps, every=8)
    assert h.wait_tiles(20)
    made = {(t.header.stamp.sec, t.header.stamp.nanosec) for t in h.tiles}
    h.publish_path(positions + [1.5, -2.0, 0.0], quats, stamps)  # every tile moves
    assert wait_for(lambda: len(replaced) >= len(made), 20.0), f'{len(replaced)} of {len(made)} replacements'
    assert {(t.header.stamp.sec, t.header.stamp.nanosec) for t in replaced} == made


def test_a_street_driven_back_beside_itself_republishes_the_tiles_that_gave_way(ros_context, ros_executor):
    """Out east, a U-turn, back west 8 m aside and 1 m higher: the first street's tiles held the return road's
    cells at their own height; when the return pass is imagined they give way and go out on tile_replaced."""
    from test_online_revisits import out_and_back

    h = Harness(ros_context, ros_executor, max_tiles_per_run=1)
    replaced: list[PointCloud2] = []
    h.client.create_subscription(PointCloud2, 'imagined_map/tile_replaced', replaced.append, qos.TILE_REPLACED)
    positions = out_and_back()
    n = len(positions)
    yaw = np.arctan2(np.gradient(positions[:, 1]), np.gradient(positions[:, 0]))
    quats = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    stamps = 1_700_000_000 * SEC + np.arange(n, dtype=np.int64) * DT
    h.drive(positions, quats, stamps, every=20)
    assert wait_for(lambda: len(replaced) > 0, 10.0), 'no tile gave way'
    made = {(t.header.stamp.sec, t.header.stamp.nanosec) for t in h.tiles}
    assert {(t.header.stamp.sec, t.header.stamp.nanosec) for t in replaced} <= made  # replacements, not new tiles
    assert h.node.finish(timeout=10.0)  # the end of the drive too (its last tiles wait for lookahead otherwise)
    points = np.asarray(h.node.session.snapshot()[0])
    beside_return = (np.abs(points[:, 1] - 8.0) < 3.0) & (points[:, 0] > 1.0) & (points[:, 0] < 80.0)
    assert beside_return.sum() > 100
    # stage 1 (model none): the points there are on the return road (z = 1 - ground offset), not the first one's
    np.testing.assert_allclose(points[beside_return, 2], 1.0 - h.node.session.config.corridor.ground_offset,
                               atol=0.05)
