"""What the network is told of the sparse returns around each group: the return field (``model.return_reach``).

Why: a return was used only where it fell (a hard point, the corridor width, and a one-cell hint of its band for
the cell prior). Fifty returns per 150 m touch about 1 % of the corridor cells, so everything else was drawn from
the training street's habits: on a street laid out otherwise, structure stood where the training street had it.
The field gives *every* cell a summary of the returns on its own side of the path within ``reach`` stations
ahead and behind, in the terms a street is laid out in (LiDiff conditions its diffusion on the scan in the same
spirit; here, on a CPU budget, through a few numbers per cell):

* per structure band k (the cell prior's bands above the first edge): how far the cell stands outward of the
  innermost return of that band, ``(|l_cell| - min |l_return|) / 10 m`` (negative: nearer the path than any
  such return), and whether there is one;
* for the road band: how far the cell stands outward of the outermost road return, and whether there is one;
* the height of the tallest return / 10 m, and the number of returns / 10;
* how many structure returns and how many road returns stand at the cell's own distance from the path (a
  Gaussian of 1.5 m in lateral distance, summed over the returns within reach): the returns are a sample of what
  the sensor saw, so where they cluster the map holds its points, and the rate of every cell can follow them.

The same function makes the field at training (from the sparse draw of each corridor variant) and at inference
(from the returns near the chunk, earlier tiles' included), so the network sees the distribution it will meet.
No returns (Mode 1 and 2) give all zeros, which the network is trained on too.

Two more summaries of the returns at each cell's distance go to the sampler, not the network: how many of each band
stand there (:func:`band_densities`, heard by the cell prior's estimate) and how high the ground returns stand there
(:func:`ground_levels`, the floor of the cell's ground points).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d, minimum_filter1d, uniform_filter1d

from gdm_ros.stage1.grouping import NUM_GROUP_FEATURES, corridor_features, path_coordinates, station_road_heights

if TYPE_CHECKING:  # pragma: no cover
    from gdm_ros.config import ModelConfig
    from gdm_ros.stage1.corridor import Corridor

_SCALE = 10.0   # [m] lateral and height scale of the field
_CLIP = 3.0     # field values are clipped to +-3 (30 m)
_ALONG = 1.5    # a return farther than this along its station's tangent lies beyond the path's ends: left out
_SIGMA = 1.5    # [m] lateral spread of a return's density
_BINS_PER_SIGMA = 6  # the grid of distances a density is summed on: 0.25 m for the 1.5 m Gaussian
#: The most returns per metre of path the field summarises; more (a full-rate LiDAR on the sparse topic) are thinned
#: evenly to it. Twice the most the shipped recipe trains on (train.sparse_count_max x sparse_per_block = 200 per
#: 150 m block), so training never thins, and the node's LiDAR keeps the field's counts and densities in the range the
#: network learnt.
MOST_PER_METRE = 400.0 / 150.0
#: Stations each way whose returns :func:`band_densities` counts: the shipped field's reach.
BAND_REACH = 20
#: The least summed weight of ground returns (each 1 at a cell's own distance) that gives a cell a ground level in
#: :func:`ground_levels`: about one return at its distance, or two 1.8 m off it.
GROUND_WEIGHT = 0.5
#: [m] Within this of the path lies the road itself: :func:`ground_levels`' wide fallback leaves it to the road
#: returns at a cell's own distance, or to the floor of ``clip_vertical`` (tried at 1.5 m on the validation split: the
#: road share at the path fell by 0.3 points, nothing else moved).
ROAD_HALF_WIDTH = 3.0


def field_channels(edges: Sequence[float]) -> int:
    """Channels of the field for band edges ``edges``: 2 per structure band, 2 for the road, height, count and
    the two densities."""
    return 2 * len(edges) + 6


def num_features(cfg: 'ModelConfig') -> int:
    """Per-group input features of a network built from ``cfg``."""
    return NUM_GROUP_FEATURES + (field_channels(cfg.height_bands) if cfg.return_reach > 0 else 0)


def network_features(corridor: 'Corridor', returns: np.ndarray | None, cfg: 'ModelConfig') -> np.ndarray:
    """(G, :func:`num_features`) float32: the group features and, with ``cfg.return_reach`` > 0, the field."""
    features = corridor_features(corridor)
    if cfg.return_reach <= 0:
        return features
    field = return_field(corridor, returns, cfg.height_bands, cfg.return_reach)
    return np.concatenate([features, field], axis=1)


def return_field(corridor: 'Corridor', returns: np.ndarray | None, edges: Sequence[float],
                 reach: int) -> np.ndarray:
    """(G, :func:`field_channels`) float32 field of every corridor cell (module docstring).

    Args:
        corridor: stage 1 of the path.
        returns: (S, 3) world sparse returns near it, or None.
        edges: the height band edges above the road [m] (``model.height_bands``).
        reach: stations each way whose returns a cell's field summarises.
    """
    field = np.zeros((len(corridor.centroids), field_channels(edges)), dtype=np.float32)
    near = _near_returns(corridor, returns, edges)
    if near is None:
        return field
    station, lateral, height, band, stations = near
    cell_station, cell_lateral = _cell_places(corridor)
    size = 2 * reach + 1
    for left in (True, False):     # the path's own cells (lateral 0) count as right
        mine = (cell_lateral > 0) == left
        on_side = (lateral > 0) == left
        if not mine.any():
            continue
        rows, dist = cell_station[mine], np.abs(cell_lateral[mine])
        out = np.zeros((len(rows), field.shape[1]), dtype=np.float64)
        for k in range(1, len(edges) + 1):
            sel = on_side & (band == k)
            inner = _window_extreme(station[sel], np.abs(lateral[sel]), stations, size, lowest=True)[rows]
            found = np.isfinite(inner)
            out[:, 2 * (k - 1)] = np.where(found, (dist - np.where(found, inner, 0.0)) / _SCALE, 0.0)
            out[:, 2 * (k - 1) + 1] = found
        road = on_side & (band == 0)
        outer = _window_extreme(station[road], np.abs(lateral[road]), stations, size, lowest=False)[rows]
        found = np.isfinite(outer)
        j = 2 * len(edges)
        out[:, j] = np.where(found, (dist - np.where(found, outer, 0.0)) / _SCALE, 0.0)
        out[:, j + 1] = found
        tall = _window_extreme(station[on_side], height[on_side], stations, size, lowest=False)[rows]
        out[:, j + 2] = np.where(np.isfinite(tall), np.maximum(tall, 0.0) / _SCALE, 0.0)
        count = np.bincount(station[on_side], minlength=stations).astype(np.float64)
        out[:, j + 3] = uniform_filter1d(count, size, mode='constant', cval=0.0)[rows] * size / _SCALE
        for c, sel in ((j + 4, on_side & (band > 0)), (j + 5, on_side & (band == 0))):
            out[:, c] = _density(rows, dist, station[sel], np.abs(lateral[sel]), reach) / 2.0
        field[mine] = np.clip(out, -_CLIP, _CLIP).astype(np.float32)
    return field


def band_densities(corridor: 'Corridor', returns: np.ndarray | None, edges: Sequence[float],
                   reach: int = BAND_REACH) -> np.ndarray:
    """(G, K) float64: per height band, how many returns stand at each cell's distance from the path on its side
    within ``reach`` stations (each weighted by a Gaussian of 1.5 m in the difference of distances, 1 at the cell's
    own): the returns' own sample of the points there, of their number and of their band shares, which the cell
    prior's estimate hears (:class:`gdm_ros.stage2.cell_prior.CellEstimate`: ``observed_rates``, ``observed_ground``,
    ``observed``).

    Args:
        corridor: stage 1 of the path.
        returns: (S, 3) world sparse returns near it, or None.
        edges: the height band edges above the road [m].
        reach: stations each way a cell's count covers.
    """
    out = np.zeros((len(corridor.centroids), len(edges) + 1))
    near = _near_returns(corridor, returns, edges)
    if near is None:
        return out
    station, lateral, _, band, _ = near
    cells = _cell_places(corridor)
    for k in range(len(edges) + 1):
        out[:, k] = _sided_density(cells, station, lateral, band == k, reach)
    return out


def ground_levels(corridor: 'Corridor', returns: np.ndarray | None, top: float,
                  reach: int = BAND_REACH, spread: float = 0.0) -> np.ndarray:
    """(G,) float64: the mean height above the road of the ground returns (lower than ``top``) at each cell's
    distance from the path on its side within ``reach`` stations (weighted as in :func:`band_densities`); NaN where
    their weights sum to less than :data:`GROUND_WEIGHT` (about no such return nearby).

    Why: beside the road the ground falls away on hillsides and setbacks (5-13 % of the validation styles' points
    stand more than 0.5 m below the road, most of them 10 m and more from the path), and nothing under the road
    exists unless a return says so: the returns near a cell are the only word on where its ground lies.

    With ``spread`` > 0 a cell that no ground return stands near in distance, farther than :data:`ROAD_HALF_WIDTH`
    from the path, takes the same mean weighted by a Gaussian of ``spread`` metres instead of 1.5 m: the nearest
    word on its ground there is a return a few metres inward or outward, and it beats the road's own height, which
    the floor of ``clip_vertical`` would give it (50 returns per 150 m leave most cells without a return within 2 m
    of their distance).

    Args:
        corridor: stage 1 of the path.
        returns: (S, 3) world sparse returns near it, or None.
        top: [m above the road] a return lower than this is on the ground (``model.height_bands[0]``).
        reach: stations each way a cell's level covers.
        spread: [m] the lateral spread of the fallback for the cells without a level (0: none).
    """
    out = np.full(len(corridor.centroids), np.nan)
    near = _near_returns(corridor, returns, (top,))
    if near is None:
        return out
    station, lateral, height, band, _ = near
    cells, ground = _cell_places(corridor), band == 0

    def mean_height(sigma: float) -> np.ndarray:
        weight = _sided_density(cells, station, lateral, ground, reach, sigma=sigma)
        total = _sided_density(cells, station, lateral, ground, reach, height, sigma=sigma)
        return np.where(weight >= GROUND_WEIGHT, total / np.maximum(weight, 1e-12), np.nan)

    out = mean_height(_SIGMA)
    if spread > 0:
        fill = np.isnan(out) & (np.abs(cells[1]) > ROAD_HALF_WIDTH)
        if fill.any():   # most chunks hold some; a chunk whose every cell has a level skips the wide sums
            out = np.where(fill, mean_height(spread), out)
    return out


def _near_returns(corridor: 'Corridor', returns: np.ndarray | None, edges: Sequence[float]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int] | None:
    """The returns beside the corridor's path (thinned to :data:`MOST_PER_METRE`): their station, signed lateral
    offset, height above the road and band, and the number of stations; None when there are none."""
    pts = np.zeros((0, 3)) if returns is None else np.asarray(returns, dtype=np.float64).reshape(-1, 3)
    if len(corridor.centroids) == 0 or len(pts) == 0:
        return None
    stations = len(corridor.path.points)
    most = int(np.ceil(MOST_PER_METRE * stations * corridor.spacing))
    if len(pts) > most:
        pts = pts[np.linspace(0, len(pts) - 1, most).astype(np.int64)]
    coords = path_coordinates(pts, corridor.path)
    keep = np.abs(coords.along) <= _ALONG
    if not keep.any():
        return None
    station, lateral = coords.station[keep], coords.lateral[keep]
    height = pts[keep, 2] - station_road_heights(corridor)[station]
    band = np.searchsorted(np.asarray(edges, dtype=np.float64), height, side='right')
    return station, lateral, height, band, stations


def _cell_places(corridor: 'Corridor') -> tuple[np.ndarray, np.ndarray]:
    """(G,) station and (G,) signed lateral offset of every corridor cell."""
    return np.asarray(corridor.cell[:, 0], dtype=np.int64), np.asarray(corridor.lateral, dtype=np.float64)


def _sided_density(cells: tuple[np.ndarray, np.ndarray], station: np.ndarray, lateral: np.ndarray,
                   chosen: np.ndarray, reach: int, values: np.ndarray | None = None,
                   sigma: float = _SIGMA) -> np.ndarray:
    """(G,) :func:`_density` of the ``chosen`` returns at every cell (``cells``: :func:`_cell_places`), each cell
    hearing only the returns on its own side of the path (times their ``values`` when given); 0 where none."""
    cell_station, cell_lateral = cells
    out = np.zeros(len(cell_station))
    for left in (True, False):
        mine = (cell_lateral > 0) == left
        sel = chosen & ((lateral > 0) == left)
        if mine.any() and sel.any():
            out[mine] = _density(cell_station[mine], np.abs(cell_lateral[mine]), station[sel], np.abs(lateral[sel]),
                                 reach, None if values is None else values[sel], sigma)
    return out


def _window_extreme(station: np.ndarray, values: np.ndarray, stations: int, size: int, lowest: bool) -> np.ndarray:
    """(M,) the lowest (or highest) of ``values`` over the returns within a window of ``size`` stations centred
    on every station; +inf (-inf) where the window holds none."""
    empty = np.inf if lowest else -np.inf
    extreme = np.full(stations, empty)
    (np.minimum if lowest else np.maximum).at(extreme, station, values)
    windowed = minimum_filter1d if lowest else maximum_filter1d
    return windowed(extreme, size, mode='constant', cval=empty)


def _density(rows: np.ndarray, dist: np.ndarray, station: np.ndarray, lateral: np.ndarray, reach: int,
             values: np.ndarray | None = None, sigma: float = _SIGMA) -> np.ndarray:
    """(C,) sum over the returns within ``reach`` stations of a cell of a Gaussian (peak 1, ``sigma`` metres) in the
    difference of their distances from the path (times each return's ``values`` when given), on a grid of distances
    a sixth of ``sigma`` wide (its cost does not grow with the number of returns: a full-rate LiDAR gives thousands
    per tile)."""
    if len(station) == 0:
        return np.zeros(len(rows))
    bin_m = sigma / _BINS_PER_SIGMA
    size = int(np.ceil(max(float(dist.max()), float(lateral.max())) / bin_m + 4 * _BINS_PER_SIGMA)) + 2
    # both sums are linear, so the lateral one runs first, on the stations that hold a return only, and the one
    # along the path is read at each cell from running sums over those stations
    held, row_of = np.unique(station, return_inverse=True)
    hist = np.zeros((len(held), size))
    np.add.at(hist, (row_of, np.minimum(np.round(lateral / bin_m).astype(np.int64), size - 1)),
              1.0 if values is None else values)
    # the filter's kernel sums to 1; a sum of unit-height Gaussians is sigma * sqrt(2 pi) times that
    hist = gaussian_filter1d(hist, float(_BINS_PER_SIGMA), axis=1, mode='constant', cval=0.0,
                             truncate=4.0) * (_BINS_PER_SIGMA * np.sqrt(2 * np.pi))
    running = np.zeros((len(held) + 1, size))
    np.cumsum(hist, axis=0, out=running[1:])
    first = np.searchsorted(held, rows - reach, side='left')
    last = np.searchsorted(held, rows + reach, side='right')
    col = np.minimum(np.round(dist / bin_m).astype(np.int64), size - 1)
    return running[last, col] - running[first, col]
