"""Training crops: the groups of every ground-truth block, and the noised batches drawn from them.

Every block is split into the groups of its own stage-1 corridor (:mod:`gdm_ros.stage1.grouping`):
``train.width_variants`` Mode 3 corridors, each from a different seeded draw of ``train.sparse_per_block``
returns of the block (as the benchmark samples them; ``train.scan_draw_fraction`` of them from the map of the
block's own scans, as a bag's sparse topic carries them), plus one Mode 1 corridor. A training sample is a *crop* of
``train.crop_length`` stations of one corridor at one timestep: a batch of ``train.batch_blocks`` crops draws t
uniformly in [0, T) per crop and standard normal noise per point, and noises the group-frame offsets with eq. 6
(paper Sec. III-B). With ``model.height_bands`` a batch also carries every point's height band and the cell-prior
input of every cell of its crops (:mod:`gdm_ros.stage2.cell_prior`).

The crops come from a numpy Generator and the noise from a torch Generator, both passed in, so that a run's random
streams are its own and can be saved and restored (:mod:`gdm_ros.training.state`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from gdm_ros.config import GdmConfig
from gdm_ros.errors import GdmError
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage1.grouping import TrainingGroups, group_block
from gdm_ros.stage1.paths import resample_path
from gdm_ros.stage2.cell_prior import PriorCells, band_labels, prior_cells, prior_crops
from gdm_ros.stage2.conditioning import network_features
from gdm_ros.stage2.network import GroupBatch
from gdm_ros.stage2.schedulers import NoiseSchedule


@dataclass(frozen=True)
class BlockArrays:
    """The parts of a ground-truth block that training uses.

    Attributes:
        points: (N, 3) float64 world points.
        path: (K, 3) float64 world positions of the block's poses.
        ground_offset: height of the pose frame above the road [m].
        name: for logs and the data recipe.
        scan_points: (S, 3) float64 world map of the block's own scans
            (:func:`gdm_ros.datasets.scan_draws.stretch_maps`), or None: Mode 3 draws from ``points`` only.
    """

    points: np.ndarray
    path: np.ndarray
    ground_offset: float
    name: str = ''
    scan_points: np.ndarray | None = None


class TrainingData:
    """Groups of every block and corridor variant, and the crop sampler over them."""

    def __init__(self, blocks: Sequence[BlockArrays], cfg: GdmConfig, seed: int = 0):
        """Prepare the groups (see the module docstring).

        Raises:
            GdmError: no block yields any group.
        """
        self.cfg = cfg
        rng = np.random.default_rng([seed, 7919])
        self.edges = tuple(cfg.model.height_bands)
        self.mode1: list[TrainingGroups] = []
        self.mode3: list[list[TrainingGroups]] = []
        self.names: list[str] = []
        # with a cell prior: every cell of each corridor, keyed by id() of the corridor's groups
        self.prior: dict[int, PriorCells] = {}
        for block in blocks:
            path = resample_path(block.path, spacing=cfg.corridor.spacing)
            ccfg = dataclasses.replace(cfg.corridor, ground_offset=float(block.ground_offset))
            corridor = build_corridor(path, dataclasses.replace(ccfg, mode=1), None, rng)
            features = network_features(corridor, None, cfg.model)
            m1 = self.groups(block.points, corridor, ccfg, features)
            priors = [self._prior(m1, block.points, corridor, None, features)]
            variants = []
            for _ in range(cfg.train.width_variants):
                count = self._sparse_count(rng)
                pool = self._pool(block, rng)
                sparse = pool[rng.choice(len(pool), size=min(count, len(pool)), replace=False)]
                corridor = build_corridor(path, dataclasses.replace(ccfg, mode=3), sparse, rng)
                features = network_features(corridor, sparse, cfg.model)
                variants.append(self.groups(block.points, corridor, ccfg, features))
                priors.append(self._prior(variants[-1], block.points, corridor, sparse, features))
            if len(m1) == 0 and all(len(v) == 0 for v in variants):
                continue
            self.prior.update(p for p in priors if p is not None)
            self.mode1.append(m1)
            self.mode3.append(variants)
            self.names.append(block.name)
        if not self.mode1:
            raise GdmError('no training block has points inside its corridor')

    def _sparse_count(self, rng: np.random.Generator) -> int:
        """Returns in one Mode 3 draw: ``train.sparse_per_block``, or uniform in 1 .. ``train.sparse_count_max``
        times that (no draw from ``rng`` in the first case, so older recipes keep their random streams)."""
        tc = self.cfg.train
        if tc.sparse_count_max <= 1.0:
            return tc.sparse_per_block
        return int(rng.integers(1, int(round(tc.sparse_count_max * tc.sparse_per_block)) + 1))

    def _pool(self, block: BlockArrays, rng: np.random.Generator) -> np.ndarray:
        """What one Mode 3 draw picks its returns from: the block's scan map for ``train.scan_draw_fraction`` of
        the draws (where the block has one), else its ground truth (no draw from ``rng`` when the fraction is 0)."""
        fraction = self.cfg.train.scan_draw_fraction
        if fraction > 0 and block.scan_points is not None and rng.random() < fraction:
            return block.scan_points
        return block.points

    def _prior(self, groups: TrainingGroups, points: np.ndarray, corridor, sparse: np.ndarray | None,
               features: np.ndarray) -> tuple[int, PriorCells] | None:
        """The cell-prior entry of one corridor (None without height bands)."""
        return (id(groups), prior_cells(points, corridor, sparse, self.edges, features)) if self.edges else None

    def groups(self, points: np.ndarray, corridor, ccfg, features: np.ndarray) -> TrainingGroups:
        """The training groups of one block on one corridor, with the network's per-centroid ``features``
        (subclasses change the grouping only)."""
        return group_block(points, corridor, features)

    def __len__(self) -> int:
        return len(self.mode1)

    def sample(self, rng: np.random.Generator, count: int, schedule: NoiseSchedule,
               gen: torch.Generator, timestep: int | None = None) -> tuple[GroupBatch, torch.Tensor, torch.Tensor]:
        """``count`` random crops as one batch: (batch with noisy x, true noise, clean x0); every crop at its own
        random timestep, or all at ``timestep`` (distillation)."""
        tc = self.cfg.train
        crops: list[tuple[TrainingGroups, np.ndarray, int]] = []
        while len(crops) < count:
            b = int(rng.integers(len(self.mode1)))
            groups = self.mode1[b] if rng.random() < tc.mode1_fraction else \
                self.mode3[b][int(rng.integers(len(self.mode3[b])))]
            if len(groups) == 0:
                continue
            st = groups.cell[:, 0]
            lo_st, hi_st = int(st.min()), int(st.max())
            start = int(rng.integers(lo_st, max(lo_st, hi_st - tc.crop_length + 1) + 1))
            sel = np.flatnonzero((st >= start) & (st < start + tc.crop_length))
            if len(sel):
                crops.append((groups, sel, start))
        jmin = min(int(g.cell[s, 1].min()) for g, s, _ in crops)
        jmax = max(int(g.cell[s, 1].max()) for g, s, _ in crops)
        xs, grp, feats, cells, samples = [], [], [], [], []
        base = 0
        for k, (groups, sel, start) in enumerate(crops):
            offsets = np.concatenate([[0], np.cumsum(groups.counts)])
            counts = groups.counts[sel]
            idx = np.repeat(offsets[sel], counts) + (np.arange(counts.sum())
                                                      - np.repeat(np.cumsum(counts) - counts, counts))
            xs.append(groups.local[idx])
            grp.append(np.repeat(np.arange(len(sel)), counts) + base)
            feats.append(groups.features[sel])
            cells.append(np.stack([groups.cell[sel, 0] - start, groups.cell[sel, 1] - jmin], axis=1))
            samples.append(np.full(len(sel), k))
            base += len(sel)
        x0 = torch.from_numpy(np.concatenate(xs).astype(np.float32))
        group = torch.from_numpy(np.concatenate(grp).astype(np.int64))
        sample = torch.from_numpy(np.concatenate(samples).astype(np.int64))
        if timestep is None:
            t = torch.from_numpy(rng.integers(0, schedule.num_train_timesteps, size=len(crops)).astype(np.int64))
        else:
            t = torch.full((len(crops),), int(timestep), dtype=torch.int64)
        eps = torch.randn(x0.shape, generator=gen)
        xt = schedule.add_noise(x0, eps, t[sample[group]])
        band = torch.from_numpy(band_labels(x0[:, 2], self.edges)) if self.edges else None
        prior = prior_crops([(self.prior[id(g)], start) for g, _, start in crops], tc.crop_length) \
            if self.edges else None
        batch = GroupBatch(x=xt, group=group, features=torch.from_numpy(np.concatenate(feats)),
                           cell=torch.from_numpy(np.concatenate(cells).astype(np.int64)), sample=sample, t=t,
                           grid_size=(tc.crop_length, jmax - jmin + 1), band=band, prior=prior)
        return batch, eps, x0
