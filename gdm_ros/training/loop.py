"""Training of the group denoiser on ground-truth block maps (paper Sec. III-B, eq. 6-8 and 14-15).

Data: every block is split into the groups of its own stage-1 corridor (:mod:`gdm_ros.stage1.grouping`):
``train.width_variants`` Mode 3 corridors, each from a different seeded draw of ``train.sparse_per_block``
returns of the block (as the benchmark samples them), plus one Mode 1 corridor. A training sample is a *crop* of
``train.crop_length`` stations of one corridor at one timestep; a step takes ``train.batch_blocks`` crops, draws
t uniformly in [0, T) per crop and standard normal noise per point, noises the group-frame offsets with eq. 6 and
regresses the noise with the loss of eq. 15 (:func:`gdm_ros.stage2.losses.diffusion_loss`; a network with
``model.height_bands`` is also given every point's height band and its cell prior is trained on every cell of the
same crops with :func:`gdm_ros.stage2.cell_prior.prior_loss`, weighted by ``train.prior_weight``; with
``train.loss_weighting = preconditioned`` weighted per value so that it is the MSE of the edm network's output,
:meth:`gdm_ros.stage2.network.GroupDenoiser.loss_weight`). AdamW with a
cosine decay from ``learning_rate`` to ``min_learning_rate`` and gradient clipping. With ``train.ema_decay`` > 0
the checkpoint's weights are an exponential moving average of the trained ones (:class:`WeightAverage`; the
trained weights travel in the resume state): the maps of single snapshots of one run differ more than their
losses do.

Determinism: all randomness comes from ``train.seed`` (a numpy Generator for the crops and a torch Generator for
the noise), and a run resumed from a checkpoint continues exactly as if it had not stopped (optimiser, schedule
and generator states are in the checkpoint). On CPU with one thread two runs give bitwise identical weights; with
several threads MKL may regroup floating-point sums when the machine is busy, so weights can differ in the last
bits (about 1e-8) while the training is otherwise the same.

Several GPUs: launched by ``torchrun`` (``WORLD_SIZE > 1``) the model is wrapped in DistributedDataParallel, each
rank draws its own crops (seed + rank) on ``cuda:LOCAL_RANK`` (or gloo on CPU), and rank 0 logs and saves.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from gdm_ros.stage2.cell_prior import PriorCells, band_labels, prior_crops, prior_cells, prior_loss
from gdm_ros.training.checkpoints import load_checkpoint, save_checkpoint
from gdm_ros.config import GdmConfig, SamplingConfig, validate
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.provenance import git_commit
from gdm_ros.errors import CheckpointError, GdmError
from gdm_ros.stage1.grouping import TrainingGroups, group_block
from gdm_ros.stage2.losses import diffusion_loss
from gdm_ros.stage2.network import GroupBatch, GroupDenoiser, build_model
from gdm_ros.stage1.paths import resample_path


@dataclass(frozen=True)
class BlockArrays:
    """The parts of a ground-truth block that training uses.

    Attributes:
        points: (N, 3) float64 world points.
        path: (K, 3) float64 world positions of the block's poses.
        ground_offset: height of the pose frame above the road [m].
        name: for logs and the data recipe.
    """

    points: np.ndarray
    path: np.ndarray
    ground_offset: float
    name: str = ''


@dataclass
class TrainResult:
    """What :func:`train` did."""

    iterations: int
    seconds: float
    loss: float
    mse: float
    history: list[dict[str, float]]
    checkpoint: Path | None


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
        self.reach = cfg.model.prior_reach
        self.mode1: list[TrainingGroups] = []
        self.mode3: list[list[TrainingGroups]] = []
        self.names: list[str] = []
        # with a cell prior: every cell of each corridor, keyed by id() of the corridor's groups
        self.prior: dict[int, PriorCells] = {}
        for block in blocks:
            path = resample_path(block.path, spacing=cfg.corridor.spacing)
            ccfg = dataclasses.replace(cfg.corridor, ground_offset=float(block.ground_offset))
            corridor = build_corridor(path, dataclasses.replace(ccfg, mode=1), None, rng)
            m1 = self.groups(block.points, corridor, ccfg)
            priors = [self._prior(m1, block.points, corridor, None)]
            variants = []
            for _ in range(cfg.train.width_variants):
                k = min(cfg.train.sparse_per_block, len(block.points))
                sparse = block.points[rng.choice(len(block.points), size=k, replace=False)]
                corridor = build_corridor(path, dataclasses.replace(ccfg, mode=3), sparse, rng)
                variants.append(self.groups(block.points, corridor, ccfg))
                priors.append(self._prior(variants[-1], block.points, corridor, sparse))
            if len(m1) == 0 and all(len(v) == 0 for v in variants):
                continue
            self.prior.update(p for p in priors if p is not None)
            self.mode1.append(m1)
            self.mode3.append(variants)
            self.names.append(block.name)
        if not self.mode1:
            raise GdmError('no training block has points inside its corridor')

    def _prior(self, groups: TrainingGroups, points: np.ndarray, corridor,
               sparse: np.ndarray | None) -> tuple[int, PriorCells] | None:
        """The cell-prior entry of one corridor (None without height bands)."""
        return (id(groups), prior_cells(points, corridor, sparse, self.edges, self.reach)) if self.edges else None

    def groups(self, points: np.ndarray, corridor, ccfg) -> TrainingGroups:
        """The training groups of one block on one corridor (subclasses change the grouping only)."""
        return group_block(points, corridor)

    def __len__(self) -> int:
        return len(self.mode1)

    def sample(self, rng: np.random.Generator, count: int, schedule: NoiseSchedule,
               gen: torch.Generator) -> tuple[GroupBatch, torch.Tensor, torch.Tensor]:
        """``count`` random crops as one batch: (batch with noisy x, true noise, clean x0)."""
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
        t = torch.from_numpy(rng.integers(0, schedule.num_train_timesteps, size=len(crops)).astype(np.int64))
        eps = torch.randn(x0.shape, generator=gen)
        xt = schedule.add_noise(x0, eps, t[sample[group]])
        band = torch.from_numpy(band_labels(x0[:, 2], self.edges)) if self.edges else None
        prior = prior_crops([(self.prior[id(g)], start) for g, _, start in crops], tc.crop_length) \
            if self.edges else None
        batch = GroupBatch(x=xt, group=group, features=torch.from_numpy(np.concatenate(feats)),
                           cell=torch.from_numpy(np.concatenate(cells).astype(np.int64)), sample=sample, t=t,
                           grid_size=(tc.crop_length, jmax - jmin + 1), band=band, prior=prior)
        return batch, eps, x0


class WeightAverage:
    """Exponential moving average of a network's parameters (buffers are copied, not averaged).

    The decay is warmed up as ``min(decay, (1 + n) / (10 + n))`` after ``n`` updates, so the first weights of a
    run, far from anything useful, are forgotten quickly.
    """

    def __init__(self, model: torch.nn.Module, decay: float, updates: int = 0):
        self.decay = float(decay)
        self.updates = int(updates)
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Move the average towards ``model``'s current parameters."""
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        self.updates += 1
        for avg, p in zip(self.model.parameters(), model.parameters()):
            avg.mul_(d).add_(p.detach(), alpha=1.0 - d)
        for avg_buffer, buffer in zip(self.model.buffers(), model.buffers()):
            avg_buffer.copy_(buffer)


