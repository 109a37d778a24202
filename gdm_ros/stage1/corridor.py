"""Stage 1: the group centroids around a path (paper Sec. III-C, "Two-Stage Map Prediction").

Along the horizontal normal of every resampled station ``o_i`` one centroid is placed per ``spacing`` metres out to
the half-width on each side, at road height (path height minus ``ground_offset``):
``C = o_i + j * spacing * n_i - ground_offset * z`` for ``-w_right <= j * spacing <= w_left``.

Widths (per station and per side):
    * Mode 1: ``cfg.width`` on both sides.
    * Mode 2: a smooth random function of arc length with values in ``cfg.width_range``, one per side. It is a
      Gaussian process with correlation length ``cfg.width_correlation`` (random Fourier features drawn from the
      given rng) pushed through the normal CDF, so its marginal is uniform on the range. Because it is a function
      of the *global* arc length ``s``, tiles built with equally seeded rngs agree where they meet.
    * Mode 3: from sparse returns. For each station and side, the lateral distance from the path tangent to the
      nearest return on that side (smallest ``|(p - o_i) . n_i|``) among returns within ``cfg.sparse_window``
      metres before or after the station (``|(p - o_i) . t_i|``), at least ``cfg.sparse_min_height`` above the
      road and at most ``1.5 * cfg.width_max`` to the side. Stations without such a return take the mean of their
      neighbours within ``cfg.width_smoothing`` metres (a moving average over stations that have one smooths
      every station), and ``cfg.width`` where none is that close. Results are clamped to
      ``[cfg.width_min, cfg.width_max]``.

Real paths:
    * Loops, repeated passes and the inner side of sharp turns, where neighbouring normals cross, would pile
      centroids on top of each other. Every centroid owns the world x-y cell of side ``spacing`` it falls in
      (:func:`gdm_ros.voxels.cell_keys`); the first candidate (in path order) of a cell keeps it, later ones are
      dropped, so the corridor has exactly one centroid per cell whatever the path does.
    * On the outer side of a turn neighbouring normals fan out (at lateral ``d`` they are ``1 + d / R`` metres
      apart); on a diagonal heading the rotated lattice misses about one axis-aligned cell in six. Between
      stations ``i - 1`` and ``i`` *fill rays* are therefore cast at interpolated positions and headings (at
      least one, more where the fan opens, so that rays are at most ``spacing / 2`` apart at the outer edge),
      with points every ``spacing / 2``. They come after the station ray in path order, so they only claim
      cells the station rays left empty; the corridor covers every cell the band sweeps, with no holes at
      turns and the same density (one centroid per cell) at every heading.
    * Stops (many poses at one place) and slopes are handled by the arc-length resampling
      (:func:`gdm_ros.stage1.paths.resample_path`); centroids follow the local path height.
    * Another pass nearby (a parallel street driven later or earlier, a crossing, a loop, the inner side of a
      tight turn): the band is flat along each normal and a cell goes to the first station that reaches it, so a
      cell on or beside the road of another pass sat at the first pass's height, off that road by the height
      difference of the two streets, and carried the features of a cell far out at the first pass's edge (on the
      real KITTI 06 path, whose streets lie 15-20 m apart at 0.6-0.9 m different heights, 44 % of the centroids
      within 3 m of the path lay more than 0.5 m off the road under them, and the network put facades on the
      road). Given the road under every pass near the path (``road``, from the drive as far as it is known), a
      candidate whose nearest road point horizontally is nearer than its own station (by more than the
      road points' spacing)
      belongs to the pass there: within the narrowest width any station has (``width``, the low end of
      ``width_range``, ``width_min`` for Modes 1, 2, 3) that pass's own rays reach it, so this station leaves it
      to them; farther out it stays, at the height of that nearer road. Heights are those under the nearest
      driven station, the rule by which :func:`gdm_ros.metrics.path_frame` scores maps and
      :mod:`gdm_ros.stage1.free_space` keeps the driven volume free. Where no other pass is near, the corridor is
      exactly the flat band. A pass not known yet (the node's future) cannot be left anything: there, as in the
      flat band, the cell stays with the station that reached it first. Nor can a pass imagined before (the node's
      earlier tiles, ``road_takes``): the cells it holds are skipped anyway, and one it does not hold (it gave the
      cell way to a pass that a correction moved since) is this station's, at that road's height, or nobody's.

Tiling: ``s_range`` keeps stations with ``s0 <= s < s1`` (global arc length). Candidates of a station never depend
on ``s_range``, and the fill rays between ``i - 1`` and ``i`` belong to station ``i``, so a corridor split into
tiles, each built with ``skip_keys`` = the keys of the tiles before it, has exactly the centroids of the corridor
built in one go (only the grid node a fill point picks near a tile end may differ).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtr

from gdm_ros.config import CorridorConfig
from gdm_ros.stage1.driven_road import other_pass
from gdm_ros.errors import PathError, PointCloudError
from gdm_ros.stage1.paths import ResampledPath
from gdm_ros.voxels import cell_keys, cells_to_keys, in_sorted

#: Mode 2: number of random Fourier features of the width process
_MODE2_FEATURES = 64
#: Mode 3: returns up to this multiple of ``width_max`` to the side are searched (then clamped to width_max)
_MODE3_LATERAL_REACH = 1.5
#: Mode 3: sparse returns are matched to stations in chunks of this many, to bound memory
_MODE3_CHUNK = 20000


@dataclass(frozen=True)
class Corridor:
    """The stage-1 centroids of a path.

    Attributes:
        centroids: (G, 3) float64 world positions, at road height.
        cell: (G, 2) int64 ``(i, j)``: index ``i`` of the station into ``path`` and signed lateral index ``j``
            (``j * spacing`` = lateral offset, + = left). For a fill point (which lies between grid nodes) the
            nearest free node within two nodes. Unique except where a fill point finds none free, mostly on the
            outside of turns, where the band holds more cells than grid nodes (about 5 % of the nodes of the real
            KITTI 00 path hold two groups), so code that scatters groups onto the ``(i, j)`` grid must accumulate
            (e.g. mean with ``index_add_``) rather than overwrite.
        lateral: (G,) float64 signed lateral offset along the (possibly interpolated) normal [m]: exactly
            ``j * spacing`` for station rays, a multiple of ``spacing / 2`` for fill points.
        height: (G,) float64 centroid height above the road at its station [m] (0: the paper's flat band).
        width_left: (M,) float64 half-width on the left of every station of ``path`` [m].
        width_right: (M,) float64 half-width on the right [m].
        path: the resampled path the stations index into.
        keys: (G,) int64 world cell keys (:func:`gdm_ros.voxels.cell_keys`), unique.
        station: (G,) float64 fractional station of each centroid (``i`` for station rays, between ``i - 1`` and
            ``i`` for fill rays); None means ``cell[:, 0]``.
        emitted: (M,) bool, the stations inside ``s_range``; None means all.
        spacing: the centroid spacing the corridor was built with [m].
        ground_offset: height of the path above the road [m] (``corridor.ground_offset``): the road under
            station ``i`` lies this far under ``path.points[i]``.
    """

    centroids: np.ndarray
    cell: np.ndarray
    lateral: np.ndarray
    height: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray
    path: ResampledPath
    keys: np.ndarray
    station: np.ndarray | None = None
    emitted: np.ndarray | None = None
    spacing: float = 1.0
    ground_offset: float = 0.0

    def __len__(self) -> int:
        return len(self.centroids)

    @property
    def station_position(self) -> np.ndarray:
        """(G,) float64 fractional station of each centroid."""
        return self.cell[:, 0].astype(np.float64) if self.station is None else self.station

    @property
    def emitted_stations(self) -> np.ndarray:
        """Indices into ``path`` of the stations inside ``s_range``."""
        if self.emitted is None:
            return np.arange(len(self.path))
        return np.flatnonzero(self.emitted)


def check_sparse(sparse: np.ndarray | None) -> np.ndarray:
    """Validate sparse returns: None or an (K, 3) finite array (K may be 0); returns float64 (K, 3).

    Raises:
        PointCloudError: wrong shape or non-finite values.
    """
    if sparse is None:
        return np.zeros((0, 3))
    arr = np.asarray(sparse)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PointCloudError(f'sparse returns must be an (K, 3) array of x y z, got shape {arr.shape}')
    if not np.issubdtype(arr.dtype, np.number):
        raise PointCloudError(f'sparse returns must be numbers, got dtype {arr.dtype}')
    arr = arr.astype(np.float64, copy=False)
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise PointCloudError(f'sparse return {bad} is not finite: {arr[bad].tolist()} (drop NaN/inf first)')
    return arr


def build_corridor(path: ResampledPath, cfg: CorridorConfig, sparse: np.ndarray | None,
                   rng: np.random.Generator, s_range: tuple[float, float] | None = None,
                   skip_keys: np.ndarray | None = None, road: np.ndarray | None = None,
                   road_takes: np.ndarray | None = None) -> Corridor:
    """Place the stage-1 centroids around a resampled path.

    Args:
        path: the path resampled every ``cfg.spacing`` metres.
        cfg: corridor settings (mode, widths, ground offset, ...).
        sparse: (K, 3) world sparse returns for Mode 3 (ignored by Modes 1 and 2); None or empty in Mode 3 gives
            the fallback width everywhere.
        rng: draws the Mode 2 width process (unused by Modes 1 and 3).
        s_range: emit only stations with ``s0 <= s < s1`` (global arc length); widths are still computed over the
            whole ``path`` so that context outside the range is used.
        skip_keys: world cell keys already mapped; their cells get no centroid.
        road: (R, 3) world road points under every pass of the drive near the path, densely spaced
            (:func:`gdm_ros.stage1.driven_road.road_under`); cells nearer to another pass than to their own station are
            left to it or take its height (see the module docstring). None: the flat band, first come first served.
        road_takes: (R,) bool, the road points whose pass still lays its own cells (default: all). A cell nearer to
            a pass that does not (one a node imagined before: its cells are in ``skip_keys``) only takes its height.

    Returns:
        The corridor; it may be empty (G = 0) when every cell is skipped or ``s_range`` holds no station.

    Raises:
        PathError: the path is empty or its arrays disagree.
        PointCloudError: ``sparse`` is malformed.
    """
    m = len(path)
    if m == 0:
        raise PathError('the resampled path has no stations')
    if not (len(path.s) == len(path.tangents) == len(path.normals) == m):
        raise PathError('the resampled path arrays have different lengths')
    sparse = check_sparse(sparse) if cfg.mode == 3 else np.zeros((0, 3))
    width_left, width_right = station_widths(path, cfg, sparse, rng)

    emitted = np.ones(m, dtype=bool)
    if s_range is not None:
        s0, s1 = float(s_range[0]), float(s_range[1])
        emitted = (path.s >= s0) & (path.s < s1)
    stations = np.flatnonzero(emitted)

    cand = _candidates(path, width_left, width_right, stations, cfg)
    own_z = cand['z'] - cfg.ground_offset
    order = np.arange(len(own_z))
    if road is not None and len(road):
        own_z, leave = other_pass(cand['xy'], np.abs(cand['lat']), own_z, road, cfg,
                                  half_ray=2 * cand['ray'] + (cand['lat'] > 0), takes=road_takes)
        order = order[~leave]
    keys = cell_keys(cand['xy'], cfg.spacing)
    if skip_keys is not None and len(skip_keys):
        order = order[~np.isin(keys[order], np.asarray(skip_keys, dtype=np.int64))]
    _, first = np.unique(keys[order], return_index=True)
    keep = order[np.sort(first)]  # first come (in path order) wins its cell

    z = own_z[keep]
    centroids = np.concatenate([cand['xy'][keep], z[:, None]], axis=1)
    cell = _grid_cells(cand['station'][keep], cand['lat'][keep] / cfg.spacing, cand['fill'][keep], m)
    return Corridor(centroids=centroids, cell=cell, lateral=cand['lat'][keep],
                    height=np.zeros(len(keep)), width_left=width_left, width_right=width_right, path=path,
                    keys=keys[keep], station=cand['station'][keep], emitted=emitted, spacing=cfg.spacing,
                    ground_offset=float(cfg.ground_offset))


def station_widths(path: ResampledPath, cfg: CorridorConfig, sparse: np.ndarray | None,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Left and right half-widths (M,) of every station for ``cfg.mode`` (see the module docstring).

    Raises:
        PointCloudError: ``sparse`` is malformed (Mode 3).
    """
    m = len(path)
    if cfg.mode == 1:
        return np.full(m, cfg.width), np.full(m, cfg.width)
    if cfg.mode == 2:
        lo, hi = cfg.width_range
        left = _random_profile(path.s, cfg.width_correlation, rng)
        right = _random_profile(path.s, cfg.width_correlation, rng)
        return lo + (hi - lo) * left, lo + (hi - lo) * right
    return _sparse_widths(path, cfg, check_sparse(sparse))


def _random_profile(s: np.ndarray, correlation: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth random function of arc length with a uniform [0, 1] marginal.

    Random Fourier features of a squared-exponential Gaussian process (length scale ``correlation``) give a
    zero-mean, unit-variance smooth process; the normal CDF maps it onto [0, 1] uniformly.
    """
    omega = rng.normal(0.0, 1.0 / correlation, _MODE2_FEATURES)
    phase = rng.uniform(0.0, 2.0 * np.pi, _MODE2_FEATURES)
    g = np.sqrt(2.0 / _MODE2_FEATURES) * np.cos(np.outer(s, omega) + phase).sum(axis=1)
    return ndtr(g)


def _sparse_widths(path: ResampledPath, cfg: CorridorConfig,
                   sparse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = len(path)
    nearest = np.full((2, m), np.inf)  # row 0: left, row 1: right
    reach = _MODE3_LATERAL_REACH * cfg.width_max
    if len(sparse):
        road = path.points[:, 2] - cfg.ground_offset
        tree = cKDTree(path.points[:, :2])
        radius = float(np.hypot(cfg.sparse_window, reach))
        for start in range(0, len(sparse), _MODE3_CHUNK):
            chunk = sparse[start:start + _MODE3_CHUNK]
            pairs = tree.sparse_distance_matrix(cKDTree(chunk[:, :2]), radius, output_type='ndarray')
            if len(pairs) == 0:
                continue
            st, pt = pairs['i'].astype(np.int64), pairs['j'].astype(np.int64)
            d = chunk[pt, :2] - path.points[st, :2]
            along = np.einsum('ij,ij->i', d, path.tangents[st, :2])
            lat = np.einsum('ij,ij->i', d, path.normals[st, :2])
            ok = (np.abs(along) <= cfg.sparse_window) & (np.abs(lat) <= reach)
            if cfg.sparse_width_rule == 'nearest':
                ok &= chunk[pt, 2] - road[st] >= cfg.sparse_min_height
            st, lat = st[ok], lat[ok]
            side = (lat < 0).astype(np.int64)  # a return exactly on the tangent counts as left
            if cfg.sparse_width_rule == 'nearest':
                np.minimum.at(nearest, (side, st), np.abs(lat))
            else:  # 'farthest': the map reaches at least as far as any return seen on that side
                found = np.where(np.isfinite(nearest), nearest, -np.inf)
                np.maximum.at(found, (side, st), np.abs(lat) + cfg.sparse_margin)
                nearest = np.where(np.isfinite(found), found, np.inf)
    widths = []
    for raw in nearest:
        value = np.where(np.isfinite(raw), np.minimum(raw, cfg.width_max), 0.0)
        valid = np.isfinite(raw).astype(np.float64)
        half = int(round(0.5 * cfg.width_smoothing / cfg.spacing))
        if half > 0:
            kernel = np.ones(2 * half + 1)
            total = np.convolve(value * valid, kernel, mode='same')
            count = np.convolve(valid, kernel, mode='same')
        else:
            total, count = value * valid, valid
        smooth = np.where(count > 0.5, total / np.maximum(count, 1e-12), cfg.width)
        widths.append(np.clip(smooth, cfg.width_min, cfg.width_max))
    return widths[0], widths[1]


def _grid_cells(station: np.ndarray, lateral: np.ndarray, fill: np.ndarray, n_stations: int) -> np.ndarray:
    """(G, 2) int64 ``(i, j)`` grid cells: exact for station rays; for fill points the nearest free node.

    A fill point sits between grid nodes (fractional station, half-integer lateral index). It takes the nearest
    node within two nodes that no station ray and no earlier fill point holds, so that the grid stays one group
    per node wherever possible (a grid model scatters groups onto it; a fill point usually exists because a
    station-ray centroid nearby lost its world cell, leaving its node free); only when none is free does it share
    the nearest node.

    The rule is sequential (a fill point's choice depends on the earlier ones' choices) but its choices are the
    one fixed point of "each takes its first candidate that no station ray and no earlier choice holds": iterated
    from nothing taken, the first ``r`` fill points are right after round ``r``, and rounds stop when nothing
    changes. Fill points compete only with their few neighbours, so a handful of rounds settle a whole chunk.
    """
    cell = np.stack([np.rint(station), np.rint(lateral)], axis=1).astype(np.int64)
    idx = np.flatnonzero(fill)
    if len(idx) == 0:
        return cell
    fs, fl = station[idx], lateral[idx]
    steps = np.arange(-1, 3)
    oi = (np.floor(fs)[:, None] + np.repeat(steps, 4)[None, :]).astype(np.int64)
    oj = (np.floor(fl)[:, None] + np.tile(steps, 4)[None, :]).astype(np.int64)
    dist = np.hypot(fs[:, None] - oi, fl[:, None] - oj)
    dist[(oi < 0) | (oi > n_stations - 1)] = np.inf  # only stations of the path
    rank = np.argsort(dist, axis=1, kind='stable')
    oi, oj = np.take_along_axis(oi, rank, 1), np.take_along_axis(oj, rank, 1)
    key = cells_to_keys(np.stack([oi.ravel(), oj.ravel()], axis=1)).reshape(oi.shape)
    free = np.isfinite(np.take_along_axis(dist, rank, 1)) & ~in_sorted(np.unique(cells_to_keys(cell[~fill])),
                                                                        key.ravel()).reshape(key.shape)
    order = np.arange(len(idx))
    choice = np.full(len(idx), -1)  # column of each fill point's node; -1: none free (it shares column 0)
    while True:
        # a node is held by an earlier fill point when the first to choose it comes before this one
        chosen = choice >= 0
        held_keys, first = np.unique(key[order[chosen], choice[chosen]], return_index=True)
        at = np.clip(np.searchsorted(held_keys, key), 0, max(len(held_keys) - 1, 0))
        earlier = np.zeros(key.shape, dtype=bool)
        if len(held_keys):
            earlier = (held_keys[at] == key) & (order[chosen][first][at] < order[:, None])
        open_ = free & ~earlier
        new = np.where(open_.any(axis=1), np.argmax(open_, axis=1), -1)
        if np.array_equal(new, choice):
            break
        choice = new
    pick = np.maximum(choice, 0)
    cell[idx, 0] = oi[order, pick]
    cell[idx, 1] = oj[order, pick]
    return cell


def _candidates(path: ResampledPath, width_left: np.ndarray, width_right: np.ndarray, stations: np.ndarray,
                cfg: CorridorConfig) -> dict[str, np.ndarray]:
    """Every candidate centroid of ``stations`` in priority order: station ray ``i``, then fill rays of ``i``
    (``ray``: the index of its ray, in that order)."""
    sp = cfg.spacing
    heading = np.arctan2(path.normals[:, 1], path.normals[:, 0])

    # Station rays: f = 0 at station i.
    ray_i = stations.astype(np.float64)
    ray_origin = path.points[stations]
    ray_heading = heading[stations]
    ray_wl, ray_wr = width_left[stations], width_right[stations]
    ray_owner = stations.astype(np.int64)
    ray_rank = np.zeros(len(stations), dtype=np.int64)

    # Fill rays between stations i-1 and i, owned by i, enough that neighbouring rays are <= sp/2 apart
    # at the outer edge of the wider side.
    seg = stations[stations > 0]
    if len(seg):
        a, b = seg - 1, seg
        dtheta = np.angle(np.exp(1j * (heading[b] - heading[a])))
        d_o = path.points[b, :2] - path.points[a, :2]
        n_a, n_b = path.normals[a, :2], path.normals[b, :2]
        wl = np.maximum(width_left[a], width_left[b])
        wr = np.maximum(width_right[a], width_right[b])
        gap = np.maximum(np.linalg.norm(d_o + wl[:, None] * (n_b - n_a), axis=1),
                         np.linalg.norm(d_o - wr[:, None] * (n_b - n_a), axis=1))
        if not np.isfinite(gap).all():  # a NaN here would become a garbage count (and a crash) below
            raise PathError('the path has non-finite normals; it cannot be laid out')
        count = np.clip(np.ceil(gap / (0.5 * sp) - 1e-9).astype(np.int64) - 1, 1, None)
        owner = np.repeat(b, count)
        k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + 1
        f = k / np.repeat(count + 1, count)
        pa, pb = path.points[np.repeat(a, count)], path.points[owner]
        fill_origin = pa + f[:, None] * (pb - pa)
        fill_heading = heading[np.repeat(a, count)] + f * np.repeat(dtheta, count)
        wla, wlb = width_left[np.repeat(a, count)], width_left[owner]
        wra, wrb = width_right[np.repeat(a, count)], width_right[owner]
        ray_i = np.concatenate([ray_i, owner - 1 + f])
        ray_origin = np.concatenate([ray_origin, fill_origin])
        ray_heading = np.concatenate([ray_heading, fill_heading])
        ray_wl = np.concatenate([ray_wl, wla + f * (wlb - wla)])
        ray_wr = np.concatenate([ray_wr, wra + f * (wrb - wra)])
        ray_owner = np.concatenate([ray_owner, owner])
        ray_rank = np.concatenate([ray_rank, k])

    # Path order: by owning station, its own ray first, then its fill rays in order.
    order = np.lexsort((ray_rank, ray_owner))
    ray_i, ray_origin, ray_heading = ray_i[order], ray_origin[order], ray_heading[order]
    ray_wl, ray_wr = ray_wl[order], ray_wr[order]

    # Station rays step sp across; fill rays sp/2, so that station and fill points together form a lattice of
    # at most sp/2 x sp/2 whose covering radius (0.35 sp) is below half a cell: every swept cell gets a point.
    # Fill points reach no farther than the station rays (whole cells), so the band is as wide as the lattice.
    step = np.where(ray_rank[order] == 0, sp, 0.5 * sp)
    n_left = np.rint(np.floor(ray_wl / sp + 1e-9) * sp / step).astype(np.int64)
    n_right = np.rint(np.floor(ray_wr / sp + 1e-9) * sp / step).astype(np.int64)
    per_ray = n_left + n_right + 1
    ray = np.repeat(np.arange(len(ray_i)), per_ray)
    lat = (np.arange(per_ray.sum()) - np.repeat(np.cumsum(per_ray) - per_ray, per_ray) - n_right[ray]) * step[ray]
    normal = np.stack([np.cos(ray_heading[ray]), np.sin(ray_heading[ray])], axis=1)
    xy = ray_origin[ray, :2] + lat[:, None] * normal
    station = ray_i[ray]
    return {'xy': xy, 'z': ray_origin[ray, 2], 'lat': lat, 'station': station, 'fill': (ray_rank[order] > 0)[ray],
            'ray': ray}
