"""Map-quality metrics of the paper's Table I: Chamfer distance and voxel IoU at 6, 4 and 2 m.

* Chamfer distance (CD), in metres: ``(mean_g min_p |g - p| + mean_p min_g |p - g|) / 2`` over the ground-truth
  points ``g`` and generated points ``p``, Euclidean, nearest neighbours by :class:`scipy.spatial.cKDTree`.
* IoU at voxel size ``v``: ``|G & P| / |G | P|`` where ``G`` and ``P`` are the *sets* of occupied voxels
  ``floor(x / v)`` of the whole map. The sets are kept sparse as unique integer keys; no dense grid is built, so
  the result does not depend on a crop window (the trap LiDiff's dense +-50 m histogram fell into) and large maps
  cost memory proportional to their occupied voxels only. A value in [0, 1].
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.errors import PointCloudError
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
