"""Baselines that need no learned model, measured beside the model by the benchmark.

* Stage-1 centroids alone: ``imagine(..., model=None)``.
* Corridor extrusion (:func:`extrude`): what a map looks like if the street were a flat road band out to the
  corridor width plus two vertical walls at its edges. The band lies at the road height of each station (path
  height minus ``ground_offset``) and covers exactly the stage-1 cells (so loops do not pile up); the walls stand at
  ``+-w`` of every generated station, from the road up to ``wall_height`` (not repeated where a later pass
  drives a street already mapped). It uses the same corridor (Mode 1, 2 or 3
  widths), the same tiling and the same ``points_per_meter`` as ``imagine``; points are spread uniformly over the
  band and wall area of each station.
"""
from __future__ import annotations

import numpy as np

from gdm_ros.pipeline.assembly import MapAssembly
from gdm_ros.config import GdmConfig
from gdm_ros.stage1.corridor import Corridor
from gdm_ros.voxels import cell_keys
from gdm_ros.errors import GdmError
from gdm_ros.pipeline.results import ImaginedMap

#: default wall height of the extrusion [m]: typical facades and tree crowns beside a street reach 8-15 m
from gdm_ros.pipeline.chunks import iter_chunks

#: default wall height of the extrusion [m]: typical facades and tree crowns beside a street reach 8-15 m
DEFAULT_WALL_HEIGHT = 10.0


def extrude_corridor(corridor: Corridor, points_per_meter: float, rng: np.random.Generator,
                     ground_offset: float, wall_height: float = DEFAULT_WALL_HEIGHT) -> np.ndarray:
    """(P, 3) float64 points of the ground band and the two walls of one corridor.

    Each emitted station gets ``points_per_meter * spacing`` points, split between its band (``w_left +
    w_right`` wide) and its two walls (``wall_height`` each) in proportion to their areas. Band points are uniform
    in the ``spacing`` x ``spacing`` square (in the station frame) around each centroid of the station, wall
    points uniform in the station's slab at lateral ``+w_left`` and ``-w_right``, from the road (path height minus
    ``ground_offset``) up to ``wall_height``.

    Raises:
        GdmError: ``wall_height`` or ``points_per_meter`` is negative.
    """
    if wall_height < 0 or points_per_meter < 0:
        raise GdmError('wall_height and points_per_meter must not be negative')
    sp = corridor.spacing
    path = corridor.path
    stations = corridor.emitted_stations
    if len(corridor) == 0 or len(stations) == 0:
        return np.zeros((0, 3))
    wl, wr = corridor.width_left, corridor.width_right
    band_area = wl + wr
    share_band = band_area / np.maximum(band_area + 2.0 * wall_height, 1e-12)
    per_station = points_per_meter * sp

    n_left = np.floor(wl / sp + 1e-9)
    n_right = np.floor(wr / sp + 1e-9)
    across = n_left + n_right + 1.0

    # Band: each centroid gets its station's band share divided by the cells across the station (as imagine's
    # points_per_group), so cells dropped at loops cost no points; rounded by a running sum.
    i = corridor.cell[:, 0]
    rate = per_station * share_band[i] / across[i]
    n_band = np.diff(np.concatenate([[0.0], np.floor(np.cumsum(rate) + 0.5)])).astype(np.int64)
    g = np.repeat(np.arange(len(corridor)), n_band)
    u = rng.uniform(-0.5 * sp, 0.5 * sp, (len(g), 2))
    band = corridor.centroids[g] + u[:, :1] * path.tangents[i[g]] + u[:, 1:] * path.normals[i[g]]

    # Walls: half of the remaining share on each side of every emitted station whose outermost cell on that
    # side belongs to this station's own pass (so a second pass over a mapped street adds no second wall).
    st = np.repeat(stations, 2)
    side = np.tile([1.0, -1.0], len(stations))
    edge = path.points[st, :2] + (side * np.where(side > 0, n_left[st], n_right[st]) * sp)[:, None] \
        * path.normals[st, :2]
    order = np.argsort(corridor.keys)
    pos = np.clip(np.searchsorted(corridor.keys[order], cell_keys(edge, sp)), 0, len(order) - 1)
    owner = order[pos]
    own = (corridor.keys[owner] == cell_keys(edge, sp)) & (np.abs(corridor.station_position[owner] - st) <= 2.0)
    wall_rate = 0.5 * per_station * (1.0 - share_band[st]) * own
    n_wall = np.diff(np.concatenate([[0.0], np.floor(np.cumsum(wall_rate) + 0.5)])).astype(np.int64)
    k = np.repeat(np.arange(len(st)), n_wall)
    offset = np.where(side > 0, wl[st], -wr[st])[k]
    along = rng.uniform(-0.5 * sp, 0.5 * sp, len(k))
    rise = rng.uniform(0.0, wall_height, len(k))
    s_k = st[k]
    wall = path.points[s_k] + along[:, None] * path.tangents[s_k] + offset[:, None] * path.normals[s_k]
    wall[:, 2] += rise - ground_offset
    return np.concatenate([band, wall])


def extrude(positions: np.ndarray, sparse: np.ndarray | None, config: GdmConfig, *,
            wall_height: float = DEFAULT_WALL_HEIGHT, s_range: tuple[float, float] | None = None,
            skip_keys: np.ndarray | None = None, seed: int | None = None) -> ImaginedMap:
    """The corridor-extrusion baseline of a whole path, in the chunks of :func:`gdm_ros.pipeline.imagine.imagine`.

    Returns:
        An :class:`ImaginedMap` with confidence 0 and ``group`` = -1 (the points belong to no centroid).

    Raises:
        PathError, PointCloudError, GdmError: as :func:`gdm_ros.pipeline.imagine.imagine`.
    """
    assembly = MapAssembly()
    for chunk in iter_chunks(positions, sparse, config, s_range=s_range, skip_keys=skip_keys, seed=seed):
        points = extrude_corridor(chunk.corridor, config.imagine.points_per_meter, chunk.rng,
                                  config.corridor.ground_offset, wall_height)
        assembly.add(chunk.corridor, points, np.zeros(len(points), np.float32), group=None)  # no centroid owns them
    return assembly.build()
