"""Groups of points on the path-aligned corridor grid, defined the same way for training and for generation.

The choice (paper Sec. III-B leaves the partition open):
    A ground-truth block is partitioned by the **stage-1 corridor of its own path**: stage 1
    (:func:`gdm_ros.stage1.corridor.build_corridor`) is run on the block path exactly as at inference, and every point
    joins the group of its nearest centroid in x-y (points more than ``1.5 * spacing`` from every centroid lie
    outside the corridor and are dropped: generation never creates them). The centroids sit on the path-aligned
    grid, one per metre along each normal of the 1 m stations of the resampled path, so on a straight stretch a
    point's group is exactly the cell ``(station, round(lateral / spacing))`` of its nearest station and signed
    lateral offset (:func:`path_coordinates`); on turns, loops and diagonal headings it is the cell stage 1
    actually keeps there (one centroid per world 1 m cell). Why: at inference the groups *are* these cells, so a
    training group has the same footprint (about 1 m x 1 m, any height), the same relation to the path (lateral
    index, side, distance to the corridor edge) and about the same number of points (50,000 points per 150 m
    block over ~40 cells per metre gives ~8, the inference density at 333 points/m). Clusterings such as k-means
    or voxel grids would produce groups whose shape and placement stage 1 never produces.

Frames (eq. 5-8):
    The paper writes ``g = p - C^i`` with ``C^i`` the group mean (eq. 5). :attr:`TrainingGroups.mean` is that
    mean, but the network frame origin is the cell's **stage-1 anchor** ``A^i = C_stage1 - height * z`` (the road
    point of the cell; stage 1 puts the centroids of the flat band there, ``Corridor.height = 0``): at inference
    the group mean is the unknown we generate, and only the anchor exists. Training on ``p - mean`` would teach
    the network groups of zero mean; fed road-level stage-1 centroids it would put every facade and crown back at
    road height (:func:`mean_frame_oracle_shift` gives the error floor of that frame: the mean distance a point
    moves when its group is re-centred from its mean onto its anchor). The offsets are also rotated into the
    station's (along, left, up) axes (:func:`station_frames`) so that a wall beside the road looks the same
    whatever the heading. Generation uses the same origins and restores ``p = A^i + R_i g`` exactly.

Group features (:func:`group_features`), computed by the same function from the same corridor fields at training
and at inference:
    lateral offset / 20 m, distance of the cell to the corridor edge on its side / 20 m (``width_left`` for
    lateral > 0, ``width_right`` for lateral < 0, the larger on the path), and a flag for the outermost metre on
    each side. At training the widths come from stage 1 in Mode 3 with sparse returns sampled from the block (and
    Mode 1 for a share of the crops), so the features have their inference distribution.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.stage1.paths import ResampledPath

if TYPE_CHECKING:  # pragma: no cover
    from gdm_ros.stage1.corridor import Corridor

#: number of per-group features produced by :func:`group_features`
NUM_GROUP_FEATURES = 3
_FEATURE_SCALE = 20.0


@dataclass(frozen=True)
class PathCoordinates:
    """Per-point coordinates on the path-aligned grid.

    Attributes:
        station: (N,) int64 index of the nearest resampled path point (x-y distance).
        along: (N,) float64 offset along that station's tangent [m].
        lateral: (N,) float64 signed offset along its left normal [m] (+ = left).
    """

    station: np.ndarray
    along: np.ndarray
    lateral: np.ndarray


def path_coordinates(points: np.ndarray, path: ResampledPath) -> PathCoordinates:
    """Project world points onto the path-aligned grid (nearest station in x-y, then tangent/normal offsets)."""
    points = np.asarray(points, dtype=np.float64)
    tree = cKDTree(path.points[:, :2])
    _, station = tree.query(points[:, :2])
    station = np.asarray(station, dtype=np.int64)
    d = points[:, :2] - path.points[station, :2]
    along = np.einsum('ij,ij->i', d, path.tangents[station, :2])
    lateral = np.einsum('ij,ij->i', d, path.normals[station, :2])
    return PathCoordinates(station=station, along=along, lateral=lateral)


def station_frames(path: ResampledPath, station: np.ndarray) -> np.ndarray:
    """(G, 3, 3) rotations whose columns are the station's tangent, left normal and up; world = R @ local."""
    up = np.zeros((len(station), 3))
    up[:, 2] = 1.0
    return np.stack([path.tangents[station], path.normals[station], up], axis=2)


def corridor_spacing(corridor: 'Corridor') -> float:
    """Grid spacing of a corridor: the station spacing of its resampled path (1 m when undefined)."""
    steps = np.diff(corridor.path.s)
    return float(np.median(steps)) if len(steps) else 1.0


def corridor_origins(corridor: 'Corridor') -> np.ndarray:
    """(G, 3) group-frame origins: the stage-1 centroids lowered by their height above the road."""
    origins = np.array(corridor.centroids, dtype=np.float64, copy=True)
    origins[:, 2] -= np.asarray(corridor.height, dtype=np.float64)
    return origins


