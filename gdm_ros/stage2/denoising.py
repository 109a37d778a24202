"""Stage 2 at generation time: denoise the noisy map P_T = C + eps of a corridor, group by group (paper eq. 9-12).

Each group lives in the frame of its stage-1 anchor (``Corridor.centroids - height * z``, the road point of the
cell, see :mod:`gdm_ros.stage1.grouping`) rotated to the station's (along, left, up) axes. The sampler runs over all
groups of the corridor together, one timestep at a time; within a timestep the network sees the groups in
batches of about ``SamplingConfig.batch_points`` points, each widened by the grid-context halo of the model
(``model.receptive_field`` stations on both sides), so that memory stays bounded and the result does not depend
on the batching. World coordinates are restored as ``p = A + R g`` in float64.

Confidence (per point, in [0, 1]): ``exp(-d / confidence_scale)`` where ``d`` [m] is how far the point's
predicted clean position moved between the last two sampler steps (the x0 estimate of the step before the last
versus the final point). A point whose estimate had settled gets a value near 1; one the network was still moving
by a metre gets ``exp(-1)`` with the default 1 m scale. With a single step there is no second estimate and the
confidence is 1. Known (sparse) points kept by the constraint below have confidence 1.

Sparse returns as constraints (``known``, RePaint-style replacement): every known point is assigned to the group
that holds it (:func:`gdm_ros.stage1.grouping.assign_to_groups`, the rule that builds the training groups); that
group's first slots are the known points (it is given at least as many points as it holds known ones), and after
every step they are overwritten with the known positions noised to the new timestep (eq. 6), so the other points of
the group, and through the grid its neighbours, are denoised around them; at the end they are exactly the known
points. Measured with the shipped model, 50 returns per 150 m block, DDIM-10 on three held-out blocks: Chamfer
distance 0.004-0.026 m lower (0.1-0.7 %), so it is kept (benchmarks/model/README.md).

Per-step constraints: after every sampler step each constraint (a callable ``(sample, timestep) -> sample`` on all
points in their group frames) replaces what it knows about the sample at the new timestep; the sparse-return
replacement above is one. They run in :func:`_sample`, in the order :func:`denoise_groups` lists them.

x0 clipping, like diffusers' ``clip_sample`` but with the bounds of a street: ``clip_heights`` (on by default) has
the sampler keep the height of every clean-point estimate within ``clip_vertical`` of the road (default -0.25 m to
40 m: the ground truth of the first validation drives had no point more than 0.5 m below the road), and step with
the noise that the clipped estimate implies. Unclipped, a network unsure of a cell sends some of its points below
the road, where nothing exists; measured on the validation drive (Mode 3, the eps network shipped before,
``benchmarks/model/tune_sampler.py``) clipping at -1 m lowered the share of points more than 1 m below the road
from 9.4 % to 1.9 % and raised IoU at 2 m from 25.7 % to 26.4 % (Chamfer 1.88 -> 1.83 m). The preconditioned
network trained on the earlier streets hardly needed it. With the network trained on the taller streets, the
lower bound -0.25 m instead of -1 m was better on both validation drives (Mode 3, ``tune_sampler.py --variant
sampling.clip_vertical=-0.25:40``: val CD 1.79 vs 1.82 m, IoU 2 m 29.0 vs 27.8 %; val2 CD 1.74 vs 1.77 m, IoU 2 m
30.8 vs 29.5 %).

The ground beside the road (``sampling.ground_margin``, with a cell prior and sparse returns): on hillsides and
setbacks the ground falls away from the road (5-13 % of the points of the held-out validation styles stand more than
0.5 m below it, most of them 10 m and more from the path), and the network cannot know where: with the floor at
-3 m instead of -0.25 m it sent ground points under the road everywhere (validation, Mode 3: CD 1.73 -> 1.75 m, road
at the path 61.5 -> 45.3 % against the ground truth's 55.5 %). So the returns decide: where the ground returns at a
cell's distance from the path give it a level (:func:`gdm_ros.stage2.conditioning.ground_levels`), its ground-band
points stay within ``ground_margin`` of that level, the floor lowered where it must be. That takes in the road cells
too: the network spreads ground points down to whatever floor it is given (with the floor at the margin under a road
level of 0, 4.9 % of the map's points within 3 m of a flat validation street stood more than 0.5 m under the road,
none of the ground truth's), and the returns say the road is flat. A cell more than 3 m from the path that no ground
return stands near in distance hears those a few metres inward or outward (``sampling.ground_spread``).

The driven volume (``vehicle`` with ``sampling.free_driven_volume``, on by default): the sampler also projects
clean-point estimates that fall inside the volume the vehicle swept onto the road (:mod:`gdm_ros.stage1.free_space`).

Height bands (a network with a cell prior, ``model.height_bands``; :mod:`gdm_ros.stage2.cell_prior`): before the first
step the prior sees every cell's features and the sparse returns in it, each station's points are shared among its
cells by the prior's rates (to the power ``sampling.rate_power``), every point draws a band from its cell's band
probabilities (a known point takes its own), the network is conditioned on the band and the clean estimate of every
point is kept inside its band (``sampling.clip_bands``), after the height clip and before the driven volume. With
sparse returns the prior's estimate first hears the returns at each cell's distance from the path
(:func:`gdm_ros.stage2.conditioning.band_densities`, :class:`gdm_ros.stage2.cell_prior.CellEstimate`): their density
sets its count (``sampling.rate_pseudocount``, ``observed_rates``), their share on the ground its kind
(``sampling.ground_pseudocount``, ``observed_ground``) and their heights a structure cell's bands
(``sampling.band_pseudocount``, ``observed``).

Stopping: ``should_stop`` is asked before every sampler step; when it returns True, :class:`~gdm_ros.errors.Cancelled`
is raised, so a node that shuts down waits at most one step.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree
import torch
from tqdm import tqdm

from gdm_ros.stage2.cell_prior import (PriorBatch, band_bounds, band_labels, draw_labels, reallocate_points,
                                       sparse_hints)
from gdm_ros.config import SamplingConfig, VehicleConfig
from gdm_ros.stage2.denoiser import BandedDenoiser, Denoiser, network_for
from gdm_ros.stage2.schedulers import CleanSampleRule, SampleBounds, Sampler, chained, make_sampler
from gdm_ros.errors import Cancelled, GdmError
from gdm_ros.stage1.driven_road import road_under
from gdm_ros.stage1.free_space import DrivenVolume
from gdm_ros.stage1.grouping import (assign_to_groups, corridor_features, corridor_origins, station_frames,
                                     station_road_heights)
from gdm_ros.stage2.conditioning import band_densities, ground_levels
from gdm_ros.stage2.network import GroupBatch

if TYPE_CHECKING:  # pragma: no cover
    from gdm_ros.stage1.corridor import Corridor

#: A per-step constraint: the sample (all points, group frames) at a timestep -> the constrained sample.
StepConstraint = Callable[[torch.Tensor, int], torch.Tensor]


class _Chunk:
    """Constant network inputs of one batch of groups: core groups plus their grid-context halo."""

    def __init__(self, groups: np.ndarray, core: np.ndarray, offsets: np.ndarray, cell: np.ndarray,
                 features: np.ndarray, device: torch.device, bands: torch.Tensor | None = None):
        counts = offsets[groups + 1] - offsets[groups]
        starts = np.repeat(offsets[groups], counts)
        within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        self.points = starts + within                                   # global point indices
        self.core_points = np.repeat(core, counts)                      # which of them get updated
        rows = cell[groups, 0] - cell[groups, 0].min()
        cols = cell[groups, 1] - cell[:, 1].min()
        self.grid_size = (int(rows.max()) + 1, int(cell[:, 1].max() - cell[:, 1].min()) + 1)
        self.group = torch.from_numpy(np.repeat(np.arange(len(groups)), counts)).to(device)
        self.features = torch.from_numpy(features[groups]).to(device)
        self.cell = torch.from_numpy(np.stack([rows, cols], axis=1).astype(np.int64)).to(device)
        self.sample = torch.zeros(len(groups), dtype=torch.int64, device=device)
        self.index = torch.from_numpy(self.points).to(device)
        self.core_index = torch.from_numpy(self.points[self.core_points]).to(device)
        self.core_mask = torch.from_numpy(self.core_points).to(device)
        self.bands = None if bands is None else bands[self.index]

    def batch(self, x: torch.Tensor, t: int) -> GroupBatch:
        return GroupBatch(x=x[self.index], group=self.group, features=self.features, cell=self.cell,
                          sample=self.sample, t=torch.tensor([t], device=x.device), grid_size=self.grid_size,
                          band=self.bands)


def _chunks(cell: np.ndarray, counts: np.ndarray, batch_points: int, halo: int,
            features: np.ndarray, device: torch.device, bands: torch.Tensor | None = None) -> list[_Chunk]:
    """Split groups into runs of whole stations of at most ``batch_points`` points (at least one station each)."""
    offsets = np.concatenate([[0], np.cumsum(counts)])
    stations = cell[:, 0]
    uniq, inverse = np.unique(stations, return_inverse=True)
    per_station = np.bincount(inverse.reshape(-1), weights=counts, minlength=len(uniq))
    chunks, start, acc = [], 0, 0.0
    bounds = []
    for k, n in enumerate(per_station):
        if acc > 0 and acc + n > batch_points:
            bounds.append((start, k))
            start, acc = k, 0.0
        acc += n
    bounds.append((start, len(uniq)))
    for a, b in bounds:
        lo, hi = uniq[a], uniq[b - 1]
        core = (stations >= lo) & (stations <= hi)
        near = (stations >= lo - halo) & (stations <= hi + halo)
        groups = np.flatnonzero(near & (counts > 0))
        if not core[groups].any():
            continue
        chunks.append(_Chunk(groups, core[groups], offsets, cell, features, device, bands))
    return chunks


def denoise_groups(corridor: 'Corridor', points_per_group: np.ndarray, model: Denoiser, sampling: SamplingConfig,
                   rng: np.random.Generator, *, known: np.ndarray | None = None,
                   returns: np.ndarray | None = None,
                   vehicle: VehicleConfig | None = None, driven_road: np.ndarray | None = None,
                   should_stop: Callable[[], bool] | None = None,
                   progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Generate the points of every corridor group by reverse diffusion (see the module docstring).

    Args:
        corridor: stage-1 output (centroids, cells, lateral offsets, heights, widths, path).
        points_per_group: (G,) number of points to generate in each group (0 allowed).
        model: the network and the noise schedule it was trained on (e.g. ``load_checkpoint(...).model``).
        sampling: run-time sampler settings (sampler, steps, eta, clipping, batching, confidence).
        rng: source of all randomness (the initial noise and the DDPM/DDIM noise).
        known: (K, 3) world points the map must pass through, or None.
        returns: (S, 3) world sparse returns near the corridor the network is conditioned on (its return field,
            :mod:`gdm_ros.stage2.conditioning`); None: ``known``.
        vehicle: the vehicle that drove the path; with ``sampling.free_driven_volume`` the volume it swept is kept
            free (:mod:`gdm_ros.stage1.free_space`). None: no such knowledge.
        driven_road: (D, 3) world road points under every pass of the drive near these groups
            (:func:`gdm_ros.stage1.driven_road.road_under`); None: the road under the corridor's own stations.
        should_stop: asked before every sampler step; True stops the generation.
        progress: show a tqdm bar over the sampler steps.

    Returns:
        points (P, 3) float64 world, confidence (P,) float32 in [0, 1], group (P,) int64 index into the corridor;
        points are ordered by group.

    Raises:
        GdmError: ``points_per_group`` does not match the corridor or is negative.
        Cancelled: ``should_stop`` returned True.
    """
    num_groups = len(corridor.centroids)
    counts = _checked_counts(points_per_group, num_groups)
    origins = corridor_origins(corridor)
    model = network_for(model, sampling)
    banded = model if isinstance(model, BandedDenoiser) and model.height_bands else None
    edges = banded.height_bands if banded is not None else ()
    probs = None
    told = known if returns is None else returns
    features = _group_features(model, corridor, told)
    owner = None if known is None else assign_to_groups(known, corridor)  # the group of each known point, or -1
    if banded is not None and int(counts.sum()) > 0:
        probs, counts = _cell_prior(banded, corridor, counts, known, owner, origins, features, told, sampling, rng)
    counts = _room_for_known(owner, counts)
    group = np.repeat(np.arange(num_groups, dtype=np.int64), counts)
    total = int(counts.sum())
    if total == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.float32), group

    frames = station_frames(corridor.path, corridor.cell[:, 0])
    device = model.device
    slots, source, known_local = _known_slots(known, owner, counts, origins, frames)
    labels = None if probs is None else _draw_bands(probs, counts, edges, slots, known_local, rng)
    bands = None if labels is None else torch.from_numpy(labels).to(device)
    ground = None
    if labels is not None and sampling.ground_margin > 0 and told is not None and len(told):
        ground = ground_levels(corridor, told, edges[0], spread=sampling.ground_spread)[group]
    rules = clean_sample_rules(sampling, labels, edges, device, ground)
    if vehicle is not None and sampling.free_driven_volume:
        road = _own_road(corridor) if driven_road is None else driven_road
        rules.append(DrivenVolume(road, origins[group], frames[group], vehicle, device))
    sampler = make_sampler(model.schedule, sampling, chained(rules))
    gen = torch.Generator(device=device)
    gen.manual_seed(int(rng.integers(0, 2 ** 63 - 1)))
    chunks = _chunks(corridor.cell, counts, sampling.batch_points, int(model.receptive_field),
                     features, device, bands)
    x = torch.randn((total, 3), generator=gen, dtype=torch.float32, device=device)

    constraints: list[StepConstraint] = []
    if len(slots):
        constraints.append(KnownPoints(slots, known_local, sampler, gen))
    x, x0_prev = _sample(model, sampler, chunks, x, constraints, gen, should_stop, progress)

    if x0_prev is None:
        conf = np.ones(total, dtype=np.float32)
    else:
        d = torch.linalg.vector_norm(x - x0_prev, dim=1).double().cpu().numpy()
        conf = np.exp(-d / sampling.confidence_scale).astype(np.float32)
    local = x.double().cpu().numpy()
    if len(slots):
        conf[slots] = 1.0
    points = origins[group] + np.einsum('nij,nj->ni', frames[group], local)
    if len(slots):
        # exactly the given coordinates, not their float32 round trip through the group frame
        points[slots] = np.asarray(known, dtype=np.float64).reshape(-1, 3)[source]
    conf = np.clip(conf, 0.0, 1.0)
    if sampling.isolated_radius > 0:
        keep = _not_isolated(points, sampling.isolated_radius)
        keep[slots] = True
        points, conf, group = points[keep], conf[keep], group[keep]
    return points, conf, group


