"""Sparse range returns of a drive: placed in the world, kept for a while, and selected near each tile.

Returns come in three kinds of frame (there is no tf2 tree without a ROS install):

* the map frame: already in the world; kept as they are.
* ``base_frame`` or a sensor frame with a mounting ``[x y z roll pitch yaw]`` relative to ``base_frame``: the
  mounting is applied at once, then the data *waits* until the track reaches its stamp and is placed with the pose
  interpolated there. A sensor usually runs ahead of the pose source, so waiting is the normal case; the buffer of
  waiting messages is bounded (the oldest is dropped when a pose source stalls).
* any other frame: refused (the caller says why).

Placed returns are voxel-downsampled and kept in chunks with the arc length where they were recorded. Chunks
recorded more than ``memory`` metres behind the tile being made are forgotten, unless they still overlap that tile
(a prior map of returns published once spans the whole route), so memory stays bounded on a long drive.

Not thread-safe: :class:`gdm_ros.online.session.OnlineSession` serialises the calls.
"""
from __future__ import annotations

import collections
import enum
from dataclasses import dataclass

import numpy as np

from gdm_ros.config import NodeConfig
from gdm_ros.online.track import PathTrack
from gdm_ros.online.transforms import mounting_matrix, pose_matrix, transform_points
from gdm_ros.voxels import voxel_downsample

#: sparse messages waiting for the track to reach their stamp; the oldest is dropped beyond this
MAX_WAITING = 256
#: returns recorded farther than this behind the tile being made are forgotten [m]
MEMORY = 300.0


class Added(enum.Enum):
    """What :meth:`SparseBuffer.add` did with a message."""

    PLACED = 'placed'  #: in the map frame: placed at once
    WAITING = 'waiting'  #: in a mounted frame: waits for the track to reach its stamp
    OVERFLOW = 'overflow'  #: waits, and the oldest waiting message was dropped to make room
    UNKNOWN_FRAME = 'unknown frame'  #: neither the map frame nor a mounted frame: dropped
    EMPTY = 'empty'  #: no points


@dataclass(frozen=True)
class _Waiting:
    stamp: int
    points: np.ndarray  # (K, 3) in base_frame


@dataclass(frozen=True)
class _Chunk:
    s: float  # arc length of the track where the chunk was recorded [m]
    points: np.ndarray  # (K, 3) world
    lo: np.ndarray  # x-y bounding box
    hi: np.ndarray

    @classmethod
    def of(cls, s: float, points: np.ndarray) -> _Chunk:
        return cls(s, points, points[:, :2].min(axis=0), points[:, :2].max(axis=0))


def mountings(node: NodeConfig) -> dict[str, np.ndarray]:
    """Frame -> 4x4 transform into ``base_frame``: every sensor frame with its mounting, and ``base_frame`` itself."""
    mounts = {frame: mounting_matrix(node.sensor_mountings[6 * k:6 * k + 6])
              for k, frame in enumerate(node.sensor_frames)}
    mounts.setdefault(node.base_frame, np.eye(4))
    return mounts


class SparseBuffer:
    """Sparse returns waiting for poses, and those placed in the world.

    Args:
        mounts: frame -> 4x4 transform into the pose frame (see :func:`mountings`).
        voxel: placed returns are kept one per voxel of this size [m]; 0 keeps all.
        max_waiting: bound of the messages waiting for the track.
        memory: see the module docstring [m].
    """

    def __init__(self, mounts: dict[str, np.ndarray], voxel: float, max_waiting: int = MAX_WAITING,
                 memory: float = MEMORY):
        self.mounts = dict(mounts)
        self.voxel = float(voxel)
        self.max_waiting = int(max_waiting)
        self.memory = float(memory)
        self._waiting: collections.deque[_Waiting] = collections.deque()
        self._chunks: list[_Chunk] = []

    @property
    def frames(self) -> list[str]:
        """The mounted frames, sorted."""
        return sorted(self.mounts)

    def add(self, frame: str, stamp: int, points: np.ndarray, map_frame: str, track_length: float) -> Added:
        """Take one message of (K, 3) points in ``frame``, stamped ``stamp`` [ns].

        ``map_frame`` is the frame of the track ('' while it is not known yet); ``track_length`` is where data in
        the map frame is recorded.
        """
        if len(points) == 0:
            return Added.EMPTY
        if frame and frame == map_frame:
            self._chunks.append(_Chunk.of(track_length, voxel_downsample(points, self.voxel)))
            return Added.PLACED
        mount = self.mounts.get(frame)
        if mount is None:
            return Added.UNKNOWN_FRAME
        overflow = len(self._waiting) >= self.max_waiting
        if overflow:
            self._waiting.popleft()
        self._waiting.append(_Waiting(int(stamp), transform_points(mount, points)))
        return Added.OVERFLOW if overflow else Added.WAITING

    def place(self, track: PathTrack) -> int:
        """Place the waiting data whose stamp the track now covers.

        Returns:
            How many messages were dropped because they are stamped before the track's first pose.
        """
        if not self._waiting or not len(track):
            return 0
        keep: collections.deque[_Waiting] = collections.deque()
        last = int(track.stamps[-1])
        early = 0
        for item in self._waiting:
            if item.stamp > last:
                keep.append(item)
                continue
            pose, s = track.pose_at(item.stamp), track.s_at(item.stamp)
            if pose is None or s is None:  # stamped before the first pose
                early += 1
                continue
            world = transform_points(pose_matrix(*pose), item.points)
            self._chunks.append(_Chunk.of(s, voxel_downsample(world, self.voxel)))
        self._waiting = keep
        return early

    def select(self, positions: np.ndarray, tile_start: float, reach: float, use: bool) -> np.ndarray | None:
        """The placed returns within ``reach`` of the x-y box of ``positions`` (a tile's path window).

        Forgets the chunks recorded more than ``memory`` behind ``tile_start`` that lie out of reach.

        Args:
            positions: (M, 3) the path the tile is made from.
            tile_start: arc length where the tile starts [m].
            reach: how far from the path returns may matter [m].
            use: whether the tile uses sparse returns at all (Mode 3); forgetting happens either way.

        Returns:
            (K, 3) world points, or None when there are none or ``use`` is false.
        """
        lo, hi = positions[:, :2].min(axis=0) - reach, positions[:, :2].max(axis=0) + reach
        near = [c for c in self._chunks if (c.lo <= hi).all() and (c.hi >= lo).all()]
        near_ids = {id(c) for c in near}
        self._chunks = [c for c in self._chunks if c.s >= tile_start - self.memory or id(c) in near_ids]
        if not use or not near:
            return None
        points = np.concatenate([c.points for c in near])
        inside = ((points[:, :2] >= lo) & (points[:, :2] <= hi)).all(axis=1)
        return points[inside] if inside.any() else None

    def status(self) -> tuple[int, int]:
        """(messages waiting for the track, returns placed in the world)."""
        return len(self._waiting), sum(len(c.points) for c in self._chunks)
