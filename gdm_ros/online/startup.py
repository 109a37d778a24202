"""What a drive needs before its first tile: the denoiser loaded, and warmed up so that the first tile is not slow.

Kept apart from the session (the state of a drive) because they touch torch and the checkpoint, not the drive.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from gdm_ros.config import GdmConfig, NodeConfig
from gdm_ros.errors import ConfigError
from gdm_ros.pipeline.imagine import imagine


def warm_up(config: GdmConfig, model: Any, should_stop: Callable[[], bool] | None = None) -> float:
    """One tiny generation, so that torch's first call (allocations, kernels: seconds) is not a tile's latency.

    Returns:
        Its wall time [s].

    Raises:
        Cancelled: ``should_stop`` returned True.
        GdmError: the model cannot run.
    """
    t0 = time.perf_counter()
    positions = np.stack([np.arange(12.0), np.zeros(12), np.zeros(12)], axis=1)
    imagine(positions, None, config, model, s_range=(4.0, 6.0), seed=0, should_stop=should_stop)
    return time.perf_counter() - t0


@dataclass(frozen=True)
class NodeModel:
    """What the node runs: the denoiser (None: the stage-1 baseline), the configuration it was trained with (None
    without a model), a name for the log, and why the students beside the checkpoint were not opened ('' if they
    were or there are none)."""

    model: Any
    config: GdmConfig | None
    name: str
    students_note: str = ''


def load_model(node: NodeConfig) -> NodeModel:
    """The denoiser the node runs (``model: none``: the stage-1 baseline). torch is imported only when a model is
    used.

    Raises:
        CheckpointError: the checkpoint is missing, corrupt or does not match.
    """
    if node.model == 'none':
        return NodeModel(None, None, 'stage-1 baseline (model: none)')
    from gdm_ros.training.checkpoints import load_checkpoint

    # torch threads are process-wide; the node's worker is their only user
    loaded = load_checkpoint(node.checkpoint or None, num_threads=node.model_threads)
    students = sorted(getattr(loaded.model, 'students', {}))
    extra = f', students for {", ".join(map(str, students))} steps' if students else \
        (f' ({loaded.students_note})' if loaded.students_note else '')
    return NodeModel(loaded.model, loaded.config, f'checkpoint {node.checkpoint or "(shipped default)"}{extra}',
                     loaded.students_note)


def check_sampler(loaded: NodeModel, config: GdmConfig) -> None:
    """Refuse sampler settings the model cannot run (the distilled sampler with no student for its steps).

    Raises:
        ConfigError: naming ``sampling.steps`` and the step counts the model's students take, or, where the
            checkpoint's students were not opened, why.
    """
    if loaded.model is None:
        return
    from gdm_ros.stage2.denoiser import network_for
    try:
        network_for(loaded.model, config.sampling)
    except ConfigError as exc:
        if not loaded.students_note:
            raise
        raise ConfigError(exc.key, f'{exc.reason}; {loaded.students_note}') from exc
