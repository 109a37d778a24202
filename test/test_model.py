"""The denoiser: shapes, permutation equivariance inside a group, and the reach of its grid context."""
from __future__ import annotations

import pytest
import torch

from gdm_ros.config import ModelConfig
from gdm_ros.stage2.network import GroupBatch, build_model, count_parameters, timestep_embedding


def plain_config(**fields) -> ModelConfig:
    """The network of the paper (eps from x_t, no cell prior) unless ``fields`` say otherwise; the defaults are the
    shipped recipe's."""
    return ModelConfig(**{'preconditioning': 'none', 'height_bands': (), 'return_reach': 0, 'structure_latent': False,
                          **fields})


def grid_batch(rows: int = 30, cols: int = 7, per_group: int = 4, seed: int = 0, t: int = 500) -> GroupBatch:
    gen = torch.Generator().manual_seed(seed)
    r, c = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing='ij')
    cell = torch.stack([r.reshape(-1), c.reshape(-1)], 1)
    g = len(cell)
    group = torch.arange(g).repeat_interleave(per_group)
    return GroupBatch(x=torch.randn(len(group), 3, generator=gen), group=group,
                      features=torch.randn(g, 3, generator=gen), cell=cell,
                      sample=torch.zeros(g, dtype=torch.long), t=torch.tensor([t]), grid_size=(rows, cols))


def test_output_shape_dtype_and_device_from_config():
    torch.manual_seed(0)
    model = build_model(plain_config(hidden=16, grid_channels=8, grid_layers=2, device='cpu'))
    batch = grid_batch()
    out = model(batch)
    assert out.shape == (batch.x.shape[0], 3) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    assert all(p.device.type == 'cpu' for p in model.parameters())
    assert count_parameters(model) > 0


def test_timestep_embedding_distinguishes_steps():
    e = timestep_embedding(torch.tensor([0, 1, 999]), 32)
    assert e.shape == (3, 32)
    assert not torch.allclose(e[0], e[1]) and not torch.allclose(e[1], e[2])


def test_permuting_points_inside_a_group_permutes_the_output():
    torch.manual_seed(0)
    model = build_model(plain_config(hidden=16, grid_channels=8, grid_layers=2)).eval()
    batch = grid_batch(per_group=5)
    perm = torch.arange(batch.x.shape[0]).view(-1, 5)[:, torch.tensor([3, 0, 4, 1, 2])].reshape(-1)
    out = model(batch)
    shuffled = GroupBatch(batch.x[perm], batch.group, batch.features, batch.cell, batch.sample, batch.t,
                          batch.grid_size)
    torch.testing.assert_close(model(shuffled), out[perm], atol=1e-5, rtol=1e-5)


def _changed_rows(model, batch, row: int) -> set[int]:
    """Grid rows whose outputs change when the points of the groups in ``row`` change."""
    base = model(batch)
    x = batch.x.clone()
    x[batch.cell[batch.group, 0] == row] += 3.0
    moved = model(GroupBatch(x, batch.group, batch.features, batch.cell, batch.sample, batch.t,
                             batch.grid_size))
    diff = (moved - base).abs().sum(1) > 1e-6
    return set(batch.cell[batch.group[diff], 0].tolist())


def test_grid_context_reaches_exactly_the_receptive_field():
    torch.manual_seed(0)
    model = build_model(plain_config(hidden=8, grid_channels=8, grid_layers=3)).eval()
    assert model.receptive_field == 1 + 2 + 4
    rows = _changed_rows(model, grid_batch(rows=40), row=20)
    assert rows == set(range(13, 28))


def test_without_grid_layers_groups_are_independent():
    torch.manual_seed(0)
    model = build_model(plain_config(hidden=8, grid_channels=8, grid_layers=0)).eval()
    assert model.receptive_field == 0
    assert _changed_rows(model, grid_batch(), row=11) == {11}


