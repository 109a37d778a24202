"""The driven volume is known free: the clean-sample rule, and stage 2 with a denoiser that wants to fill it."""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from gdm_ros.config import CorridorConfig, GdmConfig, SamplingConfig, ScheduleConfig, VehicleConfig
from gdm_ros.stage1.corridor import build_corridor
from gdm_ros.voxels import keys_to_cells
from gdm_ros.stage2.denoising import denoise_groups
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.stage1.driven_road import ROAD_STEP, passes_near, road_under
from gdm_ros.stage1.free_space import FLOOR, DrivenVolume
from gdm_ros.stage2.network import GroupBatch
from gdm_ros.stage1.paths import resample_path


def _straight_road(length: float = 20.0, z: float = 0.0) -> np.ndarray:
    x = np.arange(-length, length + 0.5, 1.0)
    return road_under([np.stack([x, np.zeros_like(x), np.full_like(x, z)], axis=1)], 0.0)


def test_estimates_inside_the_volume_go_to_the_road_and_the_others_stay():
    # group frames: origins at the road at lateral offsets 0, 1, -1.2, 2, 0.5, 0; axes = world axes
    lateral = np.array([0.0, 1.0, -1.2, 2.0, 0.5, 0.0])
    origins = np.stack([np.zeros(6), lateral, np.zeros(6)], axis=1)
    frames = np.repeat(np.eye(3)[None], 6, axis=0)
    rule = DrivenVolume(_straight_road(), origins, frames, VehicleConfig(half_width=1.5, height=2.5),
                        torch.device('cpu'))
    x0 = torch.tensor([[0.2, 0.3, 1.0],     # inside: on the path, 1 m up
                       [0.0, 0.4, 2.4],     # inside: lateral 1.4 m, just under the roof
                       [0.1, -0.2, 0.5],    # inside on the right: lateral -1.4 m
                       [0.0, -0.3, 1.0],    # outside: lateral 1.7 m
                       [0.0, 0.0, 2.6],     # above the roof: free space ends at 2.5 m
                       [0.0, 0.0, FLOOR - 0.05]])  # the road surface itself
    out = rule.clip(x0.clone())
    inside = np.array([True, True, True, False, False, False])
    np.testing.assert_array_equal(rule.inside(x0).numpy(), inside)
    np.testing.assert_allclose(out[inside, 2].numpy(), 0.0, atol=1e-6)
    np.testing.assert_allclose(out[inside, :2].numpy(), x0[inside, :2].numpy())  # along/lateral kept
    np.testing.assert_allclose(out[~inside].numpy(), x0[~inside].numpy())


def test_a_point_of_one_pass_over_another_pass_goes_to_that_pass_road():
    """A return pass 8 m to the left and 1 m higher (a cross slope): its band reaches the first pass's road at
    the height of its own road, 1 m above the first pass's, inside the first pass's swept volume."""
    roads = np.concatenate([_straight_road(), _straight_road(z=1.0) + np.array([0.0, 8.0, 0.0])])
    origins = np.array([[0.0, 8.0, 1.0], [0.0, 8.0, 1.0], [0.0, 8.0, 1.0]])  # groups of the second pass
    frames = np.repeat(np.eye(3)[None], 3, axis=0)
    rule = DrivenVolume(roads, origins, frames, VehicleConfig(), torch.device('cpu'))
    x0 = torch.tensor([[0.0, -8.0, 0.0],    # on its own band, over the first road: 1 m above it -> down to it
                       [0.0, -4.0, 0.0],    # half way: 4 m from both roads, outside both volumes
                       [0.0, 0.0, 0.5]])    # on its own road, 0.5 m up: inside its own volume -> its road
    out = rule.clip(x0.clone()).numpy()
    np.testing.assert_allclose(out[0], [0.0, -8.0, -1.0], atol=1e-6)  # world z 0: the first road
    np.testing.assert_allclose(out[1], [0.0, -4.0, 0.0])
    np.testing.assert_allclose(out[2], [0.0, 0.0, 0.0], atol=1e-6)


