"""The driven volume is known free: the clean-sample rule, and stage 2 with a denoiser that wants to fill it."""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from gdm_ros.config import CorridorConfig, SamplingConfig, ScheduleConfig, VehicleConfig
from gdm_ros.corridor import build_corridor
from gdm_ros.denoise import denoise_groups
from gdm_ros.free_space import FLOOR, DrivenVolume
from gdm_ros.model import GroupBatch
from gdm_ros.paths import resample_path


def test_estimates_inside_the_volume_go_to_the_road_and_the_others_stay():
    lateral = np.array([0.0, 1.0, -1.2, 2.0, 0.5, 0.0])
    rule = DrivenVolume(lateral, VehicleConfig(half_width=1.5, height=2.5), torch.device('cpu'))
    x0 = torch.tensor([[0.2, 0.3, 1.0],     # inside: on the path, 1 m up
                       [0.0, 0.4, 2.4],     # inside: lateral 1.4 m, just under the roof
                       [0.1, -0.2, 0.5],    # inside on the right: lateral -1.4 m
                       [0.0, -0.3, 1.0],    # outside: lateral 1.7 m
                       [0.0, 0.0, 2.6],     # above the roof: free space ends at 2.5 m
                       [0.0, 0.0, FLOOR - 0.05]])  # the road surface itself
    out = rule.clip(x0.clone())
    inside = np.array([True, True, True, False, False, False])
    np.testing.assert_array_equal(rule.inside(x0).numpy(), inside)
    np.testing.assert_allclose(out[inside, 2].numpy(), 0.0)
    np.testing.assert_allclose(out[inside, :2].numpy(), x0[inside, :2].numpy())  # along/lateral kept
    np.testing.assert_allclose(out[~inside].numpy(), x0[~inside].numpy())


@dataclasses.dataclass
class _Hedging:
    """A denoiser whose clean estimate is always 1.2 m above the road anchor: the fog of issue 13, closed form."""

    schedule: ScheduleConfig = dataclasses.field(default_factory=ScheduleConfig)
    receptive_field: int = 0
    device: torch.device = torch.device('cpu')

    def predict_noise(self, batch: GroupBatch) -> torch.Tensor:
        abar = torch.from_numpy(np.cumprod(1.0 - np.linspace(self.schedule.beta_start, self.schedule.beta_end,
                                                            self.schedule.num_train_timesteps)))
        a = abar[batch.t[batch.sample[batch.group]]].to(batch.x.dtype)[:, None]
        x0 = torch.zeros_like(batch.x)  # every point at its cell's anchor...
        x0[:, 2] = 1.2  # ...but lifted to car height
        return (batch.x - a.sqrt() * x0) / (1.0 - a).sqrt()


def _corridor():
    x = np.arange(0.0, 40.0, 0.5)
    path = resample_path(np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1))
    return build_corridor(path, CorridorConfig(width=6.0, ground_offset=0.0), None, np.random.default_rng(0))


def test_stage2_keeps_the_driven_volume_free_without_losing_points():
    corridor = _corridor()
    counts = np.full(len(corridor.centroids), 4, dtype=np.int64)
    vehicle = VehicleConfig()
    results = {}
    for free in (False, True):
        sampling = SamplingConfig(free_driven_volume=free, steps=5)
        points, conf, group = denoise_groups(corridor, counts, _Hedging(), sampling, np.random.default_rng(1),
                                             vehicle=vehicle)
        lateral = points[:, 1]  # the path is the x axis, the road at z = 0
        inside = (np.abs(lateral) < vehicle.half_width) & (points[:, 2] > FLOOR) & (points[:, 2] < vehicle.height)
        results[free] = (len(points), inside.mean(), np.abs(points[np.abs(lateral) < 1.0, 2]).max())
    assert results[False][0] == results[True][0] == counts.sum()
    assert results[False][1] > 0.1  # the hedging denoiser fills the volume when nothing stops it
    assert results[True][1] == 0.0
    assert results[True][2] < 1e-5  # the points it would have put there lie on the road
