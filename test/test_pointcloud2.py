"""numpy <-> sensor_msgs/PointCloud2: our writer, and hand-built clouds in the layouts real drivers publish."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField

from gdm_ros.errors import PointCloudError
from gdm_ros.io.pointcloud2_cdr import DATATYPES
from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2, stamp_from_ns, stamp_to_ns, to_pointcloud2


def hand_cloud(records: np.ndarray, fields: list[tuple[str, int, int, int]], *, height: int = 1,
               row_pad: int = 0, bigendian: bool = False) -> PointCloud2:
    """A cloud as a driver would build it: ``records`` (height*width,) structured, fields (name, off, type, count)."""
    width = len(records) // height
    point_step = records.dtype.itemsize
    rows = records.reshape(height, width).view(np.uint8).reshape(height, width * point_step)
    data = np.concatenate([rows, np.full((height, row_pad), 0xAB, np.uint8)], axis=1)
    msg = PointCloud2()
    msg.header.frame_id = 'lidar'
    msg.height, msg.width = height, width
    msg.fields = [PointField(name=n, offset=o, datatype=t, count=c) for n, o, t, c in fields]
    msg.is_bigendian = bigendian
    msg.point_step = point_step
    msg.row_step = width * point_step + row_pad
    msg.data = data.tobytes()
    return msg


def velodyne_records(n: int, rng: np.random.Generator, order: str = '<') -> tuple[np.ndarray, list]:
    """velodyne_driver's layout: x y z (f4) pad intensity (f4) ring (u2) pad time (f4), point_step 32."""
    dtype = np.dtype({'names': ['x', 'y', 'z', 'intensity', 'ring', 'time'],
                      'formats': [order + 'f4'] * 4 + [order + 'u2', order + 'f4'],
                      'offsets': [0, 4, 8, 16, 20, 24], 'itemsize': 32})
    rec = np.zeros(n, dtype)
    for k in 'xyz':
        rec[k] = rng.normal(0, 20, n).astype(np.float32)
    rec['intensity'] = rng.uniform(0, 255, n)
    rec['ring'] = rng.integers(0, 64, n)
    rec['time'] = rng.uniform(0, 0.1, n)
    fields = [('x', 0, PointField.FLOAT32, 1), ('y', 4, PointField.FLOAT32, 1), ('z', 8, PointField.FLOAT32, 1),
              ('intensity', 16, PointField.FLOAT32, 1), ('ring', 20, PointField.UINT16, 1),
              ('time', 24, PointField.FLOAT32, 1)]
    return rec, fields


def test_roundtrip_xyz_confidence_exact():
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 100, (1000, 3)).astype(np.float32).astype(np.float64)
    conf = rng.uniform(0, 1, 1000).astype(np.float32)
    msg = to_pointcloud2(pts, {'confidence': conf}, frame_id='map', stamp=1_700_000_000_123_456_789)
    assert msg.point_step == 16 and msg.row_step == 16000 and msg.height == 1 and not msg.is_bigendian
    assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'confidence'] and msg.is_dense
    assert stamp_to_ns(msg.header.stamp) == 1_700_000_000_123_456_789
    out, vals = from_pointcloud2(msg, ['confidence'])
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, pts)
    np.testing.assert_array_equal(vals['confidence'], conf)


def test_empty_cloud_roundtrip():
    msg = to_pointcloud2(np.empty((0, 3)), {'confidence': np.empty(0)})
    out, vals = from_pointcloud2(msg, ['confidence'])
    assert out.shape == (0, 3) and vals['confidence'].shape == (0,)


def test_stamp_conversion():
    t = stamp_from_ns(5_000_000_001)
    assert (t.sec, t.nanosec) == (5, 1) and stamp_to_ns(t) == 5_000_000_001


@pytest.mark.parametrize('datatype', sorted(DATATYPES))
@pytest.mark.parametrize('bigendian', [False, True])
def test_every_datatype_reads_exactly(datatype, bigendian):
    order = '>' if bigendian else '<'
    code = DATATYPES[datatype]
    info = np.iinfo(code) if code[0] in 'iu' else np.finfo(code)
    values = np.array([info.min, info.max, 0, 1, 7], dtype=code)
    dtype = np.dtype({'names': ['x', 'y', 'z', 'v'], 'formats': [order + code] * 3 + [order + code],
                      'offsets': [0, 8, 16, 24], 'itemsize': 40})
    rec = np.zeros(len(values), dtype)
    rec['x'], rec['y'], rec['z'], rec['v'] = values, values[::-1], 3, values
    fields = [(n, o, datatype, 1) for n, o in zip('xyzv', (0, 8, 16, 24))]
    pts, vals = from_pointcloud2(hand_cloud(rec, fields, bigendian=bigendian), ['v'])
    np.testing.assert_array_equal(pts[:, 0], values.astype(np.float64))
    np.testing.assert_array_equal(pts[:, 1], values[::-1].astype(np.float64))
    assert vals['v'].dtype == np.dtype(code) and vals['v'].dtype.isnative
    np.testing.assert_array_equal(vals['v'], values)


@pytest.mark.parametrize('order', ['<', '>'])
def test_velodyne_padded_layout(order):
    rng = np.random.default_rng(1)
    rec, fields = velodyne_records(500, rng, order)
    msg = hand_cloud(rec, fields, bigendian=order == '>')
    pts, vals = from_pointcloud2(msg, ['intensity', 'ring'])
    expect = np.stack([rec['x'], rec['y'], rec['z']], axis=1).astype(np.float64)
    np.testing.assert_array_equal(pts, expect)
    np.testing.assert_array_equal(vals['ring'], rec['ring'])
    np.testing.assert_array_equal(vals['intensity'], rec['intensity'])