def test_grids_of_a_batch_do_not_mix_and_shared_cells_are_averaged():
    torch.manual_seed(0)
    model = build_model(plain_config(hidden=8, grid_channels=8, grid_layers=2)).eval()
    a, b = grid_batch(seed=1, t=100), grid_batch(seed=2, t=700)
    ga = a.features.shape[0]
    both = GroupBatch(torch.cat([a.x, b.x]), torch.cat([a.group, b.group + ga]),
                      torch.cat([a.features, b.features]), torch.cat([a.cell, b.cell]),
                      torch.cat([a.sample, b.sample + 1]), torch.tensor([100, 700]), a.grid_size)
    out = model(both)
    torch.testing.assert_close(out[:a.x.shape[0]], model(a), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out[a.x.shape[0]:], model(b), atol=1e-5, rtol=1e-5)
    # two groups in one cell (stage 1 fill rays can do that): finite output, no error
    dup = GroupBatch(a.x, a.group, a.features, a.cell.clone().index_fill_(0, torch.tensor([1]), 0), a.sample,
                     a.t, a.grid_size)
    assert torch.isfinite(model(dup)).all()


def test_output_does_not_depend_on_how_many_points_a_group_has():
    # duplicating every point changes each group's count but not its point set: the outputs must not change
    torch.manual_seed(0)
    model = build_model(plain_config(hidden=16, grid_channels=8, grid_layers=2)).eval()
    batch = grid_batch(per_group=3)
    doubled = GroupBatch(batch.x.repeat(2, 1), batch.group.repeat(2), batch.features, batch.cell, batch.sample,
                         batch.t, batch.grid_size)
    out = model(batch)
    torch.testing.assert_close(model(doubled), out.repeat(2, 1), atol=1e-5, rtol=1e-5)


def test_edm_preconditioning_gives_unit_scale_inputs_and_targets():
    """The network input and the F that reproduces the true noise have unit spread at every t (per axis)."""
    from gdm_ros.config import ScheduleConfig
    from gdm_ros.stage2.schedulers import NoiseSchedule

    cfg = plain_config(hidden=8, grid_channels=8, grid_layers=1, preconditioning='edm', data_std=(0.3, 0.3, 5.0))
    model = build_model(cfg, ScheduleConfig())
    schedule = NoiseSchedule(ScheduleConfig())
    gen = torch.Generator().manual_seed(0)
    n = 20000
    x0 = torch.randn((n, 3), generator=gen) * torch.tensor(cfg.data_std)
    eps = torch.randn((n, 3), generator=gen)
    for t in (0, 100, 500, 999):
        xt = schedule.add_noise(x0, eps, t).float()
        batch = GroupBatch(x=xt, group=torch.zeros(n, dtype=torch.int64), features=torch.zeros(1, 3),
                           cell=torch.zeros(1, 2, dtype=torch.int64), sample=torch.zeros(1, dtype=torch.int64),
                           t=torch.tensor([t]), grid_size=(1, 1))
        inp, (skip, scale) = model._precondition(batch)
        target = (skip * inp - eps) / scale   # the F for which eps_hat == eps
        assert torch.allclose(inp.std(0), torch.ones(3), atol=0.05), (t, inp.std(0))
        assert torch.allclose(target.std(0), torch.ones(3), atol=0.05), (t, target.std(0))
        assert model(batch).shape == (n, 3)


def test_preconditioned_loss_weight_turns_the_noise_mse_into_the_mse_of_f():
    """weight * (eps_hat - eps)^2 == (F - F_target)^2 for every point, axis and t; other networks refuse."""
    from gdm_ros.config import ScheduleConfig
    from gdm_ros.errors import GdmError

    cfg = plain_config(hidden=8, grid_channels=8, grid_layers=1, preconditioning='edm', data_std=(0.3, 0.3, 5.0))
    model = build_model(cfg, ScheduleConfig())
    for t in (0, 400, 999):
        batch = grid_batch(rows=4, cols=3, t=t)
        eps = torch.randn(batch.x.shape, generator=torch.Generator().manual_seed(t))
        inp, (skip, scale) = model._precondition(batch)
        f_target = (skip * inp - eps) / scale
        with torch.no_grad():
            eps_hat = model(batch)
            f = (skip * inp - eps_hat) / scale
        weighted = model.loss_weight(batch) * (eps_hat - eps) ** 2
        torch.testing.assert_close(weighted, (f - f_target) ** 2, rtol=2e-3, atol=1e-5)
    with pytest.raises(GdmError, match='preconditioning = edm'):
        build_model(plain_config(hidden=8, grid_channels=8, grid_layers=1)).loss_weight(grid_batch())


def test_edm_preconditioning_needs_the_schedule():
    from gdm_ros.errors import GdmError

    with pytest.raises(GdmError):
        build_model(plain_config(preconditioning='edm'))
