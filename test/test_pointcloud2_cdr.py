"""The hand-serialized PointCloud2 is the message rclpy would have serialized, field by field."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2, pack_cloud, to_pointcloud2
from gdm_ros.ros.messages.pointcloud2_cdr import serialize_cloud


@pytest.mark.parametrize('n', [0, 1, 7, 10_000])
@pytest.mark.parametrize('frame', ['', 'map', 'a_much_longer_frame'])
def test_matches_the_rclpy_message(n, frame):
    rng = np.random.default_rng(n)
    points, confidence = rng.normal(size=(n, 3)) * 100, rng.random(n).astype(np.float32)
    if n:
        points[0, 1] = np.nan  # is_dense false
    stamp = 1_700_000_000_123_456_789
    raw = serialize_cloud(pack_cloud(points, {'confidence': confidence}), frame, stamp)
    got, want = deserialize_message(raw, PointCloud2), to_pointcloud2(points, {'confidence': confidence}, frame, stamp)
    for name in ('height', 'width', 'is_bigendian', 'point_step', 'row_step', 'is_dense'):
        assert getattr(got, name) == getattr(want, name), name
    assert got.header == want.header
    assert [(f.name, f.offset, f.datatype, f.count) for f in got.fields] == \
        [(f.name, f.offset, f.datatype, f.count) for f in want.fields]
    assert bytes(got.data) == bytes(want.data)
    xyz, values = from_pointcloud2(got, ['confidence'])
    keep = np.isfinite(points.astype(np.float32)).all(axis=1)
    np.testing.assert_array_equal(xyz, points[keep].astype(np.float32))
    np.testing.assert_array_equal(values['confidence'], confidence[keep])
