"""The driven track: poses merged by stamp from full-history paths, sliding windows or odometry.

Real pose streams repeat themselves (a full-history nav_msgs/Path re-sends every pose; a sliding window re-sends
the last few), arrive out of order, and now and then carry garbage (NaN after a filter reset, a relocalisation
jump). :class:`PathTrack` keeps one strictly time-ordered track: a pose whose stamp is already in the track is a
duplicate and dropped silently; a pose that goes back in time, is not finite, or jumps farther from the last
accepted pose than ``max_jump + max_speed * dt`` is rejected, and the update says why. The speed term matters: when
messages are dropped (a stalled executor, a lossy link) the next pose may lie tens of metres ahead after a pause of
seconds, which is driving, not a relocalisation jump; a fixed distance bound would reject every later pose for ever.
Pure numpy: no ROS here.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gdm_ros.errors import PathError
from gdm_ros.online.transforms import normalize_quaternions, slerp

_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass
class TrackUpdate:
    """What one :meth:`PathTrack.add` did.

    Attributes:
        added: poses appended.
        duplicates: poses whose stamp was already in the track (normal for full-history and windowed paths).
        rejected: poses rejected.
        reasons: one example message per kind of rejection, in order of first occurrence.
    """

    added: int = 0
    duplicates: int = 0
    rejected: int = 0
    reasons: list[str] = field(default_factory=list)

    def _reject(self, kind: str, message: str) -> None:
        self.rejected += 1
        if not any(r.startswith(kind) for r in self.reasons):
            self.reasons.append(f'{kind}: {message}')


class PathTrack:
    """A growing, time-ordered track of poses with arc length.

    Args:
        max_jump: largest accepted distance between consecutive accepted poses at (almost) the same stamp [m].
        max_speed: fastest plausible motion [m/s]; poses ``dt`` seconds apart may be ``max_speed * dt`` farther.
    """

    def __init__(self, max_jump: float, max_speed: float = 40.0):
        if not max_jump > 0:
            raise PathError(f'max_jump must be positive, got {max_jump}')
        if not max_speed >= 0:
            raise PathError(f'max_speed must not be negative, got {max_speed}')
        self.max_jump = float(max_jump)
        self.max_speed = float(max_speed)
        self._n = 0
        self._stamps = np.empty(256, dtype=np.int64)
        self._positions = np.empty((256, 3))
        self._quaternions = np.empty((256, 4))
        self._s = np.empty(256)

    def __len__(self) -> int:
        return self._n

    @property
    def stamps(self) -> np.ndarray:
        """(N,) int64 nanoseconds, strictly increasing (a read-only view)."""
        return self._view(self._stamps)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) float64 (a read-only view)."""
        return self._view(self._positions)

    @property
    def quaternions(self) -> np.ndarray:
        """(N, 4) float64 unit quaternions x y z w (a read-only view)."""
        return self._view(self._quaternions)

    @property
    def s(self) -> np.ndarray:
        """(N,) float64 arc length of each pose from the first [m] (a read-only view)."""
        return self._view(self._s)

    @property
    def length(self) -> float:
        """Arc length of the whole track [m]."""
        return float(self._s[self._n - 1]) if self._n else 0.0

    @property
    def last_stamp(self) -> int | None:
        return int(self._stamps[self._n - 1]) if self._n else None

    def _view(self, array: np.ndarray) -> np.ndarray:
        view = array[:self._n]
        view.flags.writeable = False
        return view

    def add(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray | None = None) -> TrackUpdate:
        """Merge poses (in message order) into the track.

        Args:
            stamps: (K,) int64 nanoseconds.
            positions: (K, 3).
            quaternions: (K, 4) x y z w, or None for identity orientations. A zero quaternion (some publishers
                leave the orientation unset) is taken as the identity.

        Returns:
            What was added, dropped as duplicate and rejected (with reasons).

        Raises:
            PathError: the array shapes disagree (a programming error, not a data error).
        """
        stamps = np.asarray(stamps, dtype=np.int64).reshape(-1)
        positions = np.asarray(positions, dtype=np.float64)
        k = len(stamps)
        if quaternions is None:
            quaternions = np.tile(_IDENTITY, (k, 1))
        quaternions = np.asarray(quaternions, dtype=np.float64)
        if positions.shape != (k, 3) or quaternions.shape != (k, 4):
            raise PathError(f'shapes disagree: stamps {stamps.shape}, positions {positions.shape}, '
                            f'quaternions {quaternions.shape}')
        update = TrackUpdate()
        if k == 0:
            return update
        if self._fast_append(stamps, positions, quaternions, update):
            return update
        for i in range(k):
            self._add_one(int(stamps[i]), positions[i], quaternions[i], update)
        return update

    def _fast_append(self, stamps, positions, quaternions, update: TrackUpdate) -> bool:
        """The common case in one vectorised step: all new, finite, increasing and without jumps."""
        if not (np.isfinite(positions).all() and np.isfinite(quaternions).all()):
            return False
        if len(stamps) > 1 and not (np.diff(stamps) > 0).all():
            return False
        if self._n and stamps[0] <= self._stamps[self._n - 1]:
            return False
        prev = self._positions[self._n - 1:self._n] if self._n else positions[:1]
        prev_t = self._stamps[self._n - 1:self._n] if self._n else stamps[:1]
        steps = np.linalg.norm(np.diff(np.concatenate([prev, positions]), axis=0), axis=1)
        dt = np.diff(np.concatenate([prev_t, stamps])) * 1e-9
        if (steps > self.max_jump + self.max_speed * dt).any():
            return False
        self._append(stamps, positions, normalize_quaternions(quaternions), steps)
        update.added += len(stamps)
        return True

    def _add_one(self, stamp: int, position: np.ndarray, quaternion: np.ndarray, update: TrackUpdate) -> None:
        if not (np.isfinite(position).all() and np.isfinite(quaternion).all()):
            update._reject('non-finite pose', f'position {position.tolist()}, orientation {quaternion.tolist()}')
            return
        if self._n:
            last = int(self._stamps[self._n - 1])
            if stamp <= last:
                at = int(np.searchsorted(self._stamps[:self._n], stamp))
                if at < self._n and self._stamps[at] == stamp:
                    update.duplicates += 1
                else:
                    update._reject('stamp goes back in time',
                                   f'{(last - stamp) * 1e-9:.3f} s before the last accepted pose')
                return
            step = float(np.linalg.norm(position - self._positions[self._n - 1]))
            dt = (stamp - last) * 1e-9
            if step > self.max_jump + self.max_speed * dt:
                update._reject('jump', f'{step:.1f} m in {dt:.2f} s from the last accepted pose exceeds max_jump '
                                       f'{self.max_jump:g} m + max_speed {self.max_speed:g} m/s')
                return
        else:
            step = 0.0
        self._append(np.array([stamp]), position[None], normalize_quaternions(quaternion[None]), np.array([step]))
        update.added += 1

    def _append(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray,
                steps: np.ndarray) -> None:
        need = self._n + len(stamps)
        if need > len(self._stamps):
            cap = max(need, 2 * len(self._stamps))
            for name in ('_stamps', '_positions', '_quaternions', '_s'):
                old = getattr(self, name)
                new = np.empty((cap, *old.shape[1:]), dtype=old.dtype)
                new[:self._n] = old[:self._n]
                setattr(self, name, new)
        start = self.length
        sl = slice(self._n, need)
        self._stamps[sl] = stamps
        self._positions[sl] = positions
        self._quaternions[sl] = quaternions
        self._s[sl] = start + np.cumsum(steps)
        self._n = need

    def pose_at(self, stamp: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Position and orientation interpolated at ``stamp`` [ns] (linear and slerp).

        Returns:
            ``(position (3,), quaternion (4,))``, or None when the stamp lies outside the track's time span.
        """
        if not self._n:
            return None
        stamps = self._stamps[:self._n]
        stamp = int(stamp)
        if stamp < stamps[0] or stamp > stamps[-1]:
            return None
        j = int(np.searchsorted(stamps, stamp))
        if stamps[j] == stamp:
            return self._positions[j].copy(), self._quaternions[j].copy()
        t = (stamp - stamps[j - 1]) / float(stamps[j] - stamps[j - 1])
        position = (1 - t) * self._positions[j - 1] + t * self._positions[j]
        return position, slerp(self._quaternions[j - 1], self._quaternions[j], t)

    def s_at(self, stamp: int) -> float | None:
        """Arc length at ``stamp`` (None outside the time span)."""
        if not self._n or not self._stamps[0] <= stamp <= self._stamps[self._n - 1]:
            return None
        return float(np.interp(float(stamp), self._stamps[:self._n].astype(np.float64), self._s[:self._n]))

    def window(self, s0: float, s1: float) -> np.ndarray:
        """Positions covering arc length [s0, s1] (clipped to the track), with ends interpolated at s0 and s1.

        Exact ends make the samples of every window fall on the same global stations when ``s0`` is a multiple
        of the resampling spacing, so pieces generated from different windows join without seams.

        Returns:
            (M, 3) float64; empty when the window misses the track.
        """
        s = self._s[:self._n]
        s0, s1 = max(float(s0), 0.0), min(float(s1), self.length)
        if self._n < 2 or s1 <= s0:
            return np.empty((0, 3))
        inside = (s > s0) & (s < s1)
        ends = np.stack([np.interp([s0, s1], s, self._positions[:self._n, k]) for k in range(3)], axis=1)
        return np.concatenate([ends[:1], self._positions[:self._n][inside], ends[1:]])
