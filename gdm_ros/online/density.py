"""The densest map the node can imagine: a generation's working set must fit in memory with the node's tiles.

Stage 2 needs about :data:`gdm_ros.pipeline.chunks.CHUNK_BYTES_PER_POINT` bytes per point of the piece of path it works
on (:func:`gdm_ros.pipeline.chunks.max_points_per_meter`, the bound ``gdm_imagine`` applies to its tiles). The node's
pieces are shorter than ``gdm_imagine``'s: one generation covers at most ``max_tiles_per_run`` tiles of
``tile_length`` metres, which :func:`gdm_ros.pipeline.imagine.imagine` cuts at ``imagine.chunk_length``.

Pure Python: no ROS here.
"""
from __future__ import annotations

from gdm_ros.config import GdmConfig
from gdm_ros.pipeline.chunks import check_points_per_meter, max_points_per_meter


def generation_length(config: GdmConfig) -> float:
    """The longest piece of path one generation of the node works on at once [m]."""
    node = config.node
    return min(config.imagine.chunk_length, node.max_tiles_per_run * node.tile_length)


def density_bound(config: GdmConfig) -> float:
    """The largest ``points_per_meter`` whose generation fits in memory with the node's tiles.

    :func:`gdm_ros.pipeline.chunks.max_points_per_meter` of :func:`generation_length`: 29,826 points per metre with the
    defaults (120 m, 2 GiB at 600 B a point).
    """
    return max_points_per_meter(generation_length(config))


def check_density(config: GdmConfig) -> None:
    """Refuse a density whose generation would not fit in memory (see :func:`density_bound`).

    Raises:
        ConfigError: naming ``points_per_meter``, with the memory it would need and the bound.
    """
    stretch = generation_length(config)
    check_points_per_meter(config.imagine.points_per_meter, stretch, 'points_per_meter',
                           f'for one generation of {stretch:g} m', 'lower max_tiles_per_run or tile_length for more')
