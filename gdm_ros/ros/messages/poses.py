"""numpy <-> nav_msgs/Path and nav_msgs/Odometry.

A pose series is positions (N, 3) float64, quaternions (N, 4) float64 in ROS order x y z w, and stamps (N,)
int64 nanoseconds. Nothing is validated here (a NaN in a message comes out as a NaN): deciding what to accept is
the job of :class:`gdm_ros.online.track.PathTrack`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped
from nav_msgs.msg import Odometry, Path

from gdm_ros.errors import PathError
from gdm_ros.ros.messages.pointcloud2 import stamp_from_ns, stamp_to_ns


@dataclass(frozen=True)
class PoseSeries:
    """Poses from one message.

    Attributes:
        positions: (N, 3) float64.
        quaternions: (N, 4) float64, x y z w.
        stamps: (N,) int64 nanoseconds.
        frame_id: the frame the poses are expressed in.
        header_stamp: the message header stamp [ns].
    """

    positions: np.ndarray
    quaternions: np.ndarray
    stamps: np.ndarray
    frame_id: str
    header_stamp: int

    def __len__(self) -> int:
        return len(self.positions)

    def tail(self, newer_than: int) -> PoseSeries:
        """The poses stamped after ``newer_than`` that end the series, plus the pose just before them (so a caller
        still sees a path that went back in time)."""
        start = max(trailing_newer(self.stamps, newer_than) - 1, 0)
        return PoseSeries(self.positions[start:], self.quaternions[start:], self.stamps[start:], self.frame_id,
                          self.header_stamp)


def trailing_newer(stamps: np.ndarray, than: int) -> int:
    """Where the run of stamps after ``than`` that ends ``stamps`` starts (``len(stamps)``: there is none)."""
    older = np.flatnonzero(np.asarray(stamps) <= than)
    return int(older[-1]) + 1 if len(older) else 0


def _pose_arrays(pose: Pose) -> tuple[list[float], list[float]]:
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z], [q.x, q.y, q.z, q.w]


def from_path(msg: Path) -> PoseSeries:
    """Arrays of a nav_msgs/Path (each pose is taken to be in the path's frame, as nav2 does).

    imagine_node reads its path messages from their bytes instead (:mod:`gdm_ros.ros.messages.path_cdr`); this serves
    the
    messages rclpy has already deserialized.
    """
    n = len(msg.poses)
    positions = np.empty((n, 3))
    quaternions = np.empty((n, 4))
    stamps = np.empty(n, dtype=np.int64)
    for i, ps in enumerate(msg.poses):
        positions[i], quaternions[i] = _pose_arrays(ps.pose)
        stamps[i] = stamp_to_ns(ps.header.stamp)
    return PoseSeries(positions, quaternions, stamps, msg.header.frame_id, stamp_to_ns(msg.header.stamp))


def from_odometry(msg: Odometry) -> PoseSeries:
    """The pose of a nav_msgs/Odometry as a one-element series stamped with the header stamp."""
    position, quaternion = _pose_arrays(msg.pose.pose)
    stamp = stamp_to_ns(msg.header.stamp)
    return PoseSeries(np.array([position]), np.array([quaternion]), np.array([stamp], dtype=np.int64),
                      msg.header.frame_id, stamp)


def _check(positions: np.ndarray, quaternions: np.ndarray | None, stamps: np.ndarray | None):
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise PathError(f'positions must be an (N, 3) array, got shape {positions.shape}')
    n = len(positions)
    if quaternions is None:
        quaternions = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    quaternions = np.asarray(quaternions, dtype=np.float64)
    if quaternions.shape != (n, 4):
        raise PathError(f'quaternions must be ({n}, 4) x y z w, got shape {quaternions.shape}')
    stamps = np.zeros(n, dtype=np.int64) if stamps is None else np.asarray(stamps, dtype=np.int64)
    if stamps.shape != (n,):
        raise PathError(f'stamps must be ({n},) nanoseconds, got shape {stamps.shape}')
    return positions, quaternions, stamps


def to_path(positions: np.ndarray, quaternions: np.ndarray | None = None, stamps: np.ndarray | None = None,
            frame_id: str = 'map', header_stamp: int | None = None) -> Path:
    """A nav_msgs/Path from arrays.

    Args:
        positions: (N, 3).
        quaternions: (N, 4) x y z w; None: identity orientations.
        stamps: (N,) int64 nanoseconds per pose; None: zeros.
        frame_id: frame of the path and of every pose.
        header_stamp: header stamp [ns]; None: the last pose stamp (0 for an empty path).

    Raises:
        PathError: the array shapes do not agree.
    """
    positions, quaternions, stamps = _check(positions, quaternions, stamps)
    msg = Path()
    msg.header.frame_id = frame_id
    if header_stamp is None:
        header_stamp = int(stamps[-1]) if len(stamps) else 0
    msg.header.stamp = stamp_from_ns(header_stamp)
    poses = []
    for p, q, t in zip(positions.tolist(), quaternions.tolist(), stamps.tolist()):
        ps = PoseStamped()
        ps.header.frame_id = frame_id
        ps.header.stamp = stamp_from_ns(t)
        ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = p
        o = ps.pose.orientation
        o.x, o.y, o.z, o.w = q
        poses.append(ps)
    msg.poses = poses
    return msg


def to_odometry(position: np.ndarray, quaternion: np.ndarray | None = None, stamp: int = 0,
                frame_id: str = 'map', child_frame_id: str = 'base_link') -> Odometry:
    """A nav_msgs/Odometry carrying one pose (twist and covariances left zero).

    Raises:
        PathError: the array shapes are wrong.
    """
    positions, quaternions, _ = _check(np.reshape(position, (1, 3)),
                                       None if quaternion is None else np.reshape(quaternion, (1, 4)), None)
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp_from_ns(stamp)
    msg.child_frame_id = child_frame_id
    p = msg.pose.pose.position
    p.x, p.y, p.z = positions[0].tolist()
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = quaternions[0].tolist()
    return msg
