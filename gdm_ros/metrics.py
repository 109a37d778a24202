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
its 1-D Wasserstein distance to the ground truth's.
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
    distance, idx = cKDTree(stations.points[:, :2]).query(pts[:, :2], k=1, workers=-1)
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
    """

    swept_volume: float
    road_share: float
    height_bands: tuple[float, ...]
    height_w1: float | None

    @property
    def above_3m(self) -> float:
        """Share of the points 3 m or more above the road."""
        return float(sum(self.height_bands[3:]))

    def as_dict(self) -> dict[str, float | None]:
        """Flat JSON-friendly form: ``swept_volume``, ``road_share``, ``above_3m``, ``height_w1`` and
        ``height_band_<k>`` for each band k (0 lowest)."""
        out: dict[str, float | None] = {'swept_volume': self.swept_volume, 'road_share': self.road_share,
                                        'above_3m': self.above_3m, 'height_w1': self.height_w1}
        out.update({f'height_band_{k}': v for k, v in enumerate(self.height_bands)})
        return out


def plausibility(points: np.ndarray, path: np.ndarray, ground_offset: float, reference: np.ndarray | None = None,
                 *, half_width: float = 1.5, height: float = 2.5, near_path: float = 3.0,
                 road_band: float = 0.5) -> Plausibility:
    """Swept-volume occupancy, road share at the path and height profile of a map.

    Args:
        points: (N, 3) world points of the map.
        path: (M, 3) world positions of the pose frame along the driven path.
        ground_offset: height of the pose frame above the road [m].
        reference: (R, 3) ground-truth points whose heights the Wasserstein distance compares against.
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
    w1 = None
    if reference is not None:
        w1 = float(wasserstein_distance(h, height_above_road(reference, path, ground_offset)))
    return Plausibility(swept_volume=swept, road_share=road, height_bands=bands, height_w1=w1)
