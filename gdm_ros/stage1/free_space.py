"""The driven volume is known free: a rule that keeps the sampler's clean-point estimates out of it.

The vehicle that drove the path occupied, at every station, the box ``|lateral| < vehicle.half_width`` and
``0.3 m < height < vehicle.height`` above the road. Nothing can stand there (a blind human knows the ground they
walked on is free and flat), yet an unconstrained network puts points there wherever it hedges between the road
and what stands beside it (without this rule 6.5 % of the imagined points on the demo drive; ground truth: none).

The rule acts on the clean-sample estimate x0 of every sampler step, like the height clip (diffusers'
``clip_sample``): an estimate that falls inside the volume is put on the road surface below it (its horizontal
position kept), and the sampler steps with the noise that the projected estimate implies. So the points that
would have gone there are drawn to the road from the first step on, their neighbours in the group and on the grid
see a road there, and the number of points is unchanged: nothing is deleted after sampling. With DDIM, DDPM and
DPM-Solver the last step returns the estimate itself, so the final map holds no point inside the volume.

Which road: the one under the *nearest driven station* horizontally, from every pass of the drive near the tile,
not only the station the point's group belongs to. Where a drive comes back along a parallel street, crosses
itself or turns tightly, a group of one pass can reach the road of another; on a cross slope its points then hang
in the other pass's swept volume (the stage-1 band is flat along the normal). Only the nearest station's road
and height count, as in :func:`gdm_ros.metrics.path_frame`, which scores the rule.

Coordinates: the estimates live in group frames (:mod:`gdm_ros.stage1.grouping`): the origin is the road point of the
cell, the columns of the frame are the station's (along, left, up), and "up" is world z, so moving an estimate to
a road height changes only its local z.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from gdm_ros.config import VehicleConfig

#: The bottom of the swept volume above the road [m]: below it lie the road surface and curbs.
FLOOR = 0.3


class DrivenVolume:
    """Projects clean-point estimates inside the swept volume onto the road (see the module docstring).

    Args:
        road: (D, 3) world points of the road under the driven stations, densely spaced along each pass
            (:func:`gdm_ros.stage1.driven_road.road_under`).
        origins: (P, 3) world origin of each point's group frame.
        frames: (P, 3, 3) each point's group frame (world = origin + frame @ local), its third column world z.
        vehicle: the vehicle's half width and height.
        device: where the sample lives.
    """

    def __init__(self, road: np.ndarray, origins: np.ndarray, frames: np.ndarray, vehicle: VehicleConfig,
                 device: torch.device):
        road = np.asarray(road, dtype=np.float64).reshape(-1, 3)
        self.half_width = float(vehicle.half_width)
        self.top = float(vehicle.height)
        self._tree = cKDTree(road[:, :2]) if len(road) else None
        self._road_z = road[:, 2]
        self._near_road = _NearRoad(road[:, :2], self.half_width)
        self._origins = torch.from_numpy(np.asarray(origins, dtype=np.float32)).to(device)
        self._frames = torch.from_numpy(np.asarray(frames, dtype=np.float32)).to(device)

    def _lift(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(inside (P,) bool, height above the nearest road (P,))`` of the estimates ``x0`` (local frames)."""
        world = self._origins + torch.bmm(self._frames, x0[:, :, None])[:, :, 0]
        points = world.detach().double().cpu().numpy()
        height = np.full(len(points), np.nan)
        if self._tree is not None and len(points):
            # most points lie far from every road: the tree is asked only about those the raster cannot rule out
            ask = np.flatnonzero(self._near_road(points[:, :2]))
            distance, index = self._tree.query(points[ask, :2], k=1, distance_upper_bound=self.half_width)
            near = np.isfinite(distance)
            height[ask[near]] = points[ask[near], 2] - self._road_z[index[near]]
        h = torch.from_numpy(height).to(x0)
        inside = (h > FLOOR) & (h < self.top)  # NaN (no road within the half width) compares False
        return inside, h

    def inside(self, x0: torch.Tensor) -> torch.Tensor:
        """(P,) bool: which estimates lie inside the swept volume."""
        return self._lift(x0)[0]

    def clip(self, x0: torch.Tensor) -> torch.Tensor:
        """``x0`` with the estimates inside the volume put on the road under them."""
        inside, height = self._lift(x0)
        down = torch.zeros_like(x0)
        down[:, 2] = torch.where(inside, height, torch.zeros_like(height))
        return x0 - down


class _NearRoad:
    """A raster of the cells within ``reach`` of some road point: a cheap test that rules most points out."""

    def __init__(self, road_xy: np.ndarray, reach: float):
        self.cell = max(reach / 2.0, 1e-3)
        pad = int(np.ceil(reach / self.cell)) + 1  # every cell that holds a point within reach of a road point
        if not len(road_xy):
            self.lo, self.grid = np.zeros(2), np.zeros((1, 1), dtype=bool)
            return
        self.lo = road_xy.min(axis=0) - (pad + 1) * self.cell
        ij = np.floor((road_xy - self.lo) / self.cell).astype(np.int64)
        self.grid = np.zeros(tuple(ij.max(axis=0) + pad + 2), dtype=bool)
        for di in range(-pad, pad + 1):
            for dj in range(-pad, pad + 1):
                self.grid[ij[:, 0] + di, ij[:, 1] + dj] = True

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: may lie within reach of the road (True for all that do, and a few more)."""
        ij = np.floor((xy - self.lo) / self.cell)
        shape = np.array(self.grid.shape)
        inside = np.all((ij >= 0) & (ij < shape), axis=1)
        out = np.zeros(len(xy), dtype=bool)
        k = ij[inside].astype(np.int64)
        out[inside] = self.grid[k[:, 0], k[:, 1]]
        return out
