"""Fault corpus: no exception of any type in a tile may kill the node's worker thread (real rclpy node)."""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from gdm_ros.config import ScheduleConfig
from node_helpers import Harness, cloud_points, straight_track


@dataclasses.dataclass
class _Broken:
    """A Denoiser whose forward pass fails with a plain RuntimeError (a bug, not a GdmError)."""

    schedule: ScheduleConfig = dataclasses.field(default_factory=ScheduleConfig)
    receptive_field: int = 0
    device: torch.device = torch.device('cpu')

    def predict_noise(self, batch):
        raise RuntimeError('simulated network failure')


def test_a_tile_that_raises_is_skipped_and_the_worker_goes_on(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor)
    h.node._model = _Broken()  # the worker reads its model per tile; the broken one fails every tile
    positions, quats, stamps = straight_track(130.0, step=1.0)
    h.publish_path(positions[:60], quats[:60], stamps[:60])  # tile 0 (0-30 m) becomes due
    assert h.wait_track(60)
    assert not h.wait_tiles(1, timeout=3.0)  # the tile failed: nothing published
    assert h.node._worker.is_alive()
    h.node._model = None  # the stage-1 baseline: the same worker must imagine the next tiles
    h.publish_path(positions, quats, stamps)  # tiles 1-3 (30-120 m) become due; the worker may join them
    assert h.wait_track(len(positions))
    assert h.wait_tiles(1)
    x = np.concatenate([cloud_points(m)[0][:, 0] for m in h.tiles])
    assert x.min() >= 29.0 and x.max() >= 89.0  # the failed tile left a gap, the later ones were imagined
    assert h.node._worker.is_alive()