def snapshot_path(out: str | Path, iteration: int) -> Path:
    """Where ``train.snapshot_every`` keeps the checkpoint of ``iteration``: ``OUT.itNNNNNN.pt``."""
    out = Path(out)
    return out.with_name(f'{out.stem}.it{iteration:06d}{out.suffix}')


def _learning_rate(cfg: GdmConfig, it: int) -> float:
    tc = cfg.train
    frac = min(it / max(tc.iterations, 1), 1.0)
    return tc.min_learning_rate + 0.5 * (tc.learning_rate - tc.min_learning_rate) * (1 + math.cos(math.pi * frac))


def _resumable(cfg: GdmConfig) -> GdmConfig:
    """The parts of a config that must agree to resume: all but the device, threads, the run length, the
    snapshot interval and the sampling section (training uses only the noise schedule; sampler defaults may change
    between releases without touching a run)."""
    return cfg.replace(model=dataclasses.replace(cfg.model, device='cpu', num_threads=0),
                       train=dataclasses.replace(cfg.train, iterations=1, max_seconds=0.0, snapshot_every=0),
                       sampling=SamplingConfig())


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get('WORLD_SIZE', '1'))
    return world, int(os.environ.get('RANK', '0')), int(os.environ.get('LOCAL_RANK', '0'))


