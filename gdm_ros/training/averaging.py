"""The exponential moving average of the trained weights (``train.ema_decay`` > 0).

The maps of single snapshots of one run differ more than their losses do, so with an average the checkpoint
ships the average of the trained weights; the trained weights themselves travel in its resume state
(:mod:`gdm_ros.training.state`).
"""
from __future__ import annotations

import copy

import torch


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
