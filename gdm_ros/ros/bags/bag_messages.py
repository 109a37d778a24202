"""Typestore message builders for bags (``rosbags`` objects, no rclpy): headers, poses, paths, odometry, clouds.

Quaternions are (x, y, z, w). The PointCloud2 layout is the one :func:`gdm_ros.ros.messages.pointcloud2.pack_cloud`
describes, so a bag's clouds and the node's carry the same fields and bytes.
"""
from __future__ import annotations

import numpy as np

from gdm_ros.errors import BagError
from gdm_ros.ros.bags.bagio import typestore
from gdm_ros.ros.messages.pointcloud2 import FieldSpec, float32_fields, pack_cloud


def time_msg(stamp_ns: int):
    """builtin_interfaces/Time from integer nanoseconds (>= 0)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return typestore().types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec)


def header_msg(stamp_ns: int, frame_id: str):
    """std_msgs/Header."""
    return typestore().types['std_msgs/msg/Header'](stamp=time_msg(stamp_ns), frame_id=frame_id)


def pose_msg(position: np.ndarray, quaternion: np.ndarray):
    """geometry_msgs/Pose from a position (3,) and a unit quaternion (4,) xyzw."""
    t = typestore().types
    p = [float(v) for v in position]
    q = [float(v) for v in quaternion]
    return t['geometry_msgs/msg/Pose'](position=t['geometry_msgs/msg/Point'](x=p[0], y=p[1], z=p[2]),
                                       orientation=t['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))


def pose_stamped_msgs(positions: np.ndarray, quaternions: np.ndarray, stamps_ns: np.ndarray,
                      frame_id: str) -> list:
    """geometry_msgs/PoseStamped for every pose (build once, then slice them into Path messages)."""
    cls = typestore().types['geometry_msgs/msg/PoseStamped']
    return [cls(header=header_msg(int(s), frame_id), pose=pose_msg(p, q))
            for p, q, s in zip(positions, quaternions, stamps_ns)]


def path_msg(poses: list, stamp_ns: int, frame_id: str):
    """nav_msgs/Path from prebuilt PoseStamped messages."""
    return typestore().types['nav_msgs/msg/Path'](header=header_msg(stamp_ns, frame_id), poses=poses)


def odometry_msg(position: np.ndarray, quaternion: np.ndarray, stamp_ns: int, frame_id: str, child_frame_id: str,
                 linear: np.ndarray | None = None, angular: np.ndarray | None = None):
    """nav_msgs/Odometry; twist (in the child frame) zero unless given; covariances zero (unknown)."""
    t = typestore().types
    lin = np.zeros(3) if linear is None else np.asarray(linear, dtype=np.float64)
    ang = np.zeros(3) if angular is None else np.asarray(angular, dtype=np.float64)
    vec = t['geometry_msgs/msg/Vector3']
    twist = t['geometry_msgs/msg/Twist'](linear=vec(x=float(lin[0]), y=float(lin[1]), z=float(lin[2])),
                                         angular=vec(x=float(ang[0]), y=float(ang[1]), z=float(ang[2])))
    return t['nav_msgs/msg/Odometry'](
        header=header_msg(stamp_ns, frame_id), child_frame_id=child_frame_id,
        pose=t['geometry_msgs/msg/PoseWithCovariance'](pose=pose_msg(position, quaternion),
                                                       covariance=np.zeros(36, dtype=np.float64)),
        twist=t['geometry_msgs/msg/TwistWithCovariance'](twist=twist, covariance=np.zeros(36, dtype=np.float64)))


def pointcloud2_msg(points: np.ndarray, stamp_ns: int, frame_id: str):
    """sensor_msgs/PointCloud2 (typestore object) in the layout of :func:`gdm_ros.ros.messages.pointcloud2.pack_cloud`.

    Unorganized, x y z float32, little-endian, point_step 12: the same bytes the node's publisher writes.

    Raises:
        BagError: points not an (N, 3) array of finite values.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise BagError(f'a PointCloud2 for a bag needs (N, 3) points, got shape {pts.shape}')
    if not np.all(np.isfinite(pts)):
        raise BagError('a PointCloud2 for a bag needs finite points')
    packed = pack_cloud(pts)
    t = typestore().types
    field_cls = t['sensor_msgs/msg/PointField']
    fields = [field_cls(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in packed.fields]
    return t['sensor_msgs/msg/PointCloud2'](header=header_msg(stamp_ns, frame_id), height=1, width=packed.width,
                                            fields=fields, is_bigendian=False, point_step=packed.point_step,
                                            row_step=packed.row_step, data=packed.data, is_dense=packed.is_dense)


def pointcloud2_points(msg) -> np.ndarray:
    """x y z of a PointCloud2 written by :func:`pointcloud2_msg` (float64 (N, 3)); for tests and tools.

    Raises:
        BagError: the cloud is not the packed little-endian x y z float32 layout this module writes.
    """
    fields = tuple(FieldSpec(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in msg.fields)
    if msg.point_step != 12 or msg.is_bigendian or fields[:3] != float32_fields('xyz'):
        raise BagError('not a packed x y z float32 PointCloud2 '
                       '(use gdm_ros.ros.messages.pointcloud2 for general clouds)')
    raw = np.asarray(msg.data, dtype=np.uint8)
    return np.frombuffer(raw.tobytes(), dtype='<f4').reshape(-1, 3).astype(np.float64)