def _not_isolated(points: np.ndarray, radius: float) -> np.ndarray:
    """(P,) bool: the point has another point within ``radius`` (a radius outlier filter).

    Why: a cell whose top band reaches from 10 m to 30 m and holds one or two of its points there leaves them
    hanging alone in the air; on the validation drives 1.4 % of the points had no neighbour within 2 m (the ground
    truth: 0.07 %), nine in ten of them more than 10 m up. A robot reads such points as obstacles that are not
    there.
    """
    if len(points) < 2:
        return np.zeros(len(points), dtype=bool)
    # Two points in one cube of diagonal below the radius are neighbours: only the points alone in their cube
    # (a few in a thousand) need the tree, which is 2.5x cheaper to build unbalanced than the whole query was.
    cube = np.floor(points / (radius / np.sqrt(3.0) * (1.0 - 1e-9))).astype(np.int64)
    cube -= cube.min(axis=0)
    size = cube.max(axis=0) + 1
    _, inverse, counts = np.unique((cube[:, 0] * size[1] + cube[:, 1]) * size[2] + cube[:, 2],
                                   return_inverse=True, return_counts=True)
    keep = counts[inverse.reshape(-1)] > 1
    alone = np.flatnonzero(~keep)
    if len(alone):
        tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
        dist, _ = tree.query(points[alone], k=2, distance_upper_bound=radius)
        keep[alone] = np.isfinite(dist[:, 1])
    return keep


