"""Which stretch of the track the node imagines next: tiles, lookahead, joining, and the end of the drive.

Arc length along the track is cut into tiles of ``tile_length`` metres. A tile is *due* once the track reaches
``lookahead`` metres past its end (so sparse returns seen a little ahead still shape it). The worker *claims* the
due tiles from the *claimed end* on; a worker that fell behind finds several due tiles and claims them as one span
of up to ``max_tiles_per_run`` tiles, so nothing queues without bound. A claimed span is *published* when its
points are on the wire, or skipped after an error; either way the *published end* moves past it.

A track in several segments (a relocalisation, a clock reset: :mod:`gdm_ros.online.track`) reports each break
(:meth:`TileScheduler.new_segment`): the rest of the old segment is released without lookahead, like a finish, and
claims then go on from the new segment's start, so no span reaches across a break. Tiles a correction bent too much
are handed back (:meth:`TileScheduler.redo`) and claimed again, before any new tile, with their own index. A span
whose generation failed is handed back too (:meth:`TileScheduler.retry`), to be claimed again once its retry time
has come, before any new tile: a failure costs time, not a stretch of the map.

*Finish* means "the drive has ended": the rest of the track is released without waiting for lookahead. After a
finish request :meth:`TileScheduler.nothing_left` says whether everything up to the end is published.

The scheduler only does arithmetic on arc lengths: no track, no thread, no clock of its own (callers pass the
time), so its rules can be tested in isolation. It is not thread-safe; :class:`gdm_ros.online.session.OnlineSession`
serialises the calls.
"""
from __future__ import annotations

import math
import collections
from dataclasses import dataclass, replace

_EPS = 1e-6


@dataclass(frozen=True)
class TileSpan:
    """A claimed stretch of track: one tile, or several due tiles joined.

    Attributes:
        index: running number of the claim (tile ``k`` is imagined with ``seed + k``).
        start: arc length where it starts [m].
        end: arc length where it ends [m].
        due_since: the caller's clock when the first of its tiles became due (the start of its latency) [s].
    """

    index: int
    start: float
    end: float
    due_since: float


