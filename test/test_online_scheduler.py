"""TileScheduler without ROS: due tiles, lookahead, joining, the end of the drive, latency start times."""
from __future__ import annotations

import pytest

from gdm_ros.online.scheduler import TileScheduler


def scheduler(**kw) -> TileScheduler:
    args = {'tile_length': 30.0, 'lookahead': 10.0, 'max_tiles_per_run': 4, 'spacing': 1.0, **kw}
    return TileScheduler(**args)


def test_a_tile_is_due_once_the_track_reaches_lookahead_past_its_end():
    s = scheduler()
    assert s.due_span(39.9) is None and s.claim(39.9, now=0.0) is None
    assert s.due_span(40.0) == (0.0, 30.0)
    span = s.claim(40.0, now=5.0)
    assert span is not None and (span.index, span.start, span.end) == (0, 0.0, 30.0)
    assert s.claimed_end == 30.0 and s.published_end == 0.0
    assert s.claim(69.9, now=6.0) is None  # the next one needs 30 + 30 + 10 m
    second = s.claim(70.0, now=7.0)
    assert second is not None and (second.index, second.start, second.end) == (1, 30.0, 60.0)


def test_due_tiles_are_joined_up_to_max_tiles_per_run():
    s = scheduler(max_tiles_per_run=3)
    span = s.claim(10 * 30.0 + 10.0, now=0.0)  # ten tiles due at once: a worker that fell far behind
    assert span is not None and (span.start, span.end) == (0.0, 90.0)
    rest = [s.claim(310.0, now=0.0) for _ in range(4)]
    assert [(r.start, r.end) for r in rest if r] == [(90.0, 180.0), (180.0, 270.0), (270.0, 300.0)]
    assert rest[-1] is None
    assert [r.index for r in rest if r] == [1, 2, 3]


def test_finish_releases_the_rest_without_lookahead_and_says_when_nothing_is_left():
    s = scheduler()
    first = s.claim(75.0, now=0.0)  # two tiles due: joined
    assert first is not None and first.end == 60.0 and s.claim(75.0, now=0.0) is None  # 15 m wait for lookahead
    s.published(first)
    assert s.nothing_left()  # nothing claimed is unpublished, and the drive has not ended
    assert s.finish(75.4) == 75.0  # rounded down to the spacing
    assert not s.nothing_left()
    last = s.claim(75.4, now=1.0)
    assert last is not None and (last.start, last.end) == (60.0, 75.0)
    assert not s.nothing_left()  # claimed, not yet on the wire
    s.published(last)
    assert s.nothing_left()
    assert s.finish(75.4) == 75.0 and s.nothing_left()  # a second finish: nothing left to imagine
    assert s.claim(75.4, now=2.0) is None


def test_finish_on_a_long_rest_still_joins_at_most_max_tiles():
    s = scheduler(max_tiles_per_run=2)
    s.finish(100.0)
    spans = [s.claim(100.0, now=0.0) for _ in range(3)]
    # 90 m are due by lookahead (two joined, then one), the last 10 m only because the drive ended
    assert [(p.start, p.end) for p in spans if p] == [(0.0, 60.0), (60.0, 90.0), (90.0, 100.0)]
    assert s.claim(100.0, now=0.0) is None


def test_a_rest_shorter_than_one_spacing_is_not_waited_for():
    s = scheduler(tile_length=2.5, lookahead=0.0, spacing=1.0)
    span = s.claim(7.9, now=0.0)  # three tiles of 2.5 m: 0-7.5
    assert span is not None and span.end == 7.5
    s.published(span)
    assert s.finish(7.9) == 7.5  # floor(7.9) = 7 < 7.5 + spacing: nothing more to claim
    assert s.nothing_left() and s.claim(7.9, now=0.0) is None


def test_due_since_is_when_the_first_tile_became_due():
    s = scheduler()
    s.track_grew(20.0, now=1.0)  # nothing due yet
    s.track_grew(41.0, now=2.0)  # tile 0 due from here
    s.track_grew(45.0, now=3.0)  # still the same due tile: the time is not moved
    span = s.claim(45.0, now=4.0)
    assert span is not None and span.due_since == 2.0
    late = s.claim(75.0, now=9.0)  # due without a track_grew call (e.g. after finish): the claim time
    assert late is not None and late.due_since == 9.0


def test_a_skipped_span_counts_as_published():
    s = scheduler()
    span = s.claim(40.0, now=0.0)
    assert span is not None and not s.nothing_left()
    s.published(span)
    assert s.published_end == 30.0 and s.nothing_left()


@pytest.mark.parametrize('kw', [{'tile_length': 0.0}, {'spacing': 0.0}, {'lookahead': -1.0},
                                {'max_tiles_per_run': 0}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        scheduler(**kw)