def _checked_counts(points_per_group: np.ndarray, num_groups: int) -> np.ndarray:
    """(G,) int64 points per group.

    Raises:
        GdmError: the counts do not match the corridor or are negative.
    """
    counts = np.asarray(points_per_group, dtype=np.int64).reshape(-1)
    if len(counts) != num_groups:
        raise GdmError(f'points_per_group has {len(counts)} entries for {num_groups} corridor groups')
    if (counts < 0).any():
        raise GdmError('points_per_group must not be negative')
    return counts


def _own_road(corridor: 'Corridor') -> np.ndarray:
    """The road under the corridor's own stations (those holding a group): (D, 3) world, densified."""
    road = np.array(corridor.path.points, dtype=np.float64)
    road[:, 2] = station_road_heights(corridor)
    held = np.zeros(len(road), dtype=bool)
    held[corridor.cell[:, 0]] = True
    return road_under([road[held]], 0.0)


def _group_features(model: Denoiser, corridor: 'Corridor', returns: np.ndarray | None) -> np.ndarray:
    """The network's per-group inputs: its own (:meth:`TrainedDenoiser.group_features`, which may be told of the
    returns) or, for a denoiser without that method (oracles, mixtures), the corridor features."""
    own = getattr(model, 'group_features', None)
    return own(corridor, returns) if own is not None else corridor_features(corridor)


