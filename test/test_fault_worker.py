"""Fault corpus: any exception in a tile costs an attempt of that tile, never the node's worker thread; the tile is
retried, failures are counted and reported (real rclpy nodes)."""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest
import torch
from std_srvs.srv import Trigger

from conftest import wait_for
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


@pytest.mark.slow
def test_a_tile_that_raises_is_retried_and_the_worker_goes_on(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor)
    h.node._worker.model = _Broken()  # the worker reads its model per tile; the broken one fails every tile
    positions, quats, stamps = straight_track(130.0, step=1.0)
    h.publish_path(positions[:60], quats[:60], stamps[:60])  # tile 0 (0-30 m) becomes due
    assert h.wait_track(60)
    assert not h.wait_tiles(1, timeout=3.0)  # the tile failed: nothing published
    assert h.node._worker.is_alive()
    h.node._worker.model = None  # the stage-1 baseline: the same worker must imagine the next tiles
    h.publish_path(positions, quats, stamps)  # tiles 1-3 (30-120 m) become due; the worker may join them
    assert h.wait_track(len(positions))
    assert h.wait_tiles(1)
    def x() -> np.ndarray:
        return np.concatenate([cloud_points(m)[0][:, 0] for m in list(h.tiles)])

    # the failed tile comes back at its next retry (RETRY_DELAYS: 7.5 s after the first attempt): no gap
    assert wait_for(lambda: x().min() < 1.0 and x().max() >= 89.0, 20.0), (x().min(), x().max())
    assert h.node._worker.is_alive() and h.node.session.unfilled == []


def _logged(capfd, text: str, timeout: float = 10.0) -> str:
    """stderr until ``text`` appears in it (the worker logs a failure just after counting it)."""
    err = ''

    def seen() -> bool:
        nonlocal err
        err += capfd.readouterr().err
        return text in err

    assert wait_for(seen, timeout), f'{text!r} not logged'
    return err


def _tiny_checkpoint(tmp_path):
    from gdm_ros.training.checkpoints import save_checkpoint
    from gdm_ros.config import GdmConfig
    from gdm_ros.stage2.network import build_model

    cfg = GdmConfig()
    cfg = cfg.replace(model=dataclasses.replace(cfg.model, hidden=8, grid_channels=4, grid_layers=1, time_embed=4,
                                                height_bands=(), return_reach=0))
    return save_checkpoint(tmp_path / 'tiny.pt', build_model(cfg.model, cfg.schedule), cfg,
                           {'note': 'untrained, test only'})


def test_a_tile_whose_forward_raises_is_skipped_and_the_node_goes_on(ros_context, ros_executor, tmp_path, capfd):
    h = Harness(ros_context, ros_executor, model='checkpoint', checkpoint=str(_tiny_checkpoint(tmp_path)),
                points_per_meter=20.0, sampler='ddim', steps=2)
    broken = threading.Event()
    broken.set()

    def forward_fails(module, inputs):
        if broken.is_set():
            raise RuntimeError('CUDA error: an illegal memory access was encountered (injected)')

    h.node._worker.model.network.register_forward_pre_hook(forward_fails)
    positions, quats, stamps = straight_track(120.0, step=1.0)
    h.publish_path(positions[:46], quats[:46], stamps[:46])
    assert wait_for(lambda: h.node.session.failures[0] >= 1, 30.0), 'the failing tile was not counted'
    err = _logged(capfd, 'tile 0 (0-30 m) failed (RuntimeError: CUDA error')  # logged just after it is counted
    assert 'retrying in 0.5 s' in err
    assert h.node._worker.is_alive() and h.node.session.map_points == 0 and not h.tiles

    broken.clear()
    h.publish_path(positions[:80], quats[:80], stamps[:80])
    assert h.wait_tiles(1, timeout=30.0), 'no tile after the failure: the worker is gone'
    assert h.node._worker.is_alive() and h.node.session.failures[0] >= 1
    assert wait_for(lambda: h.node.session.nothing_left() and len(h.tiles) >= 2, 30.0)  # tile 0 too, retried
    assert h.node.session.unfilled == [] and h.node.session.map_points > 0

    answer = h.node._on_finish(Trigger.Request(), Trigger.Response())
    assert answer.success and 'tile(s) failed so far' in answer.message and 'RuntimeError' in answer.message
    assert 'could not fill' not in answer.message
    h.node.shut_down()
    assert 'map of' in (err := capfd.readouterr().err) and 'tile(s) failed (last: tile 0' in err


def test_an_error_between_tiles_does_not_end_the_worker(ros_context, ros_executor, capfd):
    """A bug outside the generation (here: the claim itself, made to fail once) is logged and the loop goes on."""
    h = Harness(ros_context, ros_executor, max_tiles_per_run=1)
    session = h.node.session
    real_claim, calls = session._claim, []

    def claim_fails_once():
        calls.append(1)
        if len(calls) == 1:
            raise IndexError('index 7 is out of bounds for axis 0 with size 7 (injected)')
        return real_claim()

    session._claim = claim_fails_once
    positions, quats, stamps = straight_track(90.0, step=1.0)
    h.publish_path(positions[:46], quats[:46], stamps[:46])
    assert wait_for(lambda: session.failures[0] == 1, 10.0)
    _logged(capfd, 'the worker between tiles failed (IndexError')
    h.publish_path(positions, quats, stamps)
    assert h.wait_tiles(2), 'the worker did not go on after the failure'
    assert np.isfinite(session.snapshot()[0]).all()
