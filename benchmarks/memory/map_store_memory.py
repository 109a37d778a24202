"""Memory of the online map against distance: real tiles, replicated along a long straight road (no ROS).

A 100 km drive with the model takes hours; the map's memory depends only on what the tiles hold. So this imagines
``--sample`` metres of a straight road once, with the shipped checkpoint (Mode 1) through an OnlineSession, as the
node does, keeps each tile as the session handed it to the store (points, confidence, cell keys, record), and then
adds those tiles to a fresh MapStore again and again, each copy moved ``--sample`` metres further along the road
(stations, centroids and arc lengths with it, cell keys recomputed), up to ``--km`` kilometres. Every kilometre it
records the process's VmRSS and the store's bytes. At the end it applies one loop-closure-like correction to the
whole map (a 0.5 degree turn about the start and a 2 m shift: every tile moves, through ``MapStore.follow``), then
writes the map as a PLY the way ``OnlineSession.save_map`` does on that checkout, and records how far each raised
the peak RSS above the RSS just before it (VmHWM, reset through ``/proc/self/clear_refs``): a transient whole-map
copy shows up there.

It prints each run's summary (one JSON line). Run it on this checkout and on another in one go (``PYTHONPATH``
picks the package; ``--out FILE`` collects the runs, with every row, under their ``--label``)::

    git archive main | tar -x -C /tmp/mem_base    # a copy of main, without touching its worktree
    .venv/bin/python benchmarks/memory/map_store_memory.py --km 30 --label branch --out /tmp/memory.json
    PYTHONPATH=/tmp/mem_base .venv/bin/python benchmarks/memory/map_store_memory.py --km 30 --label main \\
        --out /tmp/memory.json
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

import gdm_ros
from gdm_ros.config import GdmConfig
from gdm_ros.voxels import cell_keys
from gdm_ros.online.map_store import MapStore
from gdm_ros.online.tile_records import TileRecord
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.startup import load_model

T0 = 1_700_000_000 * 1_000_000_000
DT = 50_000_000  # 20 m/s at a pose a metre


def status_kib(field: str) -> int:
    """A ``VmRSS``/``VmHWM`` line of /proc/self/status [KiB]."""
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith(field + ':'):
            return int(line.split()[1])
    raise RuntimeError(f'{field} not in /proc/self/status')


def reset_peak() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False where the kernel does not allow it."""
    try:
        Path('/proc/self/clear_refs').write_text('5')
        return True
    except OSError:
        return False


def store_bytes(store: MapStore) -> int:
    """The store's array bytes: its ``nbytes`` where it has one, else the arrays of main's float64 layout."""
    if hasattr(store, 'nbytes'):
        return int(store.nbytes)
    total = store._keys.nbytes + store._coarse_keys.nbytes  # type: ignore[attr-defined]  # main's layout
    for grow in (store._points, store._confidence, store._coarse_points,  # type: ignore[attr-defined]
                 store._coarse_confidence):  # type: ignore[attr-defined]
        total += grow._data.nbytes  # with its doubling slack: that memory is held
    for record, _, _, keys in store._layout:  # type: ignore[attr-defined]
        total += keys.nbytes
        if record is not None:
            total += record.station_s.nbytes + record.stations.nbytes + record.centroids.nbytes + record.group.nbytes
    return total


Tile = tuple[np.ndarray, np.ndarray, np.ndarray, TileRecord]


def sample_tiles(length: float) -> tuple[list[Tile], GdmConfig, float]:
    """Imagine ``length`` metres of a straight road with the shipped checkpoint; the tiles and the time it took."""
    base = GdmConfig()
    model, trained, _ = load_model(base.node)
    config = (trained or base).replace(node=dataclasses.replace(base.node, map_frame='map'))
    session = OnlineSession(config)
    n = int(length) + 1 + int(config.node.lookahead) + 1
    positions = np.stack([np.arange(n, dtype=np.float64), np.zeros(n), np.zeros(n)], axis=1)
    stamps = T0 + DT * np.arange(n, dtype=np.int64)
    tiles: list[Tile] = []
    t0 = time.perf_counter()
    for end in range(10, n + 10, 10):  # 10 poses a message and every due tile imagined at once: 30 m tiles
        session.add_poses(stamps[:end], positions[:end], None, 'map', 'path')
        tiles += _imagine_due(session, model, length)
    return tiles, config, time.perf_counter() - t0


def _imagine_due(session: OnlineSession, model: Any, length: float) -> list[Tile]:
    tiles: list[Tile] = []
    while (job := session.next_job()) is not None:
        result = session.run(job, model)
        session.published(job.span)
        if job.span.end > length:
            continue
        record = TileRecord(job.span.index, job.stamp, job.span.start, job.span.end,
                            job.window_start + np.asarray(result.stations, dtype=np.float64),
                            np.asarray(result.path, dtype=np.float64), np.asarray(result.centroids),
                            np.asarray(result.group, dtype=np.int32))
        tiles.append((np.asarray(result.points), np.asarray(result.confidence), np.asarray(result.keys), record))
    return tiles


def shifted(tile: Tile, dx: float, cell: float, index: int) -> Tile:
    """The tile moved ``dx`` metres along the road (x)."""
    points, confidence, _, r = tile
    move = np.array([dx, 0.0, 0.0])
    centroids = r.centroids + move
    record = dataclasses.replace(r, index=index, stamp=r.stamp + index, start=r.start + dx, end=r.end + dx,
                                 station_s=r.station_s + dx, stations=r.stations + move, centroids=centroids)
    return points + move, confidence, cell_keys(centroids, cell), record


