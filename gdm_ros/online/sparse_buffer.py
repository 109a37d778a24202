"""Sparse range returns of a drive: thinned as they arrive, placed in the world, and selected near each tile.

Returns come in three kinds of frame (there is no tf2 tree without a ROS install):

* the map frame: already in the world; kept as they are.
* ``base_frame`` or a sensor frame with a mounting ``[x y z roll pitch yaw]`` relative to ``base_frame``: pixels
  without a return (Ouster-style drivers write them as (0, 0, 0), not NaN) and returns nearer to the sensor than
  ``min_range`` (the vehicle itself) are dropped in the sensor frame, the mounting is applied, and the data *waits*
  until the track reaches its stamp and is placed with the pose interpolated there. A sensor usually runs ahead of
  the pose source, so waiting is the normal case; the waiting messages are bounded in number and in points (the
  oldest is dropped when a pose source stalls).
* any other frame: refused (the caller says why).

The buffer is bounded by space, not by scans: placed returns are kept one per voxel of ``voxel`` metres *across
messages* (a voxel already held takes nothing more), so a LiDAR re-observing the same street while the robot stands
still adds nothing, however long the stop (``voxel`` 0 keeps every return, and a stop then costs memory). A
mounted frame's message is thinned to one return per voxel of its own before it waits, so a 120,000-point scan
waits as the few tens of thousands of voxels it occupies. Placed returns are kept in chunks with
the arc length where they were recorded (the data of about ``CHUNK_SPAN`` metres of driving in one chunk). Chunks
recorded more than ``memory`` metres behind the tile being made are forgotten, unless they still overlap that tile
(a prior map of returns published once spans the whole route), so memory stays bounded on a long drive. A sensor's
returns are placed where the vehicle is, so their memory counts from there. Map-frame data may come long before the
vehicle gets there (a prior map published in pieces, each a place not reached yet, is recorded where the vehicle was
when it came): its memory counts from the last tile near it, and while no tile has been near it, it is kept.

What a tile takes (:meth:`Selection.points`): the returns near its path, at most ``per_cell`` per x-y cell (the
corridor's cells: a group of the map), spread over the cell's heights with the highest first, so that a dense cloud
constrains the map instead of replacing it (every group's first slots are its returns, kept exactly).

Not thread-safe: :class:`gdm_ros.online.session.OnlineSession` serialises the calls, except :meth:`SparseBuffer.prepare`
(it reads only what is fixed at construction) and :meth:`Selection.points` (it reads arrays no call changes), which
it runs without its lock.
"""
from __future__ import annotations

import collections
import enum
from dataclasses import dataclass, field

import numpy as np

from gdm_ros.config import NodeConfig
from gdm_ros.online.track import PathTrack
from gdm_ros.online.transforms import mounting_matrix, pose_matrix
from gdm_ros.voxels import cell_keys, in_sorted, point_voxel_keys

#: sparse messages waiting for the track to reach their stamp; the oldest is dropped beyond this
MAX_WAITING = 256
#: returns waiting for the track, all messages together (12 bytes each); the oldest message is dropped beyond this
MAX_WAITING_POINTS = 1_000_000
#: returns recorded farther than this behind the tile being made are forgotten [m]
MEMORY = 300.0
#: the returns placed while the track grows by this much share one chunk [m]
CHUNK_SPAN = 10.0
#: a chunk's parts (one per message that added returns) are joined into one array beyond this many
_MAX_PARTS = 16


class Added(enum.Enum):
    """What :meth:`SparseBuffer.add` did with a message."""

    PLACED = 'placed'  #: in the map frame: placed at once
    WAITING = 'waiting'  #: in a mounted frame: waits for the track to reach its stamp
    OVERFLOW = 'overflow'  #: waits, and the oldest waiting message was dropped to make room
    UNKNOWN_FRAME = 'unknown frame'  #: neither the map frame nor a mounted frame: dropped
    EMPTY = 'empty'  #: no points (or none left without the no-return and near ones)


@dataclass(frozen=True)
class Prepared:
    """One message after :meth:`SparseBuffer.prepare`: filtered, mounted and thinned (no buffer state read).

    Attributes:
        frame: the message's frame.
        map_frame: the map frame it was prepared for.
        stamp: its stamp [ns].
        kind: what it is: PLACED (map frame), WAITING (a mounted frame), UNKNOWN_FRAME or EMPTY.
        points: (K, 3) in the map frame (PLACED, float64), in ``base_frame`` (WAITING, float32), or the message's
            own (UNKNOWN_FRAME: the map frame may be adopted before :meth:`SparseBuffer.put`).
    """

    frame: str
    map_frame: str
    stamp: int
    kind: Added
    points: np.ndarray


