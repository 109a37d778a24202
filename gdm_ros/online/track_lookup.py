"""Lookups along a track's segments (pure numpy): positions and stamps at arc lengths, arc lengths at stamps.

A track (:class:`gdm_ros.online.track.PathTrack`) is a list of segments, each a run of poses with increasing
stamps and arc lengths; a lookup never interpolates across two segments, where no road lies between. The functions
take the track's arrays (or copies of them, for a worker that reads the track without its lock).
"""
from __future__ import annotations

import numpy as np


def positions_at_s(at: np.ndarray, s: np.ndarray, positions: np.ndarray, slices: list[slice]) -> np.ndarray:
    """(M, 3) positions at arc lengths ``at``, interpolated within the segments ``slices`` (newest first)."""
    at = np.asarray(at, dtype=np.float64)
    out = np.zeros((len(at), positions.shape[1]))
    left = np.ones(len(at), dtype=bool)
    for sl in slices:  # each arc length belongs to the newest segment starting before it
        mine = left & ((at >= s[sl.start]) | (sl.start == 0))
        for k in range(positions.shape[1]):
            out[mine, k] = np.interp(at[mine], s[sl], positions[sl, k])
        left &= ~mine
    return out


def stamps_at_s(at: np.ndarray, stamps: np.ndarray, s: np.ndarray, slices: list[slice]) -> np.ndarray:
    """(M,) int64 stamps [ns] at arc lengths ``at``, as :func:`positions_at_s` places them."""
    if not len(stamps):
        return np.zeros(len(at), dtype=np.int64)
    # relative to the first stamp: float64 holds an epoch stamp in ns only to ~200 ns, a difference exactly
    since = positions_at_s(at, s, (stamps - stamps[0]).astype(np.float64)[:, None], slices)[:, 0]
    return stamps[0] + np.round(since).astype(np.int64)


def arc_lengths(at: np.ndarray, stamps: np.ndarray, s: np.ndarray, slices: list[slice]) -> np.ndarray | None:
    """Arc lengths at the increasing stamps ``at`` [ns] within the newest segment whose time span holds them all;
    None when no segment does (the track does not reach them, or they straddle two segments)."""
    at = np.asarray(at, dtype=np.int64)
    if not len(at):
        return None
    for sl in slices:
        seg = stamps[sl]
        if len(seg) > 1 and seg[0] <= at[0] and at[-1] <= seg[-1]:
            return np.interp((at - seg[0]).astype(np.float64), (seg - seg[0]).astype(np.float64), s[sl])
    return None
