"""The one generation entry point: a path (and optional sparse returns) -> an imagined point-cloud map.

``imagine`` runs stage 1 (:func:`gdm_ros.stage1.corridor.build_corridor`) and stage 2
(:func:`gdm_ros.stage2.denoising.denoise_groups`) chunk by chunk; the node, the CLIs, the benchmark and the tests all
call it.

Chunking (:mod:`gdm_ros.pipeline.chunks`): the path is cut into chunks of ``ImagineConfig.chunk_length`` metres that
join without seams and never map a cell twice.

Memory: :func:`imagine_chunks` yields each chunk's points as soon as they are made, so a caller that writes them out
(``gdm_imagine`` streams them into its PLY) holds one chunk's working set, bounded by :func:`max_points_per_meter`,
plus what grows with the path: the resampled path (about 100 bytes per metre) and the set of mapped cells, one bit
per cell in 64 x 64-cell block bitmaps (:class:`gdm_ros.voxels.CellSet`). :func:`imagine` joins the chunks into one map.

Density: ``points_per_meter`` is preserved per metre of path (:func:`points_per_group`). A station's points are
shared by the cells across its band, so a wide street spreads the same points over more cells, and cells dropped
because they were already mapped (loops, repeated passes) cost no points.

Determinism: with the same inputs, config and seed the result is bit-identical. Randomness comes from
``numpy.random.default_rng`` streams keyed by ``(seed, purpose, first station of the chunk)``, so a chunk's points do
not depend on which other chunks are generated in the same call.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np
from tqdm import tqdm

from gdm_ros.config import GdmConfig
from gdm_ros.errors import Cancelled, GdmError
from gdm_ros.pipeline.assembly import MapAssembly
from gdm_ros.pipeline.results import ImaginedMap, ChunkResult
from gdm_ros.pipeline.chunks import count_chunks, iter_chunks
from gdm_ros.stage1.corridor import Corridor

if TYPE_CHECKING:  # pragma: no cover - torch is only imported for stage 2
    from gdm_ros.stage2.denoiser import Denoiser

_OWNERSHIP_HALF_WINDOW = 3


def points_per_group(corridor: Corridor, points_per_meter: float) -> np.ndarray:
    """(G,) int64 number of points of each group so that density per metre of path is preserved.

    A station's ``points_per_meter * spacing`` points are shared by its groups: each gets the share divided by
    ``max(n_i, owned_i)``, where ``n_i = floor(w_left / spacing) + floor(w_right / spacing) + 1`` is the number of
    cells across its band and ``owned_i`` the groups the station actually holds (a few more than ``n_i`` on
    diagonal headings and the outside of turns, fewer where a loop re-drives mapped cells), both summed over
    neighbouring stations (which of two neighbours owns a fill cell is arbitrary). A single pass thus gets
    ``points_per_meter`` per metre (to within 0.5 %) whatever its heading, and cells dropped at loops cost no
    points. Fractions are carried from group to group by rounding the running sum.
    """
    if len(corridor) == 0:
        return np.zeros(0, dtype=np.int64)
    sp = corridor.spacing
    i = corridor.cell[:, 0]
    across = (np.floor(corridor.width_left / sp + 1e-9) + np.floor(corridor.width_right / sp + 1e-9) + 1)
    owned = np.bincount(i, minlength=len(across)).astype(np.float64)
    # Which of two neighbouring stations owns a fill cell is arbitrary: compare counts over a few stations.
    window = np.ones(2 * _OWNERSHIP_HALF_WINDOW + 1)
    stations = np.convolve(np.ones(len(across)), window, mode='same')
    groups = np.maximum(np.convolve(across, window, mode='same'), np.convolve(owned, window, mode='same'))
    rate = (points_per_meter * sp * stations / groups)[i]
    total = np.floor(np.cumsum(rate) + 0.5)
    return np.diff(np.concatenate([[0.0], total])).astype(np.int64)


def imagine_chunks(positions: np.ndarray, sparse: np.ndarray | None, config: GdmConfig, model: 'Denoiser | None', *,
                  s_range: tuple[float, float] | None = None, skip_keys: np.ndarray | None = None,
                  seed: int | None = None, driven: np.ndarray | None = None,
                  should_stop: Callable[[], bool] | None = None, progress: bool = False) -> Iterator[ChunkResult]:
    """Imagine the map around a path chunk by chunk, yielding each chunk as soon as it is made.

    Arguments, randomness and errors are those of :func:`imagine`, which is this generator joined; the errors are
    raised when the generator is first advanced (the model's type) or at the chunk concerned.

    Yields:
        One :class:`ChunkResult` per chunk of the path, in path order (possibly with no points where every cell
        was mapped before).
    """
    if model is not None:
        from gdm_ros.stage2.denoising import denoise_groups  # torch is only needed for stage 2
        from gdm_ros.stage2.denoiser import Denoiser
        if not isinstance(model, Denoiser):
            raise GdmError(f'model must be a gdm_ros.stage2.denoiser.Denoiser (e.g. load_checkpoint(...).model) '
                           f'or None, got {type(model).__name__}')
    known_on = config.corridor.mode == 3 and config.imagine.sparse_constraint
    chunks = iter_chunks(positions, sparse, config, s_range=s_range, skip_keys=skip_keys, seed=seed, driven=driven)
    total = count_chunks(positions, config, s_range)
    with tqdm(total=total, desc='imagining', unit='chunk', disable=not progress) as bar:
        for chunk in chunks:
            if should_stop is not None and should_stop():
                raise Cancelled('stopped between two chunks')
            corridor = chunk.corridor
            if model is None:
                points = corridor.centroids
                conf = np.zeros(len(points), dtype=np.float32)
                group = np.arange(len(points), dtype=np.int64)
            elif len(corridor):
                counts = points_per_group(corridor, config.imagine.points_per_meter)
                known = chunk.known if known_on and len(chunk.known) else None
                points, conf, group = denoise_groups(corridor, counts, model, config.sampling, chunk.rng, known=known,
                                                     returns=chunk.near,
                                                     vehicle=config.vehicle, driven_road=chunk.driven,
                                                     should_stop=should_stop, progress=progress and total == 1)
            else:
                points, conf, group = np.zeros((0, 3)), np.zeros(0, np.float32), np.zeros(0, np.int64)
            yield ChunkResult(chunk=chunk, points=points, confidence=conf, group=group)
            bar.update(1)
        bar.update(max(0, total - bar.n))


def imagine(positions: np.ndarray, sparse: np.ndarray | None, config: GdmConfig, model: 'Denoiser | None', *,
            s_range: tuple[float, float] | None = None, skip_keys: np.ndarray | None = None,
            seed: int | None = None, driven: np.ndarray | None = None,
            should_stop: Callable[[], bool] | None = None, progress: bool = False) -> ImaginedMap:
    """Imagine the map around a path: the chunks of :func:`imagine_chunks` joined into one map.

    Args:
        positions: (N, 3) float64 world positions of the path frame, z up, in driving order.
        sparse: (K, 3) float64 world sparse returns (used in Mode 3), or None.
        config: the whole configuration (corridor, sampling, imagine sections are used; the noise schedule is
            the model's).
        model: the denoiser (:class:`gdm_ros.stage2.denoiser.Denoiser`, e.g. ``load_checkpoint(...).model``), or None
            for the stage-1 baseline: the centroids themselves with confidence 0.
        s_range: generate only stations with global arc length in ``[s0, s1)`` (the node's new tiles).
        skip_keys: world cell keys already mapped (:attr:`ImaginedMap.keys` of earlier calls); not generated again.
        seed: overrides ``config.imagine.seed``.
        driven: (K, 3) the whole drive's positions when ``positions`` is a window of it (the node's track): every
            pass near a chunk gives stage 1 the road height of cells nearer to it than to their own station, and
            bounds the volume kept free (``sampling.free_driven_volume``). None: ``positions``.
        should_stop: asked between chunks and before every sampler step; True raises Cancelled (a node shutting
            down).
        progress: show a tqdm progress bar over the chunks.

    Returns:
        The imagined map (possibly empty when every cell is skipped).

    Raises:
        PathError: the path is malformed (wrong shape, non-finite, too short).
        PointCloudError: the sparse returns are malformed.
        GdmError: a bad seed or ``s_range``, or a model that is not a Denoiser; errors of stage 2 propagate.
        Cancelled: ``should_stop`` returned True.
    """
    assembly = MapAssembly(started=time.perf_counter())
    for made in imagine_chunks(positions, sparse, config, model, s_range=s_range, skip_keys=skip_keys, seed=seed,
                              driven=driven, should_stop=should_stop, progress=progress):
        assembly.add(made.chunk.corridor, made.points, made.confidence, made.group)
    return assembly.build()
