"""gdm_train's multi-process path (torch.distributed, DDP) on 2 CPU processes over gloo, against one process.

Each rank draws its own crops (its random streams are seeded with the rank), so a 2-rank run is the one-process
recipe with twice the crops per step, not the same numbers. What must hold: DDP keeps the ranks' weights identical
(bit for bit), rank 0's checkpoint holds them, and the 2-rank model is as good as a one-process model trained with
the same global batch: its loss on a fixed held-out batch within 10 % of that model's, both well below the untrained
network's.
"""
from __future__ import annotations

import dataclasses
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gdm_ros.config import GdmConfig, config_from_dict
from gdm_ros.stage2.losses import diffusion_loss
from gdm_ros.stage2.network import build_model
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.training.checkpoints import load_checkpoint
from gdm_ros.training.crops import TrainingData
from gdm_ros.training.loop import train

from test_training import synth_block

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]
HERE = Path(__file__).resolve().parent


def ddp_config(batch_blocks: int = 2) -> GdmConfig:
    """A small network with the cell prior and the return field, trained for 200 steps (every rank of the run)."""
    return config_from_dict({
        'model': {'hidden': 16, 'grid_channels': 8, 'grid_layers': 2, 'prior_channels': 8, 'prior_layers': 1,
                  'height_bands': [0.5, 3.0], 'return_reach': 10},
        'corridor': {'width': 8.0, 'width_max': 10.0},
        'train': {'iterations': 200, 'log_every': 50, 'checkpoint_every': 200, 'batch_blocks': batch_blocks,
                  'crop_length': 8, 'width_variants': 2, 'sparse_per_block': 20, 'learning_rate': 5e-3,
                  'ema_decay': 0.0, 'max_seconds': 0.0}})


def _held_out_loss(model: torch.nn.Module, cfg: GdmConfig) -> float:
    """Diffusion loss of ``model`` on 16 fixed crops of a block neither run trained on."""
    data = TrainingData([synth_block(7)], cfg, seed=3)
    batch, eps, _ = data.sample(np.random.default_rng(11), 16, NoiseSchedule(cfg.schedule),
                                torch.Generator().manual_seed(5))
    model.eval()
    with torch.no_grad():
        weight = model.loss_weight(batch)
        return float(diffusion_loss(model(batch), eps, weight=weight).total)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def test_two_gloo_ranks_train_one_model_as_good_as_one_process(tmp_path):
    env = {**os.environ, 'OMP_NUM_THREADS': '1', 'OMP_WAIT_POLICY': 'PASSIVE'}
    proc = subprocess.run([sys.executable, '-m', 'torch.distributed.run', '--nproc_per_node=2', '--nnodes=1',
                           '--master_addr=127.0.0.1', f'--master_port={_free_port()}', str(HERE / 'ddp_rank.py'),
                           str(tmp_path)], env=env, cwd=HERE, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rank0 = torch.load(tmp_path / 'rank0.pt', weights_only=True)
    rank1 = torch.load(tmp_path / 'rank1.pt', weights_only=True)
    assert rank0.keys() == rank1.keys()
    assert all(torch.equal(rank0[k], rank1[k]) for k in rank0)
    saved = load_checkpoint(tmp_path / 'ddp.pt').model.network.state_dict()
    assert all(torch.equal(saved[k], rank0[k]) for k in rank0)

    torch.set_num_threads(1)
    cfg = ddp_config(batch_blocks=4)   # the 2-rank run's global batch
    data = TrainingData([synth_block(0), synth_block(1)], cfg)
    one = train(cfg, data, tmp_path / 'one.pt', progress=False, log=lambda _: None).model
    assert one is not None
    two = load_checkpoint(tmp_path / 'ddp.pt').model.network
    torch.manual_seed(0)
    untrained = build_model(dataclasses.replace(cfg.model), cfg.schedule)
    loss_one, loss_two, loss_none = (_held_out_loss(m, cfg) for m in (one, two, untrained))
    print(f'held-out loss: one process {loss_one:.4f}, two ranks {loss_two:.4f}, untrained {loss_none:.4f}')
    assert loss_one < 0.8 * loss_none and loss_two < 0.8 * loss_none
    assert abs(loss_two - loss_one) <= 0.10 * abs(loss_one)   # measured: 0.5270 vs 0.5271
