"""An explicit decision per corridor cell: how many points it holds and at which heights (``model.height_bands``).

Why (benchmarks/model/README.md): a network trained with the noise MSE answers an ambiguous cell with the
posterior mean, so a cell that may be road or facade gets points in between; and without a prior stage 2 gives
every cell of a station the same number of points, while in a real map a 1 m facade or crown column holds several times
the points of a road cell (on the validation blocks 48 % of the points but only 24 % of a cell's points on average
stand 3 m or more above the road). Even a perfect per-cell denoiser could not reach the true height profile that
way. The prior decides both explicitly, once per tile, before the diffusion starts:

* :class:`CellPrior` maps what is known of each cell (its group features and the sparse returns in it:
  :func:`sparse_hints`) through a small residual grid convolution (no timestep: it never sees noise) to
  ``K = len(height_bands) + 1`` class logits (band k: heights in ``[edges[k-1], edges[k])`` above the road, band 0
  everything below the first edge, i.e. the road) and a log point rate;
* training: the class logits by the cross-entropy of every ground-truth point's band (so a class probability is
  the expected *point* share of the band), the rate by the Poisson likelihood of the cell's point count, on every
  corridor cell, empty ones included (:func:`prior_loss`); both optima are conditional means, so
  ``rate * probability`` is the expected number of points of the band in a cell like this;
* sampling (:func:`reallocate_points`, :func:`draw_labels`, :func:`band_bounds`): a station's points are shared
  among its cells in proportion to the rates (the points per metre stay as configured), every point draws its
  band from its cell's probabilities (drawn, not the argmax: an unsure cell keeps the mixture), the denoiser is
  conditioned on the band (an input of :class:`gdm_ros.stage2.network.GroupDenoiser`) and the sampler keeps the point's
  clean estimate inside its band, so a road point goes to the road and a structure point to structure heights
  instead of the blend;
* heard (:meth:`CellEstimate.observed_rates`, :meth:`CellEstimate.observed_ground`, :meth:`CellEstimate.observed`):
  with sparse returns, before anything is drawn, the returns at each cell's distance from the path correct the
  prior's count, kind and structure shares as Bayesian updates in which the prior counts as a few returns. The prior
  learnt the training streets' habits; the returns are a sample of this street's points.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from gdm_ros.stage1.grouping import assign_to_groups, corridor_features, corridor_origins

if TYPE_CHECKING:  # pragma: no cover
    from gdm_ros.stage1.corridor import Corridor

#: Hint channels per band: whether the cell holds a sparse return of that band.
_HINT_CAP = 1.0


def band_labels(heights: np.ndarray | torch.Tensor, edges: Sequence[float]) -> np.ndarray:
    """(N,) int64 band of each height above the road: k with ``edges[k-1] <= h < edges[k]`` (0 below edges[0])."""
    h = heights.detach().cpu().numpy() if isinstance(heights, torch.Tensor) else np.asarray(heights)
    return np.searchsorted(np.asarray(edges, dtype=np.float64), h.astype(np.float64), side='right').astype(np.int64)


def sparse_hints(group: np.ndarray, heights: np.ndarray, num_groups: int, edges: Sequence[float]) -> np.ndarray:
    """(G, K) float32: 1 where a cell holds a sparse return of that band, else 0.

    Args:
        group: (S,) cell of each sparse return (-1: outside the corridor, ignored).
        heights: (S,) its height above the road (group-frame z).
        num_groups: G.
        edges: the band edges.
    """
    hints = np.zeros((num_groups, len(edges) + 1), dtype=np.float32)
    inside = np.asarray(group) >= 0
    if inside.any():
        hints[np.asarray(group)[inside], band_labels(np.asarray(heights)[inside], edges)] = _HINT_CAP
    return hints


def scatter_mean(values: torch.Tensor, cell: torch.Tensor, sample: torch.Tensor, num_grids: int,
                 grid_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-cell values on dense (B, C, rows, cols) grids, averaged where two groups share a cell, and the flat
    cell index of every group (for :func:`gather`)."""
    rows, cols = grid_size
    flat = (sample * rows + cell[:, 0]) * cols + cell[:, 1]
    grid = values.new_zeros(num_grids * rows * cols, values.shape[1]).index_add_(0, flat, values)
    hits = torch.bincount(flat, minlength=num_grids * rows * cols).clamp_min(1).to(values.dtype)
    grid = (grid / hits[:, None]).view(num_grids, rows, cols, -1).permute(0, 3, 1, 2).contiguous()
    return grid, flat


