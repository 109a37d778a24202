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

#: voxel sizes of the paper's IoU columns [m]
IOU_VOXELS = (6.0, 4.0, 2.0)
_BITS = 21  # per axis when three voxel indices are packed into one int64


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


def voxel_keys(points: np.ndarray, voxel: float, base: np.ndarray | None = None) -> np.ndarray:
    """Sorted unique keys of the voxels ``floor(x / voxel)`` that ``points`` occupy.

    The integer voxel indices, minus ``base`` (an integer (3,) offset, default their own minimum), are packed into
    one int64 when they fit in 21 bits per axis (2 million voxels, e.g. 4,000 km at 2 m), else kept as rows of a
    structured (i, j, k) int64 array; either way two clouds keyed with the same ``base`` can be intersected with
    :func:`numpy.intersect1d`. The offset only moves the keys, never the voxel boundaries.

    Raises:
        PointCloudError: ``voxel`` is not positive, or the cloud is empty or malformed.
    """
    return _keys(_voxel_index(_cloud(points, 'points'), voxel), base)


def _voxel_index(pts: np.ndarray, voxel: float) -> np.ndarray:
    if not voxel > 0:
        raise PointCloudError(f'voxel size must be positive, got {voxel}')
    return np.floor(pts / voxel).astype(np.int64)


def _keys(idx: np.ndarray, base: np.ndarray | None) -> np.ndarray:
    idx = idx - (idx.min(axis=0) if base is None else np.asarray(base, dtype=np.int64))
    if (idx.min(axis=0) >= 0).all() and (idx.max(axis=0) < (1 << _BITS)).all():
        return np.unique((idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2])
    return np.unique(_rows(idx))


def _rows(idx: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(idx).view(np.dtype([('i', np.int64), ('j', np.int64), ('k', np.int64)])).reshape(-1)


def iou(gt: np.ndarray, gen: np.ndarray, voxel: float) -> float:
    """``|G & P| / |G | P|`` over the sparse sets of occupied voxels ``floor(x / voxel)`` (in [0, 1]).

    Raises:
        PointCloudError: either cloud is empty or malformed, or ``voxel`` is not positive.
    """
    ig = _voxel_index(_cloud(gt, 'ground truth'), voxel)
    ip = _voxel_index(_cloud(gen, 'generated map'), voxel)
    base = np.minimum(ig.min(axis=0), ip.min(axis=0))
    kg, kp = _keys(ig, base), _keys(ip, base)
    if kg.dtype != kp.dtype:  # one fits in packed int64, the other does not: compare both as rows
        kg, kp = np.unique(_rows(ig - base)), np.unique(_rows(ip - base))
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
