"""Training loss of the group diffusion (paper eq. 15): the MSE of the predicted noise.

The paper adds ``r * (mean(eps_hat)^2 + (std(eps_hat) - 1)^2)`` (eq. 14, from Nunes et al. 2024); it is left out
because r = 5 inflated the predictions where the noise is not predictable and the maps drifted upward, while r = 0
trained better maps in fewer iterations (config/train.yaml, ``train`` section).

An optional per-value ``weight`` turns the noise MSE into the MSE of another parametrisation of the same network
(``train.loss_weighting = preconditioned``: EDM's lambda(sigma), see
:meth:`gdm_ros.stage2.network.GroupDenoiser.loss_weight`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class LossParts:
    """The total loss (a tensor, for backward) and the plain noise MSE as a float (for logs)."""

    total: torch.Tensor
    mse: float


def diffusion_loss(eps_hat: torch.Tensor, eps: torch.Tensor, *, weight: torch.Tensor | None = None) -> LossParts:
    """``mean(weight * (eps_hat - eps)^2)``.

    Args:
        eps_hat: predicted noise, any shape.
        eps: the true noise, same shape.
        weight: per-value weights broadcastable to ``eps``; None: 1. ``LossParts.mse`` stays the plain noise MSE,
            comparable across weightings.
    """
    sq = (eps_hat - eps) ** 2
    mse = torch.mean(sq)
    total = mse if weight is None else torch.mean(weight * sq)
    return LossParts(total=total, mse=float(mse.detach()))