@dataclass
class _Run:
    """The state of one training run that a checkpoint saves and a resume restores."""

    cfg: GdmConfig
    model: GroupDenoiser
    opt: torch.optim.Optimizer
    rng: np.random.Generator
    gen: torch.Generator
    average: WeightAverage | None = None
    iteration: int = 0
    history: list[dict[str, float]] = dataclasses.field(default_factory=list)
    seconds_before: float = 0.0

    @classmethod
    def start(cls, cfg: GdmConfig, device: torch.device, rank: int) -> '_Run':
        """A fresh run: initial weights from ``train.seed``, this rank's random streams."""
        tc = cfg.train
        torch.manual_seed(tc.seed)
        model = build_model(dataclasses.replace(cfg.model, device=str(device)), cfg.schedule)
        opt = torch.optim.AdamW(model.parameters(), lr=tc.learning_rate, weight_decay=1e-4)
        average = WeightAverage(model, tc.ema_decay) if tc.ema_decay > 0 else None
        return cls(cfg, model, opt, np.random.default_rng([tc.seed, rank]),
                   torch.Generator().manual_seed(tc.seed * 1000 + rank), average)

    def resume(self, out: Path) -> None:
        """Continue from the checkpoint ``out``.

        Raises:
            CheckpointError: the file is corrupt, holds no training state or was trained with another config.
        """
        loaded = load_checkpoint(out, device=str(next(self.model.parameters()).device))
        if _resumable(loaded.config) != _resumable(self.cfg):
            raise CheckpointError(f'{out}: cannot resume, the checkpoint was trained with another config '
                                  '(start a new --out or pass the same --config)')
        state = loaded.train_state
        if state is None:
            raise CheckpointError(f'{out}: cannot resume, the checkpoint holds no training state')
        # With an average the file's weights are the average; the trained ones are in the resume state.
        shipped = loaded.model.network.state_dict()
        self.model.load_state_dict(state['model'] if 'model' in state else shipped)
        self.opt.load_state_dict(state['optimizer'])
        self.rng.bit_generator.state = json.loads(state['numpy_rng'])
        self.gen.set_state(state['torch_gen'])
        self.iteration = int(state['iteration'])
        self.history = json.loads(state['history'])
        self.seconds_before = float(state['seconds'])
        if self.average is not None:
            self.average = WeightAverage(self.model, self.average.decay, updates=self.iteration)
            if self.iteration > 0:
                self.average.model.load_state_dict(shipped)

    def save(self, out: Path, meta: dict[str, Any], seconds: float) -> None:
        """Write the checkpoint (and the snapshot ``train.snapshot_every`` asks for)."""
        state = {'optimizer': self.opt.state_dict(), 'numpy_rng': json.dumps(self.rng.bit_generator.state),
                 'torch_gen': self.gen.get_state(), 'iteration': self.iteration,
                 'history': json.dumps(self.history), 'seconds': seconds}
        shipped: torch.nn.Module = self.model
        if self.average is not None:
            state['model'] = {k: v.detach().cpu() for k, v in self.model.state_dict().items()}
            shipped = self.average.model
        save_checkpoint(out, shipped, self.cfg, meta, train_state=state)
        every = self.cfg.train.snapshot_every
        if every > 0 and self.iteration % every == 0:
            save_checkpoint(snapshot_path(out, self.iteration), shipped, self.cfg, meta, train_state=state)


def _step(run: _Run, net: torch.nn.Module, data: TrainingData, schedule: NoiseSchedule,
          device: torch.device) -> tuple[float, float]:
    """One optimiser step; (total loss, noise MSE)."""
    tc = run.cfg.train
    batch, eps, _ = data.sample(run.rng, tc.batch_blocks, schedule, run.gen)
    batch = batch.to(device)
    for group in run.opt.param_groups:
        group['lr'] = _learning_rate(run.cfg, run.iteration)
    eps_hat = net(batch)
    weight = run.model.loss_weight(batch) if tc.loss_weighting == 'preconditioned' else None
    parts = diffusion_loss(eps_hat, eps.to(device), tc.reg_weight, weight)
    total = parts.total
    prior = batch.prior
    if prior is not None and prior.class_counts is not None and run.model.prior is not None:
        total = total + tc.prior_weight * prior_loss(run.model.prior(prior), prior.class_counts)
    run.opt.zero_grad(set_to_none=True)
    total.backward()
    if tc.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), tc.grad_clip)
    run.opt.step()
    if run.average is not None:
        run.average.update(run.model)
    run.iteration += 1
    return float(total.detach()), parts.mse


def _means(window: list[tuple[float, float]]) -> tuple[float, float]:
    """Mean total loss and mean noise MSE of the iterations since the last log line."""
    return float(np.mean([w[0] for w in window])), float(np.mean([w[1] for w in window]))


