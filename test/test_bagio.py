"""rosbag2 writing/reading with gdm_ros.ros.bags.bagio: round trips through rosbags and the independent mcap readers."""
from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import yaml

from gdm_ros.errors import BagError
from gdm_ros.ros.bags import bag_messages, bagio


def _fields(obj):
    # The typestore's field definitions, not dataclasses.fields: those also list constants and __msgtype__.
    msgtype = getattr(obj, '__msgtype__', None)
    if msgtype is None:
        return None
    return [name for name, _ in bagio.typestore().fielddefs[msgtype][1]]


def assert_msg_equal(expected, actual, where='msg'):
    """Field-by-field equality of a typestore message with any decoded message that has the same field names."""
    names = _fields(expected)
    if names is not None:
        for name in names:
            assert_msg_equal(getattr(expected, name), getattr(actual, name), f'{where}.{name}')
    elif isinstance(expected, np.ndarray):
        got = np.frombuffer(actual, dtype=expected.dtype) if isinstance(actual, (bytes, bytearray)) \
            else np.asarray(actual, dtype=expected.dtype)
        np.testing.assert_array_equal(got, expected, err_msg=where)
    elif isinstance(expected, (list, tuple)):
        assert len(actual) == len(expected), where
        for i, (e, a) in enumerate(zip(expected, actual)):
            assert_msg_equal(e, a, f'{where}[{i}]')
    else:
        assert actual == expected, f'{where}: {actual!r} != {expected!r}'


def _messages(rng):
    """A small stream of (topic, stamp_ns, typestore message) in time order."""
    n = 6
    pos = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    stamps = 1_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    poses = bag_messages.pose_stamped_msgs(pos, quat, stamps, 'map')
    out = []
    for i in range(n):
        t = int(stamps[i])
        out.append(('/path', t, bag_messages.path_msg(poses[:i + 1], t, 'map')))
        out.append(('/odom', t, bag_messages.odometry_msg(pos[i], quat[i], t, 'map', 'base_link',
                                                   rng.normal(size=3), rng.normal(size=3))))
        if i % 2 == 0:
            out.append(('/sparse_points', t, bag_messages.pointcloud2_msg(rng.normal(size=(5 + i, 3)) * 20, t, 'map')))
    return out


TYPES = {'/path': 'nav_msgs/msg/Path', '/odom': 'nav_msgs/msg/Odometry',
         '/sparse_points': 'sensor_msgs/msg/PointCloud2'}


def _write(path, msgs, storage='mcap', compression='none', custom=None):
    with bagio.BagWriter(path, storage=storage, compression=compression, custom_data=custom) as bag:
        for topic, msgtype in TYPES.items():
            qos = bagio.make_qos('best_effort', 'volatile', 5) if topic == '/sparse_points' else bagio.RELIABLE_QOS
            bag.add_topic(topic, msgtype, qos)
        for topic, t, msg in msgs:
            bag.write(topic, t, msg)


@pytest.mark.parametrize('storage,compression', [('mcap', 'none'), ('mcap', 'zstd'), ('sqlite3', 'none'),
                                                 ('sqlite3', 'zstd')])
def test_round_trip_rosbags(tmp_path, storage, compression):
    msgs = _messages(np.random.default_rng(1))
    bag = tmp_path / 'bag'
    _write(bag, msgs, storage, compression, {'gdm_ros.ground_offset': '1.73'})

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == storage
    assert meta['custom_data'] == {'gdm_ros.ground_offset': '1.73'}
    info = bagio.bag_info(bag)
    assert info.version == 9 and info.storage == storage and info.message_count == len(msgs)
    assert info.custom['gdm_ros.ground_offset'] == '1.73'
    assert (info.compression != '') == (compression == 'zstd')
    assert {t: b.msgtype for t, b in info.topics.items()} == TYPES
    assert info.topics['/path'].qos[0].reliability.name == 'RELIABLE'
    assert info.topics['/sparse_points'].qos[0].reliability.name == 'BEST_EFFORT'
    assert info.topics['/sparse_points'].qos[0].depth == 5
    assert info.start_ns == msgs[0][1] and info.end_ns == msgs[-1][1]

    read = list(bagio.iter_messages(bag))
    assert len(read) == len(msgs)
    # Same log times per topic, in order; every decoded message equals the written one.
    for topic in TYPES:
        want = [(t, m) for tp, t, m in msgs if tp == topic]
        got = [m for m in read if m.topic == topic]
        assert [m.stamp_ns for m in got] == [t for t, _ in want]
        for (_, expected), message in zip(want, got):
            assert message.msgtype == TYPES[topic]
            assert_msg_equal(expected, bagio.deserialize(message), topic)
    assert [m.stamp_ns for m in read] == sorted(m.stamp_ns for m in read)
    only = list(bagio.iter_messages(bag, topics=['/odom']))
    assert {m.topic for m in only} == {'/odom'} and len(only) == 6


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_mcap_readable_by_independent_reader(tmp_path, compression):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    msgs = _messages(np.random.default_rng(2))
    bag = tmp_path / 'bag'
    _write(bag, msgs, 'mcap', compression)
    mcap_files = list(bag.glob('*.mcap'))
    assert len(mcap_files) == 1
    with mcap_files[0].open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        decoded = list(reader.iter_decoded_messages(log_time_order=True))
    assert len(decoded) == len(msgs)
    by_topic = {}
    for schema, channel, message, ros_msg in decoded:
        assert channel.message_encoding == 'cdr'
        assert schema.encoding == 'ros2msg'
        assert schema.name == TYPES[channel.topic]
        by_topic.setdefault(channel.topic, []).append((message.log_time, ros_msg))
    for topic in TYPES:
        want = [(t, m) for tp, t, m in msgs if tp == topic]
        got = by_topic[topic]
        assert [t for t, _ in got] == [t for t, _ in want]
        for (_, expected), (_, ros_msg) in zip(want, got):
            assert_msg_equal(expected, ros_msg, topic)


