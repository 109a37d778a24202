"""The denoiser eps_theta(P_t, C, t) of the group diffusion, in plain torch and sized for 2 CPU cores.

The paper uses a sparse UNet; there is no CPU build of one here, and most of its work would be spent on points.
This network spends little per point and puts the context across groups on a small dense grid instead:

1. per point: a 2-layer MLP (width ``hidden``) of the noisy offset g_t (in the station frame), with a bias from
   the group's features and the timestep embedding;
2. per group: mean- and mean-square-pooling of those point features (a PointNet over the ~8 points of a group,
   count-invariant, see :func:`_pool`);
3. across groups: the pooled vectors are scattered into the path-aligned corridor grid (station x lateral cell),
   and ``grid_layers`` residual 3x3 convolutions with dilations 1, 2, 4, 8, ... give every group a receptive
   field of ``receptive_field`` cells (15 m with 4 layers) in both directions at a cost per cell, not per point;
4. per point again: the point features plus the group's grid context -> a 2-layer head -> eps_hat (3 values).

``grid_layers = 0`` leaves out step 3 (the group-only PointNet baseline of ``benchmarks/model/``).

Height bands (``ModelConfig.height_bands``; ``()`` leaves them out and the rest of the network unchanged): the
per-point input also holds the one-hot height band of the point, and the module owns a :class:`~gdm_ros.
cell_prior.CellPrior` that predicts every cell's band shares and point rate from its features and sparse returns
(:mod:`gdm_ros.stage2.cell_prior`): the sampler draws each point's band from it and this network denoises the point
within it.
Nothing here assumes CUDA; the device comes from :class:`~gdm_ros.config.ModelConfig`.

Preconditioning (``ModelConfig.preconditioning = 'edm'``, Karras et al. 2022, written for the VP process): group
offsets are far from the unit scale the noise schedule assumes (along/left spread ~0.33 m, heights 0-30 m), so raw
x_t reaches the network at very different scales across t and axes, and at low t predicting eps of a road point
means dividing a tiny input by sqrt(1 - abar_t). With ``x~ = x_t / sqrt(abar)``, ``sigma^2 = (1 - abar) / abar``,
``r = sqrt(sigma^2 + data_std^2)`` per axis, the network sees ``x~ / r`` (unit variance at every t) and its output
F gives ``eps_hat = (sigma / r) x~ / r - (data_std / r) F``: at high noise F predicts the clean offset in units of
data_std, at low noise it predicts -eps; both targets have unit variance. This is exactly EDM's c_in / c_skip / c_out
with the x0 estimate turned back into eps, so the samplers and the checkpoints are unchanged. Its loss must be
EDM's too (:meth:`GroupDenoiser.loss_weight`, ``train.loss_weighting = preconditioned``): the plain noise MSE
weights F by ``(data_std / r)^2``, so at high noise F, which alone sets the x0 estimate there, is hardly trained.

The shipped checkpoint uses ``edm`` with the preconditioned loss (measured on the validation drives,
benchmarks/model/README.md, last section); ``none`` is the paper's parametrisation. Variants measured and not
kept (max pooling, a noise-scaled input copy) are in benchmarks/model/README.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from gdm_ros.stage2.cell_prior import CellPrior, PriorBatch, gather, scatter_mean
from gdm_ros.config import ModelConfig, ScheduleConfig
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.errors import ConfigError, GdmError
from gdm_ros.stage2.conditioning import num_features


@dataclass
class GroupBatch:
    """One network input: groups on ``B`` grids (tiles or training crops), each grid at one timestep.

    Attributes:
        x: (N, 3) float32 noisy group-frame offsets g_t.
        group: (N,) int64 group of each point, in [0, G).
        features: (G, F) float32 group features (:func:`gdm_ros.stage1.grouping.group_features`).
        cell: (G, 2) int64 grid row (station - first station) and column (lateral index + offset), >= 0.
        sample: (G,) int64 grid of each group, in [0, B).
        t: (B,) int64 timestep of each grid.
        grid_size: (rows, cols) of every grid.
        band: (N,) int64 height band of each point (:mod:`gdm_ros.stage2.cell_prior`), for a network with
            ``model.height_bands``; None otherwise.
        prior: training only: the cell-prior inputs and targets of the same crops (every cell, empty ones too).
    """

    x: torch.Tensor
    group: torch.Tensor
    features: torch.Tensor
    cell: torch.Tensor
    sample: torch.Tensor
    t: torch.Tensor
    grid_size: tuple[int, int]
    band: torch.Tensor | None = None
    prior: PriorBatch | None = None

    def to(self, device: torch.device | str) -> 'GroupBatch':
        """The same batch on ``device``."""
        return GroupBatch(self.x.to(device), self.group.to(device), self.features.to(device),
                          self.cell.to(device), self.sample.to(device), self.t.to(device), self.grid_size,
                          None if self.band is None else self.band.to(device),
                          None if self.prior is None else self.prior.to(device))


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

    # buffers of the edm preconditioning (absent with ``preconditioning = 'none'``)
    abar: torch.Tensor
    data_std: torch.Tensor

    def __init__(self, cfg: ModelConfig, alphas_cumprod: Sequence[float] | None = None):
        super().__init__()
        self.cfg = cfg
        if cfg.preconditioning == 'edm':
            if alphas_cumprod is None:
                raise GdmError('edm preconditioning needs the noise schedule (build_model(cfg, schedule))')
            if min(cfg.data_std) <= 0:
                raise ConfigError('model.data_std', f'must be > 0 on every axis for edm, got {cfg.data_std}')
            # not in the state_dict: rebuilt from the checkpoint's schedule section
            self.register_buffer('abar', torch.as_tensor(np.asarray(alphas_cumprod), dtype=torch.float64),
                                 persistent=False)
            self.register_buffer('data_std', torch.tensor(cfg.data_std, dtype=torch.float64), persistent=False)
        h, c, e = cfg.hidden, cfg.grid_channels, cfg.time_embed
        if cfg.return_reach > 0 and not cfg.height_bands:
            raise ConfigError('model.return_reach', 'the return field needs model.height_bands')
        nf = num_features(cfg)
        self.num_bands = len(cfg.height_bands) + 1 if cfg.height_bands else 0
        self.time_mlp = nn.Sequential(nn.Linear(e, e), nn.SiLU(), nn.Linear(e, e))
        self.point_in = nn.Linear(3 + self.num_bands, h)
        self.group_bias = nn.Linear(nf + e, h)
        self.point_hidden = nn.Linear(h, h)
        self.pool = nn.Linear(2 * h + nf, c)
        self.dilations = [2 ** (k % 4) for k in range(cfg.grid_layers)]
        self.blocks = nn.ModuleList(_GridBlock(c, e, d) for d in self.dilations)
        self.context = nn.Linear(c, h)
        self.head = nn.Linear(h, h)
        self.out = nn.Linear(h, 3)
        # registered last, so the parameters (and their initial values) of a network without it are unchanged
        self.prior = CellPrior(nf, self.num_bands, cfg.prior_channels, cfg.prior_layers,
                               cfg.structure_latent) if self.num_bands else None

    @property
    def receptive_field(self) -> int:
        """How many grid cells away (each direction) a group's output can depend on another group's input."""
        return int(sum(self.dilations))

    def forward(self, batch: GroupBatch) -> torch.Tensor:
        """eps_hat (N, 3) float32 for the points of ``batch``.

        Raises:
            GdmError: the network has height bands and the batch none.
        """
        num_groups = batch.features.shape[0]
        temb = self.time_mlp(timestep_embedding(batch.t, self.cfg.time_embed))        # (B, e)
        gb = self.group_bias(torch.cat([batch.features, temb[batch.sample]], dim=1))  # (G, h)
        x, mix = batch.x, None
        if self.cfg.preconditioning == 'edm':
            x, mix = self._precondition(batch)
        inputs = x
        if self.num_bands:
            if batch.band is None:
                raise GdmError('this network is conditioned on height bands (model.height_bands): the batch has none')
            inputs = torch.cat([x, F.one_hot(batch.band, self.num_bands).to(x.dtype)], dim=1)
        hpt = F.silu(self.point_in(inputs) + gb[batch.group])
        hpt = F.silu(self.point_hidden(hpt))                                          # (N, h)
        pooled = _pool(hpt, batch.group, num_groups)
        ctx = self.pool(torch.cat([pooled, batch.features], dim=1))                   # (G, c)
        if self.blocks:
            # Stage 1 may put two centroids (a station ray and a fill ray) in one (i, j) cell: average them.
            grid, flat = scatter_mean(ctx, batch.cell, batch.sample, int(batch.t.shape[0]), batch.grid_size)
            for block in self.blocks:
                grid = block(grid, temb)
            ctx = gather(grid, flat)
        ctx = self.context(ctx)                                                       # (G, h)
        out = self.out(F.silu(self.head(hpt) + ctx[batch.group]))
        if mix is None:
            return out
        skip, scale = mix
        return skip * x - scale * out

    def loss_weight(self, batch: GroupBatch) -> torch.Tensor:
        """(N, 3) weights that make the noise MSE the MSE of the edm network output F (EDM's lambda(sigma)).

        ``eps_hat - eps = -(data_std / r) (F - F_target)``, so weighting by ``(r / data_std)^2`` trains F with unit
        weight at every t. Without it the noise MSE hardly sees F at high noise (weight ~ data_std^2 / sigma^2),
        where F alone decides the x0 estimate the first sampler steps follow.

        Raises:
            GdmError: the network is not edm-preconditioned.
        """
        if self.cfg.preconditioning != 'edm':
            raise GdmError(f'a preconditioned loss needs model.preconditioning = edm, not '
                           f'{self.cfg.preconditioning!r}')
        abar = self._point_abar(batch)
        r2 = (1.0 - abar) / abar + self.data_std ** 2
        return (r2 / self.data_std ** 2).to(batch.x.dtype)

    def _point_abar(self, batch: GroupBatch) -> torch.Tensor:
        """(N, 1) float64 abar_t of every point's grid."""
        return self.abar[batch.t][batch.sample][batch.group][:, None]

    def _precondition(self, batch: GroupBatch) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Network input x~ / r and the factors of ``eps_hat = skip * input - scale * F`` (module docstring)."""
        abar = self._point_abar(batch)
        sigma = torch.sqrt((1.0 - abar) / abar)
        r = torch.sqrt(sigma ** 2 + self.data_std ** 2)                               # (N, 3)
        x = (batch.x.double() / torch.sqrt(abar) / r).to(batch.x.dtype)
        return x, ((sigma / r).to(x.dtype), (self.data_std / r).to(x.dtype))


def _pool(h: torch.Tensor, group: torch.Tensor, num_groups: int) -> torch.Tensor:
    """(G, 2h): mean and mean square of each group's features; empty groups give zeros.

    Both are independent of how many points a group has. Max-pooling (measured and removed) is not: the maximum of
    more samples is larger, and in ground-truth blocks the point count of a 1 m cell tells what stands there (a
    facade cell holds many points, a road cell few), a cue that does not exist at inference, where every group
    gets the same count. A network with max-pooling learned it: fed 23 points per group it raised 65 % of the
    points more than 3 m above the road, fed 3 points 5 % (benchmarks/model/README.md).
    """
    width = h.shape[1]
    count = torch.bincount(group, minlength=num_groups).clamp_min(1).to(h.dtype)[:, None]
    total = h.new_zeros(num_groups, width).index_add_(0, group, h)
    square = h.new_zeros(num_groups, width).index_add_(0, group, h * h)
    return torch.cat([total / count, square / count], dim=1)


def build_model(cfg: ModelConfig, schedule: ScheduleConfig | None = None) -> GroupDenoiser:
    """A freshly initialised :class:`GroupDenoiser` on ``cfg.device``.

    Args:
        cfg: the network.
        schedule: the noise schedule it is trained with; needed (and only used) by ``preconditioning = 'edm'``.

    Raises:
        GdmError: edm preconditioning without a schedule; ConfigError for a non-positive ``data_std``.
    """
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    abar = NoiseSchedule(schedule).alphas_cumprod.tolist() if schedule is not None else None
    return GroupDenoiser(cfg, abar).to(torch.device(cfg.device))


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