@dataclass
class _Chunk:
    s: float  # arc length of the track where its first returns were recorded [m]
    mapped: bool  # from map-frame messages (a prior, a registered cloud) rather than a mounted sensor
    parts: list[np.ndarray]  # (K, 3) world, read-only
    lo: np.ndarray  # x-y bounding box
    hi: np.ndarray
    size: int = 0
    seen: float | None = None  # map-frame chunks: tile start of the last tile near it [m]; None: none yet

    def behind(self, horizon: float) -> bool:
        """Whether the chunk was left behind before arc length ``horizon``: a sensor's where it was recorded, a
        map-frame one (which may come long before the vehicle gets there) where a tile was last near it, and never
        while no tile has been."""
        if not self.mapped:
            return self.s < horizon
        return self.seen is not None and max(self.s, self.seen) < horizon

    def add(self, points: np.ndarray) -> None:
        self.parts.append(points)
        self.size += len(points)
        if len(self.parts) > _MAX_PARTS:
            self.parts = [_frozen(np.concatenate(self.parts))]

    def points(self) -> np.ndarray:
        return self.parts[0] if len(self.parts) == 1 else np.concatenate(self.parts)


@dataclass(frozen=True)
class Selection:
    """The placed returns near a tile, as references to arrays no later call changes (cheap to take under a lock).

    Attributes:
        parts: (K_i, 3) world arrays of the chunks near the tile.
        lo: x-y lower corner of the box the tile takes returns from.
        hi: x-y upper corner.
    """

    parts: list[np.ndarray] = field(default_factory=list)
    lo: np.ndarray = field(default_factory=lambda: np.zeros(2))
    hi: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def points(self, per_cell: int = 0, cell: float = 1.0, max_points: int = 0) -> np.ndarray | None:
        """The returns in the box: at most ``per_cell`` per x-y cell of side ``cell`` (0: all), then at most
        ``max_points`` in all by an even thinning (0: all).

        Returns:
            (K, 3) world points, or None when there are none.
        """
        if not self.parts:
            return None
        points = np.concatenate(self.parts) if len(self.parts) > 1 else self.parts[0]
        inside = ((points[:, :2] >= self.lo) & (points[:, :2] <= self.hi)).all(axis=1)
        if not inside.any():
            return None
        points = points[inside]
        if per_cell > 0:
            points = per_cell_spread(points, per_cell, cell)
        if 0 < max_points < len(points):
            # bounded work per tile: an even thinning keeps the coverage of every part of the tile
            points = points[np.linspace(0, len(points) - 1, max_points).astype(np.int64)]
        return points


def per_cell_spread(points: np.ndarray, per_cell: int, cell: float) -> np.ndarray:
    """At most ``per_cell`` of ``points`` in every x-y cell of side ``cell``: the highest, and with more than one
    evenly spread over the cell's heights down to the lowest. Ordered by cell (x-major), highest first in a cell.

    A cell's highest return says how tall its structure is and its lowest where the ground lies; the ones between
    repeat what the map's groups would imagine there anyway.
    """
    if len(points) <= 1:
        return points
    keys = cell_keys(points, cell)
    order = np.lexsort((-points[:, 2], keys))
    sorted_keys = keys[order]
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    counts = np.diff(np.r_[starts, len(order)])
    rank = np.arange(len(order)) - np.repeat(starts, counts)
    n = np.repeat(counts, counts)
    if per_cell == 1:
        keep = rank == 0
    else:
        step = np.maximum(n - 1, 1) / (per_cell - 1)  # more than 1 wherever a cell holds more than per_cell
        keep = (n <= per_cell) | (np.rint(np.rint(rank / step) * step) == rank)
    return points[order[keep]]


def mountings(node: NodeConfig) -> dict[str, np.ndarray]:
    """Frame -> 4x4 transform into ``base_frame``: every sensor frame with its mounting, and ``base_frame`` itself."""
    mounts = {frame: mounting_matrix(node.sensor_mountings[6 * k:6 * k + 6])
              for k, frame in enumerate(node.sensor_frames)}
    mounts.setdefault(node.base_frame, np.eye(4))
    return mounts


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """A 4x4 transform of (N, 3) float64 points (a contiguous rotation: a transposed view takes numpy's slow path,
    10x slower on a scan)."""
    out = points @ np.ascontiguousarray(T[:3, :3]).T
    out += T[:3, 3]
    return out