def gather(grid: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
    """(G, C) values of a (B, C, rows, cols) grid at the flat cell indices of :func:`scatter_mean`."""
    return grid.permute(0, 2, 3, 1).reshape(-1, grid.shape[1])[flat]


class _Block(nn.Module):
    """Residual block: SiLU -> dilated 3x3 conv -> SiLU -> 1x1 conv."""

    def __init__(self, channels: int, dilation: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.mix = nn.Conv2d(channels, channels, 1)

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        return grid + self.mix(F.silu(self.conv(F.silu(grid))))


@dataclass
class PriorBatch:
    """Inputs of :class:`CellPrior`: every corridor cell of ``B`` grids, empty ones included.

    Attributes:
        features: (G, F) float32 group features (:func:`gdm_ros.stage1.grouping.group_features`).
        hints: (G, K) float32 sparse-return hints (:func:`sparse_hints`).
        cell: (G, 2) int64 grid row and column, >= 0.
        sample: (G,) int64 grid of each cell.
        num_grids: B.
        grid_size: (rows, cols).
        class_counts: (G, K) float32 ground-truth points per band (training only).
    """

    features: torch.Tensor
    hints: torch.Tensor
    cell: torch.Tensor
    sample: torch.Tensor
    num_grids: int
    grid_size: tuple[int, int]
    class_counts: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> 'PriorBatch':
        """The same batch on ``device``."""
        counts = None if self.class_counts is None else self.class_counts.to(device)
        return PriorBatch(self.features.to(device), self.hints.to(device), self.cell.to(device),
                          self.sample.to(device), self.num_grids, self.grid_size, counts)


@dataclass(frozen=True)
class PriorCells:
    """Every cell of one training corridor with what the prior sees and what it must predict.

    Attributes:
        cell: (C, 2) int64 corridor cell (station, lateral index).
        features: (C, F) float32 group features.
        hints: (C, K) float32 sparse-return hints.
        class_counts: (C, K) float32 ground-truth points per band (0 in an empty cell).
    """

    cell: np.ndarray
    features: np.ndarray
    hints: np.ndarray
    class_counts: np.ndarray


def prior_cells(points: np.ndarray, corridor: 'Corridor', sparse: np.ndarray | None,
                edges: Sequence[float], features: np.ndarray | None = None) -> PriorCells:
    """The :class:`PriorCells` of a ground-truth block on one of its corridors.

    Args:
        points: (N, 3) world points of the block.
        corridor: stage 1 on the block path.
        sparse: (S, 3) the sparse returns that made its Mode 3 widths (as the sampler sees them), or None.
        edges: the band edges.
        features: (C, F) the network's per-cell features; None: :func:`corridor_features`.
    """
    num_cells, num_bands = len(corridor.centroids), len(edges) + 1
    origins = corridor_origins(corridor)
    counts = np.zeros((num_cells, num_bands), dtype=np.float32)
    owner = assign_to_groups(points, corridor)
    inside = owner >= 0
    if inside.any():
        heights = np.asarray(points)[inside, 2] - origins[owner[inside], 2]
        np.add.at(counts, (owner[inside], band_labels(heights, edges)), 1.0)
    hints = np.zeros((num_cells, num_bands), dtype=np.float32)
    if sparse is not None and len(sparse):
        known = assign_to_groups(sparse, corridor)
        hints = sparse_hints(known, np.asarray(sparse)[:, 2] - origins[np.maximum(known, 0), 2], num_cells, edges)
    if features is None:
        features = corridor_features(corridor)
    return PriorCells(cell=np.asarray(corridor.cell, dtype=np.int64), features=features,
                      hints=hints, class_counts=counts)


def prior_crops(crops: Sequence[tuple[PriorCells, int]], length: int) -> PriorBatch:
    """One :class:`PriorBatch` of the cells of stations ``[start, start + length)`` of each (cells, start)."""
    picked = [(c, np.flatnonzero((c.cell[:, 0] >= s) & (c.cell[:, 0] < s + length)), s) for c, s in crops]
    jmin = min(int(c.cell[i, 1].min()) for c, i, _ in picked if len(i))
    jmax = max(int(c.cell[i, 1].max()) for c, i, _ in picked if len(i))
    cell = np.concatenate([np.stack([c.cell[i, 0] - s, c.cell[i, 1] - jmin], axis=1) for c, i, s in picked])
    sample = np.concatenate([np.full(len(i), k) for k, (_, i, _) in enumerate(picked)])
    return PriorBatch(features=torch.from_numpy(np.concatenate([c.features[i] for c, i, _ in picked])),
                      hints=torch.from_numpy(np.concatenate([c.hints[i] for c, i, _ in picked])),
                      cell=torch.from_numpy(cell.astype(np.int64)), sample=torch.from_numpy(sample.astype(np.int64)),
                      num_grids=len(picked), grid_size=(length, jmax - jmin + 1),
                      class_counts=torch.from_numpy(np.concatenate([c.class_counts[i] for c, i, _ in picked])))


@dataclass
class PriorOutput:
    """What :class:`CellPrior` predicts for every cell (G cells, K bands).

    Attributes:
        band_logits: (G, K) band logits (of a structure cell when ``structure_logit`` is given).
        log_rate: (G,) log expected point count (of a ground-only cell when ``structure_logit`` is given).
        structure_logit: (G,) logit of "the cell holds a point above the first edge" (``model.structure_latent``),
            else None.
        log_rate_structure: (G,) log expected point count of a structure cell, else None.
    """

    band_logits: torch.Tensor
    log_rate: torch.Tensor
    structure_logit: torch.Tensor | None = None
    log_rate_structure: torch.Tensor | None = None


@dataclass(frozen=True)
class CellEstimate:
    """:class:`PriorOutput` as probabilities and rates (float64 numpy), for the sampler.

    Attributes:
        band_probs: (G, K) band shares (of a structure cell when ``structure`` is given).
        rate: (G,) expected points (of a ground-only cell when ``structure`` is given).
        structure: (G,) probability that the cell holds structure, or None.
        rate_structure: (G,) expected points of a structure cell, or None.
    """

    band_probs: np.ndarray
    rate: np.ndarray
    structure: np.ndarray | None = None
    rate_structure: np.ndarray | None = None

    @classmethod
    def from_output(cls, out: PriorOutput) -> 'CellEstimate':
        """Softmax and exp of the network's outputs."""
        def host(x: torch.Tensor) -> np.ndarray:
            return x.detach().double().cpu().numpy()

        structure = None if out.structure_logit is None else host(torch.sigmoid(out.structure_logit))
        rate_structure = None if out.log_rate_structure is None else host(torch.exp(out.log_rate_structure))
        return cls(host(torch.softmax(out.band_logits, dim=1)), host(torch.exp(out.log_rate)), structure,
                   rate_structure)

    def expected_points(self) -> np.ndarray:
        """(G,) expected points of every cell: with a structure latent, both kinds' rates mixed by P(structure)."""
        if self.structure is None or self.rate_structure is None:
            return np.asarray(self.rate, dtype=np.float64)
        return (1.0 - self.structure) * self.rate + self.structure * self.rate_structure

    def observed(self, counts: np.ndarray, pseudocount: float) -> 'CellEstimate':
        """The estimate after the sparse returns near each cell have had their say on how a structure cell's
        points are shared among the structure bands (1 .. K-1).

        The returns are a sample of the street's points, so near a cell they are a count of what its bands hold:
        the prior's shares act as a Dirichlet prior worth ``pseudocount`` returns and ``counts`` as observations,
        ``q_k = (pseudocount * p_k + n_k) / (pseudocount + sum n)`` over the structure bands, the ground band's
        share of a structure cell and the kind and rates kept. Why: the prior's structure shares are the training
        streets' (on a held-out validation drive, 2 m and more from the path, it gives the 3-10 m band 0.24-0.37
        of a cell's points where the ground truth has 0.41-0.54; benchmarks/model/prior_calibration.py), and a
        network also told the returns' heights at each cell's distance did not move them; with no returns nearby
        nothing changes, and with many the returns decide.

        Args:
            counts: (G, K) returns of every band at each cell's distance
                (:func:`gdm_ros.stage2.conditioning.band_densities`).
            pseudocount: > 0, how many returns the prior's shares count as.
        """
        probs = np.asarray(self.band_probs, dtype=np.float64)
        seen = np.maximum(np.asarray(counts, dtype=np.float64)[:, 1:], 0.0)
        upper = probs[:, 1:].sum(axis=1, keepdims=True)
        shares = probs[:, 1:] / np.maximum(upper, 1e-12)
        shares = (pseudocount * shares + seen) / (pseudocount + seen.sum(axis=1, keepdims=True))
        updated = np.concatenate([probs[:, :1], upper * shares], axis=1)
        return dataclasses.replace(self, band_probs=updated)

    def observed_ground(self, counts: np.ndarray, pseudocount: float) -> 'CellEstimate':
        """The estimate after the sparse returns near each cell have had their say on the share of its points on
        the ground (band 0): the kind of the cell and the ground share of a structure cell follow.

        The prior's expected ground share of the cell (ground-only and structure cells mixed by its P(structure)
        and their rates) counts as ``pseudocount`` returns against the returns of band 0 and of the other bands at
        the cell's distance, ``q = (pseudocount * e + n_0) / (pseudocount + sum n)``. ``q`` is then met by the
        cell's P(structure), the structure cell's own shares kept; a ``q`` below what even a structure cell puts on
        the ground makes it structure for sure and lowers that share to ``q``. Why: beside the path the prior puts
        the training streets' share of points on the road (on the validation split 63.5 % of the points within
        3 m of the path against 55.5 % in the ground truth; on test III 65.9 against 79.8 %), and the returns there
        say which it is. With no returns nearby nothing changes.

        Args:
            counts: (G, K) returns of every band at each cell's distance
                (:func:`gdm_ros.stage2.conditioning.band_densities`).
            pseudocount: > 0, how many returns the prior's ground share counts as.
        """
        seen = np.maximum(np.asarray(counts, dtype=np.float64), 0.0)
        probs = np.asarray(self.band_probs, dtype=np.float64)
        p0 = probs[:, 0]
        a, b, s = self.rate, self.rate_structure, self.structure
        e0 = p0 if b is None or s is None else ((1.0 - s) * a + s * b * p0) / np.maximum(self.expected_points(), 1e-12)
        q0 = (pseudocount * e0 + seen[:, 0]) / (pseudocount + seen.sum(axis=1))
        new_p0, structure = q0, None
        if b is not None and s is not None:
            lower = q0 < p0
            room = a * (1.0 - q0)
            structure = np.where(lower, 1.0, room / np.maximum(room + b * (q0 - p0), 1e-12))
            new_p0 = np.where(lower, q0, p0)
        upper = probs[:, 1:] * ((1.0 - new_p0) / np.maximum(1.0 - p0, 1e-12))[:, None]
        return dataclasses.replace(self, band_probs=np.concatenate([new_p0[:, None], upper], axis=1),
                                   structure=structure)

    def observed_rates(self, counts: np.ndarray, pseudocount: float) -> 'CellEstimate':
        """The estimate after the density of the sparse returns at each cell's distance has had its say on how
        many points the cell holds (both kinds' rates scaled alike).

        The returns are a thin sample of the street's points, so their density at a cell's distance is the cell's
        point count times one factor ``c`` for the whole corridor, estimated as all returns counted over all
        expected points. Each cell's expected count ``m`` is a Gamma prior of mean ``m`` worth ``pseudocount``
        returns, the cell's count ``n`` a Poisson observation of ``c`` times the rate: the posterior mean is
        ``(pseudocount + n) / (pseudocount / m + c)``. Why: beside the path the prior gives a cell the training
        streets' count (on a held-out validation drive 5.0-6.0 points per cell within 3 m of the path where the
        ground truth has 3.3-5.1, benchmarks/model/prior_calibration.py), and the sampler shares each station's
        points by these rates. With no returns nothing changes.

        Args:
            counts: (G, K) returns of every band at each cell's distance
                (:func:`gdm_ros.stage2.conditioning.band_densities`).
            pseudocount: > 0, how many returns the prior's count counts as.
        """
        seen = np.maximum(np.asarray(counts, dtype=np.float64), 0.0).sum(axis=1)
        expected = np.maximum(self.expected_points(), 1e-9)
        scale = seen.sum() / expected.sum()
        if scale <= 0:
            return self
        factor = (pseudocount + seen) / (pseudocount + scale * expected)
        rate_structure = None if self.rate_structure is None else self.rate_structure * factor
        return dataclasses.replace(self, rate=self.rate * factor, rate_structure=rate_structure)

    def decide(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(G, K) band probabilities and (G,) rates of every cell; with a structure latent each cell first draws
        whether it holds structure (a ground-only cell then puts all its points in band 0). Without one nothing is
        drawn."""
        if self.structure is None or self.rate_structure is None:
            return self.band_probs, self.rate
        holds = rng.random(len(self.structure)) < self.structure
        ground = np.zeros_like(self.band_probs)
        ground[:, 0] = 1.0
        return (np.where(holds[:, None], self.band_probs, ground),
                np.where(holds, self.rate_structure, self.rate))


class CellPrior(nn.Module):
    """Band logits and log point rate of every cell from its features and sparse hints (module docstring).

    Args:
        num_features: F of the group features.
        num_bands: K.
        channels: width of the grid convolution.
        layers: residual blocks, dilations 1, 2, 4, 8, ... (4 blocks reach 15 cells each way).
        structure: also predict the ground/structure latent of each cell and the rate of a structure cell.
    """

    def __init__(self, num_features: int, num_bands: int, channels: int, layers: int, structure: bool = False):
        super().__init__()
        self.structure = structure
        self.num_bands = num_bands
        self.embed = nn.Linear(num_features + num_bands, channels)
        self.blocks = nn.ModuleList(_Block(channels, 2 ** (k % 4)) for k in range(layers))
        self.out = nn.Linear(channels, num_bands + (3 if structure else 1))

    def forward(self, batch: PriorBatch) -> PriorOutput:
        """The cells' :class:`PriorOutput`."""
        x = self.embed(torch.cat([batch.features, batch.hints], dim=1))
        grid, flat = scatter_mean(x, batch.cell, batch.sample, batch.num_grids, batch.grid_size)
        for block in self.blocks:
            grid = block(grid)
        out = self.out(F.silu(gather(grid, flat)))
        k = self.num_bands
        if not self.structure:
            return PriorOutput(out[:, :k], out[:, k])
        return PriorOutput(out[:, :k], out[:, k], out[:, k + 1], out[:, k + 2])


def prior_loss(out: PriorOutput, class_counts: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of every point's band (per point) plus the Poisson NLL of every cell's count (per cell).

    ``sum_gk n_gk * -log softmax(logits)_gk / sum n`` is minimised by the count-weighted band shares;
    ``mean_g(exp(r_g) - n_g r_g)`` by ``exp(r) = E[n]`` (the constant ``log n!`` is left out). With a structure
    latent a cell holds structure when any of its points lies above the first edge: its logit gets the binary
    cross-entropy of that (per cell), the band logits the cross-entropy of the structure cells' points only, and
    each cell's count the Poisson NLL under the rate of its own kind.
    """
    counts = class_counts.sum(dim=1)
    logp = F.log_softmax(out.band_logits, dim=1)
    if out.structure_logit is None or out.log_rate_structure is None:
        ce = -(class_counts * logp).sum() / counts.sum().clamp_min(1.0)
        return ce + torch.mean(torch.exp(out.log_rate) - counts * out.log_rate)
    holds = class_counts[:, 1:].sum(dim=1) > 0
    weight = class_counts * holds[:, None].to(class_counts.dtype)
    ce = -(weight * logp).sum() / weight.sum().clamp_min(1.0)
    bce = F.binary_cross_entropy_with_logits(out.structure_logit, holds.to(out.structure_logit.dtype))
    log_rate = torch.where(holds, out.log_rate_structure, out.log_rate)
    return ce + bce + torch.mean(torch.exp(log_rate) - counts * log_rate)


def reallocate_points(counts: np.ndarray, station: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """(G,) int64 counts with every station's total kept and shared among its cells in proportion to ``rates``.

    Args:
        counts: (G,) points per cell as stage 1's even share gives them.
        station: (G,) station of each cell.
        rates: (G,) positive expected point counts (:class:`CellPrior`).

    Fractions are carried by rounding the running sum in station order, so each station keeps its total.
    """
    counts = np.asarray(counts, dtype=np.int64)
    if len(counts) == 0:
        return counts.copy()
    station = np.asarray(station, dtype=np.int64)
    rates = np.maximum(np.asarray(rates, dtype=np.float64), 1e-12)
    _, inverse = np.unique(station, return_inverse=True)
    inverse = inverse.reshape(-1)
    totals = np.bincount(inverse, weights=counts.astype(np.float64))
    weight = np.bincount(inverse, weights=rates)
    share = totals[inverse] * rates / weight[inverse]
    order = np.argsort(inverse, kind='stable')
    running = np.floor(np.cumsum(share[order]) + 0.5)
    out = np.empty_like(counts)
    out[order] = np.diff(np.concatenate([[0.0], running])).astype(np.int64)
    return out


def draw_labels(probabilities: np.ndarray, counts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(P,) int64 band of every point, drawn from its cell's band probabilities (points ordered by cell)."""
    probs = np.asarray(probabilities, dtype=np.float64)
    cdf = np.cumsum(probs / probs.sum(axis=1, keepdims=True), axis=1)
    cell = np.repeat(np.arange(len(probs)), np.asarray(counts, dtype=np.int64))
    u = rng.random(len(cell))
    labels = (u[:, None] > cdf[cell]).sum(axis=1)
    return np.minimum(labels, probs.shape[1] - 1).astype(np.int64)


def band_bounds(labels: np.ndarray, edges: Sequence[float], low: float | np.ndarray,
                high: float) -> tuple[np.ndarray, np.ndarray]:
    """(P,) lower and upper height bounds of every point's band, within the sampler's ``[low, high]`` (``low``: one
    floor, or one per point)."""
    lo = np.concatenate([[-np.inf], np.asarray(edges, dtype=np.float64)])[labels]
    hi = np.concatenate([np.asarray(edges, dtype=np.float64), [np.inf]])[labels]
    return np.clip(lo, low, high), np.clip(hi, low, high)