def _cell_prior(model: BandedDenoiser, corridor: 'Corridor', counts: np.ndarray, known: np.ndarray | None,
                owner: np.ndarray | None, origins: np.ndarray, features: np.ndarray, returns: np.ndarray | None,
                sampling: SamplingConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The prior's (G, K) band probabilities of every cell and the points per cell (shared by its rates when
    ``sampling.rate_power`` > 0), from the cells' features and the sparse returns in them (``owner``: the group of
    each, -1 outside; with a structure latent, after each cell drew its kind); before the draw the estimate hears the
    ``returns`` near each cell, as the ``sampling`` pseudocounts say (the module docstring)."""
    edges = model.height_bands
    cell = np.asarray(corridor.cell, dtype=np.int64)
    num_groups = len(cell)
    if known is None or owner is None:
        hints = np.zeros((num_groups, len(edges) + 1), dtype=np.float32)
    else:
        pts = np.asarray(known, dtype=np.float64).reshape(-1, 3)
        heights = pts[:, 2] - origins[np.maximum(owner, 0), 2]
        hints = sparse_hints(owner, heights, num_groups, edges)
    grid_cell = cell - cell.min(axis=0)
    device = model.device
    batch = PriorBatch(features=torch.from_numpy(features).to(device),
                       hints=torch.from_numpy(hints).to(device), cell=torch.from_numpy(grid_cell).to(device),
                       sample=torch.zeros(num_groups, dtype=torch.int64, device=device), num_grids=1,
                       grid_size=(int(grid_cell[:, 0].max()) + 1, int(grid_cell[:, 1].max()) + 1))
    with torch.inference_mode():
        estimate = model.cell_prior(batch)
    heard = (sampling.band_pseudocount, sampling.ground_pseudocount, sampling.rate_pseudocount)
    if returns is not None and len(returns) and max(heard) > 0:
        if sampling.rate_pseudocount > 0:
            # where a cell's points stand is local (a setback changes within a block); what kind of street it is
            # holds longer, and 50 returns per 150 m give a cell beside the path well under one return in 20 m
            estimate = estimate.observed_rates(band_densities(corridor, returns, edges), sampling.rate_pseudocount)
        seen = band_densities(corridor, returns, edges, sampling.kind_reach)
        if sampling.ground_pseudocount > 0:
            estimate = estimate.observed_ground(seen, sampling.ground_pseudocount)
        if sampling.band_pseudocount > 0:
            estimate = estimate.observed(seen, sampling.band_pseudocount)
    probs, rates = estimate.decide(rng)
    if sampling.rate_power > 0:
        counts = reallocate_points(counts, cell[:, 0], rates ** sampling.rate_power)
    return probs, counts


def _draw_bands(probs: np.ndarray, counts: np.ndarray, edges: tuple[float, ...], slots: np.ndarray,
                known_local: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Every point's band: drawn from its cell's probabilities; a known point's is its own."""
    labels = draw_labels(probs, counts, rng)
    labels[slots] = band_labels(known_local[:, 2], edges)
    return labels


