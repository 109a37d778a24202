"""Paths as the rest of gdm_ros sees them: positions resampled every ``spacing`` metres of arc length.

Real paths are not clean: a car that stops leaves many poses at one place, GPS/odometry jitter makes tiny zig-zags,
and turns can be sharp. Resampling by arc length removes stops; tangents are estimated over a window of a few
metres so that jitter does not swing the normals.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdm_ros.errors import PathError


@dataclass(frozen=True)
class ResampledPath:
    """A path resampled at constant arc-length spacing.

    Attributes:
        points: (M, 3) float64 world positions.
        s: (M,) float64 arc length of each point from the first input pose [m].
        tangents: (M, 3) float64 horizontal unit tangents (z = 0).
        normals: (M, 3) float64 horizontal unit normals pointing left of the direction of travel.
    """

    points: np.ndarray
    s: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    @property
    def length(self) -> float:
        """Arc length covered by the samples [m]."""
        return float(self.s[-1] - self.s[0]) if len(self.s) else 0.0

    def slice(self, start: int, stop: int) -> 'ResampledPath':
        """Samples ``start:stop`` as a path of their own (stations keep their global arc length ``s``)."""
        sl = slice(start, stop)
        return ResampledPath(points=self.points[sl], s=self.s[sl], tangents=self.tangents[sl],
                             normals=self.normals[sl])


def arc_length(positions: np.ndarray) -> np.ndarray:
    """Cumulative 3D arc length of a polyline, starting at 0."""
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def check_positions(positions: np.ndarray, min_points: int = 2) -> np.ndarray:
    """Validate an (N, 3) array of positions and return it as float64.

    Raises:
        PathError: wrong shape, fewer than ``min_points`` poses, or non-finite values.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise PathError(f'a path must be an (N, 3) array of positions, got shape {positions.shape}')
    if len(positions) < min_points:
        raise PathError(f'a path needs at least {min_points} poses, got {len(positions)}')
    if not np.isfinite(positions).all():
        bad = int(np.flatnonzero(~np.isfinite(positions).all(axis=1))[0])
        raise PathError(f'pose {bad} of the path is not finite: {positions[bad].tolist()}')
    return positions


def resample_path(positions: np.ndarray, spacing: float = 1.0, tangent_window: float = 3.0,
                  s_offset: float = 0.0, min_step: float = 0.05) -> ResampledPath:
    """Resample a path every ``spacing`` metres of arc length and estimate horizontal tangents and normals.

    Args:
        positions: (N, 3) world positions in driving order.
        spacing: arc-length step of the output [m].
        tangent_window: tangents are the horizontal direction between the samples ``tangent_window`` metres
            before and after each point, which smooths jitter without cutting corners much.
        s_offset: arc length assigned to the first input pose, so that a path piece keeps global stations.
        min_step: a pose closer than this to the last kept pose is dropped before measuring arc length, so
            that a stopped vehicle whose odometry jitters by centimetres does not add metres of zig-zag (and
            random tangents) at the stop. 0 keeps every distinct pose.

    Returns:
        The resampled path; samples lie at ``s_offset + k * spacing`` (k = 0, 1, ...).

    Raises:
        PathError: the path is malformed or covers less than one ``spacing``.
    """
    positions = check_positions(positions)
    positions = _drop_small_steps(positions, max(min_step, 1e-9))  # stops: many poses at one place
    s_in = arc_length(positions)
    if s_in[-1] < spacing:
        raise PathError(f'the path covers {s_in[-1]:.2f} m, less than one spacing of {spacing} m')
    first = np.ceil(s_offset / spacing - 1e-9) * spacing - s_offset
    s_out = np.arange(first, s_in[-1] + 1e-9, spacing)
    points = np.stack([np.interp(s_out, s_in, positions[:, k]) for k in range(3)], axis=1)
    tangents = _horizontal_tangents(points, max(1, int(round(tangent_window / spacing))))
    normals = np.stack([-tangents[:, 1], tangents[:, 0], np.zeros(len(tangents))], axis=1)
    return ResampledPath(points=points, s=s_out + s_offset, tangents=tangents, normals=normals)


def _drop_small_steps(positions: np.ndarray, min_step: float) -> np.ndarray:
    """Keep a pose only once it is ``min_step`` away from the last kept one (the last pose is always kept)."""
    step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    if (step >= min_step).all():
        return positions  # the common case (a moving vehicle): no Python loop
    keep = [0]
    lx, ly, lz = positions[0].tolist()
    limit = min_step * min_step
    # Sequential by nature (each decision depends on the last kept pose); plain floats keep it ~1 us a pose.
    for k, (x, y, z) in enumerate(positions.tolist()):
        if (x - lx) ** 2 + (y - ly) ** 2 + (z - lz) ** 2 >= limit:
            keep.append(k)
            lx, ly, lz = x, y, z
    last = len(positions) - 1
    if keep[-1] != last and np.linalg.norm(positions[last] - positions[keep[-1]]) > 1e-9:
        # End exactly at the last pose, replacing a kept pose less than min_step before it.
        if len(keep) > 1:
            keep[-1] = last
        else:
            keep.append(last)
    return positions[np.asarray(keep)]


def _horizontal_tangents(points: np.ndarray, half: int) -> np.ndarray:
    n = len(points)
    idx = np.arange(n)
    ahead = points[np.minimum(idx + half, n - 1), :2]
    behind = points[np.maximum(idx - half, 0), :2]
    d = ahead - behind
    norm = np.linalg.norm(d, axis=1)
    # A purely vertical or degenerate stretch has no horizontal direction: borrow the nearest valid one.
    valid = norm > 1e-9
    if not valid.any():
        raise PathError('the path has no horizontal extent: tangents are undefined')
    if not valid.all():
        # Interpolating indices would map an invalid station onto itself (a path that doubles back exactly on a
        # station has ahead == behind there): pick the nearest valid station explicitly.
        good = idx[valid]
        right = np.clip(np.searchsorted(good, idx), 0, len(good) - 1)
        left = np.clip(right - 1, 0, len(good) - 1)
        nearest = np.where(np.abs(good[left] - idx) <= np.abs(good[right] - idx), good[left], good[right])
        d, norm = d[nearest], norm[nearest]
    t = d / norm[:, None]
    return np.concatenate([t, np.zeros((n, 1))], axis=1)