def _one_per_key(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sorted distinct ``keys`` and the index of one element holding each (the first after an unstable sort:
    any one of a voxel's returns stands for it, and the sort is 2-3x faster than a stable one)."""
    order = np.argsort(keys)
    ordered = keys[order]
    first = np.empty(len(ordered), dtype=bool)
    first[:1] = True
    np.not_equal(ordered[1:], ordered[:-1], out=first[1:])
    return ordered[first], order[first]


def _local_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """float64 keys of the voxels of one message's points, relative to its own extent (exact below 2**53 voxels)."""
    q = np.floor(points * (1.0 / voxel))
    q -= q.min(axis=0)
    span = q.max(axis=0) + 1.0
    return (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def _extent(lo: np.ndarray, hi: np.ndarray) -> float:
    return float((hi - lo).max())


class SparseBuffer:
    """Sparse returns waiting for poses, and those placed in the world.

    Args:
        mounts: frame -> 4x4 transform into the pose frame (see :func:`mountings`).
        voxel: returns are kept one per voxel of this size [m], across messages; 0 keeps all.
        max_waiting: bound of the messages waiting for the track.
        memory: see the module docstring [m].
        min_range: returns of a mounted frame nearer than this to the frame's origin are dropped [m]; (0, 0, 0)
            always is (no return).
        max_waiting_points: bound of the returns waiting for the track, all messages together.
    """

    def __init__(self, mounts: dict[str, np.ndarray], voxel: float, max_waiting: int = MAX_WAITING,
                 memory: float = MEMORY, min_range: float = 0.0, max_waiting_points: int = MAX_WAITING_POINTS):
        self.mounts = dict(mounts)
        self.voxel = float(voxel)
        self.max_waiting = int(max_waiting)
        self.max_waiting_points = int(max_waiting_points)
        self.memory = float(memory)
        self.min_range = float(min_range)
        self._waiting: collections.deque[Prepared] = collections.deque()
        self._waiting_points = 0
        self._chunks: list[_Chunk] = []
        self._open: dict[bool, _Chunk] = {}  # the chunk new returns join, per kind (mapped or not)
        self._keys = np.zeros(0, dtype=np.int64)  # sorted voxel keys of every placed return (voxel > 0)

    @property
    def frames(self) -> list[str]:
        """The mounted frames, sorted."""
        return sorted(self.mounts)

    def prepare(self, frame: str, stamp: int, points: np.ndarray, map_frame: str) -> Prepared:
        """Filter, mount and thin one message of (K, 3) points in ``frame`` (``map_frame``: the track's, or '').

        Reads nothing that :meth:`put` or :meth:`place` change, so it may run while they do (in another thread).
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if frame and frame == map_frame:
            kind = Added.PLACED
        elif frame in self.mounts:
            kind = Added.WAITING
            # in the sensor frame, before mounting: a no-return pixel is (0, 0, 0) and the nearest returns are the
            # vehicle itself; both would land inside the driven volume
            r2 = np.einsum('ij,ij->i', points, points)
            near = (r2 <= 0.0) | (r2 < self.min_range ** 2)
            if near.any():
                points = points[~near]
            if len(points) and self.voxel > 0:  # the sensor's own voxels: the world's are taken when placed
                points = points[np.sort(_one_per_key(_local_keys(points, self.voxel))[1])]
            if len(points):
                # metres from the robot: float32 is exact to well under a millimetre
                points = _apply(self.mounts[frame], points).astype(np.float32)
        else:
            return Prepared(frame, map_frame, int(stamp), Added.UNKNOWN_FRAME, points)
        if len(points) == 0:
            return Prepared(frame, map_frame, int(stamp), Added.EMPTY, points)
        return Prepared(frame, map_frame, int(stamp), kind, points)

    def add(self, frame: str, stamp: int, points: np.ndarray, map_frame: str, track_length: float) -> Added:
        """Take one message of (K, 3) points in ``frame``, stamped ``stamp`` [ns]: :meth:`prepare` and :meth:`put`.

        ``map_frame`` is the frame of the track ('' while it is not known yet); ``track_length`` is where data in
        the map frame is recorded.
        """
        return self.put(self.prepare(frame, stamp, points, map_frame), map_frame, track_length)

    def put(self, prepared: Prepared, map_frame: str, track_length: float) -> Added:
        """Place (map frame) or queue (a mounted frame) a prepared message; see :meth:`add`."""
        if prepared.kind is Added.UNKNOWN_FRAME and prepared.map_frame != map_frame:
            # the track adopted its frame since (the first pose message): it may be this message's
            prepared = self.prepare(prepared.frame, prepared.stamp, prepared.points, map_frame)
        if prepared.kind is Added.PLACED:
            self._merge(track_length, prepared.points, mapped=True)
            return Added.PLACED
        if prepared.kind is not Added.WAITING:
            return prepared.kind
        overflow = False
        while self._waiting and (len(self._waiting) >= self.max_waiting
                                 or self._waiting_points + len(prepared.points) > self.max_waiting_points):
            self._waiting_points -= len(self._waiting.popleft().points)
            overflow = True
        self._waiting.append(prepared)
        self._waiting_points += len(prepared.points)
        return Added.OVERFLOW if overflow else Added.WAITING

    def place(self, track: PathTrack) -> int:
        """Place the waiting data whose stamp the track now covers.

        Returns:
            How many messages were dropped because they are stamped before the track's first pose.
        """
        if not self._waiting or not len(track):
            return 0
        keep: collections.deque[Prepared] = collections.deque()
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
            self._merge(s, _apply(pose_matrix(*pose), item.points.astype(np.float64)), mapped=False)
        self._waiting = keep
        self._waiting_points = sum(len(item.points) for item in keep)
        return early

    def _merge(self, s: float, world: np.ndarray, mapped: bool) -> None:
        """Keep the returns of ``world`` whose voxel no placed return holds yet, in the chunk of ``s``."""
        if self.voxel > 0 and len(world):
            unique, first = _one_per_key(point_voxel_keys(world, self.voxel))
            new = ~in_sorted(self._keys, unique)
            if not new.any():
                return
            world = world[np.sort(first[new])]
            self._keys = np.insert(self._keys, np.searchsorted(self._keys, unique[new]), unique[new])
        if not len(world):
            return
        world = _frozen(np.ascontiguousarray(world, dtype=np.float64))
        lo, hi = world[:, :2].min(axis=0), world[:, :2].max(axis=0)
        chunk = self._open.get(mapped)
        if chunk is not None and abs(s - chunk.s) < CHUNK_SPAN:
            both_lo, both_hi = np.minimum(lo, chunk.lo), np.maximum(hi, chunk.hi)
            # a small message does not make a chunk as wide as a prior spanning the route (it would never be
            # forgotten); the other way round costs at most one chunk's span of returns
            if _extent(both_lo, both_hi) <= _extent(chunk.lo, chunk.hi) + CHUNK_SPAN:
                chunk.lo, chunk.hi = both_lo, both_hi
                chunk.add(world)
                return
        chunk = _Chunk(float(s), mapped, [], lo, hi)
        chunk.add(world)
        self._chunks.append(chunk)
        self._open[mapped] = chunk

    def near(self, positions: np.ndarray, tile_start: float, reach: float, use: bool) -> Selection:
        """The chunks within ``reach`` of the x-y box of ``positions`` (a tile's path window), as references.

        Forgets the chunks out of reach left more than ``memory`` behind ``tile_start`` (:meth:`_Chunk.behind`; see
        the module docstring).

        Args:
            positions: (M, 3) the path the tile is made from.
            tile_start: arc length where the tile starts [m].
            reach: how far from the path returns may matter [m].
            use: whether the tile uses sparse returns at all (Mode 3); forgetting happens either way.

        Returns:
            The selection (empty when nothing is near or ``use`` is false).
        """
        lo, hi = positions[:, :2].min(axis=0) - reach, positions[:, :2].max(axis=0) + reach
        near = [c for c in self._chunks if (c.lo <= hi).all() and (c.hi >= lo).all()]
        near_ids = {id(c) for c in near}
        for c in near:
            if c.mapped:
                c.seen = float(tile_start) if c.seen is None else max(c.seen, float(tile_start))
        kept: list[_Chunk] = []
        gone: list[_Chunk] = []
        for c in self._chunks:
            (kept if id(c) in near_ids or not c.behind(tile_start - self.memory) else gone).append(c)
        if gone:
            self._forget(gone)
            self._chunks = kept
        if not use or not near:
            return Selection(lo=lo, hi=hi)
        return Selection([part for c in near for part in c.parts], lo, hi)

    def _forget(self, gone: list[_Chunk]) -> None:
        for c in gone:
            if self._open.get(c.mapped) is c:
                del self._open[c.mapped]
        if self.voxel > 0:
            keys = np.sort(point_voxel_keys(np.concatenate([c.points() for c in gone]), self.voxel))
            self._keys = self._keys[~in_sorted(keys, self._keys)]

    def select(self, positions: np.ndarray, tile_start: float, reach: float, use: bool, per_cell: int = 0,
               cell: float = 1.0, max_points: int = 0) -> np.ndarray | None:
        """:meth:`near` and :meth:`Selection.points` in one call.

        Returns:
            (K, 3) world points, or None when there are none or ``use`` is false.
        """
        return self.near(positions, tile_start, reach, use).points(per_cell, cell, max_points)

    def status(self) -> tuple[int, int]:
        """(messages waiting for the track, returns placed in the world)."""
        return len(self._waiting), sum(c.size for c in self._chunks)

    @property
    def nbytes(self) -> int:
        """Bytes held by the returns, waiting and placed, and by the voxel keys."""
        waiting = sum(item.points.nbytes for item in self._waiting)
        return waiting + sum(p.nbytes for c in self._chunks for p in c.parts) + int(self._keys.nbytes)
