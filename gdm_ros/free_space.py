"""The driven volume is known free: a rule that keeps the sampler's clean-point estimates out of it.

The vehicle that drove the path occupied, at every station, the box ``|lateral| < vehicle.half_width`` and
``0.3 m < height < vehicle.height`` above the road. Nothing can stand there (a blind human knows the ground they
walked on is free and flat), yet an unconstrained network puts points there wherever it hedges between the road
and what stands beside it (issue 13: 6.5 % of the imagined points on the demo drive; ground truth: none).

The rule acts on the clean-sample estimate x0 of every sampler step, like the height clip (diffusers'
``clip_sample``): an estimate that falls inside the volume is put on the road surface below it (height 0, its
along/lateral position kept), and the sampler steps with the noise that the projected estimate implies. So the
points that would have gone there are drawn to the road from the first step on, their neighbours in the group and
on the grid see a road there, and the number of points is unchanged: nothing is deleted after sampling. With DDIM,
DDPM and DPM-Solver the last step returns the estimate itself, so the final map holds no point inside the volume.

Coordinates: group frames (:mod:`gdm_ros.grouping`): the origin is the road point of the cell, the axes are the
station's (along, left, up), so a point's height above the road is its local z and its lateral offset from the
path is the cell's ``Corridor.lateral`` plus its local y.
"""
from __future__ import annotations

import numpy as np
import torch

from gdm_ros.config import VehicleConfig

#: The bottom of the swept volume above the road [m]: below it lie the road surface and curbs.
FLOOR = 0.3


class DrivenVolume:
    """Projects clean-point estimates inside the swept volume onto the road (see the module docstring).

    Args:
        lateral: (P,) lateral offset [m] of each point's group anchor from the path (``Corridor.lateral[group]``).
        vehicle: the vehicle's half width and height.
        device: where the sample lives.
    """

    def __init__(self, lateral: np.ndarray, vehicle: VehicleConfig, device: torch.device):
        self.lateral = torch.from_numpy(np.asarray(lateral, dtype=np.float32)).to(device)
        self.half_width = float(vehicle.half_width)
        self.top = float(vehicle.height)

    def inside(self, x0: torch.Tensor) -> torch.Tensor:
        """(P,) bool: which estimates lie inside the swept volume."""
        z = x0[:, 2]
        return ((self.lateral + x0[:, 1]).abs() < self.half_width) & (z > FLOOR) & (z < self.top)

    def clip(self, x0: torch.Tensor) -> torch.Tensor:
        """``x0`` with the estimates inside the volume put on the road (height 0)."""
        return torch.where(self.inside(x0)[:, None], x0 * _FLATTEN.to(x0), x0)


_FLATTEN = torch.tensor([1.0, 1.0, 0.0])
