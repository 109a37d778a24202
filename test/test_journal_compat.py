"""The map journal is written without ROS and stays the file ROS tools read: its constants are what rosbags
produces, its CDR is what rclpy reads and writes, a new journal reads back through the outside readers to the same
points, and a journal written when the journal serialized with rclpy and rosbags opens and is rewritten byte for byte.

test/data/journal_format2/ is such a journal (19 kB), written by that code (rclpy ``serialize_message``, rosbags'
typestore and ``dump_qos_v9``) from this file's deterministic tiles: tiles 0, 1 and 2 with their anchors, tile 1
replaced with its anchor moved by 2 m, then tile 3 without an anchor, closed cleanly.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import PointCloud2

from gdm_ros.io.pointcloud2_cdr import CloudMessage, deserialize, serialize
from gdm_ros.online.journal.journal_cells import cells_message, packed_tile, stations_message
from gdm_ros.online.journal.journal_format import CHANNEL_QOS, DUMPER, TOPICS
from gdm_ros.online.journal.journal_schema import MSGTYPE, SCHEMA_TEXT, TYPE_HASH, offered_qos
from gdm_ros.online.journal.map_journal import (CELLS_TOPIC, REPLACED_TOPIC, STATIONS_TOPIC, TILE_TOPIC, MapJournal,
                                                TileCloud, current_tiles)
from gdm_ros.online.tile_records import TileAnchor
from gdm_ros.ros.bags.bagio import make_qos
from gdm_ros.ros.node.journal import tile_cloud, tile_message
from test_journal_anchors import anchor
from test_map_journal import CELL, T0, assert_same_tile, centroids, mcap_file, outside_readers, tile

FIXTURE = Path(__file__).parent / 'data' / 'journal_format2'
STORE = get_typestore(Stores.ROS2_JAZZY)


# ------------------------------------------------------------------------------------------------ constants
def test_schema_qos_and_type_hash_are_what_rosbags_produces():
    assert SCHEMA_TEXT == STORE.generate_msgdef(MSGTYPE, ros_version=2)[0]
    assert TYPE_HASH == STORE.hash_rihs01(MSGTYPE)
    for topic in TOPICS:
        # what the node offers: tile_replaced keeps all (rosbag2 records depth 0), the others keep the last 10
        want = dump_qos_v9([make_qos('reliable', 'volatile', None if topic == REPLACED_TOPIC else 10)])
        got = offered_qos(topic == REPLACED_TOPIC)
        assert got == want and [list(p) for p in got] == [list(p) for p in want], topic  # key order too
        assert CHANNEL_QOS[topic] == yaml.dump(want, Dumper=DUMPER, default_flow_style=False).strip(), topic


# ------------------------------------------------------------------------------------------------ CDR
def _messages(n: int, frame: str) -> list[CloudMessage]:
    rng = np.random.default_rng(n)
    points = rng.normal(size=(n, 3)) * 100
    if n:
        points[0, 1] = np.nan  # is_dense false
    msg = packed_tile(TileCloud(points, rng.random(n).astype(np.float32), frame, T0 + 123_456_789))
    stamps = T0 + 50_000_000 * np.arange(n, dtype=np.int64) + 7
    return [msg, cells_message(rng.normal(size=(n, 3)), np.arange(n), msg),
            stations_message(stamps, rng.normal(size=(n, 3)), msg)]


def _same(got: CloudMessage, msg: PointCloud2) -> None:
    assert (got.sec, got.nanosec, got.frame_id) == (msg.header.stamp.sec, msg.header.stamp.nanosec,
                                                    msg.header.frame_id)
    for name in ('height', 'width', 'is_bigendian', 'point_step', 'row_step', 'is_dense'):
        assert getattr(got, name) == getattr(msg, name), name
    assert [(f.name, f.offset, f.datatype, f.count) for f in got.fields] == \
        [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert got.data.tobytes() == bytes(msg.data)


@pytest.mark.parametrize('n', [0, 1, 7, 5000])
@pytest.mark.parametrize('frame', ['', 'map', 'a_much_longer_frame'])
def test_the_cdr_is_what_rclpy_reads_and_writes(n, frame):
    for cloud in _messages(n, frame):
        raw = serialize(cloud)
        msg = deserialize_message(raw, PointCloud2)  # rclpy reads ours
        _same(cloud, msg)
        again = serialize_message(msg)  # and we read rclpy's (its padding bytes are not ours: never compare them)
        assert len(again) == len(raw)
        _same(deserialize(again), msg)


def test_a_tile_message_goes_into_the_journal_and_back_unchanged():
    tile0 = tile(0)
    tile0.points[3, 2] = np.nan
    msg = tile_message(tile0)
    got = tile_message(tile_cloud(msg))
    _same(deserialize(serialize_message(got)), msg)


# ------------------------------------------------------------------------------------------------ new journal
def test_a_new_journal_reads_back_through_the_outside_readers_to_the_same_points(tmp_path):
    folder = tmp_path / 'new'
    with MapJournal.open(folder, CELL, sync=False) as journal:
        for i in range(3):
            journal.append(tile(i), i, centroids(i), anchor=anchor(i))
    assert outside_readers(folder) == [(TILE_TOPIC, i) for i in range(3)]

    def check(topic: str, index: int, msg) -> None:
        data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
        if topic == TILE_TOPIC:
            rows = data.view([('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('confidence', '<f4')])
            np.testing.assert_array_equal(np.stack([rows['x'], rows['y'], rows['z']], axis=1),
                                          tile(index).points.astype(np.float32))
            np.testing.assert_array_equal(rows['confidence'], tile(index).confidence)
        elif topic == CELLS_TOPIC:
            rows = data.view([('x', '<f8'), ('y', '<f8'), ('z', '<f8'), ('points', '<u4')])
            np.testing.assert_array_equal(np.stack([rows['x'], rows['y'], rows['z']], axis=1), centroids(index))
            np.testing.assert_array_equal(rows['points'], anchor(index).counts)
        else:
            assert topic == STATIONS_TOPIC
            rows = data.view([('x', '<f8'), ('y', '<f8'), ('z', '<f8'), ('sec', '<u4'), ('nanosec', '<u4')])
            np.testing.assert_array_equal(rows['sec'].astype(np.int64) * 10 ** 9 + rows['nanosec'],
                                          anchor(index).station_stamps)
        assert msg.header.frame_id == 'map' and msg.header.stamp.sec == (T0 + index * 10 ** 9) // 10 ** 9

    with open(mcap_file(folder), 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        decoded = [(c.topic, m.sequence, ros) for _, c, m, ros in reader.iter_decoded_messages(log_time_order=True)]
    assert len(decoded) == 9
    for topic, index, msg in decoded:
        check(topic, index, msg)
    with Reader(folder) as bag:
        read = [(c.topic, STORE.deserialize_cdr(data, c.msgtype)) for c, _, data in bag.messages()]
    assert [t for t, _ in read] == [t for t, _, _ in decoded]
    for (topic, msg), (_, index, _) in zip(read, decoded):
        check(topic, index, msg)


# ------------------------------------------------------------------------------------------------ old journal
def _fixture(tmp_path: Path) -> Path:
    folder = tmp_path / FIXTURE.name  # the mcap file is named after its folder
    shutil.copytree(FIXTURE, folder)
    return folder


def test_a_journal_written_with_rclpy_and_rosbags_opens_with_its_tiles_and_anchors(tmp_path):
    folder = _fixture(tmp_path)
    with MapJournal.open(folder, CELL, sync=False) as journal:
        assert journal.recovery.clean and journal.next_index == 4
        got = journal.recovered
        assert [(t.index, t.replaced) for t in got] == [(0, False), (1, False), (2, False), (1, True), (3, False)]
        for t in got[:3] + got[4:]:
            assert_same_tile(t, t.index)
        replaced = tile_message(got[3].tile)
        assert replaced.header == tile_message(tile(1)).header and bytes(replaced.data) == \
            bytes(tile_message(tile(1)).data)
        np.testing.assert_array_equal(got[3].centroids, centroids(1) + 2.0)
        anchors = {t.index: t.read()[2] for t in current_tiles(got)}
        moved = anchor(1)
        moved = TileAnchor(1, moved.stamp, moved.station_stamps, moved.stations + 2.0, moved.centroids + 2.0,
                           moved.counts)
        for i, want in ((0, anchor(0)), (1, moved), (2, anchor(2))):
            assert anchors[i] is not None and (anchors[i].index, anchors[i].stamp) == (i, want.stamp)
            np.testing.assert_array_equal(anchors[i].station_stamps, want.station_stamps)
            np.testing.assert_array_equal(anchors[i].stations, want.stations)
            np.testing.assert_array_equal(anchors[i].centroids, want.centroids)
            np.testing.assert_array_equal(anchors[i].counts, want.counts)
        assert anchors[3] is None
    # the rewrite at open copies every record as it was: the file, schema, channels, QoS and metadata.yaml included
    for name in ('journal_format2_0.mcap', 'metadata.yaml'):
        assert (folder / name).read_bytes() == (FIXTURE / name).read_bytes(), name
    with MapJournal.open(folder, CELL, sync=False) as journal:
        journal.append(tile(4), 4, centroids(4), anchor=anchor(4))
    assert outside_readers(folder) == [(TILE_TOPIC, 0), (TILE_TOPIC, 1), (TILE_TOPIC, 2), (REPLACED_TOPIC, 1),
                                       (TILE_TOPIC, 3), (TILE_TOPIC, 4)]


def test_a_journal_written_with_rclpy_and_cut_by_a_crash_is_repaired(tmp_path):
    folder = _fixture(tmp_path)
    path = mcap_file(folder)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) * 3 // 4])  # inside a late tile or the summary
    with MapJournal.open(folder, CELL, sync=False) as journal:
        assert not journal.recovery.clean and journal.recovery.detail
        assert len(journal.recovered) >= 2
        for t in journal.recovered[:3]:
            assert_same_tile(t, t.index)
        recovered = [(t.topic, t.index) for t in journal.recovered]
    assert outside_readers(folder) == recovered