def clean_sample_rules(sampling: SamplingConfig, labels: np.ndarray | None, edges: tuple[float, ...],
                       device: torch.device, ground: np.ndarray | None = None) -> list[CleanSampleRule]:
    """What the sampler does to every clean-point estimate before the driven volume: the height clip
    (``sampling.clip_heights``), then each point's own band (``labels``, with ``sampling.clip_bands``).

    ``ground``: (P,) the ground level of every point's cell as the returns give it
    (:func:`gdm_ros.stage2.conditioning.ground_levels`), NaN where they do not; None: nowhere. A ground-band point
    with a level stays within ``sampling.ground_margin`` of it, the floor lowered where the level lies that deep
    (:func:`ground_floors`)."""
    floor = None if ground is None else ground_floors(ground, sampling)
    rules: list[CleanSampleRule] = [rule for rule in (height_bounds(sampling, device, floor),) if rule is not None]
    if labels is not None and edges and sampling.clip_bands:
        rules.append(band_rule(labels, edges, sampling, device, ground))
    return rules


def ground_floors(ground: np.ndarray, sampling: SamplingConfig) -> np.ndarray:
    """(P,) the lower height bound of every point: ``clip_vertical``'s, or ``ground_margin`` under its cell's ground
    level where that lies lower."""
    low = sampling.clip_vertical[0]
    level = np.asarray(ground, dtype=np.float64)
    deeper = np.isfinite(level) & (level - sampling.ground_margin < low)
    return np.where(deeper, level - sampling.ground_margin, low)