def test_passes_split_at_jumps_and_box_edges():
    def street(x0: float, x1: float, y: float) -> np.ndarray:
        x = np.arange(x0, x1, 1.0 if x1 > x0 else -1.0)
        return np.stack([x, np.full_like(x, y), np.zeros_like(x)], axis=1)

    drive = np.concatenate([street(0, 20, 0.0),     # first pass, in the box
                            street(40, 46, 0.0),    # a 21 m jump inside the box: a new run, no road between
                            street(300, 310, 0.0),  # out of the box
                            street(19, -1, 3.0)])   # the same street driven back, 3 m to the left
    passes = passes_near(drive, np.array([-1.0, -1.0]), np.array([50.0, 10.0]), max_step=5.0)
    assert [len(p) for p in passes] == [20, 6, 20]
    road = road_under(passes, ground_offset=1.7)
    first = road_under(passes[:1], ground_offset=1.7)
    assert len(first) == 77 and np.all(np.linalg.norm(np.diff(first[:, :2], axis=0), axis=1) <= ROAD_STEP + 1e-9)
    assert not np.any((road[:, 0] > 19.5) & (road[:, 0] < 39.5) & (road[:, 1] == 0.0))  # no road across the jump
    np.testing.assert_allclose(road[:, 2], -1.7)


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
        sampling = SamplingConfig(sampler='ddim', free_driven_volume=free, steps=5)
        points, conf, group = denoise_groups(corridor, counts, _Hedging(), sampling, np.random.default_rng(1),
                                             vehicle=vehicle)
        lateral = points[:, 1]  # the path is the x axis, the road at z = 0
        inside = (np.abs(lateral) < vehicle.half_width) & (points[:, 2] > FLOOR) & (points[:, 2] < vehicle.height)
        results[free] = (len(points), inside.mean(), np.abs(points[np.abs(lateral) < 1.0, 2]).max())
    assert results[False][0] == results[True][0] == counts.sum()
    assert results[False][1] > 0.1  # the hedging denoiser fills the volume when nothing stops it
    assert results[True][1] == 0.0
    assert results[True][2] < 1e-5  # the points it would have put there lie on the road


def test_a_return_pass_keeps_the_first_pass_volume_free_when_it_knows_the_whole_drive():
    """Out east on y = 0, a U-turn, back west on y = 8 one metre higher (a cross slope). The return pass's flat
    band reaches over the first road at its own height; only the whole drive (``driven``) tells it that this is
    the first pass's road and swept volume. The first pass was imagined before (a node's tile): the cells it holds
    (``skip_keys``: those nearer to its road, once it gave way to the return pass) stay its own, and the return
    pass takes the rest, at the first road's height where that is nearer."""
    out_x = np.arange(0.0, 60.0, 0.5)
    turn = np.linspace(-np.pi / 2, np.pi / 2, 26)[1:-1]
    back_x = out_x[::-1]
    drive = np.concatenate([np.stack([out_x, np.zeros_like(out_x), np.zeros_like(out_x)], axis=1),
                            np.stack([60.0 + 4.0 * np.cos(turn), 4.0 + 4.0 * np.sin(turn), (turn + np.pi / 2) / np.pi],
                                     axis=1),
                            np.stack([back_x, np.full_like(back_x, 8.0), np.ones_like(back_x)], axis=1)])
    window = drive[len(out_x) + len(turn):][20:100]  # the return pass from x = 50 to x = 10
    cfg = GdmConfig().replace(corridor=CorridorConfig(mode=1, width=10.0, ground_offset=0.0),
                              sampling=SamplingConfig(sampler='ddim', steps=5))
    vehicle = cfg.vehicle

    def in_first_volume(points: np.ndarray) -> int:
        over = (np.abs(points[:, 1]) < vehicle.half_width) & (points[:, 0] > 12.0) & (points[:, 0] < 48.0)
        return int(np.sum(over & (points[:, 2] > FLOOR) & (points[:, 2] < vehicle.height)))

    alone = imagine(window, None, cfg, _Hedging())
    y = keys_to_cells(alone.keys)[:, 1] + 0.5
    held = alone.keys[y < 4.0]  # the first pass's cells, nearer to its road (y = 0) than to the return one (y = 8)
    knowing = imagine(window, None, cfg, _Hedging(), driven=drive, skip_keys=held)
    assert in_first_volume(alone.points) > 100  # the band's hedged points hang over the first road
    assert in_first_volume(knowing.points) == 0
    kept = np.isin(alone.keys, knowing.keys)
    assert kept[y > 4.0].all() and not kept[y < 4.0].any()
    # a cell the first pass does not hold is the return pass's, or it would be nobody's: what it lays there stands
    # on the first road (y = 0, z = 0), nothing in the first pass's volume
    taking = imagine(window, None, cfg, _Hedging(), driven=drive)
    assert in_first_volume(taking.points) == 0
    near_first = (taking.centroids[:, 1] < 3.5) & (taking.centroids[:, 0] > 12.0) & (taking.centroids[:, 0] < 48.0)
    assert near_first.sum() > 100 and np.abs(taking.centroids[near_first, 2]).max() < 0.05
