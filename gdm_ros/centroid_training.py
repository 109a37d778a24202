"""Training of the learned variant: the centroid-stage DDPM and the height-cluster stage-2 denoiser.

Centroid stage (:func:`train_centroid_stage`): every training block is rasterised once into its height profile on
the grid of its own resampled path (:func:`gdm_ros.centroid_stage.rasterise_profile`). Conditions are prepared per
block for several corridor variants, as stage 1 makes them at inference: Mode 3 widths from seeded draws of
``sparse_per_block`` ground-truth returns (their per-cell, per-bin raster is the sparse condition), one Mode 1 and
one Mode 2 variant without returns. A step takes ``batch`` random crops of ``crop_length`` stations, each mirrored
left-right and/or reversed in driving direction at random (a street seen the other way is still a street), draws
t per crop, and regresses the noise (MSE) of the profile channels. AdamW with cosine decay and gradient clipping.

Stage 2 (:class:`ClusterTrainingData`): the same crops and loss as :mod:`gdm_ros.training`, but a block is split
into **height-cluster groups**: the points of a stage-1 cell are split by the height bins of the centroid stage, and
each non-empty (cell, bin) is a group whose frame origin is the cell's road point raised to the group's mean height
(at inference: the height the centroid stage sampled). The network thus only draws the detail around a centroid
that already stands at the right height.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from gdm_ros.centroid_stage import (HEIGHT_EDGES, NUM_BINS, CentroidNet, CentroidNetConfig, condition_grid,
                                    height_bin, rasterise_profile, save_centroid_stage, widen_corridor)
from gdm_ros.config import GdmConfig
from gdm_ros.corridor import station_widths
from gdm_ros.diffusion import NoiseSchedule
from gdm_ros.errors import GdmError
from gdm_ros.grouping import (TrainingGroups, assign_to_groups, corridor_features, station_frames)
from gdm_ros.paths import resample_path
from gdm_ros.training import BlockArrays, TrainingData


@dataclass(frozen=True)
class CentroidTrainSettings:
    """Hyper-parameters of the centroid-stage training (stored in its checkpoint meta)."""

    iterations: int = 2000
    batch: int = 8
    crop_length: int = 48
    learning_rate: float = 2e-3
    min_learning_rate: float = 1e-4
    grad_clip: float = 1.0
    mode3_variants: int = 6
    sparse_per_block: int = 50
    max_seconds: float = 900.0
    seed: int = 0
    log_every: int = 100


class CentroidData:
    """Profiles and condition variants of every training block, and the crop sampler over them."""

    def __init__(self, blocks: Sequence[BlockArrays], cfg: GdmConfig, net: CentroidNetConfig,
                 settings: CentroidTrainSettings):
        rng = np.random.default_rng([settings.seed, 4242])
        self.profiles: list[np.ndarray] = []
        self.conds: list[list[np.ndarray]] = []
        for block in blocks:
            path = resample_path(block.path, spacing=cfg.corridor.spacing)
            if len(path) < 4:
                continue
            go = float(block.ground_offset)
            ccfg = dataclasses.replace(cfg.corridor, ground_offset=go)
            self.profiles.append(rasterise_profile(block.points, path, go, net.half_cols, ccfg.spacing))
            variants = []
            for _ in range(settings.mode3_variants):
                k = min(settings.sparse_per_block, len(block.points))
                sparse = block.points[rng.choice(len(block.points), size=k, replace=False)]
                wl, wr = station_widths(path, dataclasses.replace(ccfg, mode=3), sparse, rng)
                variants.append(condition_grid(path, wl, wr, sparse, go, net.half_cols, ccfg.spacing))
            for mode in (1, 2):
                wl, wr = station_widths(path, dataclasses.replace(ccfg, mode=mode), None, rng)
                variants.append(condition_grid(path, wl, wr, None, go, net.half_cols, ccfg.spacing))
            self.conds.append(variants)
        if not self.profiles:
            raise GdmError('no training block has a path of at least 4 stations')

    def __len__(self) -> int:
        return len(self.profiles)

    def sample(self, rng: np.random.Generator, count: int, length: int) -> tuple[np.ndarray, np.ndarray]:
        """``count`` crops: profiles (B, 2K, L, W) and conditions (B, C, L, W) float32 (rows past a block: 0)."""
        xs, cs = [], []
        for _ in range(count):
            b = int(rng.integers(len(self.profiles)))
            prof = self.profiles[b]
            cond = self.conds[b][int(rng.integers(len(self.conds[b])))]
            m = len(prof)
            start = int(rng.integers(0, max(1, m - length + 1)))
            x = np.zeros((length,) + prof.shape[1:], dtype=np.float32)
            c = np.zeros((length,) + cond.shape[1:], dtype=np.float32)
            n = min(length, m - start)
            x[:n], c[:n] = prof[start:start + n], cond[start:start + n]
            x[n:, :, :NUM_BINS] = -1.0  # padding rows: empty
            if rng.random() < 0.5:  # mirror left-right
                x, c = x[:, ::-1], c[:, ::-1].copy()
                c[..., 0] *= -1.0
            if rng.random() < 0.5:  # reverse the driving direction (also mirrors left-right)
                x, c = x[::-1, ::-1], c[::-1, ::-1].copy()
                c[..., 0] *= -1.0
            xs.append(np.ascontiguousarray(x.transpose(2, 0, 1)))
            cs.append(np.ascontiguousarray(c.transpose(2, 0, 1)))
        return np.stack(xs), np.stack(cs)


def train_centroid_stage(blocks: Sequence[BlockArrays], cfg: GdmConfig, out: str | Path,
                         net_cfg: CentroidNetConfig = CentroidNetConfig(),
                         settings: CentroidTrainSettings = CentroidTrainSettings(),
                         log: Callable[[str], None] = print, init: str | Path | None = None) -> dict:
    """Train the centroid-stage DDPM and save it to ``out``; returns a summary (iterations, seconds, loss).

    ``init``: a centroid-stage file whose weights start the run (fine-tuning; the net size comes from it).
    """
    t_prep = time.perf_counter()
    data = CentroidData(blocks, cfg, net_cfg, settings)
    prep = time.perf_counter() - t_prep
    torch.manual_seed(settings.seed)
    if init is not None:
        from gdm_ros.centroid_stage import load_centroid_stage
        start = load_centroid_stage(init)
        net_cfg = start.net.cfg
        net = CentroidNet(net_cfg)
        net.load_state_dict(start.net.state_dict())
    else:
        net = CentroidNet(net_cfg)
    schedule = NoiseSchedule(cfg.diffusion)
    opt = torch.optim.AdamW(net.parameters(), lr=settings.learning_rate, weight_decay=1e-4)
    rng = np.random.default_rng([settings.seed, 1])
    gen = torch.Generator().manual_seed(settings.seed)
    t0 = time.perf_counter()
    window, history, it = [], [], 0
    net.train()
    while it < settings.iterations:
        if settings.max_seconds > 0 and time.perf_counter() - t0 >= settings.max_seconds:
            break
        frac = it / max(settings.iterations, 1)
        lr = settings.min_learning_rate + 0.5 * (settings.learning_rate - settings.min_learning_rate) * (
            1 + math.cos(math.pi * frac))
        for group in opt.param_groups:
            group['lr'] = lr
        x0, cond = data.sample(rng, settings.batch, settings.crop_length)
        x0, cond = torch.from_numpy(x0), torch.from_numpy(cond)
        t = torch.from_numpy(rng.integers(0, schedule.num_train_timesteps, size=len(x0)).astype(np.int64))
        eps = torch.randn(x0.shape, generator=gen)
        xt = schedule.add_noise(x0, eps, t)
        valid = cond[:, 3:4]  # rows of a block (not padding)
        loss = (((net(xt, cond, t) - eps) ** 2) * valid).sum() / (valid.sum() * x0.shape[1]).clamp_min(1.0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), settings.grad_clip)
        opt.step()
        it += 1
        window.append(float(loss.detach()))
        if it % settings.log_every == 0 or it == settings.iterations:
            history.append({'iteration': it, 'loss': float(np.mean(window)),
                            'seconds': round(time.perf_counter() - t0, 1)})
            log(f'centroid stage it {it} loss {np.mean(window):.4f} lr {lr:.2e} {time.perf_counter() - t0:.0f} s')
            window = []
    seconds = time.perf_counter() - t0
    final = history[-1]['loss'] if history else float(np.mean(window)) if window else float('nan')
    summary = {'init': str(init) if init is not None else None, 'iterations': it, 'seconds': round(seconds, 1), 'prepare_seconds': round(prep, 1),
               'loss': final, 'blocks': len(data), 'settings': dataclasses.asdict(settings), 'history': history}
    save_centroid_stage(out, net, cfg.diffusion, summary)
    return summary


def cluster_groups(points: np.ndarray, corridor) -> TrainingGroups:
    """Split world points into the height-cluster groups of a stage-1 corridor (see the module docstring)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    owner = assign_to_groups(points, corridor)
    inside = owner >= 0
    pts, owner = points[inside], owner[inside]
    cent = np.asarray(corridor.centroids, dtype=np.float64)
    h = np.clip(pts[:, 2] - cent[owner, 2], HEIGHT_EDGES[0], HEIGHT_EDGES[-1])
    key = owner * NUM_BINS + height_bin(h)
    used, group = np.unique(key, return_inverse=True)
    group = group.reshape(-1).astype(np.int64)
    order = np.argsort(group, kind='stable')
    group, pts, h = group[order], pts[order], h[order]
    counts = np.bincount(group, minlength=len(used)).astype(np.int64)
    parent = used // NUM_BINS
    mean = np.zeros((len(used), 3))
    np.add.at(mean, group, pts)
    mean /= np.maximum(counts, 1)[:, None]
    mean_h = np.bincount(group, weights=h, minlength=len(used)) / np.maximum(counts, 1)
    origin = cent[parent].copy()
    origin[:, 2] += mean_h
    cell = np.asarray(corridor.cell, dtype=np.int64)[parent]
    frames = station_frames(corridor.path, cell[:, 0])
    local = np.einsum('nji,nj->ni', frames[group], pts - origin[group])
    return TrainingGroups(local=local, group=group, cell=cell, origin=origin, mean=mean,
                          features=corridor_features(corridor)[parent], counts=counts)


class ClusterTrainingData(TrainingData):
    """:class:`gdm_ros.training.TrainingData` with height-cluster groups (same corridor variants and crops)."""

    def groups(self, points: np.ndarray, corridor, ccfg) -> TrainingGroups:
        return cluster_groups(points, widen_corridor(corridor, corridor.path, ccfg, None, None))
