"""Progressive distillation: the closed-form target, an exact teacher, a round that does its job, the students file."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gdm_ros.config import DistillConfig, SamplingConfig
from gdm_ros.errors import ConfigError
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.stage2.denoiser import DistilledDenoiser, TrainedDenoiser
from gdm_ros.stage2.network import GroupBatch
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.training.checkpoints import load_checkpoint, save_students, students_path
from gdm_ros.training.crops import TrainingData
from gdm_ros.training.distillation import (ddim_sampler, distill, distill_round, nested_targets, round_steps,
                                           student_x0, teacher_steps)
from gdm_ros.training.loop import train
from test_training import synth_block, tiny_config


def test_rounds_halve_the_steps_down_to_the_fewest():
    assert round_steps(DistillConfig(teacher_steps=8, fewest_steps=1)) == [4, 2, 1]
    assert round_steps(DistillConfig(teacher_steps=16, fewest_steps=4)) == [8, 4]


def test_the_target_is_the_clean_sample_whose_ddim_step_lands_on_the_teachers():
    sched = NoiseSchedule(tiny_config().schedule)
    gen = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(500, 3, generator=gen, dtype=torch.float64), torch.randn(500, 3, generator=gen,
                                                                                   dtype=torch.float64)
    for t, end in ((999, 499), (600, 100), (249, -1)):
        x_t = sched.add_noise(x0, eps, t)
        x_end = math.sqrt(sched.abar(end)) * x0 + math.sqrt(1.0 - sched.abar(end)) * eps  # DDIM, eta 0
        torch.testing.assert_close(student_x0(x_t, x_end, sched.abar(t), sched.abar(end)), x0)


class _Exact(torch.nn.Module):
    """The exact noise prediction for data that is one known point per slot (a closed-form teacher)."""

    def __init__(self, x0: torch.Tensor, schedule: NoiseSchedule):
        super().__init__()
        self.x0, self.schedule = x0, schedule

    def forward(self, batch: GroupBatch) -> torch.Tensor:
        a = self.schedule.abar(int(batch.t[0]))
        return (batch.x - math.sqrt(a) * self.x0) / math.sqrt(1.0 - a)


def test_an_exact_teacher_teaches_its_own_clean_sample():
    cfg = tiny_config()
    sched = NoiseSchedule(cfg.schedule)
    gen = torch.Generator().manual_seed(1)
    x0 = torch.randn(64, 3, generator=gen)
    teacher = _Exact(x0, sched)
    sampler = ddim_sampler(cfg, 8)
    for t, (mid, end) in nested_targets(sampler, ddim_sampler(cfg, 4)).items():
        x_t = sched.add_noise(x0, torch.randn(64, 3, generator=gen), t)
        batch = GroupBatch(x=x_t, group=torch.zeros(64, dtype=torch.int64), features=torch.zeros(1, 1),
                           cell=torch.zeros(1, 2, dtype=torch.int64), sample=torch.zeros(1, dtype=torch.int64),
                           t=torch.tensor([t]), grid_size=(1, 1))
        x_end = teacher_steps(teacher, sampler, batch, t, mid, None)
        torch.testing.assert_close(student_x0(x_t, x_end, sched.abar(t), sched.abar(end)), x0,
                                   atol=1e-3, rtol=1e-3)


def test_the_teachers_timesteps_must_nest_the_students():
    cfg = tiny_config()
    assert nested_targets(ddim_sampler(cfg, 8), ddim_sampler(cfg, 4)) == {
        999: (874, 749), 749: (624, 499), 499: (374, 249), 249: (124, -1)}
    with pytest.raises(ConfigError, match='nest'):
        nested_targets(ddim_sampler(cfg, 7), ddim_sampler(cfg, 3))


@pytest.fixture(scope='module')
def teacher_run(tmp_path_factory):
    """A tiny teacher trained on two straight streets, its checkpoint and its data."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    cfg = tiny_config(iterations=150, learning_rate=3e-3)
    data = TrainingData([synth_block(0), synth_block(1)], cfg)
    out = tmp_path_factory.mktemp('teacher') / 'teacher.pt'
    train(cfg, data, out, progress=False, log=lambda _: None)
    torch.set_num_threads(before)
    return out, data


