"""What a soak run measured, from the driver's record: rows per distance, totals, corrections, lost and doubled.

Definitions (stated in RESULTS.md too):

- tile latency: from the first path message that held the pose a tile is stamped with (the pose that completed
  it) to the tile's arrival at the driver. Tiles completed while the node was dead or restarting ("catch-up") wait
  for the restart by construction; they are counted apart and left out of p50/p95.
- tiles lost: tiles the node's log says it put on the wire (``... on the wire ...`` lines that are not
  replacements) that never arrived on ``imagined_map/tile``; and, beside it, stretches of the final estimate
  of the route that no received tile covers (no map point in the 2 m cell of a pose). The seam check is finer: the
  lane (each pose of the final estimate and 1.5 m either side of it) against the received map, in x-y; a lane
  point with no map point within 1 m is a hole (a seam that tiles moved apart opens one), and the widest distance
  is reported (the points of a tile lie around centroids a metre apart: ~0.5-0.7 m where the map is whole).
- cells mapped twice: exactly, from the node's journal (``/imagined_map/tile_cells``: one stage-1 centroid per
  1 m cell a tile covers, last version of each tile): a cell key in two current tiles. From the wire alone a
  tile's cells are not known (its points spill up to ~1 m past its cells at every seam), so the wire figure is an
  estimate: 1 m cells in which two current tiles have a point within the cell's inner 0.4 m x 0.4 m square
  (on a clean 400 m drive, 0-1 per seam).
- correction time: from the corrected path's publication to the arrival of the last replaced tile the node's
  ``correction:`` log line announced (moved + to imagine again), and to the first ``imagined_map`` after it; a
  closure's window ends at the next closure or at a kill -9 (the restarted node's own follow is not the closure's).
  Where fewer replacements arrive than were announced, there is no such time: the table gives the arrival of the
  last one that came and the time of the node's log line (written once it has published the moved tiles). Where
  that time went: each message also carries its DDS source timestamp (the node's publish call) and the time the
  driver's middleware received it, both on the system clock and turned into the driver's monotonic seconds.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gdm_ros.voxels import cell_keys
from harness import stats  # benchmarks/harness.py (bench_soak.py puts benchmarks/ on sys.path)

_CORRECTION = re.compile(r'correction: (\d+) tile\(s\) moved, (\d+) to imagine again, (\d+) point')
_PUBLISHED = re.compile(r'tile \d+: path .*on the wire')
_TILE = re.compile(r'tile \d+: path ([0-9]+)-([0-9]+) m, .* in ([0-9.]+) s .*on the wire ([0-9.]+) s')
_STOP = re.compile(r'stopped: track of (\d+) poses over ([0-9.]+) m, map of (\d+) points, (\d+) tile\(s\) failed')


@dataclass(frozen=True)
class Tile:
    """A tile message as it arrived: time of the driver's callback [monotonic s], header stamp [ns], (P, 3) float32
    points; when the node published it and when the driver's middleware had it [monotonic s] (NaN: not known)."""

    arrival: float
    stamp: int
    points: np.ndarray
    published: float = float('nan')
    delivered: float = float('nan')


@dataclass(frozen=True)
class Closure:
    """A loop closure the driver published: when (just before the publish call), at which pose, how far it moved
    the estimate at most [m]."""

    sent: float
    index: int
    moved_m: float


@dataclass
class Record:
    """Everything the driver kept (see bench_soak.main)."""

    args: dict[str, Any]
    step: float
    stamps: np.ndarray
    truth: np.ndarray
    estimate: np.ndarray
    jumps: list[int]
    first_sent: np.ndarray
    late: float
    closures: list[Closure]
    events: list[tuple[float, int, str]]
    sent: dict[str, int]
    tiles: list[Tile]
    replaced: list[Tile]
    maps: list[tuple[float, int]]
    log: list[tuple[float, int, str]]
    rss: list[tuple[float, int, int, float, float]]
    journal: Path | None


