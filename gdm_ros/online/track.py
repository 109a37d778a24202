"""The driven track: poses merged by stamp from full-history paths, sliding windows or odometry.

Real pose streams repeat themselves (a full-history nav_msgs/Path re-sends every pose; a sliding window re-sends
the last few), arrive out of order, rewrite the past and now and then carry garbage. :class:`PathTrack` keeps a
time-ordered track made of *segments*:

* A pose whose stamp is already in the track is a duplicate (dropped silently), or a *correction* when it comes
  back moved by more than ``correction_tolerance`` metres or ``correction_heading`` radians (a loop closure): the
  track takes the moved poses, unless one of them moves by more than ``max_correction`` metres (a teleport of the
  history, not a correction: rejected with the reason). Arc length ``s`` is assigned when a pose is first accepted
  and corrections leave it as it is: it is the coordinate of the tile bookkeeping, which must not shift under
  tiles already made.
* A new pose that is not finite, goes back in time, or lies farther from the last accepted pose than
  ``max_jump + max_speed * min(dt, max_gap)`` is rejected, and the update says why. The speed term covers dropped
  messages (tens of metres after a pause of seconds is driving); it stops growing after ``max_gap`` seconds, so a
  teleport after a long pause is a jump, never a phantom road.
* Rejected poses that agree with each other for ``reanchor_distance`` metres (:mod:`gdm_ros.online.reanchor`) start
  a new segment: a relocalisation (a jump) or a clock reset (stamps back in time). A new segment starts at an arc
  length past the old one's end rounded up to ``segment_align`` metres, so no window of the track spans two
  segments and the first tile of the new one starts on the tile grid.
* A re-sent history that holds poses the track never took is the past, not news: those between poses the track
  holds are ignored (stale); those older than a one-segment track's first pose (a node restarted on its journal and
  fed new poses first) are put before it where they lead to it, at arc lengths counted back from its start.

A message is merged in O(K) numpy steps however long it is and however much of it the track holds: its stamps are
looked up at once, corrections are judged at once, and each run of new poses the rules accept one after another is
appended in one step; only a pose that breaks such a run (a rejection, a new segment) takes a step of Python.

Pure numpy: no ROS here.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gdm_ros.config import NodeConfig
from gdm_ros.errors import PathError
from gdm_ros.online import track_lookup as lookup
from gdm_ros.online.reanchor import Candidate, step_allowance
from gdm_ros.online.transforms import normalize_quaternions, slerp

_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])

#: The node's defaults: the limits of a track built without them are those of the node parameters.
_NODE = NodeConfig()


@dataclass
class TrackUpdate:
    """What one :meth:`PathTrack.add` did.

    Attributes:
        added: poses appended (those of a new segment included).
        duplicates: poses whose stamp was already in the track, unmoved (normal for full-history and windowed paths).
        corrected: poses already in the track that came back moved and were taken.
        rejected: poses rejected.
        reasons: one example message per kind of rejection, in order of first occurrence.
        breaks: ``(end of the old segment, start of the new one)`` arc lengths of each segment started [m].
        events: one message per segment started (a relocalisation or a clock reset).
        first_corrected: index of the first corrected pose in the track, or None.
        prepended: poses of a re-sent history put before the track's first pose (counted in ``added`` too).
    """

    added: int = 0
    duplicates: int = 0
    corrected: int = 0
    rejected: int = 0
    reasons: list[str] = field(default_factory=list)
    breaks: list[tuple[float, float]] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    first_corrected: int | None = None
    prepended: int = 0

    def _reject(self, kind: str, message: str, count: int = 1) -> None:
        self.rejected += count
        if not any(r.startswith(kind) for r in self.reasons):
            self.reasons.append(f'{kind}: {message}')


@dataclass(frozen=True)
class TrackLimits:
    """The plausibility rules of a :class:`PathTrack` (see the module docstring; the node parameters of the same
    names, whose defaults they take; :meth:`from_node_config`).

    Raises:
        PathError: a limit is not positive (or negative, for those that may be 0), or not finite.
    """

    max_jump: float = _NODE.max_jump
    max_speed: float = _NODE.max_speed
    max_gap: float = _NODE.max_gap
    reanchor_distance: float = _NODE.reanchor_distance
    correction_tolerance: float = _NODE.correction_tolerance
    correction_heading: float = _NODE.correction_heading
    max_correction: float = _NODE.max_correction
    segment_align: float = 1.0

    @classmethod
    def from_node_config(cls, node: NodeConfig) -> 'TrackLimits':
        """The limits of the node's parameters; new segments start on its tile grid (``node.tile_length``).

        Raises:
            PathError: a limit is invalid.
        """
        return cls(max_jump=node.max_jump, max_speed=node.max_speed, max_gap=node.max_gap,
                   reanchor_distance=node.reanchor_distance, correction_tolerance=node.correction_tolerance,
                   correction_heading=node.correction_heading, max_correction=node.max_correction,
                   segment_align=node.tile_length)

    def __post_init__(self) -> None:
        for name in ('max_jump', 'max_gap', 'reanchor_distance', 'correction_tolerance', 'correction_heading',
                     'max_correction', 'segment_align'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise PathError(f'{name} must be positive and finite, got {value}')
        if not (math.isfinite(self.max_speed) and self.max_speed >= 0):
            raise PathError(f'max_speed must not be negative, got {self.max_speed}')


class PathTrack:
    """A growing, time-ordered track of poses with arc length, in one or more segments.

    Args:
        max_jump: largest accepted distance between consecutive accepted poses at (almost) the same stamp [m].
        max_speed: fastest plausible motion [m/s]; poses ``dt`` seconds apart may be ``max_speed * dt`` farther.
        limits: all rules at once (overrides ``max_jump`` and ``max_speed``); see :class:`TrackLimits`.

    Raises:
        PathError: a limit is invalid.
    """

    def __init__(self, max_jump: float = _NODE.max_jump, max_speed: float = _NODE.max_speed,
                 limits: TrackLimits | None = None):
        self.limits = limits or TrackLimits(max_jump=float(max_jump), max_speed=float(max_speed))
        self.max_jump, self.max_speed = self.limits.max_jump, self.limits.max_speed
        self._n = 0
        self._stamps = np.empty(256, dtype=np.int64)
        self._positions = np.empty((256, 3))
        self._quaternions = np.empty((256, 4))
        self._s = np.empty(256)
        self._segments = [0]  # index of the first pose of each segment
        self._candidate = Candidate(self.max_jump, self.max_speed, self.limits.max_gap)
        self.revision = 0  # counts corrections taken

    def __len__(self) -> int:
        return self._n

    @property
    def stamps(self) -> np.ndarray:
        """(N,) int64 nanoseconds, strictly increasing within each segment (a read-only view)."""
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
        """(N,) float64 arc length of each pose, increasing (with a gap between segments) [m] (a read-only view)."""
        return self._view(self._s)

    @property
    def length(self) -> float:
        """Arc length at the last pose [m]."""
        return float(self._s[self._n - 1]) if self._n else 0.0

    @property
    def last_stamp(self) -> int | None:
        return int(self._stamps[self._n - 1]) if self._n else None

    @property
    def segments(self) -> int:
        """Number of segments (1 until a relocalisation or a clock reset)."""
        return len(self._segments) if self._n else 0

    def _view(self, array: np.ndarray) -> np.ndarray:
        view = array[:self._n]
        view.flags.writeable = False
        return view

    def _slices(self) -> list[slice]:
        """Index ranges of the segments, newest first."""
        ends = [*self._segments[1:], self._n]
        return [slice(a, b) for a, b in zip(self._segments, ends)][::-1]

    def segment_bounds(self, s: float) -> tuple[float, float]:
        """Arc-length span ``(first, last)`` of the segment that holds (or last ended before) ``s`` [m]."""
        for sl in self._slices():
            if self._s[sl.start] <= s or sl.start == 0:
                return float(self._s[sl.start]), float(self._s[sl.stop - 1])
        return 0.0, 0.0

    def add(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray | None = None) -> TrackUpdate:
        """Merge poses (in message order) into the track: corrections first, then a history older than the track
        (see the module docstring), then the new poses.

        Args:
            stamps: (K,) int64 nanoseconds.
            positions: (K, 3).
            quaternions: (K, 4) x y z w, or None for identity orientations. A zero quaternion (some publishers
                leave the orientation unset) is taken as the identity.

        Returns:
            What was added, dropped as duplicate, corrected and rejected (with reasons).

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
        where = self._find(stamps)
        known = where >= 0
        new = ~known
        older = stale = np.zeros(k, dtype=bool)
        if known.any():
            self._merge_known(where[known], positions[known], quaternions[known], update)
            # A history message (a loop closure re-sends the whole path) also holds the poses the track never
            # took: rejected when they first came, or lost with dropped messages. They are older than poses the
            # track holds, so they are the past, not a clock reset (the 10 km soak made a phantom segment of them).
            stale = new & (stamps < int(stamps[known].max()))
            if len(self._segments) == 1:
                # Older than the whole track (a node restarted on its journal, fed new poses first): the history
                # before its start, which the restored tiles were made on; prepended where it leads to the track.
                older = stale & (stamps < int(self._stamps[0]))
                stale &= ~older
            new &= ~stale & ~older
        if older.any():
            self._prepend(stamps[older], positions[older], quaternions[older], update)
        if stale.any():
            update._reject('stale history', f'{int(stale.sum())} pose(s) of a re-sent history that the track '
                                            f'never took, older than poses it holds: ignored', int(stale.sum()))
        self._add_new(stamps[new], positions[new], quaternions[new], update)
        return update

    def _prepend(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray,
                 update: TrackUpdate) -> None:
        """Poses older than the first one of a one-segment track (message order), put before it where they lead
        to it: the newest run of finite poses with increasing stamps whose steps the motion bound allows, ending
        at the track's first pose. Arc lengths count back from the first pose's (negative from a track's start),
        so the arc lengths the tiles are bookkept in stay. The others are stale history.
        """
        chain_t = np.concatenate([stamps, self._stamps[:1]])
        chain_p = np.concatenate([positions, self._positions[:1]])
        finite = np.isfinite(positions).all(axis=1) & np.isfinite(quaternions).all(axis=1)
        steps = np.linalg.norm(np.diff(chain_p, axis=0), axis=1)
        dt = np.diff(chain_t)
        allowance = self.max_jump + self.max_speed * np.minimum(np.maximum(dt, 0) * 1e-9, self.limits.max_gap)
        ok = finite & (dt > 0) & (steps <= allowance)  # pose i leads on to pose i + 1 (or the track's first)
        bad = np.flatnonzero(~ok)
        start = int(bad[-1]) + 1 if len(bad) else 0
        taken = len(stamps) - start
        if start:
            update._reject('stale history', f'{start} pose(s) of a re-sent history older than the track that do '
                                            f'not lead to its first pose: ignored', start)
        if not taken:
            return
        back = np.cumsum(steps[start:][::-1])[::-1]  # distance from each taken pose to the track's first
        s = float(self._s[0]) - back
        n = self._n
        for name, head in (('_stamps', stamps[start:]), ('_positions', positions[start:]),
                           ('_quaternions', normalize_quaternions(quaternions[start:])), ('_s', s)):
            old = getattr(self, name)
            grown = np.empty((max(len(old), n + taken), *old.shape[1:]), dtype=old.dtype)
            grown[:taken] = head
            grown[taken:taken + n] = old[:n]
            setattr(self, name, grown)
        self._n = n + taken
        update.added += taken
        update.prepended += taken
        if update.first_corrected is not None:
            update.first_corrected += taken

    def _add_new(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray,
                 update: TrackUpdate) -> None:
        """Poses at stamps the track does not hold, in message order, with the rules of :meth:`_add_one`.

        A run of poses that those rules would accept one after another (finite, stamps increasing, each step
        within the motion bound of the pose before) is appended in one step; only a pose that breaks a run goes
        through :meth:`_add_one`, and a run of non-finite poses is rejected at once. Whether pose ``i`` continues
        from pose ``i - 1`` does not depend on the track, so it is judged once for the whole message, and each
        run's end is found by bisection: O(K + breaks * log K) instead of K steps of Python.
        """
        k = len(stamps)
        if not k:
            return
        finite = np.isfinite(positions).all(axis=1) & np.isfinite(quaternions).all(axis=1)
        steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
        dt = np.diff(stamps)
        allowance = self.max_jump + self.max_speed * np.minimum(np.maximum(dt, 0) * 1e-9, self.limits.max_gap)
        follows = finite[1:] & finite[:-1] & (dt > 0) & (steps <= allowance)  # pose i + 1 continues pose i
        breaks = np.flatnonzero(~follows) + 1  # poses that do not continue the one before
        i = 0
        while i < k:
            if not finite[i]:
                run = np.flatnonzero(finite[i:])
                end = i + int(run[0]) if len(run) else k
                update._reject('non-finite pose', f'position {positions[i].tolist()}, orientation '
                                                  f'{quaternions[i].tolist()}', end - i)
                i = end
                continue
            if self._continues(int(stamps[i]), positions[i]):
                at = int(np.searchsorted(breaks, i, side='right'))
                end = int(breaks[at]) if at < len(breaks) else k
                first = float(np.linalg.norm(positions[i] - self._positions[self._n - 1])) if self._n else 0.0
                self._append(stamps[i:end], positions[i:end], normalize_quaternions(quaternions[i:end]),
                             np.concatenate([[first], steps[i:end - 1]]))
                update.added += end - i
                self._candidate.clear()
                i = end
                continue
            self._add_one(int(stamps[i]), positions[i], quaternions[i], update)
            i += 1

    def _continues(self, stamp: int, position: np.ndarray) -> bool:
        """Whether the finite pose would be appended after the track's last pose (always, to an empty track)."""
        if not self._n:
            return True
        last = int(self._stamps[self._n - 1])
        if stamp <= last:
            return False
        step = float(np.linalg.norm(position - self._positions[self._n - 1]))
        return step <= step_allowance(self.max_jump, self.max_speed, self.limits.max_gap, (stamp - last) * 1e-9)

    def _find(self, stamps: np.ndarray) -> np.ndarray:
        """Track index of each stamp already in the track (newest segment first), -1 for the others."""
        where = np.full(len(stamps), -1, dtype=np.int64)
        for sl in self._slices():
            seg = self._stamps[sl]
            if not len(seg):
                continue
            at = np.minimum(np.searchsorted(seg, stamps), len(seg) - 1)
            hit = (where < 0) & (seg[at] == stamps)
            where[hit] = sl.start + at[hit]
        return where

    def moved(self, stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray) -> bool:
        """Whether any of these poses is at a stamp the track holds and came back moved (nothing is changed)."""
        from gdm_ros.online.corrections import moved_poses

        where = self._find(np.asarray(stamps, dtype=np.int64))
        known = where >= 0
        if not known.any():
            return False
        moved, _ = moved_poses(self._positions[where[known]], self._quaternions[where[known]], positions[known],
                               normalize_quaternions(quaternions[known]), self.limits.correction_tolerance,
                               self.limits.correction_heading)
        return bool(moved.any())

    def _merge_known(self, index: np.ndarray, positions: np.ndarray, quaternions: np.ndarray,
                     update: TrackUpdate) -> None:
        """Poses at stamps the track holds: duplicates, or a correction (taken whole or rejected whole)."""
        from gdm_ros.online.corrections import moved_poses  # a sibling; imported here to keep the cycle out

        finite = np.isfinite(positions).all(axis=1) & np.isfinite(quaternions).all(axis=1)
        if not finite.all():
            bad = int(np.flatnonzero(~finite)[0])
            update._reject('non-finite pose', f'a correction of pose {int(index[bad])} holds '
                                              f'{positions[bad].tolist()}, {quaternions[bad].tolist()}',
                           int((~finite).sum()))
            index, positions, quaternions = index[finite], positions[finite], quaternions[finite]
        quaternions = normalize_quaternions(quaternions)
        moved, shift = moved_poses(self._positions[index], self._quaternions[index], positions, quaternions,
                                   self.limits.correction_tolerance, self.limits.correction_heading)
        update.duplicates += int((~moved).sum())
        if not moved.any():
            return
        if shift > self.limits.max_correction:
            update._reject('correction', f'{int(moved.sum())} pose(s) would move by up to {shift:.1f} m, more than '
                                         f'max_correction {self.limits.max_correction:g} m: not a correction',
                           int(moved.sum()))
            return
        self._positions[index[moved]] = positions[moved]
        self._quaternions[index[moved]] = quaternions[moved]
        update.corrected += int(moved.sum())
        first = int(index[moved].min())
        update.first_corrected = first if update.first_corrected is None else min(first, update.first_corrected)
        self.revision += 1

    def _fast_append(self, stamps, positions, quaternions, update: TrackUpdate) -> bool:
        """The common case in one vectorised step: all new, finite, increasing and without jumps."""
        if not (np.isfinite(positions).all() and np.isfinite(quaternions).all()):
            return False
        if len(stamps) > 1 and not (np.diff(stamps) > 0).all():
            return False
        if self._n and stamps[0] <= self._stamps[self._n - 1]:
            return False
        if len(self._segments) > 1 and (self._find(stamps) >= 0).any():  # after a clock reset: old stamps ahead
            return False
        prev = self._positions[self._n - 1:self._n] if self._n else positions[:1]
        prev_t = self._stamps[self._n - 1:self._n] if self._n else stamps[:1]
        steps = np.linalg.norm(np.diff(np.concatenate([prev, positions]), axis=0), axis=1)
        dt = np.minimum(np.diff(np.concatenate([prev_t, stamps])) * 1e-9, self.limits.max_gap)
        if (steps > self.max_jump + self.max_speed * dt).any():
            return False
        self._append(stamps, positions, normalize_quaternions(quaternions), steps)
        update.added += len(stamps)
        self._candidate.clear()
        return True

    def _add_one(self, stamp: int, position: np.ndarray, quaternion: np.ndarray, update: TrackUpdate) -> None:
        if not (np.isfinite(position).all() and np.isfinite(quaternion).all()):
            update._reject('non-finite pose', f'position {position.tolist()}, orientation {quaternion.tolist()}')
            return
        step = 0.0
        if self._n:
            last = int(self._stamps[self._n - 1])
            step = float(np.linalg.norm(position - self._positions[self._n - 1]))
            dt = (stamp - last) * 1e-9
            if stamp <= last and self._find(np.array([stamp]))[0] >= 0:  # added earlier in this message
                update.duplicates += 1
                return
            if stamp <= last:
                update._reject('stamp goes back in time', f'{-dt:.3f} s before the last accepted pose')
            elif step > step_allowance(self.max_jump, self.max_speed, self.limits.max_gap, dt):
                update._reject('jump', f'{step:.1f} m in {dt:.2f} s from the last accepted pose exceeds max_jump '
                                       f'{self.max_jump:g} m + max_speed {self.max_speed:g} m/s * '
                                       f'min(dt, max_gap {self.limits.max_gap:g} s)')
            else:
                self._append(np.array([stamp]), position[None], normalize_quaternions(quaternion[None]),
                             np.array([step]))
                update.added += 1
                self._candidate.clear()
                return
            self._candidate.offer(stamp, position, quaternion)
            if len(self._candidate) >= 2 and self._candidate.length >= self.limits.reanchor_distance:
                update.rejected -= 1  # this pose is taken after all, with the run it completes
                self._start_segment(update)
            return
        self._append(np.array([stamp]), position[None], normalize_quaternions(quaternion[None]), np.array([step]))
        update.added += 1

    def _start_segment(self, update: TrackUpdate) -> None:
        """The candidate becomes a new segment, starting on the ``segment_align`` grid past the old one's end."""
        last_stamp, last_position = int(self._stamps[self._n - 1]), self._positions[self._n - 1].copy()
        old_end = self.length
        stamps, positions, quaternions = self._candidate.take()
        align = self.limits.segment_align
        new_start = math.floor(old_end / align + 1.0) * align
        steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
        self._segments.append(self._n)
        self._append(stamps, positions, normalize_quaternions(quaternions), np.concatenate([[new_start - old_end],
                                                                                             steps]))
        update.added += len(stamps)
        update.breaks.append((old_end, new_start))
        if stamps[0] <= last_stamp:
            what = f'clock reset: stamps went back by {(last_stamp - stamps[0]) * 1e-9:.3f} s and went on'
        else:
            what = (f'relocalised: the pose jumped {np.linalg.norm(positions[0] - last_position):.1f} m and stayed '
                    f'consistent there')
        update.events.append(f'{what} for {float(steps.sum()):.1f} m ({len(stamps)} poses): segment '
                             f'{len(self._segments)} of the track starts at {new_start:.0f} m; the map made so far '
                             f'stays')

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

    def _segment_of_stamp(self, stamp: int) -> slice | None:
        """The newest segment whose time span holds ``stamp`` (after a clock reset, time spans may overlap)."""
        for sl in self._slices():
            if sl.stop > sl.start and self._stamps[sl.start] <= stamp <= self._stamps[sl.stop - 1]:
                return sl
        return None

    def pose_at(self, stamp: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Position and orientation interpolated at ``stamp`` [ns] (linear and slerp), within one segment.

        Returns:
            ``(position (3,), quaternion (4,))``, or None when no segment's time span holds the stamp.
        """
        sl = self._segment_of_stamp(int(stamp))
        if sl is None:
            return None
        stamps = self._stamps[sl]
        j = sl.start + int(np.searchsorted(stamps, int(stamp)))
        if self._stamps[j] == stamp:
            return self._positions[j].copy(), self._quaternions[j].copy()
        t = (stamp - self._stamps[j - 1]) / float(self._stamps[j] - self._stamps[j - 1])
        position = (1 - t) * self._positions[j - 1] + t * self._positions[j]
        return position, slerp(self._quaternions[j - 1], self._quaternions[j], t)

    def s_at(self, stamp: int) -> float | None:
        """Arc length at ``stamp`` (None when no segment's time span holds it)."""
        sl = self._segment_of_stamp(int(stamp))
        if sl is None:
            return None
        return float(np.interp(float(stamp), self._stamps[sl].astype(np.float64), self._s[sl]))

    def stamps_at_s(self, s: np.ndarray) -> np.ndarray:
        """(M,) int64 stamps interpolated at arc lengths ``s``, each within the segment that holds it (clipped)."""
        return lookup.stamps_at_s(s, self._stamps[:self._n], self._s[:self._n], self._slices())

    def arc_lengths(self) -> Callable[[np.ndarray], np.ndarray | None]:
        """A function of the track as it is now (on copies) that gives the arc lengths at increasing stamps [ns]
        when one segment's time span holds them all, else None: where a journal tile's stations lie after a
        restart."""
        stamps, s = self._stamps[:self._n].copy(), self._s[:self._n].copy()
        return functools.partial(lookup.arc_lengths, stamps=stamps, s=s, slices=self._slices())

    def positions_at_s(self, s: np.ndarray) -> np.ndarray:
        """(M, 3) positions interpolated at arc lengths ``s``, each within the segment that holds it (clipped)."""
        return lookup.positions_at_s(s, self._s, self._positions, self._slices())

    def shape(self) -> Callable[[np.ndarray], np.ndarray]:
        """:meth:`positions_at_s` of the track as it is now, on copies: later poses and corrections leave it be.

        The worker moves the map onto this without the session's lock, while new poses go on arriving.
        """
        s, positions = self._s[:self._n].copy(), self._positions[:self._n].copy()
        return functools.partial(lookup.positions_at_s, s=s, positions=positions, slices=self._slices())

    def window(self, s0: float, s1: float) -> np.ndarray:
        """Positions covering arc length [s0, s1] within the segment of ``s0``, with ends interpolated.

        Exact ends make the samples of every window fall on the same global stations when ``s0`` is a multiple
        of the resampling spacing, so pieces generated from different windows join without seams. A window never
        reaches into another segment: between segments lies no road.

        Returns:
            (M, 3) float64; empty when the window misses the track.
        """
        lo, hi = self.segment_bounds(float(s0))
        s0, s1 = max(float(s0), lo), min(float(s1), hi)
        first = int(np.searchsorted(self._s[:self._n], lo))
        last = int(np.searchsorted(self._s[:self._n], hi, side='right'))
        s, positions = self._s[first:last], self._positions[first:last]
        if len(s) < 2 or s1 <= s0:
            return np.empty((0, 3))
        inside = (s > s0) & (s < s1)
        ends = np.stack([np.interp([s0, s1], s, positions[:, k]) for k in range(3)], axis=1)
        return np.concatenate([ends[:1], positions[inside], ends[1:]])

