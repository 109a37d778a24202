"""The contract between stage 2 and a trained network.

:func:`gdm_ros.stage2.denoising.denoise_groups` samples with any :class:`Denoiser`: something that predicts the noise
of a
:class:`~gdm_ros.stage2.network.GroupBatch`, says on which noise schedule it was trained (the sampler must run on that
one,
whatever the run-time sampler settings are) and how far its grid context reaches (groups are batched with that
halo, so the batching does not change the result). :class:`TrainedDenoiser` is the package's own: a
:class:`~gdm_ros.stage2.network.GroupDenoiser` together with its schedule, what
:func:`gdm_ros.training.checkpoints.load_checkpoint`
opens a file to. Tests and experiments pass their own (closed-form oracles, mixtures of two networks).

A checkpoint with few-step students (:mod:`gdm_ros.training.distillation`) opens to a :class:`DistilledDenoiser`:
the teacher, which every sampler but ``distilled`` runs, and one student network per step count;
:func:`network_for` picks the one a run's sampler settings name.

A network with a cell prior (``model.height_bands``, :mod:`gdm_ros.stage2.cell_prior`) is also a
:class:`BandedDenoiser`:
it says its band edges and predicts each cell's band shares and point rate; the sampler then conditions every
point on a drawn band.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Mapping, Protocol, runtime_checkable

import numpy as np
import torch

from gdm_ros.stage2.cell_prior import CellEstimate, PriorBatch
from gdm_ros.config import SamplingConfig, ScheduleConfig
from gdm_ros.errors import ConfigError, GdmError
from gdm_ros.stage2.conditioning import network_features
from gdm_ros.stage2.network import GroupBatch, GroupDenoiser

if TYPE_CHECKING:  # pragma: no cover
    from gdm_ros.stage1.corridor import Corridor


@runtime_checkable
class Denoiser(Protocol):
    """What stage 2 needs of a trained network."""

    @property
    def schedule(self) -> ScheduleConfig:
        """The forward process the network was trained on."""
        ...

    @property
    def receptive_field(self) -> int:
        """How many grid cells away (each direction) a group's output depends on other groups' inputs."""
        ...

    @property
    def device(self) -> torch.device:
        """Where the network's inputs must be."""
        ...

    def predict_noise(self, batch: GroupBatch) -> torch.Tensor:
        """eps_hat (N, 3) for the points of ``batch`` (called under ``torch.inference_mode``)."""
        ...


@runtime_checkable
class BandedDenoiser(Denoiser, Protocol):
    """A :class:`Denoiser` that may be conditioned on height bands and predicts them per cell."""

    @property
    def height_bands(self) -> tuple[float, ...]:
        """Band edges above the road [m]; () when the network has no cell prior."""
        ...

    def cell_prior(self, batch: PriorBatch) -> CellEstimate:
        """Band probabilities and expected point counts of every cell of ``batch``."""
        ...


@dataclass(frozen=True)
class TrainedDenoiser:
    """A :class:`~gdm_ros.stage2.network.GroupDenoiser` and the noise schedule it was trained on (a :class:`Denoiser`).

    The network is put in eval mode: this object is for sampling; training works on the module itself.

    Attributes:
        network: the torch module.
        schedule: the schedule section of its training run.
    """

    network: GroupDenoiser
    schedule: ScheduleConfig

    def __post_init__(self) -> None:
        self.network.eval()

    @property
    def receptive_field(self) -> int:
        """The network's grid reach in cells (:attr:`gdm_ros.stage2.network.GroupDenoiser.receptive_field`)."""
        return self.network.receptive_field

    @property
    def device(self) -> torch.device:
        """The device of the network's weights."""
        return next(self.network.parameters()).device

    def predict_noise(self, batch: GroupBatch) -> torch.Tensor:
        """eps_hat (N, 3) float32 for the points of ``batch``."""
        return self.network(batch)

    @property
    def height_bands(self) -> tuple[float, ...]:
        """The network's band edges (``model.height_bands``); () without a cell prior."""
        return tuple(self.network.cfg.height_bands)

    def cell_prior(self, batch: PriorBatch) -> CellEstimate:
        """Band probabilities and expected point counts of every cell (:class:`gdm_ros.stage2.cell_prior.CellPrior`).

        Raises:
            GdmError: the network has no cell prior.
        """
        if self.network.prior is None:
            raise GdmError('this network has no cell prior (model.height_bands is empty)')
        return CellEstimate.from_output(self.network.prior(batch))

    def group_features(self, corridor: 'Corridor', returns: np.ndarray | None) -> np.ndarray:
        """The network's per-group inputs: the corridor features and what it is told of the sparse returns
        (:func:`gdm_ros.stage2.conditioning.network_features`). Optional for other denoisers: without it the
        sampler gives them the corridor features."""
        return network_features(corridor, returns, self.network.cfg)


@dataclass(frozen=True)
class DistilledDenoiser(TrainedDenoiser):
    """A trained network (the teacher, which it is as a :class:`Denoiser`) with its few-step students.

    Attributes:
        students: step count -> the student distilled to sample in that many DDIM steps (same schedule, same
            cell prior as the teacher).
    """

    students: Mapping[int, TrainedDenoiser] = field(default_factory=dict)


def network_for(model: Denoiser, sampling: SamplingConfig) -> Denoiser:
    """The network a run samples with: the student for ``sampling.steps`` when ``sampling.sampler`` is
    ``distilled``, else ``model`` itself.

    Raises:
        ConfigError: ``distilled`` with a model that has no student for that many steps.
    """
    if sampling.sampler != 'distilled':
        return model
    students = getattr(model, 'students', None) or {}
    if not students:
        raise ConfigError('sampling.sampler', 'distilled runs a few-step student of the checkpoint, and this one has '
                                              'none (gdm_distill makes them beside it); or choose sampler ddim')
    if sampling.steps not in students:
        have = ', '.join(str(n) for n in sorted(students))
        raise ConfigError('sampling.steps', f'the checkpoint\'s students take {have} steps, not {sampling.steps} '
                                            f'(choose one of them, or sampler ddim)')
    return students[sampling.steps]
