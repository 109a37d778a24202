"""The learned centroid stage: what stands over each corridor cell, and at which heights (beyond the paper).

The paper's stage 1 puts one centroid per 1 m cell at road height, and stage 2 moves points only about a group's
size away from it, so facades and tree crowns cannot appear. This stage sits between stage 1 and stage 2. It
imagines, for every cell of the path-aligned corridor grid (station ``i`` x signed lateral index ``j``), a
**height profile**: for each of ``K`` height bins above the road (:data:`HEIGHT_EDGES`) how many ground-truth-like
points stand there and at which mean height. Every occupied bin of a stage-1 cell becomes one group whose
centroid is the cell's road point raised by the bin's height, with the bin's point count; stage 2 (a denoiser
trained on such height-cluster groups, :mod:`gdm_ros.centroid_training`) then draws the detail around it.

Representation (per cell, ``2K`` float channels in about [-1, 1]):
    ``v_k = log1p(n_k) / COUNT_SCALE - 1`` (``n_k``: points of the cell in bin ``k`` at the ground-truth density
    of 50,000 points per 150 m), and ``u_k`` = the bin's mean height mapped linearly from the bin onto [-1, 1]
    (0 where the bin is empty). Ground truth is rasterised with :func:`rasterise_profile`.

Generation: a small conditional DDPM over the grid (:class:`CentroidNet`: a 3x3 input conv, residual dilated 3x3
convs with a timestep bias, a 1x1 output), sampled with the project's DDIM sampler (:mod:`gdm_ros.diffusion`)
from a seeded generator, so it draws varied, plausible streets where nothing is known. Conditions
(:func:`condition_grid`): lateral offset, inside-corridor mask, distance to the corridor edge (the stage-1 widths
of any mode), a valid-row mask, and the sparse returns rasterised per cell and height bin.

Sparse returns (Mode 3) are honoured twice: the network is trained with them as conditions, and after sampling
every bin of a stage-1 cell that holds a return keeps at least :data:`SPARSE_MIN_COUNT` points, at the returns'
mean height if the sample had left the bin empty (a return 12 m up on the left means something stands there).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from gdm_ros.checkpoints import save_atomic
from gdm_ros.config import DiffusionConfig
from gdm_ros.diffusion import make_sampler
from gdm_ros.errors import CheckpointError
from gdm_ros.grouping import path_coordinates
from gdm_ros.model import timestep_embedding
from gdm_ros.paths import ResampledPath

#: height bin edges above the road [m]; heights outside are clipped into the first / last bin
HEIGHT_EDGES = np.array([-6.0, -1.0, 0.5, 3.0, 8.0, 15.0, 35.0])
#: number of height bins
NUM_BINS = len(HEIGHT_EDGES) - 1
#: ``v = log1p(n) / COUNT_SCALE - 1``: n = 0 -> -1, n ~ 6 -> 0, n ~ 54 -> 1
COUNT_SCALE = 2.0
#: points per metre of path of the ground-truth blocks the counts are measured at (50,000 per 150 m)
REFERENCE_DENSITY = 50000.0 / 150.0
#: number of condition channels of :func:`condition_grid`
NUM_CONDITIONS = 4 + NUM_BINS
#: a bin holding a sparse return keeps at least this many points (at the reference density)
SPARSE_MIN_COUNT = 4.0
#: most points one 1 m cell may hold (reference density; the densest ground-truth facade cells hold ~150)
MAX_CELL_COUNT = 200.0
#: a sampled bin becomes a group from this many points (at the reference density)
MIN_GROUP_COUNT = 0.5
_LATERAL_SCALE = 20.0
FORMAT = 'gdm_ros-centroid-stage'


def default_centroid_checkpoint_path() -> Path:
    """The shipped learned centroid stage (``gdm_ros/resources/centroid_learned.pt``)."""
    return Path(__file__).resolve().parent / 'resources' / 'centroid_learned.pt'


def default_learned_checkpoint_path() -> Path:
    """The shipped stage-2 denoiser trained on height-cluster groups (``gdm_ros/resources/gdm_learned.pt``)."""
    return Path(__file__).resolve().parent / 'resources' / 'gdm_learned.pt'


def height_bin(height: np.ndarray) -> np.ndarray:
    """(N,) int64 height bin of heights above the road (clipped into the first and last bin)."""
    idx = np.searchsorted(HEIGHT_EDGES, np.asarray(height, dtype=np.float64), side='right') - 1
    return np.clip(idx, 0, NUM_BINS - 1).astype(np.int64)


def _grid_coordinates(points: np.ndarray, path: ResampledPath, ground_offset: float, half_cols: int,
                      spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Station, column (``j + half_cols``), height above the road and a keep mask of world points."""
    pc = path_coordinates(points, path)
    j = np.rint(pc.lateral / spacing).astype(np.int64)
    height = points[:, 2] - (path.points[pc.station, 2] - ground_offset)
    keep = (np.abs(j) <= half_cols) & (np.abs(pc.along) <= spacing)
    return pc.station, j + half_cols, height, keep


