"""Simple statistics of a point-cloud map around a path, to compare synthetic and real street maps.

Heights are above the road under the nearest path station (pose height minus the ground offset); lateral
distances are horizontal distances to the path. The realism check of DESIGN.md asks, for a real tree-lined
street accumulated from a roof LiDAR within 40 m of the path: about half of the points more than 3 m above the
road, a quarter within 0.5 m of it, and a median lateral distance of about 13 m.
"""
from __future__ import annotations

import numpy as np

from gdm_ros.datasets.synth.primitives import LABEL_GROUPS, LABEL_NAMES
from gdm_ros.metrics import path_frame
from gdm_ros.stage1.paths import resample_path

HEIGHT_BINS = (-5.0, -0.5, 0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 40.0)
LATERAL_BINS = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0)
#: Targets of the realism check (DESIGN.md).
TARGETS = {'share_above_3m': 0.5, 'share_within_0.5m': 0.25, 'median_lateral_m': 13.0}


def height_and_lateral(points: np.ndarray, path_positions: np.ndarray,
                       ground_offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Height above the road and horizontal distance to the path of each point (:func:`gdm_ros.metrics.path_frame`).

    Raises:
        PointCloudError: ``points`` is empty or malformed.
        PathError: the path is malformed or too short.
    """
    frame = path_frame(points, path_positions, ground_offset)
    return frame.height, frame.distance


def map_statistics(points: np.ndarray, path_positions: np.ndarray, ground_offset: float,
                   labels: np.ndarray | None = None) -> dict:
    """Statistics of a map (e.g. a block map) around its path.

    Args:
        points: (N, 3) world points.
        path_positions: (M, 3) positions of the pose frame along the path.
        ground_offset: height of the pose frame above the road [m].
        labels: optional (N,) labels (:data:`~gdm_ros.datasets.synth.scene.LABEL_NAMES`).

    Returns:
        A JSON-friendly dict: point count, shares above 3 m / within 0.5 m, median lateral distance, height
        and lateral histograms (shares), density per square metre in 5 m lateral bands, and label-group shares
        when labels are given.
    """
    points = np.asarray(points, dtype=np.float64)
    height, lateral = height_and_lateral(points, path_positions, ground_offset)
    path_len = float(resample_path(path_positions, 1.0).length)
    return statistics_from_arrays(height, lateral, path_len, labels)


def statistics_from_arrays(height: np.ndarray, lateral: np.ndarray, path_length: float,
                           labels: np.ndarray | None = None) -> dict:
    """:func:`map_statistics` from precomputed heights above the road and lateral distances (e.g. of many
    blocks concatenated; ``path_length`` is their total path length)."""
    n = max(len(height), 1)
    hist_h, _ = np.histogram(np.clip(height, HEIGHT_BINS[0], HEIGHT_BINS[-1] - 1e-6), bins=HEIGHT_BINS)
    hist_l, _ = np.histogram(np.clip(lateral, 0, LATERAL_BINS[-1] - 1e-6), bins=LATERAL_BINS)
    band_area = 2.0 * np.diff(LATERAL_BINS) * max(path_length, 1.0)
    out = {
        'points': int(len(height)),
        'path_length_m': round(float(path_length), 1),
        'share_above_3m': round(float((height > 3.0).mean()), 3),
        'share_within_0.5m': round(float((np.abs(height) <= 0.5).mean()), 3),
        'median_lateral_m': round(float(np.median(lateral)), 2),
        'median_height_m': round(float(np.median(height)), 2),
        'height_histogram': {f'{a:g}..{b:g}': round(int(c) / n, 3)
                             for a, b, c in zip(HEIGHT_BINS[:-1], HEIGHT_BINS[1:], hist_h)},
        'lateral_histogram': {f'{a:g}..{b:g}': round(int(c) / n, 3)
                              for a, b, c in zip(LATERAL_BINS[:-1], LATERAL_BINS[1:], hist_l)},
        'density_per_m2': {f'{a:g}..{b:g}': round(float(c / area), 2)
                           for a, b, c, area in zip(LATERAL_BINS[:-1], LATERAL_BINS[1:], hist_l, band_area)},
    }
    if labels is not None:
        labels = np.asarray(labels)
        out['label_groups'] = {g: round(float(np.isin(labels, ids).mean()), 3) for g, ids in LABEL_GROUPS.items()}
        out['labels'] = {name: round(float((labels == k).mean()), 3) for k, name in enumerate(LABEL_NAMES)}
    return out