def station_road_heights(corridor: 'Corridor') -> np.ndarray:
    """(M,) road height under every station of the corridor's path: the path's own height less its height above
    the road, at stations that hold no cell too.

    Why not the cells' anchors: a cell of another pass stands at that road's height (:mod:`gdm_ros.stage1.
    corridor`), and a station holding no cell (the margin a chunk or a tile is given to hear the returns beyond its
    ends) has no anchor; interpolated across a 42 m margin on a 4 % slope the road was off by 1.7 m there, and the
    returns measured from it were put in the wrong height bands.
    """
    return np.asarray(corridor.path.points, dtype=np.float64)[:, 2] - float(corridor.ground_offset)


def group_features(lateral: np.ndarray, station: np.ndarray, width_left: np.ndarray,
                   width_right: np.ndarray, spacing: float) -> np.ndarray:
    """(G, NUM_GROUP_FEATURES) float32 features of each group (see the module docstring)."""
    wl, wr = width_left[station], width_right[station]
    side_width = np.where(lateral > 0, wl, np.where(lateral < 0, wr, np.maximum(wl, wr)))
    edge = side_width - np.abs(lateral)
    outer = (edge < spacing * 0.999).astype(np.float64)
    return np.stack([lateral / _FEATURE_SCALE, edge / _FEATURE_SCALE, outer], axis=1).astype(np.float32)


def corridor_features(corridor: 'Corridor') -> np.ndarray:
    """:func:`group_features` of every corridor centroid."""
    return group_features(np.asarray(corridor.lateral, dtype=np.float64), corridor.cell[:, 0],
                          np.asarray(corridor.width_left, dtype=np.float64),
                          np.asarray(corridor.width_right, dtype=np.float64), corridor_spacing(corridor))


def assign_to_groups(points: np.ndarray, corridor: 'Corridor') -> np.ndarray:
    """(N,) int64 index of the nearest corridor centroid (x-y) of every point, -1 beyond ``1.5 * spacing``.

    The bound is looser than half a cell diagonal because stage 1 keeps one centroid per *world* cell, so its
    centroids are not a perfect lattice (e.g. on a slope the stations are a little under 1 m apart in x-y and
    one ray can lose its cells to its neighbour); points in such a gap join the nearest centroid, as the
    generated points of that centroid will have to cover them at inference.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0 or len(corridor.centroids) == 0:
        return np.full(len(points), -1, dtype=np.int64)
    tree = cKDTree(np.asarray(corridor.centroids)[:, :2])
    dist, idx = tree.query(points[:, :2], distance_upper_bound=1.5 * corridor_spacing(corridor))
    return np.where(np.isfinite(dist), idx, -1).astype(np.int64)


@dataclass(frozen=True)
class TrainingGroups:
    """A ground-truth block split into the groups of a corridor, points sorted by group.

    Attributes:
        local: (N, 3) float64 point offsets from the group origin in the station frame (along, left, up).
        group: (N,) int64 group index of each point, non-decreasing, into the arrays below.
        cell: (G, 2) int64 corridor cell (station, lateral index) of each group.
        origin: (G, 3) float64 world origin of each group's frame (:func:`corridor_origins`).
        mean: (G, 3) float64 world group mean (paper eq. 5).
        features: (G, F) float32 network features (:func:`group_features`, and the return field where the
            network has one).
        counts: (G,) int64 points per group (all >= 1).
    """

    local: np.ndarray
    group: np.ndarray
    cell: np.ndarray
    origin: np.ndarray
    mean: np.ndarray
    features: np.ndarray
    counts: np.ndarray

    def __len__(self) -> int:
        return len(self.cell)


def group_block(points: np.ndarray, corridor: 'Corridor', features: np.ndarray | None = None) -> TrainingGroups:
    """Partition world points into the groups of ``corridor`` (see the module docstring).

    Args:
        points: (N, 3) world points of the ground-truth block.
        corridor: stage 1 run on the block path.
        features: (C, F) per-centroid network features (a network told of the sparse returns,
            :func:`gdm_ros.stage2.conditioning.network_features`); None: :func:`corridor_features`.

    Returns:
        The non-empty groups; G = 0 when no point falls inside the corridor.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    owner = assign_to_groups(points, corridor)
    inside = owner >= 0
    pts, owner = points[inside], owner[inside]
    used, group = np.unique(owner, return_inverse=True)
    group = group.reshape(-1).astype(np.int64)
    order = np.argsort(group, kind='stable')
    group, pts = group[order], pts[order]
    counts = np.bincount(group, minlength=len(used)).astype(np.int64)
    mean = np.zeros((len(used), 3))
    np.add.at(mean, group, pts)
    mean /= np.maximum(counts, 1)[:, None]
    origin = corridor_origins(corridor)[used]
    cell = np.asarray(corridor.cell, dtype=np.int64)[used]
    frames = station_frames(corridor.path, cell[:, 0])
    local = np.einsum('nji,nj->ni', frames[group], pts - origin[group])
    return TrainingGroups(local=local, group=group, cell=cell, origin=origin, mean=mean,
                          features=(corridor_features(corridor) if features is None else features)[used],
                          counts=counts)


def mean_frame_oracle_shift(groups: TrainingGroups) -> float:
    """Mean distance a point moves if its group is re-centred from its true mean onto its origin [m].

    This is the error floor of the paper-literal frame (``g = p - mean``) when generation only knows the stage-1
    anchors: even a perfect network would reproduce each group's shape around the wrong centre.
    """
    if len(groups) == 0:
        return 0.0
    shift = np.linalg.norm(groups.mean - groups.origin, axis=1)
    return float(np.sum(shift * groups.counts) / np.sum(groups.counts))
