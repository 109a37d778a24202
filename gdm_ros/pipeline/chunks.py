"""Stage 1 of a path, chunk by chunk: the cut into chunks, each chunk's corridor, its sparse returns and driven road.

The path is resampled once (global arc-length stations, tangents from the whole path) and cut into chunks of
``ImagineConfig.chunk_length`` metres at multiples of that length in global arc length. Each chunk's corridor is
built over the chunk plus a margin (Mode 3 width smoothing needs its neighbours) but emits only the chunk's own
stations, with the cells of the chunks before it as ``skip_keys``; chunks therefore join without seams and never map
a cell twice, and the union of the chunks' centroids equals the corridor of the whole path built in one go.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.config import GdmConfig
from gdm_ros.errors import ConfigError, GdmError
from gdm_ros.stage1.corridor import Corridor, build_corridor, check_sparse
from gdm_ros.stage1.driven_road import farthest_centroid, passes_near, road_under
from gdm_ros.stage1.paths import ResampledPath, check_positions, resample_path
from gdm_ros.voxels import CellSet, cell_keys, keys_to_cells

_STREAM_WIDTHS = 0
_STREAM_CHUNK = 1
#: A step between consecutive driven positions longer than this is a jump, not road [m].
_MAX_ROAD_STEP = 5.0


@dataclass(frozen=True)
class Chunk:
    """One chunk of a path as :func:`iter_chunks` yields it.

    Attributes:
        index: chunk number within the call, from 0.
        s_range: the global arc-length interval ``[s0, s1)`` of its stations.
        corridor: its stage-1 corridor (stations indexed into the chunk's path with margin).
        rng: the chunk's random stream (for stage 2 or a baseline).
        known: (K, 3) sparse returns that fall in the chunk's cells (Mode 3), else (0, 3).
        near: (R, 3) every sparse return near the chunk's path, margin included (Mode 3), else (0, 3): what the
            network's return field (:mod:`gdm_ros.stage2.conditioning`) summarises.
        driven: (D, 3) world road points under every pass of the drive near the chunk (the driven volume's floor,
            :func:`gdm_ros.stage1.driven_road.road_under`).
    """

    index: int
    s_range: tuple[float, float]
    corridor: Corridor
    rng: np.random.Generator
    known: np.ndarray
    driven: np.ndarray
    near: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


#: peak memory of stage 2 per generated point of a chunk [bytes]: the float32 sampler state (x, eps, two x0
#: estimates, the clipping temporaries), the per-point index tensors of the network batches and their halos, and
#: the float64 world transform at the end (frames 72 B, origins, local and world points). Measured 520 B per point
#: (gdm_imagine peak RSS at 333 and 3,333 points per metre on one 150 m chunk, shipped model), rounded up.
CHUNK_BYTES_PER_POINT = 600
#: what one chunk may take [bytes]; :func:`max_points_per_meter` keeps a chunk's working set under it
CHUNK_MEMORY_BUDGET = 2 << 30


def max_points_per_meter(chunk_length: float) -> float:
    """The largest ``points_per_meter`` whose chunk fits :data:`CHUNK_MEMORY_BUDGET`.

    A chunk holds ``points_per_meter * chunk_length`` points whatever the corridor's width (density is per metre of
    path: a wider street spreads the same points over more cells), each costing :data:`CHUNK_BYTES_PER_POINT`.
    With the default 150 m chunks the bound is 23,860 points per metre (72x the paper's 333).
    """
    return CHUNK_MEMORY_BUDGET / (CHUNK_BYTES_PER_POINT * chunk_length)


def check_points_per_meter(points_per_meter: float, length: float, key: str, piece: str, advice: str) -> None:
    """Refuse a density whose working set over ``length`` metres of path would not fit :data:`CHUNK_MEMORY_BUDGET`.

    Args:
        points_per_meter: the density asked for.
        length: the longest piece of path one generation works on [m].
        key: the setting to name in the error (a config key or a command-line option).
        piece: that piece in words, for the message (e.g. ``'per 150 m chunk'``).
        advice: what to change for more (e.g. ``'shorten imagine.chunk_length for more'``).

    Raises:
        ConfigError: naming ``key``, with the memory it would need and the bound.
    """
    bound = max_points_per_meter(length)
    if points_per_meter > bound:
        need = points_per_meter * length * CHUNK_BYTES_PER_POINT / 2 ** 30
        raise ConfigError(key, f'{points_per_meter:g} points per metre would need about {need:.1f} GiB {piece}; '
                               f'at most {math.floor(bound):,} fit in {CHUNK_MEMORY_BUDGET / 2 ** 30:g} GiB '
                               f'({advice})')


def chunk_margin(config: GdmConfig) -> float:
    """Path length built on each side of a chunk for context [m]: enough for Mode 3 width smoothing and, in Mode 3,
    for every station whose returns a cell hears (``sampling.kind_reach``, ``model.return_reach``), so that a cell
    at a chunk's end hears what one in its middle does."""
    c = config.corridor
    # two more stations: a return past the margin's end is put on its end station, which must lie out of reach
    heard = (max(config.sampling.kind_reach, config.model.return_reach) + 2) * c.spacing if c.mode == 3 else 0.0
    return max(config.imagine.chunk_margin, 0.5 * c.width_smoothing + 2.0 * c.spacing, heard)


def iter_chunks(positions: np.ndarray, sparse: np.ndarray | None, config: GdmConfig, *,
               s_range: tuple[float, float] | None = None, skip_keys: np.ndarray | None = None,
               seed: int | None = None, driven: np.ndarray | None = None) -> Iterator[Chunk]:
    """Stage 1 of a path, chunk by chunk (see the module docstring); shared by ``imagine`` and the baselines.

    ``driven``: the whole drive's pose positions when ``positions`` is only a window of it (the node's track);
    None: ``positions`` is the whole drive. Its passes near a chunk give stage 1 the road heights of other passes
    (:func:`~gdm_ros.stage1.corridor.build_corridor`'s ``road``) and bound the driven volume (:attr:`Chunk.driven`).

    Raises:
        PathError: the path is malformed or shorter than one spacing.
        PointCloudError: the sparse returns are malformed.
        GdmError: a negative seed or ``s1 < s0``.
    """
    positions = check_positions(positions)
    sparse = check_sparse(sparse)
    ccfg = config.corridor
    seed = config.imagine.seed if seed is None else int(seed)
    if seed < 0:
        raise GdmError(f'seed must be a non-negative integer, got {seed}')
    path = resample_path(positions, spacing=ccfg.spacing, tangent_window=ccfg.tangent_window)
    lo, hi = (float(path.s[0]), float(path.s[-1]) + ccfg.spacing) if s_range is None else map(float, s_range)
    if hi < lo:
        raise GdmError(f's_range must satisfy s0 <= s1, got {s_range}')
    lo, hi = max(lo, float(path.s[0])), min(hi, float(path.s[-1]) + ccfg.spacing)  # s1 may be inf
    length, margin = config.imagine.chunk_length, chunk_margin(config)
    first = int(np.floor(lo / length))
    bounds = [(max(lo, k * length), min(hi, (k + 1) * length))
              for k in range(first, int(np.ceil(hi / length)) + 1)]
    bounds = [(a, b) for a, b in bounds if b > a and np.any((path.s >= a) & (path.s < b))] if hi > lo else []
    reach = float(np.hypot(ccfg.sparse_window, 1.5 * ccfg.width_max)) + 2.0 * ccfg.spacing
    use_sparse = ccfg.mode == 3 and len(sparse) > 0
    widest = farthest_centroid(ccfg)
    drive = path.points if driven is None else check_positions(driven)
    # a centroid lies within `widest` of its station and takes the height of a pass nearer than that (stage 1), and
    # a point's nearest driven station lies within the half width: farther passes matter to neither
    drive_reach = 2.0 * widest + float(config.vehicle.half_width) + 2.0 * ccfg.spacing
    own_road = None if driven is None else cKDTree(road_under([positions], ccfg.ground_offset)[:, :2])
    done = CellSet()
    if skip_keys is not None and len(bounds):
        # A node passes its whole map's keys; only those near the stations generated now can matter.
        skip_keys = np.asarray(skip_keys, dtype=np.int64).reshape(-1)
        span = path.points[(path.s >= bounds[0][0] - margin) & (path.s < bounds[-1][1] + margin), :2]
        cells = keys_to_cells(skip_keys)
        lo_c = np.floor((span.min(axis=0) - widest) / ccfg.spacing)
        hi_c = np.floor((span.max(axis=0) + widest) / ccfg.spacing)
        done.add(skip_keys[np.all((cells >= lo_c) & (cells <= hi_c), axis=1)])
    for index, (a, b) in enumerate(bounds):
        start = int(np.searchsorted(path.s, a - margin, side='left'))
        stop = int(np.searchsorted(path.s, b + margin, side='left'))
        sub = path.slice(start, stop)
        near = _crop(sparse, sub, reach) if use_sparse else np.zeros((0, 3))
        lo_xy = sub.points[:, :2].min(axis=0) - widest
        hi_xy = sub.points[:, :2].max(axis=0) + widest
        skip = done.near(lo_xy, hi_xy, ccfg.spacing)
        passes = passes_near(drive, sub.points[:, :2].min(axis=0) - drive_reach,
                             sub.points[:, :2].max(axis=0) + drive_reach, _MAX_ROAD_STEP)
        road = road_under(passes, ccfg.ground_offset)
        # online, the passes outside the window were imagined before and hold all they ever will (in skip_keys):
        # a cell nearer to one of them that it does not hold is this tile's, or nobody's
        takes = None
        if own_road is not None and len(road):
            takes = np.isfinite(own_road.query(road[:, :2], distance_upper_bound=0.05)[0])
        corridor = build_corridor(sub, ccfg, near, np.random.default_rng([seed, _STREAM_WIDTHS]),
                                  s_range=(a, b), skip_keys=skip, road=road, road_takes=takes)
        done.add(corridor.keys)
        known = near[np.isin(cell_keys(near, ccfg.spacing), corridor.keys)] if use_sparse else near
        station = int(round(a / ccfg.spacing))
        rng = np.random.default_rng([seed, _STREAM_CHUNK, station])
        yield Chunk(index=index, s_range=(a, b), corridor=corridor, rng=rng, known=known, driven=road, near=near)


def count_chunks(positions: np.ndarray, config: GdmConfig, s_range: tuple[float, float] | None = None) -> int:
    """Upper bound of the number of chunks :func:`iter_chunks` yields (for progress bars)."""
    positions = check_positions(positions)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()
    lo, hi = (0.0, steps + config.corridor.spacing) if s_range is None else s_range
    length = config.imagine.chunk_length
    return max(1, int(np.ceil(hi / length)) - int(np.floor(lo / length)))


def _crop(sparse: np.ndarray, path: ResampledPath, reach: float) -> np.ndarray:
    """The sparse returns within ``reach`` of the bounding box of ``path`` in x-y."""
    lo = path.points[:, :2].min(axis=0) - reach
    hi = path.points[:, :2].max(axis=0) + reach
    inside = np.all((sparse[:, :2] >= lo) & (sparse[:, :2] <= hi), axis=1)
    return sparse[inside]
