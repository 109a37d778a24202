"""Training loss of the group diffusion (paper eq. 14-15).

``L = L_mse + r * (L_mean + L_std)`` with ``L_mean = mean(eps_hat)^2`` and ``L_std = (std(eps_hat) - 1)^2``
over all predicted noise values of the batch: the regulariser (from Nunes et al. 2024) pulls the prediction's
statistics toward those of the standard normal noise it estimates, which speeds up early training.

An optional per-value ``weight`` turns the noise MSE into the MSE of another parametrisation of the same network
(``train.loss_weighting = preconditioned``: EDM's lambda(sigma), see
:meth:`gdm_ros.stage2.network.GroupDenoiser.loss_weight`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class LossParts:
    """The total loss (a tensor, for backward) and its parts as floats (for logs)."""

    total: torch.Tensor
    mse: float
    mean: float
    std: float


def diffusion_loss(eps_hat: torch.Tensor, eps: torch.Tensor, reg_weight: float,
                   weight: torch.Tensor | None = None) -> LossParts:
    """``mean(weight * (eps_hat - eps)^2) + reg_weight * (mean(eps_hat)^2 + (std(eps_hat) - 1)^2)``.

    Args:
        eps_hat: predicted noise, any shape.
        eps: the true noise, same shape.
        reg_weight: r of the paper (5 there; :class:`~gdm_ros.config.TrainConfig` defaults to 0, see its doc).
        weight: per-value weights broadcastable to ``eps``; None: 1. ``LossParts.mse`` stays the plain noise MSE,
            comparable across weightings.
    """
    sq = (eps_hat - eps) ** 2
    mse = torch.mean(sq)
    l_mean = torch.mean(eps_hat) ** 2
    l_std = (torch.std(eps_hat) - 1.0) ** 2
    total = (mse if weight is None else torch.mean(weight * sq)) + reg_weight * (l_mean + l_std)
    return LossParts(total=total, mse=float(mse.detach()), mean=float(l_mean.detach()),
                     std=float(l_std.detach()))