def analyse(rec: Record) -> dict[str, Any]:
    """The result record (JSON-ready) of a run."""
    period = int(rec.stamps[1] - rec.stamps[0])
    index = {int(s): k for k, s in enumerate(rec.stamps)}
    kill = next((t for t, _, what in rec.events if what == 'kill -9'), None)
    back = next((t for t, _, what in rec.events if what == 'full history republished'), None)
    tiles = []
    for tile in rec.tiles:
        k = index.get(tile.stamp, int(round((tile.stamp - int(rec.stamps[0])) / period)))
        k = min(max(k, 0), len(rec.stamps) - 1)
        sent = rec.first_sent[k]
        catch_up = kill is not None and sent < (back or np.inf) and tile.arrival > kill
        tiles.append({'index': k, 'km': k * rec.step / 1000, 'latency': tile.arrival - sent if sent else None,
                      'catch_up': bool(catch_up), 'points': len(tile.points)})
    latency = np.array([t['latency'] for t in tiles if t['latency'] is not None and not t['catch_up']])
    result: dict[str, Any] = {
        'args': {k: (str(v) if isinstance(v, Path) else v) for k, v in rec.args.items()},
        'poses': len(rec.stamps), 'sent': rec.sent, 'driver_late_s': rec.late,
        'jumps_km': [j * rec.step / 1000 for j in rec.jumps],
        'events': [{'km': i * rec.step / 1000, 'what': what} for _, i, what in rec.events],
        'tiles_received': len(rec.tiles), 'replacements_received': len(rec.replaced),
        'latency_s': stats(latency),
        'catch_up': {'tiles': sum(t['catch_up'] for t in tiles),
                     'max_latency_s': max((t['latency'] for t in tiles if t['catch_up'] and t['latency']),
                                          default=None)},
        'corrections': corrections(rec),
        'lost': lost(rec),
        'doubled': doubled(rec),
        'rows': rows(rec, tiles),
        'rss': [{'km': i * rec.step / 1000, 'run': run, 'rss_mib': r, 'hwm_mib': h} for _, i, run, r, h in rec.rss],
        'tiles': tiles,
        'node': node_lines(rec.log),
    }
    return result


def current_tiles(rec: Record) -> dict[int, np.ndarray]:
    """The map as a consumer keyed by stamp holds it: each tile's newest version (new, then replacements)."""
    current: dict[int, np.ndarray] = {}
    for tile in sorted(rec.tiles + rec.replaced, key=lambda t: t.arrival):
        current[tile.stamp] = tile.points
    return current


def corrections(rec: Record) -> list[dict[str, Any]]:
    """Per loop closure: what the node announced, and when its replaced tiles and map were here."""
    out = []
    for k, closure in enumerate(rec.closures):
        # a closure's window ends at the next closure or at a kill -9: what the restarted node follows then (its
        # restored tiles onto the history republished to it) is the restart's doing, not this closure's
        ends = [rec.closures[k + 1].sent] if k + 1 < len(rec.closures) else []
        ends += [t for t, _, what in rec.events if what == 'kill -9' and t > closure.sent]
        until = min(ends, default=np.inf)
        lines = [(t, line) for t, _, line in rec.log if closure.sent <= t < until]
        announced = [m for m in (_CORRECTION.search(line) for _, line in lines) if m]
        rejected = [line for _, line in lines if 'correction' in line and 'reject' in line]
        expected = sum(int(m.group(1)) + int(m.group(2)) for m in announced)
        here = sorted((t for t in rec.replaced if closure.sent <= t.arrival < until), key=lambda t: t.arrival)
        arrivals = [t.arrival for t in here]
        entry: dict[str, Any] = {'km': closure.index * rec.step / 1000, 'moved_m': closure.moved_m,
                                 'announced': len(announced), 'tiles_to_replace': expected,
                                 'moved': sum(int(m.group(1)) for m in announced),
                                 'again': sum(int(m.group(2)) for m in announced),
                                 'replacements_received': len(arrivals), 'rejected': rejected[:2],
                                 'tiles_s': None, 'map_s': None,
                                 'dropped_points': sum(int(m.group(3)) for m in announced)}
        entry['node_down'] = any(what == 'kill -9' and t <= closure.sent for t, _, what in rec.events) and not any(
            what == 'full history republished' and t <= closure.sent for t, _, what in rec.events)
        # the node logs the correction line once it has put the moved tiles on the wire (stamped here to 0.25 s)
        line_at = [t for t, line in lines if _CORRECTION.search(line)]
        entry['node_line_s'] = line_at[0] - closure.sent if line_at else None
        entry['last_replacement_s'] = arrivals[-1] - closure.sent if arrivals else None
        if announced and len(arrivals) >= expected:
            done = arrivals[expected - 1] if expected else closure.sent
            entry['tiles_s'] = done - closure.sent
            # the same last tile: when the node's executor published it, when this process's middleware had it
            last = here[expected - 1] if expected else None
            entry['published_s'] = last.published - closure.sent if last is not None else None
            entry['delivered_s'] = last.delivered - closure.sent if last is not None else None
            after = [t for t, _ in rec.maps if t >= done - 0.01 and t < until]
            entry['map_s'] = after[0] - closure.sent if after else None
        out.append(entry)
    return out