def _start_distributed(device: torch.device, local_rank: int) -> tuple[torch.device, bool]:
    """Join the torchrun process group: this rank's device, and whether this call created the group."""
    import torch.distributed as dist
    own_group = not dist.is_initialized()
    if own_group:
        dist.init_process_group(backend='nccl' if device.type == 'cuda' else 'gloo')
    if device.type == 'cuda':
        device = torch.device('cuda', local_rank)
        torch.cuda.set_device(device)
    return device, own_group


def _stop_distributed(own_group: bool) -> None:
    """Wait for every rank, and leave the process group when :func:`_start_distributed` created it."""
    import torch.distributed as dist
    dist.barrier()
    if own_group:
        dist.destroy_process_group()


def train(cfg: GdmConfig, data: TrainingData, out: str | Path | None, *, recipe: dict[str, Any] | None = None,
          resume: bool = False, progress: bool = True,
          log: Callable[[str], None] | None = None) -> TrainResult:
    """Train a denoiser (see the module docstring) and save it to ``out`` (None: do not save).

    Args:
        cfg: the full configuration; ``train`` and ``model`` drive this run, all of it goes in the checkpoint.
        data: the prepared groups.
        out: checkpoint path, written every ``train.checkpoint_every`` iterations and at the end.
        recipe: description of the training data stored in the checkpoint meta.
        resume: continue from ``out`` when it exists (its config must match ``cfg``).
        progress: tqdm bar.
        log: called with one line per ``train.log_every`` iterations (default: tqdm.write).

    Raises:
        CheckpointError: resuming from a file that is corrupt or was trained with another config.
        ConfigError: ``cfg`` is invalid (it is checked again here: a config assembled with ``replace`` is not).
    """
    validate(cfg)
    tc = cfg.train
    world, rank, local_rank = _dist_info()
    device, own_group = torch.device(cfg.model.device), False
    if world > 1:
        device, own_group = _start_distributed(device, local_rank)
    run = _Run.start(cfg, device, rank)
    if resume and out is not None and Path(out).exists():
        run.resume(Path(out))
    model, schedule = run.model, NoiseSchedule(cfg.schedule)
    net: torch.nn.Module = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel
        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == 'cuda' else None)
    writer = log or tqdm.write
    is_main = rank == 0
    meta_base = {'recipe': recipe or {}, 'git_commit': git_commit(), 'blocks': len(data)}
    t0 = time.perf_counter()
    loss_avg = mse_avg = float('nan')

    def save(seconds: float | None = None) -> None:
        if out is not None and is_main:
            seconds = run.seconds_before + time.perf_counter() - t0 if seconds is None else seconds
            meta = {**meta_base, 'iteration': run.iteration, 'loss': loss_avg, 'mse': mse_avg,
                    'seconds': round(seconds, 1)}
            run.save(Path(out), meta, seconds)

    window: list[tuple[float, float]] = []
    bar = tqdm(total=tc.iterations, initial=run.iteration, desc='training', unit='it',
               disable=not (progress and is_main))
    net.train()
    try:
        while run.iteration < tc.iterations:
            if tc.max_seconds > 0 and run.seconds_before + time.perf_counter() - t0 >= tc.max_seconds:
                break
            window.append(_step(run, net, data, schedule, device))
            it = run.iteration
            bar.update(1)
            if it % tc.log_every == 0 or it == tc.iterations:
                loss_avg, mse_avg = _means(window)
                window = []
                seconds = run.seconds_before + time.perf_counter() - t0
                run.history.append({'iteration': it, 'loss': loss_avg, 'mse': mse_avg,
                                    'seconds': round(seconds, 1)})
                bar.set_postfix(loss=f'{loss_avg:.4f}')
                if is_main:
                    writer(f'it {it} loss {loss_avg:.4f} mse {mse_avg:.4f} lr {_learning_rate(cfg, it):.2e} '
                           f'{seconds:.0f} s')
            if it % tc.checkpoint_every == 0 or (tc.snapshot_every > 0 and it % tc.snapshot_every == 0):
                save()
    finally:
        bar.close()
    if window:
        loss_avg, mse_avg = _means(window)
    seconds = run.seconds_before + time.perf_counter() - t0
    save(seconds)
    if world > 1:
        _stop_distributed(own_group)
    return TrainResult(iterations=run.iteration, seconds=seconds, loss=loss_avg, mse=mse_avg, history=run.history,
                       checkpoint=Path(out) if out is not None else None)
