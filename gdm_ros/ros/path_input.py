"""nav_msgs/Path messages into the poses the track needs, at O(new poses) per message where it can.

A pose source re-sends its path on every message: a sliding window, or the whole history (slam_toolbox, nav2).
Converting a long history costs O(poses) per message, so :class:`PathInput` normally converts only the poses
after the previous message's newest. It converts a message whole when the track must see all of it:

- its newest pose is older than the previous message's (a clock reset, a replayed bag): the new time line;
- its re-sent history moved (a loop closure), judged on a sample of the history (spread over it, plus its newest
  poses, where local smoothing acts), which costs O(sample), not O(history).

Publishers that leave the pose stamps unset (all equal) give one usable pose per message: the newest, stamped
with the header (or the node's clock when the header has none); so does a one-pose path stamped 0.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from nav_msgs.msg import Path

from gdm_ros.online.session import OnlineSession
from gdm_ros.ros.pointcloud2 import stamp_to_ns
from gdm_ros.ros.poses import PoseSeries, from_path

#: Poses of the re-sent history compared for a correction (spread over it, and as many of its newest).
HISTORY_PROBES = 32


class PathInput:
    """Converts the path messages of one drive (see the module docstring).

    Args:
        session: where the poses go; read for its newest stamp and asked whether a sample of a history moved.
        now_ns: the node's clock [ns], for poses without any stamp.
    """

    def __init__(self, session: OnlineSession, now_ns: Callable[[], int]) -> None:
        self._session = session
        self._now_ns = now_ns
        self._last_path_stamp: int | None = None  # newest pose stamp of the previous message

    def convert(self, msg: Path) -> PoseSeries:
        """The poses of ``msg`` the track has not seen, or all of them when it must see the whole message."""
        if len(msg.poses) > 1 and stamp_to_ns(msg.poses[0].header.stamp) == stamp_to_ns(msg.poses[-1].header.stamp):
            self._session.warn('unstamped', 'path poses carry no distinct stamps; using only the last pose of each '
                                            'message, stamped with the header')
            return self._restamped(from_path(msg, newer_than=2 ** 62))
        series = from_path(msg, newer_than=self._convert_after(msg))
        return self._restamped(series) if len(msg.poses) == 1 and series.stamps[0] == 0 else series

    def _convert_after(self, msg: Path) -> int | None:
        """Poses newer than this need converting (None: all of them)."""
        newest = stamp_to_ns(msg.poses[-1].header.stamp) if msg.poses else None
        previous, self._last_path_stamp = self._last_path_stamp, newest
        if previous is None or newest is None or newest < previous or self._history_moved(msg):
            return None
        return previous

    def _history_moved(self, msg: Path) -> bool:
        """Whether the re-sent history of ``msg`` (poses the track holds) moved, judged on a sample."""
        last = self._session.last_stamp
        old = len(msg.poses)
        while last is not None and old > 0 and stamp_to_ns(msg.poses[old - 1].header.stamp) > last:
            old -= 1
        if last is None or old == 0:
            return False
        spread = np.linspace(0, old - 1, HISTORY_PROBES).astype(int).tolist()
        picks = sorted({*spread, *range(max(0, old - HISTORY_PROBES), old)})
        sample = from_path(Path(header=msg.header, poses=[msg.poses[i] for i in picks]))
        return self._session.history_moved(sample.stamps, sample.positions, sample.quaternions)

    def _restamped(self, series: PoseSeries) -> PoseSeries:
        """The last pose of ``series`` stamped with the header stamp (or now, when the header has none)."""
        stamp = series.header_stamp if series.header_stamp > 0 else self._now_ns()
        return PoseSeries(series.positions[-1:], series.quaternions[-1:], np.array([stamp]), series.frame_id,
                          series.header_stamp)