def test_pointcloud2_layout():
    pts = np.array([[1.0, -2.0, 3.5], [1e5, 0.25, -7.0]])
    msg = bag_messages.pointcloud2_msg(pts, 5, 'map')
    assert msg.point_step == 12 and msg.row_step == 24 and msg.width == 2 and msg.height == 1
    assert not msg.is_bigendian and msg.data.dtype == np.uint8
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [('x', 0, 7, 1), ('y', 4, 7, 1),
                                                                             ('z', 8, 7, 1)]
    np.testing.assert_allclose(bag_messages.pointcloud2_points(msg), pts.astype(np.float32))
    with pytest.raises(BagError, match=r'\(N, 3\)'):
        bag_messages.pointcloud2_msg(np.zeros((3, 2)), 0, 'map')
    with pytest.raises(BagError, match='finite'):
        bag_messages.pointcloud2_msg(np.array([[np.nan, 0, 0]]), 0, 'map')


def test_bag_cloud_and_node_cloud_share_one_layout():
    # The bag's PointCloud2 (rosbags typestore) and the node's (rclpy) come from one packer: same fields, same
    # bytes; and the node's general reader reads the bag's message after a CDR round trip.
    from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2, to_pointcloud2

    pts = np.random.default_rng(4).normal(size=(7, 3)) * 30
    bag_msg = bag_messages.pointcloud2_msg(pts, 5, 'map')
    node_msg = to_pointcloud2(pts, frame_id='map', stamp=5)
    assert [(f.name, f.offset, f.datatype, f.count) for f in bag_msg.fields] == \
        [(f.name, f.offset, f.datatype, f.count) for f in node_msg.fields]
    assert (bag_msg.point_step, bag_msg.row_step, bag_msg.is_dense) == \
        (node_msg.point_step, node_msg.row_step, node_msg.is_dense)
    assert bag_msg.data.tobytes() == bytes(node_msg.data)
    store = bagio.typestore()
    decoded = store.deserialize_cdr(store.serialize_cdr(bag_msg, 'sensor_msgs/msg/PointCloud2'),
                                    'sensor_msgs/msg/PointCloud2')
    read, _ = from_pointcloud2(decoded)
    np.testing.assert_array_equal(read, pts.astype(np.float32).astype(np.float64))


def test_existing_output_is_refused_and_untouched(tmp_path):
    out = tmp_path / 'bag'
    out.mkdir()
    (out / 'keep.txt').write_text('precious')
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(BagError, match='exists already'):
        with bagio.BagWriter(out) as bag:
            bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
    assert (out / 'keep.txt').read_text() == 'precious'
    assert sorted(os.listdir(out)) == ['keep.txt']
    assert sorted(os.listdir(tmp_path)) == before
    with pytest.raises(BagError, match='parent folder'):
        bagio.BagWriter(tmp_path / 'missing' / 'bag').__enter__()


