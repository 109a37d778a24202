"""Map-quality metrics: the paper's Table I (Chamfer distance, voxel IoU at 6, 4 and 2 m) and plausibility.

* Chamfer distance (CD), in metres: ``(mean_g min_p |g - p| + mean_p min_g |p - g|) / 2`` over the ground-truth
  points ``g`` and generated points ``p``, Euclidean, nearest neighbours by :class:`scipy.spatial.cKDTree`.
* IoU at voxel size ``v``: ``|G & P| / |G | P|`` where ``G`` and ``P`` are the *sets* of occupied voxels
  ``floor(x / v)`` of the whole map. The sets are kept sparse as unique integer keys; no dense grid is built, so
  the result does not depend on a crop window (the trap LiDiff's dense +-50 m histogram fell into) and large maps
  cost memory proportional to their occupied voxels only. A value in [0, 1].

Plausibility, measured against the driven path (:func:`plausibility`), for what CD and IoU average away (points
where the vehicle itself drove, a road buried under facade points): the share of points inside the volume the
vehicle swept, the share of the points near the path that lie on the road, the height profile above the road and
its 1-D Wasserstein distance to the ground truth's; and the layout, for a map that stands at street heights but
in the training street's places: the same distance for the lateral distances of the points above the road (where
structure stands), the share of towers over the street and the share of isolated points (floaters).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import wasserstein_distance

from gdm_ros.errors import PointCloudError
from gdm_ros.stage1.paths import resample_path
from gdm_ros.voxels import occupied_keys, voxel_indices, voxel_rows

#: voxel sizes of the paper's IoU columns [m]
IOU_VOXELS = (6.0, 4.0, 2.0)


def _cloud(points: np.ndarray, name: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PointCloudError(f'{name} must be an (N, 3) array, got shape {pts.shape}')
    if len(pts) == 0:
        raise PointCloudError(f'{name} is empty: metrics need at least one point on each side')
    if not np.isfinite(pts).all():
        raise PointCloudError(f'{name} holds non-finite coordinates')
    return pts


def nearest_distances(reference: np.ndarray, query: np.ndarray) -> np.ndarray:
    """(Q,) distance of every ``query`` point to its nearest ``reference`` point [m] (the Fig. 5 error colours).

    Raises:
        PointCloudError: either cloud is empty or malformed.
    """
    ref = _cloud(reference, 'reference')
    qry = _cloud(query, 'query')
    dist, _ = cKDTree(ref).query(qry, k=1, workers=-1)
    return dist


def chamfer_distance(gt: np.ndarray, gen: np.ndarray) -> float:
    """Symmetric Chamfer distance ``(mean GT->gen + mean gen->GT) / 2`` [m].

    Raises:
        PointCloudError: either cloud is empty or malformed.
    """
    return float(np.mean(chamfer_terms(gt, gen)))


def chamfer_terms(gt: np.ndarray, gen: np.ndarray) -> tuple[float, float]:
    """The two directed terms: mean nearest distance GT->generated and generated->GT [m]."""
    g = _cloud(gt, 'ground truth')
    p = _cloud(gen, 'generated map')
    return float(nearest_distances(p, g).mean()), float(nearest_distances(g, p).mean())


def iou(gt: np.ndarray, gen: np.ndarray, voxel: float) -> float:
    """``|G & P| / |G | P|`` over the sparse sets of occupied voxels ``floor(x / voxel)`` (in [0, 1]).

    Raises:
        PointCloudError: either cloud is empty or malformed, or ``voxel`` is not positive.
    """
    ig = voxel_indices(_cloud(gt, 'ground truth'), voxel)
    ip = voxel_indices(_cloud(gen, 'generated map'), voxel)
    base = np.minimum(ig.min(axis=0), ip.min(axis=0))
    kg, kp = occupied_keys(ig, base), occupied_keys(ip, base)
    if kg.dtype != kp.dtype:  # one fits in packed int64, the other does not: compare both as rows
        kg, kp = np.unique(voxel_rows(ig - base)), np.unique(voxel_rows(ip - base))
    inter = len(np.intersect1d(kg, kp, assume_unique=True))
    return inter / float(len(kg) + len(kp) - inter)


def evaluate(gt: np.ndarray, gen: np.ndarray, voxels: tuple[float, ...] = IOU_VOXELS) -> dict[str, float]:
    """Table I metrics of a generated map against the ground truth.

    Returns:
        ``{'cd': ..., 'cd_gt_to_gen': ..., 'cd_gen_to_gt': ..., 'iou_6': ..., 'iou_4': ..., 'iou_2': ...}``
        (CD terms in metres, IoU in [0, 1]; one ``iou_<v>`` per voxel size, ``<v>`` written without ``.0``).

    Raises:
        PointCloudError: either cloud is empty or malformed.
    """
    g = _cloud(gt, 'ground truth')
    p = _cloud(gen, 'generated map')
    to_gen, to_gt = chamfer_terms(g, p)
    out = {'cd': 0.5 * (to_gen + to_gt), 'cd_gt_to_gen': to_gen, 'cd_gen_to_gt': to_gt}
    for v in voxels:
        out[f'iou_{v:g}'] = iou(g, p, v)
    return out


# --- plausibility: is the map free where the vehicle drove, and does it stand at street heights? ---

#: Spacing of the path stations that heights and horizontal distances are measured to [m]: a point's horizontal
#: distance to the nearest station exceeds its distance to the polyline by at most half of it.
STATION_SPACING = 0.25
#: Edges of the height profile's bands [m above the road]: below -0.5, -0.5..0.5, 0.5..3, 3..10, above 10.
HEIGHT_BAND_EDGES = (-0.5, 0.5, 3.0, 10.0)
HEIGHT_BAND_NAMES = ('below -0.5 m', '-0.5..0.5 m', '0.5..3 m', '3..10 m', 'above 10 m')
#: A point higher than this above the road is structure (not road) for the lateral W1 [m].
LATERAL_ABOVE_ROAD = 1.0
#: A point higher than this above the road [m] and within :data:`TOWER_RADIUS` of the path (horizontally) is a
#: tower over the street: a real street has open sky there, the training street's tall crowns and facades do not.
TOWER_HEIGHT = 12.0
TOWER_RADIUS = 10.0
#: A point whose nearest other point is farther than this is isolated (a floater) [m].
ISOLATED_DISTANCE = 2.0


@dataclass(frozen=True)
class PathFrame:
    """Where points stand relative to a driven path, each measured at its nearest path station.

    Attributes:
        height: (N,) height above the road: z minus (the station's pose height minus the ground offset) [m].
        lateral: (N,) signed horizontal offset along the station's left normal [m] (left of travel positive).
        distance: (N,) horizontal distance to the station [m].
    """

    height: np.ndarray
    lateral: np.ndarray
    distance: np.ndarray


def path_frame(points: np.ndarray, path: np.ndarray, ground_offset: float,
               spacing: float = STATION_SPACING) -> PathFrame:
    """Height above the road and horizontal position of each point relative to the path.

    The path is resampled every ``spacing`` metres (:func:`gdm_ros.stage1.paths.resample_path`) and each point is
    measured at its nearest station (horizontally, by :class:`scipy.spatial.cKDTree`), so that hilly drives use
    the road under the point, not the road at the start.

    Args:
        points: (N, 3) world points.
        path: (M, 3) world positions of the pose frame in driving order.
        ground_offset: height of the pose frame above the road [m].
        spacing: station spacing [m].

    Raises:
        PointCloudError: ``points`` is empty or malformed.
        PathError: the path is malformed or shorter than one ``spacing``.
    """
    pts = _cloud(points, 'points')
    stations = resample_path(path, spacing=spacing)
    # one worker: gdm_imagine scores every chunk with this, and a Ctrl-C that lands while cKDTree's worker threads
    # run unwinds the main thread under them (a segfault, about one interrupt in ten here)
    distance, idx = cKDTree(stations.points[:, :2]).query(pts[:, :2], k=1)
    offset = pts[:, :2] - stations.points[idx, :2]
    lateral = np.einsum('ij,ij->i', offset, stations.normals[idx, :2])
    height = pts[:, 2] - (stations.points[idx, 2] - ground_offset)
    return PathFrame(height=height, lateral=lateral, distance=distance)


def height_above_road(points: np.ndarray, path: np.ndarray, ground_offset: float) -> np.ndarray:
    """(N,) height of each point above the road under its nearest path station [m] (see :func:`path_frame`).

    Raises:
        PointCloudError: ``points`` is empty or malformed.
        PathError: the path is malformed or too short.
    """
    return path_frame(points, path, ground_offset).height


@dataclass(frozen=True)
class Plausibility:
    """Plausibility of a map around the path it was made for.

    Attributes:
        swept_volume: share of the points inside the volume the vehicle swept: within its half width of the path
            horizontally and between 0.3 m and its height above the road (a real map has none there).
        road_share: of the points within ``near_path`` metres of the path, the share within 0.5 m of the road;
            NaN when no point is that near.
        height_bands: shares of the points in the bands of :data:`HEIGHT_BAND_NAMES` (they sum to 1).
        height_w1: 1-D Wasserstein distance between the map's and the reference's heights above the road [m];
            None when no reference was given.
        lateral_w1: 1-D Wasserstein distance between the horizontal distances from the path of the map's and the
            reference's points more than :data:`LATERAL_ABOVE_ROAD` above the road [m]; None when no reference
            was given, NaN when either side has no such point.
        towers_share: share of all points more than :data:`TOWER_HEIGHT` above the road within
            :data:`TOWER_RADIUS` of the path.
        isolated_share: share of the points whose nearest other point is farther than :data:`ISOLATED_DISTANCE`.
    """

    swept_volume: float
    road_share: float
    height_bands: tuple[float, ...]
    height_w1: float | None
    lateral_w1: float | None
    towers_share: float
    isolated_share: float

    @property
    def above_3m(self) -> float:
        """Share of the points 3 m or more above the road."""
        return float(sum(self.height_bands[3:]))

    def as_dict(self) -> dict[str, float | None]:
        """Flat JSON-friendly form: ``swept_volume``, ``road_share``, ``above_3m``, ``height_w1``,
        ``lateral_w1``, ``towers_share``, ``isolated_share`` and ``height_band_<k>`` for each band k (0 lowest)."""
        out: dict[str, float | None] = {'swept_volume': self.swept_volume, 'road_share': self.road_share,
                                        'above_3m': self.above_3m, 'height_w1': self.height_w1,
                                        'lateral_w1': self.lateral_w1, 'towers_share': self.towers_share,
                                        'isolated_share': self.isolated_share}
        out.update({f'height_band_{k}': v for k, v in enumerate(self.height_bands)})
        return out


def plausibility(points: np.ndarray, path: np.ndarray, ground_offset: float, reference: np.ndarray | None = None,
                 *, half_width: float = 1.5, height: float = 2.5, near_path: float = 3.0,
                 road_band: float = 0.5) -> Plausibility:
    """Swept-volume occupancy, road share at the path, height profile and layout of a map.

    Args:
        points: (N, 3) world points of the map.
        path: (M, 3) world positions of the pose frame along the driven path.
        ground_offset: height of the pose frame above the road [m].
        reference: (R, 3) ground-truth points whose heights and lateral distances the Wasserstein distances
            compare against.
        half_width: half of the vehicle's width [m] (``vehicle.half_width``).
        height: the vehicle's height above the road [m] (``vehicle.height``).
        near_path: horizontal distance from the path within which the road share is measured [m].
        road_band: a point within this height of the road counts as on the road [m].

    Raises:
        PointCloudError: a cloud is empty or malformed, or ``height`` is not above the 0.3 m floor.
        PathError: the path is malformed or too short.
    """
    if not height > 0.3:
        raise PointCloudError(f'the vehicle height must be above 0.3 m, got {height}')
    frame = path_frame(points, path, ground_offset)
    h, d = frame.height, frame.distance
    swept = float(np.mean((d <= half_width) & (h >= 0.3) & (h <= height)))
    near = d <= near_path
    road = float(np.mean(np.abs(h[near]) <= road_band)) if near.any() else float('nan')
    band = np.searchsorted(np.asarray(HEIGHT_BAND_EDGES), h, side='right')
    bands = tuple(float(c) / len(h) for c in np.bincount(band, minlength=len(HEIGHT_BAND_EDGES) + 1))
    w1 = lateral = None
    if reference is not None:
        ref = path_frame(reference, path, ground_offset)
        w1 = float(wasserstein_distance(h, ref.height))
        lateral = lateral_w1(frame, ref)
    return Plausibility(swept_volume=swept, road_share=road, height_bands=bands, height_w1=w1, lateral_w1=lateral,
                        towers_share=towers_share(frame), isolated_share=isolated_share(points))


def lateral_w1(frame: PathFrame, reference: PathFrame, above: float = LATERAL_ABOVE_ROAD) -> float:
    """1-D Wasserstein distance between the horizontal distances from the path of the points more than ``above``
    metres above the road in ``frame`` and in ``reference`` [m]; NaN when either has no such point (there is no
    structure to place, so no distance, rather than an error)."""
    ours, theirs = frame.distance[frame.height > above], reference.distance[reference.height > above]
    if not len(ours) or not len(theirs):
        return float('nan')
    return float(wasserstein_distance(ours, theirs))


def towers_share(frame: PathFrame, height: float = TOWER_HEIGHT, radius: float = TOWER_RADIUS) -> float:
    """Share of all the points of ``frame`` more than ``height`` above the road and within ``radius`` of the path
    horizontally."""
    return float(np.mean((frame.height > height) & (frame.distance <= radius))) if len(frame.height) else 0.0


def isolated_points(points: np.ndarray, context: np.ndarray | None = None,
                    distance: float = ISOLATED_DISTANCE) -> np.ndarray:
    """(N,) bool: the points whose nearest other point (of ``points`` and ``context``) is farther than
    ``distance``.

    The neighbour search stops at ``distance`` (:class:`scipy.spatial.cKDTree` with ``distance_upper_bound``), so
    that a dense map costs one short search per point however far its floaters are.

    Raises:
        PointCloudError: ``points`` or ``context`` is empty or malformed, or ``distance`` is not positive.
    """
    pts = _cloud(points, 'points')
    if not distance > 0:
        raise PointCloudError(f'the isolation distance must be positive, got {distance}')
    every = pts if context is None or not len(context) else np.concatenate([pts, _cloud(context, 'context')])
    # The bound is inclusive of ``distance`` itself: a neighbour at exactly that distance is not "farther".
    bound = float(np.nextafter(distance, np.inf))
    dist, _ = cKDTree(every).query(pts, k=2, distance_upper_bound=bound)  # one worker: see path_frame
    return dist[:, 1] > distance  # column 0 is the point itself (or a duplicate of it, at 0 m)


def isolated_share(points: np.ndarray, distance: float = ISOLATED_DISTANCE) -> float:
    """Share of the points whose nearest other point is farther than ``distance`` [m].

    Raises:
        PointCloudError: ``points`` is empty or malformed, or ``distance`` is not positive.
    """
    return float(np.mean(isolated_points(points, distance=distance)))


class LayoutTally:
    """The towers and isolated shares of a map that is made chunk by chunk, holding three chunks at a time.

    Each chunk's heights are measured against its own stretch of path (with the chunk's margin: a point's nearest
    station lies there unless the drive passes it again farther along), and its points' neighbours are searched in
    the chunk and the chunks just before and after it. Where a drive comes back near a street it passed chunks
    earlier, a point there may therefore count as isolated although the other pass's points lie within reach, or
    miss the towers share for standing nearer the other pass: elsewhere both equal the whole map's.
    """

    def __init__(self, ground_offset: float) -> None:
        """Nothing counted yet; ``ground_offset``: height of the pose frame above the road [m]."""
        self.ground_offset = ground_offset
        self.points = 0
        self.towers = 0
        self.isolated = 0
        self._previous = np.zeros((0, 3))
        self._pending: np.ndarray | None = None

    def add(self, points: np.ndarray, path: np.ndarray) -> None:
        """Count one chunk's points against ``path`` (the chunk's stretch of the driven path, pose frame).

        Raises:
            PointCloudError: ``points`` is malformed.
            PathError: ``path`` is malformed or too short.
        """
        if not len(points):
            return
        pts = _cloud(points, 'points')
        frame = path_frame(pts, path, self.ground_offset)
        self.towers += int(np.sum((frame.height > TOWER_HEIGHT) & (frame.distance <= TOWER_RADIUS)))
        self.points += len(pts)
        if self._pending is not None:
            self._settle(np.concatenate([self._previous, pts]))
        self._pending = pts

    def shares(self) -> tuple[float, float]:
        """(towers share, isolated share) of every point added; NaN for both before any point."""
        if self._pending is not None:
            self._settle(self._previous)
        if not self.points:
            return float('nan'), float('nan')
        return self.towers / self.points, self.isolated / self.points

    def _settle(self, context: np.ndarray) -> None:
        if self._pending is None:
            return
        self.isolated += int(np.sum(isolated_points(self._pending, context)))
        self._previous, self._pending = self._pending, None