def _one_step_errors(teacher, student, cfg, data, seed: int) -> tuple[float, float]:
    """Mean squared distance to the teacher's two steps 999 -> 499 -> clean of one step by each network."""
    sched = NoiseSchedule(cfg.schedule)
    rng, gen = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
    two, one = ddim_sampler(cfg, 2), ddim_sampler(cfg, 1)
    errors = {'teacher': [], 'student': []}
    for _ in range(8):
        batch, _, _ = data.sample(rng, 2, sched, gen, timestep=999)
        target = teacher_steps(teacher, two, batch, 999, 499, None)
        with torch.no_grad():
            for name, net in (('teacher', teacher), ('student', student)):
                x = one.step(net(batch), 999, batch.x).prev_sample
                errors[name].append(float(torch.mean((x - target) ** 2)))
    return float(np.mean(errors['teacher'])), float(np.mean(errors['student']))


def test_a_round_teaches_one_step_what_the_teacher_does_in_two(teacher_run, one_thread):
    path, data = teacher_run
    loaded = load_checkpoint(path)
    cfg = loaded.config.replace(distill=DistillConfig(teacher_steps=2, iterations=150, batch_blocks=2,
                                                      learning_rate=1e-3))
    cfg = cfg.replace(sampling=SamplingConfig(sampler='ddim', clip_heights=False, isolated_radius=0.0))
    student, history = distill_round(loaded.model.network, 1, cfg, data, np.random.default_rng(0),
                                     torch.Generator().manual_seed(0), progress=False, log=lambda _: None)
    assert [h['steps'] for h in history] == [1] * len(history)
    teacher_error, student_error = _one_step_errors(loaded.model.network, student, cfg, data, seed=99)
    assert student_error < 0.7 * teacher_error, (student_error, teacher_error)


def test_students_open_with_their_teacher_and_run_the_distilled_sampler(teacher_run, tmp_path, one_thread):
    path, data = teacher_run
    loaded = load_checkpoint(path)
    cfg = loaded.config.replace(distill=DistillConfig(teacher_steps=4, iterations=3, batch_blocks=2))
    result = distill(loaded.model, cfg, data, progress=False, log=lambda _: None)
    assert sorted(result.students) == [1, 2]
    teacher = tmp_path / 'teacher.pt'
    teacher.write_bytes(path.read_bytes())
    save_students(teacher, result.students, {'test': True})
    opened = load_checkpoint(teacher)
    assert isinstance(opened.model, DistilledDenoiser) and sorted(opened.model.students) == [1, 2]
    assert opened.students_note == ''

    positions = np.stack([np.arange(40.0), np.zeros(40), np.full(40, 1.7)], 1)
    fast = cfg.replace(sampling=SamplingConfig(sampler='distilled', steps=2, isolated_radius=0.0))
    made = imagine(positions, None, fast, opened.model)
    assert len(made.points) > 0
    # the other samplers run the teacher: the same map as the teacher opened without its students
    ddim = cfg.replace(sampling=SamplingConfig(sampler='ddim', steps=2, isolated_radius=0.0))
    np.testing.assert_array_equal(imagine(positions, None, ddim, opened.model).points,
                                  imagine(positions, None, ddim, loaded.model).points)
    assert not np.array_equal(made.points, imagine(positions, None, ddim, loaded.model).points)
    with pytest.raises(ConfigError, match='students take 1, 2 steps, not 3'):
        imagine(positions, None, cfg.replace(sampling=SamplingConfig(sampler='distilled', steps=3)),
                opened.model)
    with pytest.raises(ConfigError, match='has none'):
        imagine(positions, None, fast, loaded.model)

    # a teacher changed since: it opens alone and says why
    other = load_checkpoint(teacher)
    torch.nn.init.zeros_(other.model.network.out.weight)
    from gdm_ros.training.checkpoints import save_checkpoint
    save_checkpoint(teacher, other.model.network, other.config, other.meta)
    alone = load_checkpoint(teacher)
    assert type(alone.model) is TrainedDenoiser
    assert 'another teacher.pt' in alone.students_note and 'gdm_distill' in alone.students_note
    # ... and the node's refusal of the distilled sampler says it too (not only "has none")
    from gdm_ros.online.startup import NodeModel, check_sampler
    with pytest.raises(ConfigError, match='has none.*another teacher.pt'):
        check_sampler(NodeModel(alone.model, alone.config, 'teacher.pt', alone.students_note), fast)
    check_sampler(NodeModel(alone.model, alone.config, 'teacher.pt', alone.students_note), ddim)
    assert students_path(teacher).name == 'teacher.students.pt'
