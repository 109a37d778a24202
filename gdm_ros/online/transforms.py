"""Rigid transforms in numpy: quaternions (x, y, z, w, as ROS orders them), roll-pitch-yaw, 4x4 matrices.

Used where tf2 would be used in a full ROS install (tf2 has no PyPI wheel): sensor mountings given as parameters
and poses interpolated along the track.
"""
from __future__ import annotations

import numpy as np


def normalize_quaternions(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) xyzw; a zero or non-finite quaternion becomes the identity."""
    q = np.array(q, dtype=np.float64, copy=True)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    bad = ~np.isfinite(norm) | (norm < 1e-12)
    q = np.where(bad, np.array([0.0, 0.0, 0.0, 1.0]), q / np.where(bad, 1.0, norm))
    return q


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) xyzw (normalized first)."""
    x, y, z, w = np.moveaxis(normalize_quaternions(q), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation R = Rz(yaw) Ry(pitch) Rx(roll), the convention of URDF and tf2's setRPY."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def mounting_matrix(xyz_rpy) -> np.ndarray:
    """4x4 transform from a mounting ``[x, y, z, roll, pitch, yaw]`` (metres, radians)."""
    x, y, z, roll, pitch, yaw = (float(v) for v in xyz_rpy)
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(roll, pitch, yaw)
    T[:3, 3] = (x, y, z)
    return T


def pose_matrix(position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """4x4 transform from a position (3,) and a quaternion (4,) xyzw."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quaternion)
    T[:3, 3] = position
    return T


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation between two unit quaternions xyzw at fraction ``t`` in [0, 1]."""
    q0, q1 = normalize_quaternions(q0), normalize_quaternions(q1)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # the shorter way round
        q1, dot = -q1, -dot
    if dot > 0.9995:
        return normalize_quaternions(q0 + t * (q1 - q0))
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def heading_quaternions(positions: np.ndarray) -> np.ndarray:
    """Yaw-only quaternions (N, 4) xyzw facing along a path's horizontal direction of travel."""
    positions = np.asarray(positions, dtype=np.float64)
    if len(positions) < 2:
        return np.tile([0.0, 0.0, 0.0, 1.0], (len(positions), 1))
    d = np.gradient(positions[:, :2], axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
