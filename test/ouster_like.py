"""An Ouster-like organized LiDAR scan of a street, for the tests of dense clouds on ``sparse_points``.

128 rings x 938 columns = 120,064 pixels, point_step 48 (x y z float32, intensity, t, reflectivity, ring, ambient,
range, with the padding of the real driver's layout); a pixel without a return is (0, 0, 0) with range 0, as
Ouster's driver writes it, not NaN. The scene: flat ground, two walls along the street, sky above them; a few
pixels see the vehicle's own roof.
"""
from __future__ import annotations

import numpy as np

RINGS, COLUMNS = 128, 938
POINT_STEP = 48
#: the sensor's height above the ground, the walls' distance either side and their height above the sensor [m]
SENSOR_HEIGHT, WALL, WALL_TOP = 2.0, 10.0, 10.0
MAX_RANGE = 120.0
#: pixels that see the roof of the vehicle, at this range [m]
ROOF_RANGE = 0.3

#: a Fast DDS profile for the LiDAR's publisher: shared memory segments big enough for these 6 MB clouds (with the
#: defaults most of them never reach another process, ROS_NOTES.md); test/test_node_lidar.py and the node
#: benchmark's LiDAR publish with it
FASTDDS_BIG_SHM = """<?xml version="1.0" encoding="UTF-8"?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor><transport_id>big_shm</transport_id><type>SHM</type>
      <segment_size>33554432</segment_size></transport_descriptor>
    <transport_descriptor><transport_id>udp</transport_id><type>UDPv4</type></transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rig" is_default_profile="true">
    <rtps><userTransports><transport_id>big_shm</transport_id><transport_id>udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports></rtps>
  </participant>
</profiles>
"""


def directions() -> np.ndarray:
    """(RINGS, COLUMNS, 3) unit ray directions in the sensor frame (x forward, z up)."""
    elevation = np.radians(np.linspace(-22.5, 22.5, RINGS))[:, None]
    azimuth = np.linspace(0.0, 2 * np.pi, COLUMNS, endpoint=False)[None, :]
    return np.stack(np.broadcast_arrays(np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                        np.sin(elevation)), axis=-1)


def street_scan(rng: np.random.Generator, noise: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """One scan: (RINGS, COLUMNS, 3) float32 points in the sensor frame and (RINGS, COLUMNS) uint32 range [mm].

    No-return pixels are (0, 0, 0) with range 0; the lowest rings' first columns see the roof at ROOF_RANGE.
    """
    d = directions()
    with np.errstate(divide='ignore', invalid='ignore'):
        t_ground = np.where(d[..., 2] < 0, -SENSOR_HEIGHT / d[..., 2], np.inf)
        t_wall = np.where(np.abs(d[..., 1]) > 1e-9, WALL / np.abs(d[..., 1]), np.inf)
    t_wall = np.where(t_wall * d[..., 2] <= WALL_TOP, t_wall, np.inf)  # over the wall: sky
    t = np.minimum(t_ground, t_wall)
    t[:4, :40] = ROOF_RANGE
    hit = t <= MAX_RANGE
    t = np.where(hit, t + rng.normal(0.0, noise, t.shape), 0.0)
    points = (d * t[..., None]).astype(np.float32)
    points[~hit] = 0.0
    return points, np.round(t * 1000).astype(np.uint32)


def ouster_dtype() -> np.dtype:
    """The driver's point layout: 48 bytes with padding."""
    return np.dtype({'names': ['x', 'y', 'z', 'intensity', 't', 'reflectivity', 'ring', 'ambient', 'range'],
                     'formats': ['<f4', '<f4', '<f4', '<f4', '<u4', '<u2', '<u2', '<u2', '<u4'],
                     'offsets': [0, 4, 8, 16, 20, 24, 26, 28, 32], 'itemsize': POINT_STEP})


def ouster_bytes(points: np.ndarray, ranges: np.ndarray) -> bytes:
    """The ``data`` of an organized PointCloud2 in the driver's layout."""
    cloud = np.zeros(points.shape[:2], dtype=ouster_dtype())
    cloud['x'], cloud['y'], cloud['z'] = points[..., 0], points[..., 1], points[..., 2]
    cloud['range'] = ranges
    cloud['ring'] = np.arange(points.shape[0], dtype=np.uint16)[:, None]
    cloud['intensity'] = 100.0
    return cloud.tobytes()


def ouster_msg(points: np.ndarray, ranges: np.ndarray, frame_id: str, stamp_ns: int):
    """A sensor_msgs/PointCloud2 as an Ouster driver publishes it (needs rclpy's message packages)."""
    from sensor_msgs.msg import PointCloud2, PointField

    from gdm_ros.ros.messages.pointcloud2 import stamp_from_ns

    dtype = ouster_dtype()
    kinds = {'<f4': PointField.FLOAT32, '<u4': PointField.UINT32, '<u2': PointField.UINT16}
    msg = PointCloud2()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.height, msg.width = points.shape[0], points.shape[1]
    msg.fields = [PointField(name=name, offset=dtype.fields[name][1], datatype=kinds[dtype.fields[name][0].str],
                             count=1) for name in dtype.names]
    msg.is_bigendian = False
    msg.point_step = POINT_STEP
    msg.row_step = POINT_STEP * points.shape[1]
    msg.data = ouster_bytes(points, ranges)
    msg.is_dense = True
    return msg