def peak_above(action: Callable[[], Any]) -> tuple[float, float]:
    """(seconds, MiB the peak RSS rose above the RSS just before) of ``action()``."""
    reset_peak()
    before = status_kib('VmRSS')
    t0 = time.perf_counter()
    action()
    return time.perf_counter() - t0, (status_kib('VmHWM') - before) / 1024.0


def save(store: MapStore, folder: str) -> None:
    """Write the map as the checkout's ``OnlineSession.save_map`` does: streamed where the store has chunks."""
    from gdm_ros.io import ply

    path = Path(folder) / 'map.ply'
    if hasattr(store, 'chunks'):
        with ply.PlyStreamWriter(path, ('confidence',)) as out:
            for points, confidence in store.chunks():
                out.append(points, {'confidence': confidence})
    else:
        points, confidence = store.full()
        ply.write_ply(path, points, {'confidence': confidence})


def closure(store: MapStore, length: float, last: float, bend: float) -> dict[str, Any]:
    """Time a loop closure of the last ``last`` metres (the estimate there 2 m aside, a 100 m ramp in), followed
    through a real :class:`~gdm_ros.online.track.PathTrack` of the whole road (one pose a metre), as the node does."""
    from gdm_ros.online.track import PathTrack

    n = int(length) + 1
    positions = np.stack([np.arange(n, dtype=np.float64), np.zeros(n), np.zeros(n)], axis=1)
    stamps = 1_700_000_000 * 10 ** 9 + 50_000_000 * np.arange(n, dtype=np.int64)
    track = PathTrack()
    track.add(stamps, positions)
    moved = positions.copy()
    moved[:, 1] += 2.0 * np.clip((positions[:, 0] - (length - last)) / 100.0, 0.0, 1.0)
    update = track.add(stamps, moved)
    t0 = time.perf_counter()
    done = store.follow(track.positions_at_s, bend)
    return {'last_km': last / 1000.0, 'poses_corrected': update.corrected, 'moved': len(done.moved),
            'removed': len(done.removed), 'seconds': round(time.perf_counter() - t0, 2)}


def run(km: float, sample: float, closure_km: float = 0.0) -> dict[str, Any]:
    tiles, config, imagine_s = sample_tiles(sample)
    node = config.node
    store = MapStore(node.max_map_points, node.publish_voxel, config.corridor.spacing)
    rows: list[dict[str, Any]] = []
    rss0, t0, index, copy = status_kib('VmRSS'), time.perf_counter(), 0, 0
    while (copy + 1) * sample <= km * 1000.0 + 1e-9:
        for tile in tiles:
            store.add_tile(*shifted(tile, copy * sample, config.corridor.spacing, index))
            index += 1
        copy += 1
        if int((copy * sample) // 1000) > len(rows) or (copy + 1) * sample > km * 1000.0 + 1e-9:  # and the last
            store.view()  # what the node publishes after each tile: at most max_points
            rows.append({'km': round(copy * sample / 1000.0, 2), 'points': len(store),
                         'store_mib': round(store_bytes(store) / 2 ** 20, 1),
                         'rss_mib': round(status_kib('VmRSS') / 1024.0, 1),
                         'seconds': round(time.perf_counter() - t0, 1)})
            print(json.dumps(rows[-1]), flush=True)
    # a loop closure of the last stretch first (what a SLAM system sends): its cost is the whole map's overhead
    last_stretch = closure(store, copy * sample, closure_km * 1000.0, node.correction_bend) if closure_km else None
    angle, shift = np.deg2rad(0.5), np.array([2.0, -1.0, 0.0])
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def corrected(arc: np.ndarray) -> np.ndarray:
        return np.stack([arc, np.zeros_like(arc), np.zeros_like(arc)], axis=1) @ rotation.T + shift

    followed: dict[str, int] = {}

    def follow() -> None:
        done = store.follow(corrected, node.correction_bend)
        followed.update(moved=len(done.moved), removed=len(done.removed), dropped_points=done.dropped_points)

    follow_s, follow_mib = peak_above(follow)
    with tempfile.TemporaryDirectory() as folder:
        save_s, save_mib = peak_above(lambda: save(store, folder))
    last = rows[-1]
    return {'package': str(Path(gdm_ros.__file__).parent), 'km': km, 'sample_m': sample,
            'sample_tiles': len(tiles), 'sample_points_per_m': round(sum(len(t[0]) for t in tiles) / sample, 1),
            'sample_imagine_s': round(imagine_s, 1), 'rss_before_map_mib': round(rss0 / 1024.0, 1), 'rows': rows,
            'bytes_per_point': round(last['store_mib'] * 2 ** 20 / max(last['points'], 1), 2),
            'closure_of_last_stretch': last_stretch,
            'correction': {**followed, 'seconds': round(follow_s, 2), 'peak_above_rss_mib': round(follow_mib, 1)},
            'save_map': {'seconds': round(save_s, 2), 'peak_above_rss_mib': round(save_mib, 1)},
            'peak_reset_works': reset_peak(), 'final_rss_mib': round(status_kib('VmRSS') / 1024.0, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--km', type=float, default=10.0, help='length of the map [km]')
    p.add_argument('--sample', type=float, default=300.0, help='metres imagined with the model, then replicated')
    p.add_argument('--closure-km', type=float, default=0.0,
                   help='also time a loop closure of the last this many km before the whole-map correction')
    p.add_argument('--label', default='branch', help='key of this run in the --out file')
    p.add_argument('--out', type=Path, default=None, help='add this run (with every row) to this JSON file')
    args = p.parse_args()
    result = run(args.km, args.sample, args.closure_km)
    print(json.dumps({k: v for k, v in result.items() if k != 'rows'}), flush=True)
    if args.out is None:
        return
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    results[args.label] = result
    args.out.write_text(json.dumps(results, indent=1) + '\n')


if __name__ == '__main__':
    main()