def test_organized_cloud_with_row_padding_and_nan_holes():
    """Ouster-style organized cloud (height = rings), padded rows, NaN where there was no return."""
    rng = np.random.default_rng(2)
    dtype = np.dtype({'names': ['x', 'y', 'z', 'intensity', 't', 'reflectivity', 'ring', 'range'],
                      'formats': ['<f4', '<f4', '<f4', '<f4', '<u4', '<u2', '<u2', '<u4'],
                      'offsets': [0, 4, 8, 16, 20, 24, 26, 32], 'itemsize': 48})
    height, width = 4, 16
    rec = np.zeros(height * width, dtype)
    for k in 'xyz':
        rec[k] = rng.normal(0, 10, height * width)
    rec['ring'] = np.repeat(np.arange(height), width)
    holes = rng.choice(height * width, 10, replace=False)
    rec['x'][holes[:5]] = np.nan
    rec['z'][holes[5:]] = np.inf
    fields = [('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1), ('intensity', 16, 7, 1), ('t', 20, 6, 1),
              ('reflectivity', 24, 4, 1), ('ring', 26, 4, 1), ('range', 32, 6, 1)]
    msg = hand_cloud(rec, fields, height=height, row_pad=24)
    pts, vals = from_pointcloud2(msg, ['ring'])
    keep = np.ones(height * width, bool)
    keep[holes] = False
    expect = np.stack([rec['x'], rec['y'], rec['z']], axis=1)[keep].astype(np.float64)
    np.testing.assert_array_equal(pts, expect)
    np.testing.assert_array_equal(vals['ring'], rec['ring'][keep])


def test_field_count_greater_than_one():
    dtype = np.dtype([('xyz', '<f8', (3,)), ('rgb', 'u1', (3,)), ('pad', 'u1', (5,))])
    rec = np.zeros(6, dtype)
    rec['xyz'] = np.arange(18).reshape(6, 3)
    rec['rgb'] = np.arange(18).reshape(6, 3) * 10
    # x y z declared as three separate float64 fields inside a count-3 block, plus a count-3 colour field.
    fields = [('x', 0, 8, 1), ('y', 8, 8, 1), ('z', 16, 8, 1), ('rgb', 24, PointField.UINT8, 3)]
    pts, vals = from_pointcloud2(hand_cloud(rec, fields), ['rgb'])
    np.testing.assert_array_equal(pts, rec['xyz'])
    assert vals['rgb'].shape == (6, 3)
    np.testing.assert_array_equal(vals['rgb'], rec['rgb'])


def test_reading_is_zero_copy_of_the_buffer_until_selection():
    rng = np.random.default_rng(3)
    rec, fields = velodyne_records(50, rng)
    msg = hand_cloud(rec, fields)
    before = bytes(msg.data)
    from_pointcloud2(msg, ['ring'])
    assert bytes(msg.data) == before


def _valid_msg() -> PointCloud2:
    rec, fields = velodyne_records(10, np.random.default_rng(4))
    return hand_cloud(rec, fields)


@pytest.mark.parametrize('breakage, message', [
    (lambda m: setattr(m, 'data', bytes(m.data)[:-1]), 'data holds 319 bytes, expected height*row_step'),
    (lambda m: setattr(m, 'row_step', m.row_step - 1), 'row_step 319 is smaller than width*point_step'),
    (lambda m: setattr(m, 'height', 2), 'expected height*row_step = 2*320'),
    (lambda m: setattr(m, 'point_step', 0), 'point_step is 0'),
    (lambda m: setattr(m, 'point_step', 20), 'past point_step 20'),
    (lambda m: m.fields.pop(2), "no field 'z'"),
    (lambda m: setattr(m.fields[0], 'name', 'X'), "no field 'x'"),
    (lambda m: setattr(m.fields[3], 'datatype', 9), 'unknown datatype 9'),
    (lambda m: setattr(m.fields[1], 'name', 'x'), "field 'x' appears twice"),
])
def test_malformed_clouds_raise_with_their_reason(breakage, message):
    msg = _valid_msg()
    breakage(msg)
    with pytest.raises(PointCloudError, match=message.replace('*', r'\*').replace('(', r'\(')):
        from_pointcloud2(msg)


def test_missing_requested_field():
    with pytest.raises(PointCloudError, match="no field 'confidence'"):
        from_pointcloud2(_valid_msg(), ['confidence'])


@pytest.mark.parametrize('points, fields, message', [
    (np.zeros((3, 2)), {}, 'must be an \\(N, 3\\)'),
    (np.zeros((3, 3)), {'c': np.zeros(2)}, "field 'c' has shape"),
    (np.zeros((3, 3)), {'x': np.zeros(3)}, 'reserved'),
])
def test_writer_rejects_bad_arrays(points, fields, message):
    with pytest.raises(PointCloudError, match=message):
        to_pointcloud2(points, fields)


def test_writer_marks_non_finite_clouds_not_dense():
    msg = to_pointcloud2(np.array([[0.0, 0, 0], [np.nan, 0, 0]]))
    assert not msg.is_dense
    pts, _ = from_pointcloud2(msg)
    assert pts.shape == (1, 3)