def lost(rec: Record) -> dict[str, Any]:
    """Published vs received tiles, and the stretches of the route no received tile covers."""
    published = sum(1 for _, _, line in rec.log if _PUBLISHED.search(line) and 'replaces a tile' not in line)
    received = len({t.stamp for t in rec.tiles})
    points = np.concatenate([p for p in current_tiles(rec).values()] or [np.zeros((0, 3), np.float32)])
    mapped = np.unique(cell_keys(points.astype(np.float64), 2.0))
    covered = np.isin(cell_keys(rec.estimate, 2.0), mapped)
    covered[-2:] = True  # the track ends at the last pose: the last tile ends there, its cells may stop short
    gaps = []
    edges = np.flatnonzero(np.diff(np.concatenate([[1], covered.astype(np.int8), [1]])))
    for a, b in zip(edges[0::2], edges[1::2]):
        near = [f'{what} at {i * rec.step / 1000:.2f} km' for _, i, what in rec.events
                if abs(i - a) * rec.step < 400] + [f'jump at {j * rec.step / 1000:.2f} km' for j in rec.jumps
                                                    if abs(j - a) * rec.step < 400]
        gaps.append({'from_km': a * rec.step / 1000, 'length_m': (b - a) * rec.step, 'near': near})
    return {'published': published, 'received': received, 'not_received': published - received,
            'uncovered_m': float((~covered).sum() * rec.step), 'gaps': gaps, 'lane': lane_holes(rec, points)}


def lane_holes(rec: Record, points: np.ndarray, half_lane: float = 1.5, hole: float = 1.0) -> dict[str, Any]:
    """The seam check (see the module docstring): the widest distance from the lane to the map, and the stretches
    of the route where a lane point has no map point within ``hole`` metres."""
    from scipy.spatial import cKDTree

    from gdm_ros.online.corrections import lane_points  # the lane as the node's own lane test lays it

    path = rec.estimate[:, :2]
    if len(path) < 2 or not len(points):
        return {'widest_m': None, 'holes': []}
    tree = cKDTree(points[:, :2].astype(np.float64))
    far = np.zeros(len(path))
    for offset in (half_lane, 0.5 * half_lane):  # each pose, and this far either side of it
        lane = lane_points(rec.estimate, offset)
        far = np.maximum(far, tree.query(lane, distance_upper_bound=10.0)[0].reshape(3, -1).max(axis=0))
    far[-2:] = 0.0  # the last poses: the last tile ends there (as for the route above)
    # a relocalisation jump: no lane between its two poses, and a segment's map starts (ends) at its first (last)
    # pose, like the track's last poses
    jump = np.flatnonzero(np.linalg.norm(np.diff(path, axis=0), axis=1) > 5.0 * rec.step)
    ends = (jump[:, None] + np.arange(-2, 4)[None, :]).ravel()
    far[ends[(ends >= 0) & (ends < len(far))]] = 0.0
    bare = far > hole
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bare.astype(np.int8), [0]])))
    holes = [{'from_km': a * rec.step / 1000, 'length_m': (b - a) * rec.step,
              'widest_m': float(min(far[a:b].max(), 10.0))} for a, b in zip(edges[0::2], edges[1::2])]
    return {'widest_m': float(min(far.max(), 10.0)), 'holes': holes}


