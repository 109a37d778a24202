"""The soak drive as data: the true route, what a drifting SLAM system believes, and when it corrects itself.

Pure numpy, no ROS: :mod:`bench_soak` publishes what this module decides.

The estimate a SLAM system publishes is ``truth + offset + drift``:

- ``offset`` is piecewise constant: zero at the start, and at each relocalisation jump it changes by tens of
  metres and stays (a localiser that snapped to another place; its later loop closures keep that place, they do
  not undo the jump).
- ``drift`` is odometry drift: each pose is the previous believed pose plus the true step turned by a yaw error
  that random-walks from zero after every loop closure, plus a small x-y random step. The position error thus grows
  with the distance driven, while over a tile (30 m) the estimate stays nearly rigid, as with a real odometry. A
  loop closure removes it from every pose so far (the corrected full-history path: ``truth + offset``, same
  stamps), as slam_toolbox or LIO-SAM publish after closing a loop.

Orientations are the heading of each pose from its predecessor (backward differences), so a pose keeps its
quaternion when a later message re-sends it unmoved: a re-sent pose that is not a correction is an exact duplicate.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DriftModel:
    """Random-walk drift per pose step (a pose is ``speed / rate`` metres from the previous one).

    Attributes:
        yaw_per_step: standard deviation of the yaw increment per step [rad]; the default gives about 0.4 degrees
            (and ~10 m of position error) after 3 km at 1 m per step.
        xy_per_step: standard deviation of the x-y increment per step [m].
    """

    yaw_per_step: float = 1.2e-4
    xy_per_step: float = 0.02


class Scenario:
    """The whole drive: truth, relocalisation offsets, drift, closures and message faults, fixed by a seed.

    Args:
        truth: (N, 3) true positions, one per pose, in driving order.
        closure_every: a loop closure after every this many poses (0: none).
        jumps: pose indices at which the estimate jumps, with the (3,) jump vectors.
        drift: the drift's random walk.
        drop: fraction of sliding-window messages not sent.
        reorder: fraction of sliding-window messages sent after the next one instead of before it.
        seed: seed of every random choice.
    """

    def __init__(self, truth: np.ndarray, closure_every: int, jumps: dict[int, np.ndarray], drift: DriftModel,
                 drop: float, reorder: float, seed: int = 7):
        rng = np.random.default_rng(seed)
        self.truth = np.asarray(truth, dtype=np.float64)
        n = len(self.truth)
        self.offset = np.zeros_like(self.truth)
        for index, jump in sorted(jumps.items()):
            self.offset[index:] += np.asarray(jump, dtype=np.float64)
        self.jumps = sorted(jumps)
        self.closures = set(range(closure_every, n, closure_every)) if closure_every > 0 else set()
        self._yaw_steps = rng.normal(0.0, drift.yaw_per_step, n)
        self._xy_steps = rng.normal(0.0, drift.xy_per_step, (n, 2))
        faults = rng.uniform(size=n)
        self.dropped = faults < drop
        self.reordered = (faults >= drop) & (faults < drop + reorder)
        self._yaw = 0.0  # the yaw error accumulated since the last closure [rad]
        self._positions = np.zeros_like(self.truth)
        self._quaternions = np.zeros((n, 4))
        self.count = 0  # poses made so far

    @property
    def positions(self) -> np.ndarray:
        """(count, 3) what the SLAM system believes now of each pose so far (a view)."""
        return self._positions[:self.count]

    @property
    def quaternions(self) -> np.ndarray:
        """(count, 4) x y z w orientation of each pose so far (a view)."""
        return self._quaternions[:self.count]

    def __len__(self) -> int:
        return len(self.truth)

    def corrected(self, upto: int) -> np.ndarray:
        """(upto + 1, 3) positions of poses 0..upto with the drift removed (what a loop closure publishes)."""
        return self.truth[:upto + 1] + self.offset[:upto + 1]

    def advance(self, i: int) -> None:
        """Append pose ``i`` (the next one) to the estimate, drifted from the last closure on."""
        if i != self.count:
            raise ValueError(f'poses are appended in order: expected {self.count}, got {i}')
        self._yaw += self._yaw_steps[i]
        if i == 0:
            position = self.truth[0] + self.offset[0]
        else:
            # odometry: the true step, turned by the yaw error so far, on from the believed previous pose
            c, s = np.cos(self._yaw), np.sin(self._yaw)
            step = self.truth[i] - self.truth[i - 1]
            position = self._positions[i - 1] + self.offset[i] - self.offset[i - 1]
            position[:2] += np.array([c * step[0] - s * step[1], s * step[0] + c * step[1]]) + self._xy_steps[i]
            position[2] += step[2]
        self._positions[i] = position
        before = self._positions[i - 1] if i else self.truth[0] - (self.truth[1] - self.truth[0])
        self._quaternions[i] = _heading(np.stack([before, position]))[-1]
        self.count = i + 1

    def close_loop(self, i: int) -> float:
        """Pose ``i`` closes a loop: every pose so far loses its drift, the drift starts again from zero.

        Returns:
            The largest distance a pose moved [m].
        """
        if i != self.count - 1:
            raise ValueError(f'a loop closes at the newest pose ({self.count - 1}), got {i}')
        corrected = self.corrected(i)
        moved = float(np.linalg.norm(corrected - self.positions, axis=1).max(initial=0.0))
        self._positions[:i + 1] = corrected
        self._quaternions[:i + 1] = _heading(corrected)
        self._yaw = 0.0
        return moved


def _heading(positions: np.ndarray) -> np.ndarray:
    """(N, 4) x y z w quaternions of the yaw from each position's predecessor (the first: towards the second)."""
    d = np.diff(positions[:, :2], axis=0)
    if len(d) == 0:
        return np.array([[0.0, 0.0, 0.0, 1.0]])
    yaw = np.arctan2(d[:, 1], d[:, 0])
    yaw = np.concatenate([yaw[:1], yaw])
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