def rasterise_profile(points: np.ndarray, path: ResampledPath, ground_offset: float, half_cols: int,
                      spacing: float = 1.0) -> np.ndarray:
    """(M, 2 half_cols + 1, 2K) float32 profile channels ``[v_0..v_K-1, u_0..u_K-1]`` of ground-truth points.

    Points are counted at their density (no rescaling): block maps hold 50,000 points per 150 m, the
    :data:`REFERENCE_DENSITY` the counts are defined at.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    m, cols = len(path), 2 * half_cols + 1
    counts = np.zeros((m, cols, NUM_BINS))
    hsum = np.zeros((m, cols, NUM_BINS))
    if len(points):
        st, col, h, keep = _grid_coordinates(points, path, ground_offset, half_cols, spacing)
        h = np.clip(h[keep], HEIGHT_EDGES[0], HEIGHT_EDGES[-1])
        b = height_bin(h)
        np.add.at(counts, (st[keep], col[keep], b), 1.0)
        np.add.at(hsum, (st[keep], col[keep], b), h)
    return encode_profile(counts, np.where(counts > 0, hsum / np.maximum(counts, 1.0), np.nan))


def encode_profile(counts: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """Counts (..., K) and mean heights (..., K) (NaN where empty) -> (..., 2K) float32 channels."""
    lo, hi = HEIGHT_EDGES[:-1], HEIGHT_EDGES[1:]
    v = np.log1p(counts) / COUNT_SCALE - 1.0
    u = np.where(np.isfinite(heights), 2.0 * (np.nan_to_num(heights) - lo) / (hi - lo) - 1.0, 0.0)
    return np.concatenate([v, np.clip(u, -1.0, 1.0)], axis=-1).astype(np.float32)


def decode_profile(channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 2K) channels -> counts (..., K) >= 0 (reference density) and mean heights (..., K) within the bins."""
    v = np.clip(channels[..., :NUM_BINS].astype(np.float64), -1.0, 2.0)
    u = np.clip(channels[..., NUM_BINS:].astype(np.float64), -1.0, 1.0)
    lo, hi = HEIGHT_EDGES[:-1], HEIGHT_EDGES[1:]
    return np.expm1(COUNT_SCALE * (v + 1.0)), lo + 0.5 * (u + 1.0) * (hi - lo)


