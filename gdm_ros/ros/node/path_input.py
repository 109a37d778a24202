"""nav_msgs/Path messages into the poses the track needs.

A pose source re-sends its path on every message: a sliding window, or the whole history (slam_toolbox, nav2).
The message arrives serialized (imagine_node subscribes with ``raw=True``) and is read into arrays at C speed by
:func:`gdm_ros.ros.messages.path_cdr.parse_path`; :class:`PathInput` then hands the track only the poses after the
previous message's newest (plus the one before them, so the track still sees a path that went back in time).
It hands over a message whole when the track must see all of it:

- its newest pose is older than the previous message's (a clock reset, a replayed bag): the new time line;
- its re-sent history moved (a loop closure), judged on a sample of the history (spread over it, plus its newest
  poses, where local smoothing acts), which costs O(sample) of the session's time, not O(history).

Publishers that leave the pose stamps unset (all equal) give one usable pose per message: the newest, stamped
with the header (or the node's clock when the header has none); so does a one-pose path stamped 0.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from gdm_ros.errors import PathError
from gdm_ros.online.session import OnlineSession
from gdm_ros.ros.messages.path_cdr import UnsupportedEncoding, parse_path
from gdm_ros.ros.messages.poses import PoseSeries, from_path, trailing_newer

#: Poses of the re-sent history compared for a correction (spread over it, and as many of its newest).
HISTORY_PROBES = 32


def read_path(raw: bytes) -> PoseSeries:
    """All poses of a serialized nav_msgs/Path (rclpy deserializes encodings the fast reader does not know).

    Raises:
        PathError: the bytes are cut short or inconsistent.
    """
    try:
        return parse_path(raw)
    except UnsupportedEncoding as unknown:
        from nav_msgs.msg import Path
        from rclpy.serialization import deserialize_message

        try:
            return from_path(deserialize_message(raw, Path))
        except Exception as exc:  # rclpy raises whatever its C layer reports
            raise PathError(f'{unknown}, and rclpy could not read it either: {exc}') from exc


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

    def convert(self, path: PoseSeries) -> PoseSeries:
        """The poses of a whole message the track has not seen, or all of them when it must see them all."""
        stamps = path.stamps
        if len(path) > 1 and stamps[0] == stamps[-1]:
            self._session.warn('unstamped', 'path poses carry no distinct stamps; using only the last pose of each '
                                            'message, stamped with the header')
            return self._restamped(path)
        if len(path) == 1 and stamps[0] == 0:
            return self._restamped(path)
        after = self._convert_after(path)
        return path if after is None else path.tail(after)

    def _convert_after(self, path: PoseSeries) -> int | None:
        """Poses newer than this need converting (None: all of them)."""
        newest = int(path.stamps[-1]) if len(path) else None
        previous, self._last_path_stamp = self._last_path_stamp, newest
        if previous is None or newest is None or newest < previous or self._history_moved(path):
            return None
        return previous

    def _history_moved(self, path: PoseSeries) -> bool:
        """Whether the re-sent history of ``path`` (poses the track holds) moved, judged on a sample."""
        last = self._session.last_stamp
        if last is None:
            return False
        old = trailing_newer(path.stamps, last)  # the poses before the new ones
        if old == 0:
            return False
        spread = np.linspace(0, old - 1, HISTORY_PROBES).astype(int).tolist()
        picks = np.array(sorted({*spread, *range(max(0, old - HISTORY_PROBES), old)}))
        return self._session.history_moved(path.stamps[picks], path.positions[picks], path.quaternions[picks])

    def _restamped(self, series: PoseSeries) -> PoseSeries:
        """The last pose of ``series`` stamped with the header stamp (or now, when the header has none)."""
        stamp = series.header_stamp if series.header_stamp > 0 else self._now_ns()
        return PoseSeries(series.positions[-1:], series.quaternions[-1:], np.array([stamp]), series.frame_id,
                          series.header_stamp)
