"""Model checkpoints: the weights together with everything needed to rebuild and trust them.

A checkpoint is one ``torch.save`` file holding a dict::

    format: 'gdm_ros-checkpoint'   version: FORMAT_VERSION
    config: GdmConfig.to_dict() of the training run (the model section rebuilds the network)
    state_dict: the network weights (with ``train.ema_decay`` > 0: the moving average of the trained ones)
    meta: plain data, e.g. {'recipe': {...data...}, 'git_commit': ..., 'iteration': ..., 'loss': ...}
    train_state: optional optimiser / RNG state for resuming, and under 'model' the trained weights of a run with
        a moving average (:meth:`LoadedModel.trained_model`)

It is read with ``torch.load(weights_only=True)``, so opening a checkpoint never runs code from it.

Few-step students (:mod:`gdm_ros.training.distillation`) live beside their teacher in ``NAME.students.pt``::

    format: 'gdm_ros-students'   version: FORMAT_VERSION
    teacher_sha256: the sha256 of the teacher file they were distilled from
    students: {'4': state_dict, '2': ..., '1': ...}   (step count -> weights of the teacher's network)
    meta: plain data (the distill section, the rounds' log, the git commit)

:func:`load_checkpoint` opens them with their teacher (a
:class:`~gdm_ros.stage2.denoiser.DistilledDenoiser`) when the teacher's sha256 matches; a teacher retrained
since then opens alone, and :attr:`LoadedModel.students_note` says why.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import torch

from gdm_ros.config import GdmConfig, config_from_dict
from gdm_ros.stage2.denoiser import DistilledDenoiser, TrainedDenoiser
from gdm_ros.errors import CheckpointError, ConfigError, GdmError
from gdm_ros.provenance import file_sha256
from gdm_ros.stage2.network import build_model

FORMAT = 'gdm_ros-checkpoint'
FORMAT_VERSION = 1
STUDENTS_FORMAT = 'gdm_ros-students'


@dataclass
class LoadedModel:
    """A checkpoint opened for use.

    Attributes:
        model: the network (in eval mode, on the requested device) with the noise schedule it was trained on,
            ready for :func:`gdm_ros.pipeline.imagine.imagine`; ``model.network`` is the torch module.
        config: the full configuration of the training run.
        meta: the checkpoint's metadata (data recipe, git commit, iteration, loss, ...).
        train_state: optimiser and RNG state when the file holds them (for resuming), else None.
    """

    model: TrainedDenoiser
    config: GdmConfig
    meta: dict[str, Any]
    train_state: dict[str, Any] | None = None
    students_note: str = ''  # why the students file beside the checkpoint was not opened ('' if none or opened)

    def trained_model(self) -> TrainedDenoiser | None:
        """The network with the trained weights of a run whose file holds their moving average, else None."""
        if not self.train_state or 'model' not in self.train_state:
            return None
        trained = copy.deepcopy(self.model.network)
        trained.load_state_dict(self.train_state['model'])
        return TrainedDenoiser(trained, self.model.schedule)


#: Model keys added after checkpoints without them were written, with the value those networks have.
_BEFORE_THEIR_KEY = {'return_reach': 0}


def default_checkpoint_path() -> Path:
    """The checkpoint shipped with the package (``gdm_ros/resources/gdm_default.pt``)."""
    return Path(__file__).resolve().parents[1] / 'resources' / 'gdm_default.pt'


def save_checkpoint(path: str | Path, model: torch.nn.Module, config: GdmConfig, meta: dict[str, Any],
                    train_state: dict[str, Any] | None = None) -> Path:
    """Write a checkpoint atomically (a temporary file renamed over ``path``).

    Raises:
        CheckpointError: the file cannot be written.
    """
    path = Path(path)
    module = model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model
    payload: dict[str, Any] = {
        'format': FORMAT,
        'version': FORMAT_VERSION,
        'config': config.to_dict(),
        'state_dict': {k: v.detach().cpu() for k, v in module.state_dict().items()},
        'meta': dict(meta),
    }
    if train_state is not None:
        payload['train_state'] = train_state
    return save_atomic(path, payload, 'checkpoint')


def save_atomic(path: str | Path, payload: dict[str, Any], what: str) -> Path:
    """``torch.save`` to a temporary sibling renamed over ``path``, so a crash never leaves half a file.

    Raises:
        CheckpointError: the file cannot be written (``what`` names it in the message).
    """
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(payload, tmp)
        tmp.replace(path)
    except OSError as exc:
        raise CheckpointError(f'{path}: cannot write {what}: {exc.strerror or exc}') from exc
    return path


def load_checkpoint(path: str | Path | None = None, device: str = 'cpu', num_threads: int = 0) -> LoadedModel:
    """Open a checkpoint (``None``: the shipped default) and rebuild its network on ``device``.

    ``num_threads`` > 0 sets torch's intra-op threads (process-wide), 0 leaves them as they are.

    Raises:
        CheckpointError: the file is missing, unreadable, not a gdm_ros checkpoint, of another format version,
            has an invalid config, or its weights do not fit the network its config describes.
    """
    path = default_checkpoint_path() if path is None else Path(path)
    if not path.is_file():
        raise CheckpointError(f'{path}: checkpoint not found')
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises many types (pickle, zip, runtime) for a damaged file
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f'{path}: not a readable checkpoint ({reason[:200]})') from exc
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise CheckpointError(f'{path}: not a gdm_ros checkpoint (no {FORMAT!r} header)')
    if payload.get('version') != FORMAT_VERSION:
        raise CheckpointError(f'{path}: checkpoint format version {payload.get("version")!r}, '
                              f'this gdm_ros reads version {FORMAT_VERSION}; retrain or use a matching release')
    for key in ('config', 'state_dict', 'meta'):
        if key not in payload:
            raise CheckpointError(f'{path}: checkpoint has no {key!r} entry')
    stored = payload['config']
    if isinstance(stored, dict) and isinstance(stored.get('model'), dict):
        # the keys a network gained after a file was written must take the value that network had, not today's
        # default; the loop's training section is history, not a network, so its new keys take the defaults
        stored = {**stored, 'model': {**_BEFORE_THEIR_KEY, **stored['model']}}
    try:
        config = config_from_dict(stored)
    except ConfigError as exc:
        raise CheckpointError(f'{path}: invalid config in checkpoint: {exc}') from exc
    config = config.replace(model=dataclasses.replace(config.model, device=device, num_threads=num_threads))
    try:
        model = build_model(config.model, config.schedule)
    except GdmError as exc:
        raise CheckpointError(f'{path}: cannot build its network: {exc}') from exc
    try:
        model.load_state_dict(payload['state_dict'], strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()
        detail = ' '.join(line.strip() for line in first[:3])[:300]
        raise CheckpointError(f'{path}: weights do not match the model config in the file: {detail}') from exc
    students, note = _students(path, config)
    trained = DistilledDenoiser(model, config.schedule, students=students) if students else \
        TrainedDenoiser(model, config.schedule)
    return LoadedModel(model=trained, config=config, meta=dict(payload['meta']),
                       train_state=payload.get('train_state'), students_note=note)


def students_path(checkpoint: str | Path) -> Path:
    """Where the few-step students of ``checkpoint`` live: ``NAME.students.pt`` beside ``NAME.pt``."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(f'{checkpoint.stem}.students{checkpoint.suffix}')


