"""What a training run is and saves, so that a run resumed from its checkpoint continues exactly.

A run is the network, the AdamW optimiser, the numpy Generator of the crops and the torch Generator of the noise
(both from ``train.seed`` and the rank), the weight average (:mod:`gdm_ros.training.averaging`), the iteration,
the loss history and the seconds trained. Its checkpoint (:mod:`gdm_ros.training.checkpoints`) holds all of them:
the shipped weights (the average, when there is one) as the file's weights and the rest as its ``train_state``.
A checkpoint resumes only a run of the same config but for the device, the threads, the run length, the snapshot
interval and the sampling section.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gdm_ros.config import GdmConfig, SamplingConfig
from gdm_ros.errors import CheckpointError
from gdm_ros.stage2.network import GroupDenoiser, build_model
from gdm_ros.training.averaging import WeightAverage
from gdm_ros.training.checkpoints import load_checkpoint, save_checkpoint


def snapshot_path(out: str | Path, iteration: int) -> Path:
    """Where ``train.snapshot_every`` keeps the checkpoint of ``iteration``: ``OUT.itNNNNNN.pt``."""
    out = Path(out)
    return out.with_name(f'{out.stem}.it{iteration:06d}{out.suffix}')


def _resumable(cfg: GdmConfig) -> GdmConfig:
    """The parts of a config that must agree to resume: all but the device, threads, the run length, the
    snapshot interval and the sampling section (training uses only the noise schedule; sampler defaults may change
    between releases without touching a run)."""
    return cfg.replace(model=dataclasses.replace(cfg.model, device='cpu', num_threads=0),
                       train=dataclasses.replace(cfg.train, iterations=1, max_seconds=0.0, snapshot_every=0),
                       sampling=SamplingConfig())


@dataclass
class RunState:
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
    def start(cls, cfg: GdmConfig, device: torch.device, rank: int) -> 'RunState':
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

    @property
    def shipped(self) -> torch.nn.Module:
        """The network a checkpoint holds: the weight average where there is one, else the trained weights."""
        return self.average.model if self.average is not None else self.model

    def save(self, out: Path, meta: dict[str, Any], seconds: float) -> None:
        """Write the checkpoint (and the snapshot ``train.snapshot_every`` asks for).

        Raises:
            CheckpointError: a file cannot be written.
        """
        state = {'optimizer': self.opt.state_dict(), 'numpy_rng': json.dumps(self.rng.bit_generator.state),
                 'torch_gen': self.gen.get_state(), 'iteration': self.iteration,
                 'history': json.dumps(self.history), 'seconds': seconds}
        shipped = self.shipped
        if self.average is not None:
            state['model'] = {k: v.detach().cpu() for k, v in self.model.state_dict().items()}
        save_checkpoint(out, shipped, self.cfg, meta, train_state=state)
        every = self.cfg.train.snapshot_every
        if every > 0 and self.iteration % every == 0:
            save_checkpoint(snapshot_path(out, self.iteration), shipped, self.cfg, meta, train_state=state)
