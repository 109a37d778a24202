"""The road the vehicle drove: the road points under its passes, and which pass a place belongs to.

A drive comes back: along a parallel street, across itself, round a loop, on the inner side of a tight turn.
Stage 1 (:mod:`gdm_ros.stage1.corridor`), the driven-volume rule (:mod:`gdm_ros.stage1.free_space`) and the node's
revisits
(:mod:`gdm_ros.online.revisits`) all measure a place against the road under the *nearest* driven station of any
pass, the rule by which :func:`gdm_ros.metrics.path_frame` scores maps. This module holds that road (the passes of
a drive near a tile, densified to :data:`ROAD_STEP`) and the tests on it. Pure numpy (no torch: stage 1 uses it).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.config import CorridorConfig

#: Spacing of the road points [m]: the driven volume's edge between two stations must not fall between them
ROAD_STEP = 0.25
#: Another pass takes a place when its road is nearer than the own station by more than this [m]: the spacing of
#: the road points; a smaller difference is within their discretisation (a crossing)
NEARER_BY = ROAD_STEP


def road_under(passes: list[np.ndarray], ground_offset: float, step: float = ROAD_STEP) -> np.ndarray:
    """The road under one or more driven polylines, densified to ``step``: (D, 3) world points.

    Args:
        passes: each an (M, 3) stretch of consecutive pose-frame positions (a stretch of one point is kept as is).
        ground_offset: height of the pose frame above the road [m].
        step: the largest distance between consecutive road points [m].
    """
    out = []
    for line in passes:
        line = np.asarray(line, dtype=np.float64).reshape(-1, 3)
        if len(line) < 2:
            out.append(line)
            continue
        seg = np.diff(line, axis=0)
        pieces = np.maximum(1, np.ceil(np.linalg.norm(seg[:, :2], axis=1) / step)).astype(np.int64)
        start = np.repeat(np.arange(len(seg)), pieces)
        frac = (np.arange(int(pieces.sum())) - np.repeat(np.cumsum(pieces) - pieces, pieces)) / pieces[start]
        out.append(np.concatenate([line[start] + frac[:, None] * seg[start], line[-1:]]))
    road = np.concatenate(out) if out else np.zeros((0, 3))
    return road - np.array([0.0, 0.0, ground_offset])


def passes_near(positions: np.ndarray, lo_xy: np.ndarray, hi_xy: np.ndarray, max_step: float) -> list[np.ndarray]:
    """The stretches of a driven polyline inside an x-y box, as consecutive runs (one per pass through the box).

    Args:
        positions: (N, 3) pose-frame positions in driving order.
        lo_xy: (2,) lower corner of the box.
        hi_xy: (2,) upper corner.
        max_step: a step longer than this between consecutive positions is not road (a relocalisation jump, a
            gap in the input) and splits the run [m].
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    inside = np.all((positions[:, :2] >= lo_xy) & (positions[:, :2] <= hi_xy), axis=1)
    index = np.flatnonzero(inside)
    if not len(index):
        return []
    steps = np.linalg.norm(np.diff(positions[index, :2], axis=0), axis=1)
    breaks = np.flatnonzero((np.diff(index) > 1) | (steps > max_step)) + 1
    return [positions[run] for run in np.split(index, breaks)]


def road_beside(road: np.ndarray, index: np.ndarray, xy: np.ndarray, beyond: float,
                step: float = ROAD_STEP) -> np.ndarray:
    """(K,) bool: whether each position ``xy`` lies beside the pass of its nearest road point ``index``.

    A cell past the end of a pass (the drive's start or end, a jump) by more than ``beyond`` metres lies on none of
    that pass's rays: leaving it to that pass would leave a hole. ``road`` holds the passes one after another,
    each densified to ``step`` (:func:`road_under`), so a road point is inside its pass when the
    points before and after it in the array are that close; at an end, the position is beside when it lies no more
    than ``beyond`` past it along the last step. ``index`` may be ``len(road)`` (no point found): False.
    """
    n = len(road)
    index = np.asarray(index, dtype=np.int64)
    found, at = index < n, np.clip(index, 0, max(n - 1, 0))
    before, after = np.clip(at - 1, 0, n - 1), np.clip(at + 1, 0, n - 1)
    has_before = (at > 0) & (np.linalg.norm(road[at, :2] - road[before, :2], axis=1) <= 2.0 * step)
    has_after = (at < n - 1) & (np.linalg.norm(road[at, :2] - road[after, :2], axis=1) <= 2.0 * step)
    outward = road[at, :2] - road[np.where(has_before, before, after), :2]  # out of the pass at an end
    length = np.maximum(np.linalg.norm(outward, axis=1), 1e-12)
    past = np.einsum('ij,ij->i', np.asarray(xy, dtype=np.float64)[:, :2] - road[at, :2], outward) / length
    at_end = has_before ^ has_after
    return found & ((has_before & has_after) | (at_end & (past <= beyond)))


def narrowest_width(cfg: CorridorConfig) -> float:
    """The half-width that every station of ``cfg.mode`` reaches on both sides [m]."""
    return {1: cfg.width, 2: cfg.width_range[0]}.get(cfg.mode, cfg.width_min)


def farthest_centroid(cfg: CorridorConfig) -> float:
    """The farthest a centroid can lie from its station in any mode, fill rays included [m]."""
    return max(cfg.width, cfg.width_range[1], cfg.width_max) + 2.0 * cfg.spacing


