"""The denoiser eps_theta(P_t, C, t) of the group diffusion, in plain torch and sized for 2 CPU cores.

The paper uses a sparse UNet; there is no CPU build of one here, and most of its work would be spent on points.
This network spends little per point and puts the context across groups on a small dense grid instead:

1. per point: a 2-layer MLP (width ``hidden``) of the noisy offset g_t (in the station frame), with a bias from
   the group's features and the timestep embedding;
2. per group: mean- and max- or mean-square-pooling of those point features (a PointNet over the ~8 points of
   a group; ``pooling = mean_square`` is count-invariant, see :func:`_pool`);
3. across groups: the pooled vectors are scattered into the path-aligned corridor grid (station x lateral cell),
   and ``grid_layers`` residual 3x3 convolutions with dilations 1, 2, 4, 8, ... give every group a receptive
   field of ``receptive_field`` cells (15 m with 4 layers) in both directions at a cost per cell, not per point;
4. per point again: the point features plus the group's grid context -> a 2-layer head -> eps_hat (3 values).

``grid_layers = 0`` leaves out step 3 (the group-only PointNet baseline of ``benchmarks/model/``).
Nothing here assumes CUDA; the device comes from :class:`~gdm_ros.config.ModelConfig`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from gdm_ros.config import ModelConfig
from gdm_ros.grouping import NUM_GROUP_FEATURES


@dataclass
class GroupBatch:
    """One network input: groups on ``B`` grids (tiles or training crops), each grid at one timestep.

    Attributes:
        x: (N, 3) float32 noisy group-frame offsets g_t.
        group: (N,) int64 group of each point, in [0, G).
        features: (G, F) float32 group features (:func:`gdm_ros.grouping.group_features`).
        cell: (G, 2) int64 grid row (station - first station) and column (lateral index + offset), >= 0.
        sample: (G,) int64 grid of each group, in [0, B).
        t: (B,) int64 timestep of each grid.
        grid_size: (rows, cols) of every grid.
    """

    x: torch.Tensor
    group: torch.Tensor
    features: torch.Tensor
    cell: torch.Tensor
    sample: torch.Tensor
    t: torch.Tensor
    grid_size: tuple[int, int]

    def to(self, device: torch.device | str) -> 'GroupBatch':
        """The same batch on ``device``."""
        return GroupBatch(self.x.to(device), self.group.to(device), self.features.to(device),
                          self.cell.to(device), self.sample.to(device), self.t.to(device), self.grid_size)


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding (B, dim) of integer timesteps (Vaswani et al. / Ho et al.)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class _GridBlock(nn.Module):
    """Residual block: SiLU -> dilated 3x3 conv -> + time bias -> SiLU -> 1x1 conv."""

    def __init__(self, channels: int, time_dim: int, dilation: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.time = nn.Linear(time_dim, channels)
        self.mix = nn.Conv2d(channels, channels, 1)

    def forward(self, grid: torch.Tensor, temb: torch.Tensor) -> torch.Tensor:
        y = self.conv(F.silu(grid)) + self.time(temb)[:, :, None, None]
        return grid + self.mix(F.silu(y))


class GroupDenoiser(nn.Module):
    """eps_theta(P_t, C, t): predicts the noise of every point of every group (see the module docstring)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        h, c, e = cfg.hidden, cfg.grid_channels, cfg.time_embed
        self.time_mlp = nn.Sequential(nn.Linear(e, e), nn.SiLU(), nn.Linear(e, e))
        self.point_in = nn.Linear(3, h)
        self.group_bias = nn.Linear(NUM_GROUP_FEATURES + e, h)
        self.point_hidden = nn.Linear(h, h)
        self.pool = nn.Linear(2 * h + NUM_GROUP_FEATURES, c)
        self.dilations = [2 ** (k % 4) for k in range(cfg.grid_layers)]
        self.blocks = nn.ModuleList(_GridBlock(c, e, d) for d in self.dilations)
        self.context = nn.Linear(c, h)
        self.head = nn.Linear(h, h)
        self.out = nn.Linear(h, 3)

    @property
    def receptive_field(self) -> int:
        """How many grid cells away (each direction) a group's output can depend on another group's input."""
        return int(sum(self.dilations))

    def forward(self, batch: GroupBatch) -> torch.Tensor:
        """eps_hat (N, 3) float32 for the points of ``batch``."""
        num_groups = batch.features.shape[0]
        temb = self.time_mlp(timestep_embedding(batch.t, self.cfg.time_embed))        # (B, e)
        gb = self.group_bias(torch.cat([batch.features, temb[batch.sample]], dim=1))  # (G, h)
        hpt = F.silu(self.point_in(batch.x) + gb[batch.group])
        hpt = F.silu(self.point_hidden(hpt))                                          # (N, h)
        pooled = _pool(hpt, batch.group, num_groups, self.cfg.pooling)
        ctx = self.pool(torch.cat([pooled, batch.features], dim=1))                   # (G, c)
        if self.blocks:
            rows, cols = batch.grid_size
            nb = int(batch.t.shape[0])
            flat = (batch.sample * rows + batch.cell[:, 0]) * cols + batch.cell[:, 1]
            # Stage 1 may put two centroids (a station ray and a fill ray) in one (i, j) cell: average them.
            grid = ctx.new_zeros(nb * rows * cols, ctx.shape[1]).index_add_(0, flat, ctx)
            hits = torch.bincount(flat, minlength=nb * rows * cols).clamp_min(1).to(ctx.dtype)
            grid = (grid / hits[:, None]).view(nb, rows, cols, -1).permute(0, 3, 1, 2).contiguous()
            for block in self.blocks:
                grid = block(grid, temb)
            ctx = grid.permute(0, 2, 3, 1).reshape(nb * rows * cols, -1)[flat]
        ctx = self.context(ctx)                                                       # (G, h)
        return self.out(F.silu(self.head(hpt) + ctx[batch.group]))


def _pool(h: torch.Tensor, group: torch.Tensor, num_groups: int, mode: str = 'mean_max') -> torch.Tensor:
    """(G, 2h): mean and max (``mean_max``) or mean and mean square (``mean_square``) of each group's features.

    Mean and mean square are independent of how many points a group has. Max-pooling is not: the maximum of
    more samples is larger, and in ground-truth blocks the point count of a 1 m cell tells what stands there (a
    facade cell holds many points, a road cell few), a cue that does not exist at inference, where every group
    gets the same count. A network with max-pooling learned it: fed 23 points per group it raised 65 % of the
    points more than 3 m above the road, fed 3 points 5 % (benchmarks/model/README.md). Empty groups give zeros.
    """
    width = h.shape[1]
    count = torch.bincount(group, minlength=num_groups).clamp_min(1).to(h.dtype)[:, None]
    total = h.new_zeros(num_groups, width).index_add_(0, group, h)
    if mode == 'mean_square':
        square = h.new_zeros(num_groups, width).index_add_(0, group, h * h)
        return torch.cat([total / count, square / count], dim=1)
    index = group[:, None].expand(-1, width)
    peak = h.new_zeros(num_groups, width).scatter_reduce(0, index, h, 'amax', include_self=False)
    return torch.cat([total / count, peak], dim=1)


def build_model(cfg: ModelConfig) -> GroupDenoiser:
    """A freshly initialised :class:`GroupDenoiser` on ``cfg.device``."""
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    return GroupDenoiser(cfg).to(torch.device(cfg.device))


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
