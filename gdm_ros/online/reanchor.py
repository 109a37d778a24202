"""Poses the track rejected that agree with each other: maybe a relocalised place, maybe a reset clock.

A pose source that relocalises (AMCL after a kidnapping, a SLAM system that merged maps) jumps to a new place and
stays there; a clock reset (a restarted driver, a replayed bag with new stamps) sends stamps earlier than the
track's last one for ever. :class:`gdm_ros.online.track.PathTrack` rejects such poses (a jump, a stamp going
back), and offers each to a :class:`Candidate`. The candidate keeps the rejected poses as long as they form a
plausible drive of their own (increasing stamps, steps within the track's motion bound); a pose that does not fit
starts it afresh, and a pose the track accepts clears it (the old place was right after all: the rejected poses
were outliers). Once the candidate spans ``reanchor_distance`` metres, the track starts a new segment with it.

Pure numpy: no ROS here.
"""
from __future__ import annotations

import numpy as np


def step_allowance(max_jump: float, max_speed: float, max_gap: float, dt: float) -> float:
    """How far a pose ``dt`` seconds after another may lie from it [m].

    The speed term covers dropped messages (a pause of seconds while driving); it stops growing at ``max_gap``
    seconds, so that a teleport after a long pause is a jump, not a straight phantom road to the new place.
    """
    return max_jump + max_speed * min(max(dt, 0.0), max_gap)


class Candidate:
    """A run of mutually consistent rejected poses (see the module docstring).

    Args:
        max_jump: as :class:`~gdm_ros.online.track.PathTrack` [m].
        max_speed: as the track [m/s].
        max_gap: as the track [s].
    """

    def __init__(self, max_jump: float, max_speed: float, max_gap: float):
        self.max_jump, self.max_speed, self.max_gap = max_jump, max_speed, max_gap
        self._stamps: list[int] = []
        self._positions: list[np.ndarray] = []
        self._quaternions: list[np.ndarray] = []
        self._length = 0.0

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def length(self) -> float:
        """Path length of the run [m]."""
        return self._length

    @property
    def first_stamp(self) -> int | None:
        return self._stamps[0] if self._stamps else None

    def offer(self, stamp: int, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Take a rejected (finite) pose: appended when it continues the run, else the start of a new run.

        A stamp at or before the run's last one is a repetition (a full-history path re-sends the run) and
        changes nothing.
        """
        if self._stamps and stamp <= self._stamps[-1]:
            return
        if self._stamps:
            step = float(np.linalg.norm(position - self._positions[-1]))
            dt = (stamp - self._stamps[-1]) * 1e-9
            if step > step_allowance(self.max_jump, self.max_speed, self.max_gap, dt):
                self.clear()
            else:
                self._length += step
        self._stamps.append(int(stamp))
        self._positions.append(np.array(position, dtype=np.float64))
        self._quaternions.append(np.array(quaternion, dtype=np.float64))

    def clear(self) -> None:
        """Forget the run."""
        self._stamps, self._positions, self._quaternions, self._length = [], [], [], 0.0

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The run as (stamps (K,), positions (K, 3), quaternions (K, 4)), and forget it."""
        out = (np.array(self._stamps, dtype=np.int64), np.array(self._positions).reshape(-1, 3),
               np.array(self._quaternions).reshape(-1, 4))
        self.clear()
        return out