def doubled(rec: Record) -> dict[str, Any]:
    """Cells mapped twice: exact from the journal when there is one, and the wire estimate."""
    inner = []
    for points in current_tiles(rec).values():
        xy = points[:, :2].astype(np.float64)
        centre = np.all(np.abs(xy - np.floor(xy) - 0.5) < 0.2, axis=1)
        inner.append(np.unique(cell_keys(xy[centre])))
    keys = np.concatenate(inner) if inner else np.zeros(0, np.int64)
    _, counts = np.unique(keys, return_counts=True)
    result: dict[str, Any] = {'wire_estimate': int((counts > 1).sum()), 'wire_cells': int(len(counts)),
                              'journal': None}
    if rec.journal is not None:
        result['journal'] = journal_doubles(rec.journal)
    return result


def journal_doubles(folder: Path) -> dict[str, Any]:
    """Cells in two current tiles of the journal (the node's own record of which cells each tile holds)."""
    try:
        from gdm_ros.online.journal.map_journal import MapJournal, current_tiles as journal_tiles
    except ImportError as exc:
        return {'error': f'no map journal in this checkout: {exc}'}
    try:
        journal = MapJournal.open(folder)
        tiles = journal_tiles(journal.recovered)
        journal.close()
    except Exception as exc:  # a benchmark reports what it could not read instead of losing the whole run
        return {'error': f'{type(exc).__name__}: {exc}'}
    # Two tiles holding one cell is a cell mapped twice. One tile holding two centroids in a cell is not: a tile
    # moved by a rotation puts some of its path-aligned centroids two to a world cell (its points are not doubled).
    per_tile = [np.unique(t.keys) for t in tiles]
    keys = np.concatenate(per_tile) if tiles else np.zeros(0, np.int64)
    _, counts = np.unique(keys, return_counts=True)
    return {'tiles': len(tiles), 'cells': int(len(counts)), 'doubled': int((counts > 1).sum()),
            'two_centroids_in_a_cell': int(sum(len(t.keys) - len(u) for t, u in zip(tiles, per_tile))),
            'stamps': sorted(t.stamp_ns for t in tiles)}


def rows(rec: Record, tiles: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per ``row_every`` metres of the drive."""
    every = float(rec.args['row_every'])
    length = len(rec.stamps) * rec.step
    out = []
    for r in range(int(np.ceil(length / every))):
        lo, hi = r * every, min((r + 1) * every, length)
        samples = [(rss, hwm) for _, i, _, rss, hwm in rec.rss if lo <= i * rec.step < hi]
        in_row = [t for t in tiles if lo <= t['km'] * 1000 < hi]
        latency = np.array([t['latency'] for t in in_row if t['latency'] is not None and not t['catch_up']])
        fixes = [c for c in corrections(rec) if lo <= c['km'] * 1000 < hi]
        times = [c['tiles_s'] for c in fixes if c['tiles_s'] is not None]
        out.append({'from_km': lo / 1000, 'to_km': hi / 1000,
                    'rss_mib': samples[-1][0] if samples else None,
                    'hwm_mib': max(h for _, h in samples) if samples else None,
                    'tiles': len(in_row), 'catch_up': sum(t['catch_up'] for t in in_row),
                    'latency_s': stats(latency), 'corrections': len(fixes),
                    'corrections_followed': len(times), 'correction_max_s': max(times, default=None)})
    return out


def node_lines(log: list[tuple[float, int, str]]) -> dict[str, Any]:
    """The node's own account: stop line, warnings (by kind) and errors."""
    warnings = [line for _, _, line in log if '[WARN]' in line]
    kinds: dict[str, int] = {}
    for line in warnings:
        text = line.split(']: ', 1)[-1]
        key = re.sub(r'[-0-9.]+', '#', text)[:70]
        kinds[key] = kinds.get(key, 0) + 1
    stop = next((m for m in (_STOP.search(line) for _, _, line in log) if m), None)
    tiles = [m for m in (_TILE.search(line) for _, _, line in log) if m]
    return {'generation_s': stats(np.array([float(m.group(3)) for m in tiles])),
            'due_to_wire_s': stats(np.array([float(m.group(4)) for m in tiles])),
            'metres_per_tile_message': stats(np.array([float(m.group(2)) - float(m.group(1)) for m in tiles])),
            'warnings': len(warnings), 'warning_kinds': kinds,
            'errors': [line for _, _, line in log if '[ERROR]' in line or 'Traceback' in line][:10],
            'stop_line': stop.group(0) if stop else None,
            'relocalised': [line for _, _, line in log if 'relocalis' in line][:5],
            'journal': [line for _, _, line in log if 'map journal' in line][:6]}