def condition_grid(path: ResampledPath, width_left: np.ndarray, width_right: np.ndarray,
                   sparse: np.ndarray | None, ground_offset: float, half_cols: int,
                   spacing: float = 1.0) -> np.ndarray:
    """(M, 2 half_cols + 1, NUM_CONDITIONS) float32 conditions of the grid.

    Channels: lateral offset / 20 m, inside the stage-1 band (0/1), distance to the band edge on the cell's side
    / 20 m (negative outside), 1 (a valid row; padding rows are 0), and per height bin 1 where a sparse return of
    that bin falls in the cell.
    """
    m, cols = len(path), 2 * half_cols + 1
    lat = (np.arange(cols) - half_cols) * spacing
    side = np.where(lat[None, :] > 0, width_left[:, None],
                    np.where(lat[None, :] < 0, width_right[:, None],
                             np.maximum(width_left, width_right)[:, None]))
    edge = side - np.abs(lat)[None, :]
    cond = np.zeros((m, cols, NUM_CONDITIONS), dtype=np.float32)
    cond[..., 0] = lat[None, :] / _LATERAL_SCALE
    cond[..., 1] = edge >= -1e-9
    cond[..., 2] = edge / _LATERAL_SCALE
    cond[..., 3] = 1.0
    if sparse is not None and len(sparse):
        st, col, h, keep = _grid_coordinates(np.asarray(sparse, dtype=np.float64), path, ground_offset,
                                             half_cols, spacing)
        cond[st[keep], col[keep], 4 + height_bin(h[keep])] = 1.0
    return cond


@dataclass(frozen=True)
class CentroidNetConfig:
    """Size of :class:`CentroidNet` (stored in its checkpoint)."""

    channels: int = 32
    layers: int = 6
    time_embed: int = 32
    half_cols: int = 40