class TileScheduler:
    """Tile bookkeeping along the arc length of a growing track.

    Args:
        tile_length: path length per tile [m].
        lookahead: track needed past a tile's end before it is due [m].
        max_tiles_per_run: most tiles joined into one claim.
        spacing: centroid spacing [m]; the end of the drive is rounded down to it, and a rest shorter than it is
            not worth a tile.

    Raises:
        ValueError: a length is not positive or ``max_tiles_per_run < 1``.
    """

    def __init__(self, tile_length: float, lookahead: float, max_tiles_per_run: int, spacing: float):
        if not (tile_length > 0 and spacing > 0 and lookahead >= 0 and max_tiles_per_run >= 1):
            raise ValueError(f'need tile_length > 0, lookahead >= 0, max_tiles_per_run >= 1, spacing > 0; got '
                             f'{tile_length}, {lookahead}, {max_tiles_per_run}, {spacing}')
        self.tile_length = float(tile_length)
        self.lookahead = float(lookahead)
        self.max_tiles_per_run = int(max_tiles_per_run)
        self.spacing = float(spacing)
        self._claimed_end = 0.0
        self._published_end = 0.0
        self._drive_end = 0.0  # set by finish(): imagine up to here without lookahead
        self._next_index = 0
        self._due_since: float | None = None
        self._breaks: collections.deque[tuple[float, float]] = collections.deque()  # (old end, new start)
        self._redo: collections.deque[TileSpan] = collections.deque()
        self._retry: list[tuple[float, TileSpan]] = []  # (not before, span) of failed spans
        self._outstanding = 0  # claimed, not yet published

    def new_segment(self, old_end: float, new_start: float) -> None:
        """The track broke at ``old_end`` and goes on at ``new_start`` (arc lengths [m])."""
        end = math.floor(old_end / self.spacing) * self.spacing
        self._breaks.append((end, max(float(new_start), end)))

    def redo(self, spans: list[TileSpan]) -> None:
        """Imagine these (already published) spans again, before any new tile."""
        self._redo.extend(spans)

    def retry(self, span: TileSpan, not_before: float) -> None:
        """``span`` (claimed) failed: claim it again, with its index, once the caller's clock reaches ``not_before``."""
        self._outstanding = max(0, self._outstanding - 1)
        self._retry.append((float(not_before), span))

    @property
    def retrying(self) -> int:
        """Failed spans waiting for their retry."""
        return len(self._retry)

    def _advance(self) -> None:
        """Step over each break whose old segment has no rest worth a tile left."""
        while self._breaks and self._breaks[0][0] - self._claimed_end < self.spacing:
            self._claimed_end = max(self._claimed_end, self._breaks.popleft()[1])
            if not self._outstanding:
                self._published_end = max(self._published_end, self._claimed_end)

    @property
    def claimed_end(self) -> float:
        """End of the last span handed to the worker [m]."""
        return self._claimed_end

    @property
    def published_end(self) -> float:
        """End of the last span on the wire (or skipped after an error) [m]."""
        return self._published_end

    @property
    def next_index(self) -> int:
        """Index the next claim gets."""
        return self._next_index

    def due_span(self, track_length: float) -> tuple[float, float] | None:
        """The span the worker would claim now, or None when nothing is due (a redo is claimed first)."""
        self._advance()
        if self._breaks:  # the old segment is over: its rest needs no lookahead
            limit = min(self._breaks[0][0], self._claimed_end + self.max_tiles_per_run * self.tile_length)
            return self._claimed_end, limit
        ready = track_length - self.lookahead - self._claimed_end
        count = min(int(ready // self.tile_length), self.max_tiles_per_run)
        if count >= 1:
            return self._claimed_end, self._claimed_end + count * self.tile_length
        if self._drive_end - self._claimed_end >= self.spacing:
            rest = min(self._drive_end, self._claimed_end + self.max_tiles_per_run * self.tile_length)
            return self._claimed_end, rest
        return None

    def track_grew(self, track_length: float, now: float) -> None:
        """Note new track: remember when a tile first became due, for its latency."""
        if self._due_since is None and self.due_span(track_length) is not None:
            self._due_since = now

    def claim(self, track_length: float, now: float) -> TileSpan | None:
        """Hand the due span to the worker (None when nothing is due)."""
        if self._redo:
            self._outstanding += 1
            return replace(self._redo.popleft(), due_since=now)
        ready = [i for i, (when, _) in enumerate(self._retry) if when <= now]
        if ready:
            self._outstanding += 1
            return self._retry.pop(ready[0])[1]  # its latency counts from when it first became due
        span = self.due_span(track_length)
        if span is None:
            return None
        claimed = TileSpan(self._next_index, span[0], span[1],
                           self._due_since if self._due_since is not None else now)
        self._claimed_end = span[1]
        self._next_index += 1
        self._due_since = None
        self._outstanding += 1
        return claimed

    def resume(self, next_index: int, completed_at: float | None = None) -> None:
        """Go on after a restart from a map journal: number claims from ``next_index`` on and, when the track holds
        the pose that completed the last restored tile (at arc length ``completed_at``, a lookahead past its end),
        claim from that tile's end instead of from the start of the track."""
        self._next_index = max(self._next_index, int(next_index))
        if completed_at is not None:
            end = max(0.0, math.floor((completed_at - self.lookahead + _EPS) / self.tile_length) * self.tile_length)
            self._claimed_end = self._published_end = max(self._claimed_end, end)

    def published(self, span: TileSpan) -> None:
        """``span`` is on the wire, or was skipped after an error: nobody waits for it any more."""
        self._outstanding = max(0, self._outstanding - 1)
        self._published_end = max(self._published_end, self._claimed_end if not self._outstanding else span.end)

    def finish(self, track_length: float) -> float:
        """The drive has ended: release the rest of the track without lookahead.

        Returns:
            The arc length [m] the map will reach once every span is published.
        """
        self._drive_end = max(self._drive_end, math.floor(track_length / self.spacing) * self.spacing)
        return self.target_end()

    def target_end(self) -> float:
        """Where the map will end once the claimed and released spans are published [m]."""
        if self._drive_end - self._claimed_end >= self.spacing:
            return self._drive_end
        return self._claimed_end  # a rest shorter than one spacing is never claimed

    def nothing_left(self) -> bool:
        """True when every claimed and released span is published (nothing more to imagine until the track grows)."""
        self._advance()
        return (not (self._redo or self._retry or self._outstanding or self._breaks)
                and self._published_end >= self.target_end() - _EPS)
