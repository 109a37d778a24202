"""Typed exceptions of gdm_ros.

Every error a user can cause (bad file, bad parameter, bad message) is one of these, with a message that says
what is wrong and, where it helps, what to do. Library code raises; only command-line entry points turn an error
into a one-line message and an exit status.
"""
from __future__ import annotations

from pathlib import Path


class GdmError(Exception):
    """Base class of every error raised on purpose by gdm_ros."""


class ConfigError(GdmError, ValueError):
    """A configuration key is unknown, has the wrong type or is out of range."""

    def __init__(self, key: str, reason: str):
        self.key = key
        self.reason = reason
        super().__init__(f'config key {key!r}: {reason}')


class DataFormatError(GdmError, ValueError):
    """An input file does not have the expected format.

    Attributes:
        path: the offending file.
        line: 1-based line number, or None when the problem is not tied to one line.
    """

    def __init__(self, path: str | Path, reason: str, line: int | None = None):
        self.path = Path(path)
        self.line = line
        self.reason = reason
        where = f'{self.path}:{line}' if line is not None else f'{self.path}'
        super().__init__(f'{where}: {reason}')


class PointCloudError(GdmError, ValueError):
    """A sensor_msgs/PointCloud2 (or the array meant for one) is malformed."""


class PathError(GdmError, ValueError):
    """A path (sequence of poses) is unusable: too short, non-finite, or inconsistent."""


class CheckpointError(GdmError):
    """A model checkpoint is missing, corrupt or does not match the configuration."""


class BagError(GdmError):
    """A rosbag2 bag cannot be written or read."""


class Cancelled(GdmError):
    """A long computation stopped because its caller asked it to (e.g. a node shutting down between sampler
    steps); nothing it would have returned was produced."""


class JournalError(BagError):
    """A map journal cannot be opened, recovered or appended to; nothing it holds was overwritten.

    Attributes:
        path: the journal folder (or the file in it that is at fault).
        reason: what is wrong, in one line.
    """

    def __init__(self, path: str | Path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f'{self.path}: {reason}')