class _Block(nn.Module):
    def __init__(self, channels: int, time_dim: int, dilation: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.time = nn.Linear(time_dim, channels)
        self.mix = nn.Conv2d(channels, channels, 1)

    def forward(self, x: torch.Tensor, temb: torch.Tensor) -> torch.Tensor:
        y = self.conv(F.silu(x)) + self.time(temb)[:, :, None, None]
        return x + self.mix(F.silu(y))


class CentroidNet(nn.Module):
    """eps_theta(profile_t, conditions, t) over the corridor grid (see the module docstring)."""

    def __init__(self, cfg: CentroidNetConfig):
        super().__init__()
        self.cfg = cfg
        c, e = cfg.channels, cfg.time_embed
        self.time_mlp = nn.Sequential(nn.Linear(e, e), nn.SiLU(), nn.Linear(e, e))
        self.inp = nn.Conv2d(2 * NUM_BINS + NUM_CONDITIONS, c, 3, padding=1)
        self.dilations = [(1, 2, 4, 8)[k % 4] for k in range(cfg.layers)]
        self.blocks = nn.ModuleList(_Block(c, e, d) for d in self.dilations)
        self.out = nn.Conv2d(c, 2 * NUM_BINS, 1)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """eps_hat (B, 2K, H, W) for noisy profiles x (B, 2K, H, W), conditions (B, C, H, W), timesteps (B,)."""
        temb = self.time_mlp(timestep_embedding(t, self.cfg.time_embed))
        h = self.inp(torch.cat([x, cond], dim=1))
        for block in self.blocks:
            h = block(h, temb)
        return self.out(F.silu(h))


@dataclass
class CentroidStage:
    """A loaded learned centroid stage: the network, its noise schedule and metadata."""

    net: CentroidNet
    diffusion: DiffusionConfig
    meta: dict[str, Any]

    @property
    def half_cols(self) -> int:
        return self.net.cfg.half_cols


def save_centroid_stage(path: str | Path, net: CentroidNet, diffusion: DiffusionConfig,
                        meta: dict[str, Any]) -> Path:
    """Write the centroid stage (weights, net size, schedule, meta) atomically.

    Raises:
        CheckpointError: the file cannot be written.
    """
    path = Path(path)
    payload = {'format': FORMAT, 'net': dataclasses.asdict(net.cfg), 'diffusion': dataclasses.asdict(diffusion),
               'state_dict': {k: v.detach().cpu() for k, v in net.state_dict().items()}, 'meta': dict(meta)}
    return save_atomic(path, payload, 'centroid stage')


def load_centroid_stage(path: str | Path | None = None) -> CentroidStage:
    """Open a centroid-stage file (None: the shipped one).

    Raises:
        CheckpointError: missing, unreadable, not a centroid-stage file, or weights that do not fit.
    """
    path = default_centroid_checkpoint_path() if path in (None, '') else Path(path)
    return _load_cached(str(path.resolve()), path.stat().st_mtime_ns if path.is_file() else -1)


@lru_cache(maxsize=4)
def _load_cached(path: str, mtime: int) -> CentroidStage:
    if mtime < 0:
        raise CheckpointError(f'{path}: centroid-stage checkpoint not found')
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise CheckpointError(f'{path}: not a readable centroid-stage checkpoint ({type(exc).__name__})') from exc
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise CheckpointError(f'{path}: not a gdm_ros centroid-stage checkpoint (no {FORMAT!r} header)')
    try:
        net = CentroidNet(CentroidNetConfig(**payload['net']))
        net.load_state_dict(payload['state_dict'], strict=True)
        diffusion = DiffusionConfig(**{k: tuple(v) if isinstance(v, list) else v
                                       for k, v in payload['diffusion'].items()})
    except (KeyError, TypeError, RuntimeError) as exc:
        raise CheckpointError(f'{path}: centroid-stage weights or settings do not fit: '
                              f'{str(exc).splitlines()[0][:200]}') from exc
    net.eval()
    return CentroidStage(net=net, diffusion=diffusion, meta=dict(payload.get('meta', {})))


def sample_profile(stage: CentroidStage, cond: np.ndarray, rng: np.random.Generator, steps: int = 10,
                   temperature: float = 1.0) -> np.ndarray:
    """Draw one profile (M, W, 2K) float32 for the conditions (M, W, NUM_CONDITIONS) with DDIM-``steps``.

    ``temperature`` scales the initial noise (deterministic DDIM after it): below 1 the draw keeps to the
    likelier streets, trading variety for fewer imagined structures where the ground truth has none.
    """
    cfg = dataclasses.replace(stage.diffusion, sampler='ddim', steps=int(steps), eta=0.0)
    sampler = make_sampler(cfg)
    gen = torch.Generator().manual_seed(int(rng.integers(0, 2 ** 63 - 1)))
    c = torch.from_numpy(np.ascontiguousarray(cond.transpose(2, 0, 1)[None], dtype=np.float32))
    x = float(temperature) * torch.randn((1, 2 * NUM_BINS) + tuple(c.shape[2:]), generator=gen)
    with torch.inference_mode():
        for t in [int(t) for t in sampler.timesteps]:
            eps = stage.net(x, c, torch.tensor([t]))
            x = sampler.step(eps, t, x, gen)
    return x[0].permute(1, 2, 0).numpy().astype(np.float32)


@dataclass(frozen=True)
class HeightGroups:
    """The groups the learned stage puts over a corridor.

    Attributes:
        parent: (H,) int64 index of the stage-1 corridor cell of each group.
        bin: (H,) int64 height bin of each group.
        height: (H,) float64 centroid height above the road [m], within the bin (clipped to [-6, 35]).
        counts: (H,) int64 points of each group at the requested density.
    """

    parent: np.ndarray
    bin: np.ndarray
    height: np.ndarray
    counts: np.ndarray

    def __len__(self) -> int:
        return len(self.parent)


def height_groups(corridor: Any, profile: np.ndarray, half_cols: int, points_per_meter: float,
                  sparse: np.ndarray | None = None, ground_offset: float = 0.0) -> HeightGroups:
    """Turn a sampled profile into groups over the cells of a stage-1 corridor (see the module docstring).

    Args:
        corridor: the stage-1 corridor whose path the profile's rows index.
        profile: (M, 2 half_cols + 1, 2K) sampled channels.
        half_cols: lateral half-extent of the profile grid [cells].
        points_per_meter: output density at which the sampled counts are read (they are defined at
            :data:`REFERENCE_DENSITY`); a cool sample (temperature < 1) holds fewer points than that.
        sparse: (K, 3) world returns to honour (or None).
        ground_offset: height of the path above the road [m] (places the returns' heights).
    """
    counts, heights = decode_profile(profile)
    g = len(corridor.centroids)
    i = corridor.cell[:, 0]
    col = np.clip(corridor.cell[:, 1] + half_cols, 0, 2 * half_cols)
    n = counts[i, col].copy()                     # (G, K)
    h = heights[i, col].copy()
    cell_total = n.sum(axis=1, keepdims=True)
    n = n * np.minimum(1.0, MAX_CELL_COUNT / np.maximum(cell_total, 1e-9))  # guard for a badly trained net
    if sparse is not None and len(sparse):
        from gdm_ros.grouping import assign_to_groups
        sparse = np.asarray(sparse, dtype=np.float64).reshape(-1, 3)
        owner = assign_to_groups(sparse, corridor)
        ok = owner >= 0
        if ok.any():
            sh = sparse[ok, 2] - corridor.centroids[owner[ok], 2]
            sh = np.clip(sh, HEIGHT_EDGES[0], HEIGHT_EDGES[-1])
            sb = height_bin(sh)
            total = np.zeros((g, NUM_BINS))
            hits = np.zeros((g, NUM_BINS))
            np.add.at(total, (owner[ok], sb), sh)
            np.add.at(hits, (owner[ok], sb), 1.0)
            marked = hits > 0
            empty = marked & (n < MIN_GROUP_COUNT)
            h[empty] = (total / np.maximum(hits, 1.0))[empty]
            n[marked] = np.maximum(n[marked], SPARSE_MIN_COUNT)
    # The sampled counts are kept (scaled to the requested density): renormalising their total to
    # points_per_meter was measured worse (sequence III, Mode 3, T = 0.8: CD 1.76 vs 1.34 m, IoU@2 0.247 vs
    # 0.279), as it inflates the small groups the network is unsure of.
    scaled = n * (points_per_meter / REFERENCE_DENSITY)
    keep = n >= MIN_GROUP_COUNT
    parent, b = np.nonzero(keep)
    cum = np.floor(np.cumsum(scaled[parent, b]) + 0.5)
    pts = np.diff(np.concatenate([[0.0], cum])).astype(np.int64)
    return HeightGroups(parent=parent.astype(np.int64), bin=b.astype(np.int64),
                        height=h[parent, b].astype(np.float64), counts=np.maximum(pts, 0))


def raised_corridor(corridor: Any, groups: HeightGroups) -> Any:
    """The corridor stage 2 denoises: one entry per height group, its centroid raised to the group's height.

    ``height`` is 0 in the result, so :func:`gdm_ros.grouping.corridor_origins` frames each group at its raised
    centroid, as the height-cluster denoiser was trained (:mod:`gdm_ros.centroid_training`). ``keys`` repeat the
    parent cell's key (several groups share a world cell).
    """
    p = groups.parent
    centroids = np.array(corridor.centroids[p], dtype=np.float64, copy=True)
    centroids[:, 2] += groups.height
    station = None if corridor.station is None else corridor.station[p]
    return dataclasses.replace(corridor, centroids=centroids, cell=corridor.cell[p], lateral=corridor.lateral[p],
                               height=np.zeros(len(p)), keys=corridor.keys[p], station=station)


def learned_stage(corridor: Any, sparse: np.ndarray | None, stage: CentroidStage, rng: np.random.Generator,
                  points_per_meter: float, ground_offset: float, steps: int = 10,
                  temperature: float = 1.0) -> tuple[Any, HeightGroups]:
    """Run the learned centroid stage on a stage-1 corridor: (raised corridor, its groups).

    Args:
        corridor: stage-1 output of a tile.
        sparse: (K, 3) world sparse returns near the tile (Mode 3), or None.
        stage: the loaded network (:func:`load_centroid_stage`).
        rng: the tile's random stream.
        points_per_meter: output density.
        ground_offset: height of the path above the road [m].
        steps: DDIM steps of the profile sampler.
        temperature: scale of the sampler's initial noise (:func:`sample_profile`).
    """
    cond = condition_grid(corridor.path, corridor.width_left, corridor.width_right, sparse, ground_offset,
                          stage.half_cols, corridor.spacing)
    profile = sample_profile(stage, cond, rng, steps, temperature)
    groups = height_groups(corridor, profile, stage.half_cols, points_per_meter, sparse, ground_offset)
    return raised_corridor(corridor, groups), groups


def widen_corridor(corridor: Any, path: ResampledPath, cfg: Any, s_range: tuple[float, float] | None,
                   skip_keys: np.ndarray | None) -> Any:
    """The learned stage's support: every cell out to ``cfg.width_max`` on both sides, with the mode's widths.

    The ground truth reaches the whole radius around the path, while a Mode 3 width stops at the nearest
    return (often a parked car or a tree in front of a facade). The learned stage decides itself what stands
    over each cell of the full band; the stage-1 widths of the configured mode (``corridor.width_left/right``)
    become its conditions and the stage-2 features.

    Args:
        corridor: stage 1 of the tile in the configured mode (its widths are kept).
        path: the tile's resampled path (``corridor.path``).
        cfg: the :class:`~gdm_ros.config.CorridorConfig`.
        s_range, skip_keys: as given to :func:`gdm_ros.corridor.build_corridor` for ``corridor``.
    """
    from gdm_ros.corridor import build_corridor
    band = dataclasses.replace(cfg, mode=1, width=cfg.width_max)
    wide = build_corridor(path, band, None, np.random.default_rng(0), s_range=s_range, skip_keys=skip_keys)
    return dataclasses.replace(wide, width_left=corridor.width_left, width_right=corridor.width_right)


def imagine_tile(corridor: Any, known: np.ndarray | None, model: Any, config: Any, rng: np.random.Generator,
                 progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Learned variant of one tile for :func:`gdm_ros.imagine.imagine`: centroid stage, then stage 2.

    Args:
        corridor: the tile's stage-1 corridor (not empty).
        known: (K, 3) sparse returns in the tile's cells (Mode 3), or None. They condition and constrain the
            centroid stage; with ``imagine.sparse_constraint`` they are also part of the map (confidence 1).
        model: the height-cluster denoiser (``gdm_learned.pt``).
        config: the whole :class:`~gdm_ros.config.GdmConfig`.
        rng: the tile's random stream.
        progress: tqdm bar over the stage-2 sampler steps.

    Returns:
        points (P, 3) float64, confidence (P,) float32, group (P,) int64 index of the stage-1 cell of each point.

    Raises:
        CheckpointError: the centroid-stage file is missing or corrupt.
    """
    from gdm_ros.denoise import denoise_groups
    stage = load_centroid_stage(config.imagine.centroid_checkpoint or None)
    raised, groups = learned_stage(corridor, known, stage, rng, config.imagine.points_per_meter,
                                   config.corridor.ground_offset, config.imagine.centroid_steps,
                                   config.imagine.centroid_temperature)
    if len(groups):
        # Height clipping bounds heights above the road; these groups are framed at their raised centroids.
        diffusion = dataclasses.replace(config.diffusion, clip_heights=False)
        points, conf, group = denoise_groups(raised, groups.counts, model, diffusion, rng, progress=progress)
        group = groups.parent[group]
    else:
        points, conf, group = np.zeros((0, 3)), np.zeros(0, np.float32), np.zeros(0, np.int64)
    if known is not None and len(known) and config.imagine.sparse_constraint:
        from gdm_ros.grouping import assign_to_groups
        known = np.asarray(known, dtype=np.float64).reshape(-1, 3)
        owner = assign_to_groups(known, corridor)
        ok = owner >= 0
        points = np.concatenate([points, known[ok]])
        conf = np.concatenate([conf, np.ones(int(ok.sum()), dtype=np.float32)])
        group = np.concatenate([group, owner[ok]])
    return points, conf, group
