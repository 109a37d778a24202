"""PointCloud2 faults that decode without a layout error: a wrong is_bigendian flag is caught, not dropped silently."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import PointCloudError
from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2, to_pointcloud2


def _points(n: int = 500) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.uniform([-40, -40, -2], [40, 40, 3], size=(n, 3))


def test_little_endian_data_flagged_big_endian_is_refused_with_the_reason():
    msg = to_pointcloud2(_points(), frame_id='lidar')
    msg.is_bigendian = True
    with pytest.raises(PointCloudError, match='is_bigendian true.*publisher sets is_bigendian wrong'):
        from_pointcloud2(msg)


def test_big_endian_data_flagged_little_endian_is_refused():
    points = _points().astype('>f4')
    msg = to_pointcloud2(np.zeros((len(points), 3)), frame_id='lidar')
    msg.data = points.tobytes()  # the layout stays x y z float32 at offsets 0 4 8: only the byte order lies
    with pytest.raises(PointCloudError, match='is_bigendian false'):
        from_pointcloud2(msg)


def test_correctly_flagged_big_endian_data_and_odd_but_real_values_pass():
    points = _points().astype('>f4')
    msg = to_pointcloud2(np.zeros((len(points), 3)), frame_id='lidar')
    msg.data, msg.is_bigendian = points.tobytes(), True
    np.testing.assert_allclose(from_pointcloud2(msg)[0], points.astype(np.float64))
    # all zeros (a sensor parked at the origin), and a cloud mostly of "no return" NaNs: not a byte-order fault
    zeros = to_pointcloud2(np.zeros((10, 3)), frame_id='lidar')
    assert len(from_pointcloud2(zeros)[0]) == 10
    mostly_nan = np.full((10, 3), np.nan)
    mostly_nan[0] = (1.0, 2.0, 3.0)
    assert len(from_pointcloud2(to_pointcloud2(mostly_nan, frame_id='lidar'))[0]) == 1