def save_students(checkpoint: str | Path, students: Mapping[int, torch.nn.Module], meta: dict[str, Any]) -> Path:
    """Write the students of the teacher file ``checkpoint`` to :func:`students_path` (atomically).

    Raises:
        CheckpointError: the teacher cannot be read or the file cannot be written.
    """
    try:
        digest = file_sha256(checkpoint)
    except OSError as exc:
        raise CheckpointError(f'{checkpoint}: cannot read the teacher: {exc.strerror or exc}') from exc
    payload = {'format': STUDENTS_FORMAT, 'version': FORMAT_VERSION, 'teacher_sha256': digest,
               'students': {str(n): {k: v.detach().cpu() for k, v in m.state_dict().items()}
                            for n, m in sorted(students.items())},
               'meta': dict(meta)}
    return save_atomic(students_path(checkpoint), payload, 'students')


def _students(path: Path, config: GdmConfig) -> tuple[dict[int, TrainedDenoiser], str]:
    """The students beside the teacher ``path`` (rebuilt like it), and why not where they cannot be used."""
    file = students_path(path)
    if not file.is_file():
        return {}, ''
    try:
        payload = torch.load(file, map_location='cpu', weights_only=True)
    except Exception as exc:  # as for the teacher: torch raises many types for a damaged file
        return {}, f'{file}: not readable ({type(exc).__name__})'
    if not isinstance(payload, dict) or payload.get('format') != STUDENTS_FORMAT or \
            payload.get('version') != FORMAT_VERSION:
        return {}, f'{file}: not a gdm_ros students file of version {FORMAT_VERSION}'
    teacher = file_sha256(path)
    if payload.get('teacher_sha256') != teacher:
        return {}, (f'{file} was distilled from another {path.name} (sha256 {str(payload.get("teacher_sha256"))[:12]}, '
                    f'this one {teacher[:12]}): run gdm_distill again')
    students = {}
    for steps, state in dict(payload.get('students', {})).items():
        network = build_model(config.model, config.schedule)
        try:
            network.load_state_dict(state, strict=True)
        except (RuntimeError, TypeError, AttributeError):
            return {}, f'{file}: the {steps}-step student does not fit the teacher\'s network'
        students[int(steps)] = TrainedDenoiser(network, config.schedule)
    return students, ''
