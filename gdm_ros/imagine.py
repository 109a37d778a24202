"""The one generation entry point: a path (and optional sparse returns) -> an imagined point-cloud map.

``imagine`` runs stage 1 (:func:`gdm_ros.corridor.build_corridor`) and stage 2
(:func:`gdm_ros.denoise.denoise_groups`) tile by tile; the node, the CLIs, the benchmark and the tests all call it.

Tiling: the path is resampled once (global arc-length stations, tangents from the whole path) and cut into tiles of
``ImagineConfig.tile_length`` metres at multiples of that length in global arc length. Each tile's corridor is
built over the tile plus a margin (Mode 3 width smoothing needs its neighbours) but emits only the tile's own
stations, with the cells of the tiles before it as ``skip_keys``; tiles therefore join without seams and never map
a cell twice, and the union of the tiles' centroids equals the corridor of the whole path built in one go. Memory
is bounded by one tile's corridor and points (plus the output).

Density: ``points_per_meter`` is preserved per metre of path (:func:`points_per_group`). A station's points are
shared by the cells across its band, so a wide street spreads the same points over more cells, and cells dropped
because they were already mapped (loops, repeated passes) cost no points.

Determinism: with the same inputs, config and seed the result is bit-identical. Randomness comes from
``numpy.random.default_rng`` streams keyed by ``(seed, purpose, first station of the tile)``, so a tile's points do
not depend on which other tiles are generated in the same call.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np
from tqdm import tqdm

from gdm_ros.assembly import MapAssembly
from gdm_ros.config import GdmConfig
from gdm_ros.corridor import Corridor, build_corridor, cell_keys, check_sparse, keys_to_cells
from gdm_ros.errors import Cancelled, GdmError
from gdm_ros.paths import ResampledPath, check_positions, resample_path

if TYPE_CHECKING:  # pragma: no cover - torch is only imported for stage 2
    from gdm_ros.denoiser import Denoiser

_STREAM_WIDTHS = 0
_STREAM_TILE = 1
_OWNERSHIP_HALF_WINDOW = 3


@dataclass(frozen=True)
class ImaginedMap:
    """An imagined map.

    Attributes:
        points: (P, 3) float64 world points.
        confidence: (P,) float32 in [0, 1]; stage 2 defines it (:mod:`gdm_ros.denoise`: how settled each point's
            clean-position estimate was over the last sampler steps; 1 for kept sparse returns); 0 for the
            stage-1 baseline (``model=None``), whose points are the centroids themselves.
        keys: (G,) int64 world cell keys covered (:func:`gdm_ros.corridor.cell_keys`), unique.
        width_left: (M,) float64 left half-width of every generated station [m].
        width_right: (M,) float64 right half-width [m].
        seconds: wall time of the call [s].
        stations: (M,) float64 global arc length of the generated stations [m].
        path: (M, 3) float64 world positions of the generated stations.
        centroids: (G, 3) float64 stage-1 centroids, in the order of ``keys``.
        group: (P,) int64 index of each point's centroid.
    """

    points: np.ndarray
    confidence: np.ndarray
    keys: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray
    seconds: float
    stations: np.ndarray
    path: np.ndarray
    centroids: np.ndarray
    group: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class Tile:
    """One tile of a path as :func:`iter_tiles` yields it.

    Attributes:
        index: tile number within the call, from 0.
        s_range: the global arc-length interval ``[s0, s1)`` of its stations.
        corridor: its stage-1 corridor (stations indexed into the tile's path with margin).
        rng: the tile's random stream (for stage 2 or a baseline).
        known: (K, 3) sparse returns that fall in the tile's cells (Mode 3), else (0, 3).
    """

    index: int
    s_range: tuple[float, float]
    corridor: Corridor
    rng: np.random.Generator
    known: np.ndarray


def tile_margin(config: GdmConfig) -> float:
    """Path length built on each side of a tile for context [m]: enough for Mode 3 width smoothing."""
    c = config.corridor
    return max(config.imagine.tile_margin, 0.5 * c.width_smoothing + 2.0 * c.spacing)


def iter_tiles(positions: np.ndarray, sparse: np.ndarray | None, config: GdmConfig, *,
               s_range: tuple[float, float] | None = None, skip_keys: np.ndarray | None = None,
               seed: int | None = None) -> Iterator[Tile]:
    """Stage 1 of a path, tile by tile (see the module docstring); shared by ``imagine`` and the baselines.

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
    length, margin = config.imagine.tile_length, tile_margin(config)
    first = int(np.floor(lo / length))
    bounds = [(max(lo, k * length), min(hi, (k + 1) * length))
              for k in range(first, int(np.ceil(hi / length)) + 1)]
    bounds = [(a, b) for a, b in bounds if b > a and np.any((path.s >= a) & (path.s < b))] if hi > lo else []
    reach = float(np.hypot(ccfg.sparse_window, 1.5 * ccfg.width_max)) + 2.0 * ccfg.spacing
    use_sparse = ccfg.mode == 3 and len(sparse) > 0
    widest = max(ccfg.width, ccfg.width_range[1], ccfg.width_max) + 2.0 * ccfg.spacing  # farthest centroid
    done = _KeyIndex(ccfg.spacing)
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
        skip = done.near(lo_xy, hi_xy)
        corridor = build_corridor(sub, ccfg, near, np.random.default_rng([seed, _STREAM_WIDTHS]),
                                  s_range=(a, b), skip_keys=skip)
        done.add(corridor.keys)
        known = near[np.isin(cell_keys(near, ccfg.spacing), corridor.keys)] if use_sparse else near
        station = int(round(a / ccfg.spacing))
        rng = np.random.default_rng([seed, _STREAM_TILE, station])
        yield Tile(index=index, s_range=(a, b), corridor=corridor, rng=rng, known=known)


def count_tiles(positions: np.ndarray, config: GdmConfig, s_range: tuple[float, float] | None = None) -> int:
    """Upper bound of the number of tiles :func:`iter_tiles` yields (for progress bars)."""
    positions = check_positions(positions)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()
    lo, hi = (0.0, steps + config.corridor.spacing) if s_range is None else s_range
    length = config.imagine.tile_length
    return max(1, int(np.ceil(hi / length)) - int(np.floor(lo / length)))


def points_per_group(corridor: Corridor, points_per_meter: float) -> np.ndarray:
    """(G,) int64 number of points of each group so that density per metre of path is preserved.

    A station's ``points_per_meter * spacing`` points are shared by its groups: each gets the share divided by
    ``max(n_i, owned_i)``, where ``n_i = floor(w_left / spacing) + floor(w_right / spacing) + 1`` is the number of
    cells across its band and ``owned_i`` the groups the station actually holds (a few more than ``n_i`` on
    diagonal headings and the outside of turns, fewer where a loop re-drives mapped cells), both summed over
    neighbouring stations (which of two neighbours owns a fill cell is arbitrary). A single pass thus gets
    ``points_per_meter`` per metre (to within 0.5 %) whatever its heading, and cells dropped at loops cost no
    points. Fractions are carried from group to group by rounding the running sum.
    """
    if len(corridor) == 0:
        return np.zeros(0, dtype=np.int64)
    sp = corridor.spacing
    i = corridor.cell[:, 0]
    across = (np.floor(corridor.width_left / sp + 1e-9) + np.floor(corridor.width_right / sp + 1e-9) + 1)
    owned = np.bincount(i, minlength=len(across)).astype(np.float64)
    # Which of two neighbouring stations owns a fill cell is arbitrary: compare counts over a few stations.
    window = np.ones(2 * _OWNERSHIP_HALF_WINDOW + 1)
    stations = np.convolve(np.ones(len(across)), window, mode='same')
    groups = np.maximum(np.convolve(across, window, mode='same'), np.convolve(owned, window, mode='same'))
    rate = (points_per_meter * sp * stations / groups)[i]
    total = np.floor(np.cumsum(rate) + 0.5)
    return np.diff(np.concatenate([[0.0], total])).astype(np.int64)


def imagine(positions: np.ndarray, sparse: np.ndarray | None, config: GdmConfig, model: 'Denoiser | None', *,
            s_range: tuple[float, float] | None = None, skip_keys: np.ndarray | None = None,
            seed: int | None = None, should_stop: Callable[[], bool] | None = None,
            progress: bool = False) -> ImaginedMap:
    """Imagine the map around a path.

    Args:
        positions: (N, 3) float64 world positions of the path frame, z up, in driving order.
        sparse: (K, 3) float64 world sparse returns (used in Mode 3), or None.
        config: the whole configuration (corridor, sampling, imagine sections are used; the noise schedule is
            the model's).
        model: the denoiser (:class:`gdm_ros.denoiser.Denoiser`, e.g. ``load_checkpoint(...).model``), or None
            for the stage-1 baseline: the centroids themselves with confidence 0.
        s_range: generate only stations with global arc length in ``[s0, s1)`` (the node's new tiles).
        skip_keys: world cell keys already mapped (:attr:`ImaginedMap.keys` of earlier calls); not generated again.
        seed: overrides ``config.imagine.seed``.
        should_stop: asked between tiles and before every sampler step; True raises Cancelled (a node shutting
            down).
        progress: show a tqdm progress bar over the tiles.

    Returns:
        The imagined map (possibly empty when every cell is skipped).

    Raises:
        PathError: the path is malformed (wrong shape, non-finite, too short).
        PointCloudError: the sparse returns are malformed.
        GdmError: a bad seed or ``s_range``, or a model that is not a Denoiser; errors of stage 2 propagate.
        Cancelled: ``should_stop`` returned True.
    """
    t0 = time.perf_counter()
    if model is not None:
        from gdm_ros.denoise import denoise_groups  # torch is only needed for stage 2
        from gdm_ros.denoiser import Denoiser
        if not isinstance(model, Denoiser):
            raise GdmError(f'model must be a gdm_ros.denoiser.Denoiser (e.g. load_checkpoint(...).model) or None, '
                           f'got {type(model).__name__}')
    ccfg = config.corridor
    known_on = ccfg.mode == 3 and config.imagine.sparse_constraint
    assembly = MapAssembly(started=t0)
    tiles = iter_tiles(positions, sparse, config, s_range=s_range, skip_keys=skip_keys, seed=seed)
    total = count_tiles(positions, config, s_range)
    with tqdm(total=total, desc='imagining', unit='tile', disable=not progress) as bar:
        for tile in tiles:
            if should_stop is not None and should_stop():
                raise Cancelled('stopped between two tiles')
            corridor = tile.corridor
            if model is None:
                points = corridor.centroids
                conf = np.zeros(len(points), dtype=np.float32)
                group = np.arange(len(points), dtype=np.int64)
            elif len(corridor):
                counts = points_per_group(corridor, config.imagine.points_per_meter)
                known = tile.known if known_on and len(tile.known) else None
                points, conf, group = denoise_groups(corridor, counts, model, config.sampling, tile.rng, known=known,
                                                     vehicle=config.vehicle, should_stop=should_stop,
                                                     progress=progress and total == 1)
            else:
                points, conf, group = np.zeros((0, 3)), np.zeros(0, np.float32), np.zeros(0, np.int64)
            assembly.add(corridor, points, conf, group)
            bar.update(1)
        bar.update(max(0, total - bar.n))
    return assembly.build()


class _KeyIndex:
    """World cell keys already mapped, bucketed by coarse blocks so a tile only looks at keys near it.

    A flat array would make every tile pay for the whole map (quadratic in path length).
    """

    _BLOCK = 64  # cells per block side

    def __init__(self, cell: float):
        self.cell = cell
        self.blocks: dict[tuple[int, int], list[np.ndarray]] = {}

    def add(self, keys: np.ndarray) -> None:
        if len(keys) == 0:
            return
        block = keys_to_cells(keys) // self._BLOCK
        order = np.lexsort((block[:, 1], block[:, 0]))
        keys, block = keys[order], block[order]
        cut = np.flatnonzero(np.any(np.diff(block, axis=0) != 0, axis=1)) + 1
        for part, b in zip(np.split(keys, cut), block[np.concatenate([[0], cut])]):
            self.blocks.setdefault((int(b[0]), int(b[1])), []).append(part)

    def near(self, lo_xy: np.ndarray, hi_xy: np.ndarray) -> np.ndarray:
        """Every stored key in blocks overlapping the x-y box ``[lo_xy, hi_xy]``."""
        size = self.cell * self._BLOCK
        b0 = np.floor(np.asarray(lo_xy) / size).astype(int)
        b1 = np.floor(np.asarray(hi_xy) / size).astype(int)
        parts = [p for bx in range(b0[0], b1[0] + 1) for by in range(b0[1], b1[1] + 1)
                 for p in self.blocks.get((bx, by), ())]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def _crop(sparse: np.ndarray, path: ResampledPath, reach: float) -> np.ndarray:
    """The sparse returns within ``reach`` of the bounding box of ``path`` in x-y."""
    lo = path.points[:, :2].min(axis=0) - reach
    hi = path.points[:, :2].max(axis=0) + reach
    inside = np.all((sparse[:, :2] >= lo) & (sparse[:, :2] <= hi), axis=1)
    return sparse[inside]