def band_rule(labels: np.ndarray, edges: tuple[float, ...], sampling: SamplingConfig,
              device: torch.device, ground: np.ndarray | None = None) -> SampleBounds:
    """Per-point clip of the clean estimate's height into the point's band (within ``clip_vertical`` when the
    height clip is on), a ground-band point with a ground level (``ground`` (P,), NaN: none; see
    :func:`clean_sample_rules`) within ``ground_margin`` of it."""
    inf = float('inf')
    low, high = sampling.clip_vertical if sampling.clip_heights else (-inf, inf)
    level = None if ground is None or not sampling.clip_heights else np.asarray(ground, dtype=np.float64)
    floors = np.full(len(labels), low) if level is None else ground_floors(level, sampling)
    lo, hi = band_bounds(labels, edges, floors, high)
    if level is not None:
        near = np.isfinite(level) & (labels == 0)
        level = np.where(near, level, 0.0)
        lo = np.where(near, np.maximum(lo, level - sampling.ground_margin), lo)
        hi = np.where(near, np.maximum(np.minimum(hi, level + sampling.ground_margin), lo), hi)
    lo3 = np.full((len(labels), 3), -inf, dtype=np.float32)
    hi3 = np.full((len(labels), 3), inf, dtype=np.float32)
    lo3[:, 2], hi3[:, 2] = lo, hi
    return SampleBounds(low=torch.from_numpy(lo3).to(device), high=torch.from_numpy(hi3).to(device))


def height_bounds(sampling: SamplingConfig, device: torch.device,
                  floor: np.ndarray | None = None) -> SampleBounds | None:
    """The sampler's clip range of the clean-point estimate: heights above the road only (group frames), from
    ``floor`` (P,) up when given."""
    if not sampling.clip_heights:
        return None
    inf = float('inf')
    z_lo, z_hi = sampling.clip_vertical
    if floor is not None:
        lo3 = np.full((len(floor), 3), -inf, dtype=np.float32)
        lo3[:, 2] = floor
        return SampleBounds(low=torch.from_numpy(lo3).to(device),
                            high=torch.tensor([inf, inf, z_hi], dtype=torch.float32, device=device))
    return SampleBounds(low=torch.tensor([-inf, -inf, z_lo], dtype=torch.float32, device=device),
                        high=torch.tensor([inf, inf, z_hi], dtype=torch.float32, device=device))