def test_failure_leaves_no_bag(tmp_path):
    out = tmp_path / 'bag'
    msgs = _messages(np.random.default_rng(3))
    with pytest.raises(RuntimeError, match='boom'):
        with bagio.BagWriter(out) as bag:
            bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
            for topic, t, msg in msgs:
                if topic == '/odom':
                    bag.write(topic, t, msg)
            raise RuntimeError('boom')
    assert os.listdir(tmp_path) == []
    # Writer misuse is a BagError and also leaves nothing behind.
    with pytest.raises(BagError, match='not declared'):
        with bagio.BagWriter(out) as bag:
            bag.write('/odom', 1, msgs[1][2])
    with pytest.raises(BagError, match='carries'):
        with bagio.BagWriter(out) as bag:
            bag.add_topic('/path', 'nav_msgs/msg/Path')
            bag.write('/path', 1, msgs[1][2])
    assert os.listdir(tmp_path) == []


def test_bad_writer_arguments(tmp_path):
    with pytest.raises(BagError, match='storage'):
        bagio.BagWriter(tmp_path / 'b', storage='rosbag1')
    with pytest.raises(BagError, match='compression'):
        bagio.BagWriter(tmp_path / 'b', compression='lz4')
    with pytest.raises(BagError, match='unknown message type'):
        with bagio.BagWriter(tmp_path / 'b') as bag:
            bag.add_topic('/x', 'nav_msgs/msg/Nope')
    with pytest.raises(BagError, match='policy'):
        bagio.make_qos('sometimes')
    assert not (tmp_path / 'b').exists()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_truncated_bag_is_a_clear_error(tmp_path, storage):
    good = tmp_path / 'good'
    _write(good, _messages(np.random.default_rng(4)), storage)
    data = next(p for p in good.iterdir() if p.name != 'metadata.yaml')
    size = data.stat().st_size
    for keep in (size // 2, 10):
        bad = tmp_path / f'bad{keep}'
        shutil.copytree(good, bad)
        os.truncate(bad / data.name, keep)
        with pytest.raises(BagError, match=str(bad)):
            list(bagio.iter_messages(bad))
        with pytest.raises(BagError):
            bagio.bag_info(bad)


def test_corrupt_and_missing_bags(tmp_path):
    good = tmp_path / 'good'
    _write(good, _messages(np.random.default_rng(5)))
    with pytest.raises(BagError, match='no such bag'):
        bagio.bag_info(tmp_path / 'nothing')
    (tmp_path / 'file.txt').write_text('x')
    with pytest.raises(BagError, match='not a bag folder'):
        bagio.bag_info(tmp_path / 'file.txt')

    no_meta = tmp_path / 'no_meta'
    shutil.copytree(good, no_meta)
    (no_meta / 'metadata.yaml').unlink()
    with pytest.raises(BagError, match='no metadata.yaml'):
        list(bagio.iter_messages(no_meta))

    bad_yaml = tmp_path / 'bad_yaml'
    shutil.copytree(good, bad_yaml)
    (bad_yaml / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    with pytest.raises(BagError, match='unreadable rosbag2 metadata'):
        bagio.bag_info(bad_yaml)

    garbage = tmp_path / 'garbage'
    shutil.copytree(good, garbage)
    mcap = next(garbage.glob('*.mcap'))
    mcap.write_bytes(b'\x00' * 4096)
    with pytest.raises(BagError, match='truncated or corrupt'):
        bagio.bag_info(garbage)

    missing_file = tmp_path / 'missing_file'
    shutil.copytree(good, missing_file)
    next(missing_file.glob('*.mcap')).unlink()
    with pytest.raises(BagError, match='missing'):
        bagio.bag_info(missing_file)

    with pytest.raises(BagError, match='no topic /nope'):
        list(bagio.iter_messages(good, topics=['/nope']))
    bad_msg = bagio.BagMessage('/odom', 'nav_msgs/msg/Odometry', 0, b'\x00\x01\x00\x00\x01')
    with pytest.raises(BagError, match='cannot decode'):
        bagio.deserialize(bad_msg)


def test_comparator_detects_differences():
    msgs = _messages(np.random.default_rng(6))
    ts = bagio.typestore()
    for topic, _, msg in msgs[:3]:
        decoded = ts.deserialize_cdr(ts.serialize_cdr(msg, TYPES[topic]), TYPES[topic])
        assert_msg_equal(msg, decoded)
    odom = msgs[1][2]
    other = bag_messages.odometry_msg([0, 0, 0], [0, 0, 0, 1], 5, 'map', 'base_link')
    with pytest.raises(AssertionError):
        assert_msg_equal(odom, other)
    cloud = msgs[2][2]
    with pytest.raises(AssertionError):
        assert_msg_equal(cloud, bag_messages.pointcloud2_msg(np.zeros((5, 3)), 1_000_000_000, 'map'))