def other_pass(xy: np.ndarray, lateral: np.ndarray, own_z: np.ndarray, road: np.ndarray, cfg: CorridorConfig,
               half_ray: np.ndarray | None = None, takes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stage 1's candidates nearer to another pass (:mod:`gdm_ros.stage1.corridor`): ``(heights, left to that pass)``.

    Along one side of a ray (a straight line out of its origin) the test can only turn true once, outwards: the
    distance to the road changes by at most a metre a metre, the own distance grows by exactly one, so
    ``road distance - own distance`` never grows. Where the outermost candidate of a half-ray is not nearer to
    another pass, no candidate on it is: on a drive that does not come back, one query a half-ray instead of one a
    candidate (stage 1's largest cost). On the half-rays whose outermost one is, bisection finds the first that is
    nearer, and only the candidates from there outwards are looked at (they need their road point).

    Args:
        xy: (C, 2) candidate positions; ``lateral``: (C,) their distance from their own station [m].
        own_z: (C,) road height at their own station; ``road``: (R, 3) road points under every pass near the path.
        cfg: the corridor settings (the narrowest width and the spacing).
        half_ray: (C,) int, the half-ray of each candidate: those with one id lie on one straight line out of one
            origin, each ``lateral`` metres from it; None: every candidate is looked at.
        takes: (R,) bool, the road points whose pass lays its own cells yet (default: all): a candidate nearer to
            another is left only to one of those.
    """
    road = np.asarray(road, dtype=np.float64).reshape(-1, 3)
    if not len(xy):
        return own_z, np.zeros(0, dtype=bool)
    xy, lateral = np.asarray(xy, dtype=np.float64), np.asarray(lateral, dtype=np.float64)
    tree, reach, beyond = cKDTree(road[:, :2]), narrowest_width(cfg) - 0.5 * cfg.spacing, 0.5 * cfg.spacing
    look = np.arange(len(xy))
    if half_ray is not None:
        half = np.asarray(half_ray, dtype=np.int64)
        order = np.lexsort((lateral, half))  # each half-ray's candidates together, from its origin outwards
        ends = np.concatenate([np.flatnonzero(np.diff(half[order])), [len(order) - 1]])
        starts = np.concatenate([[0], ends[:-1] + 1])
        reached = _nearer(tree, xy[order[ends]], lateral[order[ends]])[0]
        first = _first_nearer(tree, xy, lateral, order, starts[reached], ends[reached])
        count = ends[reached] - first + 1
        look = order[np.repeat(first - np.cumsum(count) + count, count) + np.arange(int(count.sum()))]
    heights, leave = np.array(own_z, dtype=np.float64), np.zeros(len(xy), dtype=bool)
    if len(look):
        nearer, left, road_z, index = nearer_road(tree, road, xy[look], lateral[look], reach, beyond)
        heights[look] = np.where(nearer, road_z, heights[look])
        if takes is not None:
            left &= np.asarray(takes, dtype=bool)[np.minimum(index, len(road) - 1)]
        leave[look] = left
    return heights, leave


def _first_nearer(tree: cKDTree, xy: np.ndarray, lateral: np.ndarray, order: np.ndarray, starts: np.ndarray,
                  ends: np.ndarray) -> np.ndarray:
    """Each half-ray's first position in ``order`` that is nearer to another pass, by bisection.

    Half-ray ``i`` holds ``order[starts[i]:ends[i] + 1]``, inwards to outwards, and its outermost candidate is nearer
    to another pass; the test turns true once along it (:func:`other_pass`), so a round of one query a half-ray
    halves every half-ray's unknown stretch.
    """
    lo, hi = starts - 1, ends.copy()  # lo: the last known not nearer (or before the start); hi: the first known nearer
    while True:
        open_ = np.flatnonzero(hi - lo > 1)
        if not len(open_):
            return hi
        mid = (lo[open_] + hi[open_]) // 2
        nearer = _nearer(tree, xy[order[mid]], lateral[order[mid]])[0]
        hi[open_[nearer]] = mid[nearer]
        lo[open_[~nearer]] = mid[~nearer]


def _nearer(tree: cKDTree, xy: np.ndarray, own: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K,) bool, whether each place's nearest road point is nearer than its own station by more than
    :data:`NEARER_BY`, with that point's distance and index (inf and ``len(road)`` where none lies within ``own``)."""
    distance, index = tree.query(xy[:, :2], k=1, distance_upper_bound=float(np.max(own)))
    return distance < own - NEARER_BY, distance, index  # inf (no road within reach) compares False


def nearer_road(tree: cKDTree, road: np.ndarray, xy: np.ndarray, own: np.ndarray, reach: float,
                beyond: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rule stage 1 and revisits share: which places belong to another pass than their own.

    Args:
        tree: a KD-tree of ``road[:, :2]``; ``road``: (R, 3) road points under the passes (:func:`road_under`).
        xy: (K, 2+) places; ``own``: (K,) their distance from their own station [m].
        reach: a place nearer to the other pass than this is left to it (its rays reach it) [m].
        beyond: ... when beside that pass, not more than this past one of its ends (:func:`road_beside`) [m].

    Returns:
        ``(nearer, leave, road_z, index)``: whose nearest road point is nearer than their own station by more than
        :data:`NEARER_BY`; which of those are left to that pass; the height of that road point; its index
        (``len(road)`` where none lies within ``own``).
    """
    xy = np.asarray(xy, dtype=np.float64)[:, :2]
    nearer, distance, index = _nearer(tree, xy, own)
    leave = nearer & (distance <= reach) & road_beside(road, index, xy, beyond)
    return nearer, leave, road[np.minimum(index, len(road) - 1), 2], index