def _sample(model: Denoiser, sampler: Sampler, chunks: Sequence[_Chunk], x: torch.Tensor,
            constraints: Sequence[StepConstraint], gen: torch.Generator, should_stop: Callable[[], bool] | None,
            progress: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The reverse process from ``x`` at the first timestep: the final sample and the x0 estimate of the step
    before the last (None with a single step).

    Raises:
        Cancelled: ``should_stop`` returned True before a step.
    """
    timesteps = [int(t) for t in sampler.timesteps]
    for constraint in constraints:
        x = constraint(x, timesteps[0])
    x0_prev: torch.Tensor | None = None
    x0_last: torch.Tensor | None = None
    with torch.inference_mode():
        for t in tqdm(timesteps, desc='denoising', unit='step', disable=not progress, leave=False):
            if should_stop is not None and should_stop():
                raise Cancelled(f'denoising stopped before the sampler step at t = {t}')
            eps = torch.empty_like(x)
            for chunk in chunks:
                out = model.predict_noise(chunk.batch(x, t))
                eps[chunk.core_index] = out[chunk.core_mask]
            step = sampler.step(eps, t, x, gen)
            x0_prev, x0_last = x0_last, step.pred_original_sample
            x = step.prev_sample
            for constraint in constraints:
                x = constraint(x, sampler.prev_timestep(t))
    return x, x0_prev


class KnownPoints:
    """RePaint-style constraint: known slots hold the known points noised to the current timestep (eq. 6).

    Args:
        slots: (K,) global point indices taken by known points.
        local: (K, 3) their group-frame coordinates.
        sampler: gives abar_t.
        generator: draws the noise (the run's generator, so the result stays seeded).
    """

    def __init__(self, slots: np.ndarray, local: np.ndarray, sampler: Sampler, generator: torch.Generator):
        self.sampler = sampler
        self.generator = generator
        self.slots = torch.from_numpy(slots).to(generator.device)
        self.x0 = torch.from_numpy(local.astype(np.float32)).to(generator.device)

    def __call__(self, x: torch.Tensor, t: int) -> torch.Tensor:
        a = self.sampler.abar(t)
        noise = torch.randn(self.x0.shape, generator=self.generator, dtype=x.dtype, device=x.device)
        x[self.slots] = (a ** 0.5) * self.x0 + ((1.0 - a) ** 0.5) * noise
        return x


def _room_for_known(owner: np.ndarray | None, counts: np.ndarray) -> np.ndarray:
    """``counts`` with every cell given at least as many points as it holds known points (``owner``: the group of
    each, -1 outside): a return is a point of the map whatever the prior's rate for its cell (a far cell it rates
    empty, two returns in one cell)."""
    if owner is None or not len(owner):
        return counts
    held = np.bincount(owner[owner >= 0], minlength=len(counts))
    return np.maximum(counts, held).astype(counts.dtype)


def _known_assignment(owner: np.ndarray | None, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global point slots taken by known points and the index of the known point in each slot (``owner``: the
    group of each known point, -1 outside; ``counts`` has room for them all, :func:`_room_for_known`)."""
    if owner is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    src = np.flatnonzero(owner >= 0)
    src = src[np.argsort(owner[src], kind='stable')]
    g = owner[src]
    # the first slots of its group, one per known point in it, in the order given
    rank = np.arange(len(g)) - np.searchsorted(g, g, side='left')
    offsets = np.concatenate([[0], np.cumsum(counts)])
    return (offsets[g] + rank).astype(np.int64), src


def _known_slots(known: np.ndarray | None, owner: np.ndarray | None, counts: np.ndarray,
                 origins: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slots, source indices and group-frame coordinates of the known points that fall in a group."""
    slots, src = _known_assignment(owner, counts)
    if len(slots) == 0:
        return slots, src, np.zeros((0, 3))
    pts = np.asarray(known, dtype=np.float64).reshape(-1, 3)[src]
    offsets = np.concatenate([[0], np.cumsum(counts)])
    g = np.searchsorted(offsets, slots, side='right') - 1
    local = np.einsum('nji,nj->ni', frames[g], pts - origins[g])
    return slots, src, local
