"""What :class:`gdm_ros.online.session.OnlineSession` hands out: tile jobs, map updates, corrections, answers.

Plain frozen records, copied out under the session's lock, so that the worker and the node read them without it.
Pure numpy: no ROS here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdm_ros.config import GdmConfig
from gdm_ros.pipeline.results import ImaginedMap
from gdm_ros.online.tile_records import MovedTile, TileRecord
from gdm_ros.online.scheduler import TileSpan


@dataclass(frozen=True)
class TileJob:
    """Everything the worker needs to imagine one claimed span, copied out of the session.

    Attributes:
        span: the claimed span (index, arc-length interval, due time).
        positions: (M, 3) the track from a lookahead before the span to a lookahead past it.
        window_start: arc length of ``positions[0]`` [m].
        sparse: (K, 3) world sparse returns near the span, or None.
        skip_keys: cell keys already mapped (the whole map's; :func:`gdm_ros.pipeline.chunks.iter_chunks` keeps those
        near).
        config: the configuration at claim time (run-time parameter changes apply from the next tile on).
        stamp: stamp of the pose that completed the span [ns] (the tile message's stamp, whatever the timing),
            unique per tile; a tile imagined again keeps the stamp of the tile it replaces.
        revision: the track's correction count at claim time (a correction while it is imagined moves it).
        replaces: it is imagined again after a correction bent it (published as a replacement).
        driven: (N, 3) the whole track at claim time (a copy): every pass near the tile bounds the volume kept
            free (:func:`gdm_ros.pipeline.imagine.imagine`'s ``driven``); None: the window alone.
    """

    span: TileSpan
    positions: np.ndarray
    window_start: float
    sparse: np.ndarray | None
    skip_keys: np.ndarray
    config: GdmConfig
    stamp: int
    revision: int = 0
    replaces: bool = False
    driven: np.ndarray | None = None

    @property
    def seed(self) -> int:
        """Tile ``k`` is imagined with ``config.imagine.seed + k``."""
        return self.config.imagine.seed + self.span.index

    @property
    def s_range(self) -> tuple[float, float]:
        """The span in the arc length of ``positions``."""
        return self.span.start - self.window_start, self.span.end - self.window_start

    def describe(self) -> str:
        return f'tile {self.span.index} ({self.span.start:.0f}-{self.span.end:.0f} m)'

    def report(self, result: ImaginedMap, map_points: int, pack_seconds: float) -> str:
        """The log line of the finished tile (``map_points``: the whole map's size with it)."""
        span = self.span
        return (f'tile {span.index}: path {span.start:.0f}-{span.end:.0f} m, {len(result.points)} points in '
                f'{result.seconds:.2f} s (+{pack_seconds:.2f} s to pack); map {map_points} points')


@dataclass(frozen=True)
class MapUpdate:
    """The whole map to publish (voxel-downsampled above ``max_map_points``), its full size and that voxel."""

    points: np.ndarray
    confidence: np.ndarray
    total: int
    voxel: float


@dataclass(frozen=True)
class FinishStatus:
    """The answer to "the drive has ended": how far the map will reach and whether anything is left to do.

    Attributes:
        target: arc length the map reaches once everything released is published [m].
        nothing_left: everything up to ``target`` is already published (a second finish, or no track).
        poses: poses in the track.
        failed: tile attempts (or worker rounds between tiles) that raised so far.
        last_failure: the last of them in words ('' when none).
        retrying: failed tiles waiting for their next attempt.
        unfilled: stretches ``(start, end)`` [m] whose tile failed every attempt: the map has no points there.
    """

    target: float
    nothing_left: bool
    poses: int
    failed: int = 0
    last_failure: str = ''
    retrying: int = 0
    unfilled: tuple[tuple[float, float], ...] = ()

    def describe(self) -> str:
        """The answer of ``~/finish`` in words (with the failed tiles, when there were any)."""
        if self.poses == 0:
            line = 'nothing to imagine: no poses received yet'
        elif self.nothing_left:
            line = f'nothing left to imagine: the map already reaches {self.target:.0f} m, the end of the track'
        else:
            line = f'imagining the track up to {self.target:.0f} m'
        if self.failed:
            line += f'; {self.failed} tile(s) failed so far (last: {self.last_failure})'
        if self.retrying:
            line += f'; {self.retrying} failed tile(s) waiting for a retry'
        if self.unfilled:
            line += ('; the map could not fill ' + ', '.join(f'{a:.0f}-{b:.0f} m' for a, b in self.unfilled)
                     + ' (every attempt failed; a parameter change tries again)')
        return line




@dataclass(frozen=True)
class Correction:
    """What following one correction of the track did to the map (:meth:`OnlineSession.follow_correction`).

    Attributes:
        moved: the tiles moved by their rigid fit, each with its record (index, and the stamp of the tile message
            it replaces) and its points now: publish them as replacements.
        removed: the tiles the correction bent more than ``correction_bend``: they are out of the map and come
            back from :meth:`OnlineSession.next_job` first, as jobs with ``replaces`` set (same index, seed, stamp).
        dropped_points: points dropped because a corrected loop now maps their cell twice (the first tile keeps it).
        map: the whole map after the move, to republish; None after a revisit (the tile it makes way for follows
            at once, with the whole map).
        stamp: stamp for the whole-map message: the newest tile's [ns] (0 for an empty map).
        seconds: wall time of the move [s].
        revisit: what a revisit did instead of a correction (:meth:`OnlineSession.give_way`): ``(cells freed for
            the tile about to be imagined, centroids moved onto its road)``; None for a correction.
    """

    moved: list[MovedTile]
    removed: list[TileRecord]
    dropped_points: int
    map: MapUpdate | None
    stamp: int
    seconds: float
    revisit: tuple[int, int] | None = None

    def describe(self) -> str:
        """The log line."""
        if self.revisit is not None:
            freed, lifted = self.revisit
            return (f'revisit: {len(self.moved)} earlier tile(s) gave {freed} cell(s) to the road driven now and '
                    f'moved {lifted} onto its height, in {self.seconds:.2f} s')
        return (f'correction: {len(self.moved)} tile(s) moved, {len(self.removed)} to imagine again, '
                f'{self.dropped_points} point(s) of cells now mapped twice dropped, in {self.seconds:.2f} s')
