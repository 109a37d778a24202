"""Training: the loss goes down, runs are deterministic and resumable, checkpoints fail loudly when damaged."""
from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
import torch

from gdm_ros.training.checkpoints import FORMAT, FORMAT_VERSION, load_checkpoint, save_checkpoint
from gdm_ros.config import GdmConfig, config_from_dict
from gdm_ros.stage2.schedulers import NoiseSchedule
from gdm_ros.errors import CheckpointError
from gdm_ros.stage2.losses import diffusion_loss
from gdm_ros.stage2.network import build_model
from gdm_ros.training.averaging import WeightAverage
from gdm_ros.training.crops import BlockArrays, TrainingData
from gdm_ros.training.loop import train
from gdm_ros.training.state import snapshot_path


def synth_block(seed: int, length: float = 30.0, n: int = 6000) -> BlockArrays:
    """A straight street: road between walls 6 m left and 5 m right, in world coordinates."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(0, length, n)
    kind = rng.random(n)
    lat = np.where(kind < 0.5, rng.uniform(-5, 6, n), np.where(kind < 0.75, 6.0, -5.0))
    z = np.where(kind < 0.5, 0.0, rng.uniform(0, 6, n))
    pts = np.stack([s, lat, z], 1) + rng.normal(0, 0.03, (n, 3))
    k = int(length) + 1
    path = np.stack([np.arange(k, dtype=float), np.zeros(k), np.full(k, 1.7)], 1)
    return BlockArrays(points=pts, path=path, ground_offset=1.7, name=f'synth{seed}')


def tiny_config(**train) -> GdmConfig:
    # the paper's plain eps network without a cell prior, saving the last weights: small and fast; a test turns on
    # what it checks (the defaults are the shipped recipe)
    t = {'iterations': 30, 'log_every': 5, 'checkpoint_every': 10, 'batch_blocks': 2, 'crop_length': 8,
         'width_variants': 2, 'sparse_per_block': 40, 'learning_rate': 1e-3, 'loss_weighting': 'uniform',
         'ema_decay': 0.0, 'max_seconds': 0.0}
    t.update(train)
    return config_from_dict({'model': {'hidden': 16, 'grid_channels': 8, 'grid_layers': 2, 'preconditioning': 'none',
                                       'height_bands': [], 'return_reach': 0,
                                       'structure_latent': False},
                             'corridor': {'width': 8.0, 'width_max': 10.0}, 'train': t,
                             # an untrained net leaves many points alone: tests of densities count them all
                             'sampling': {'isolated_radius': 0.0, 'sampler': 'ddim', 'steps': 10}})


@pytest.fixture(scope='module')
def data():
    return TrainingData([synth_block(0), synth_block(1)], tiny_config())


def test_loss_is_the_noise_mse_and_a_weight_changes_only_the_total():
    eps = torch.randn(1000, 3)
    hat = 0.5 * eps + 0.2
    parts = diffusion_loss(hat, eps)
    torch.testing.assert_close(parts.total, torch.mean((hat - eps) ** 2))
    weight = torch.rand(1000, 1)
    weighted = diffusion_loss(hat, eps, weight=weight)
    torch.testing.assert_close(weighted.total, torch.mean(weight * (hat - eps) ** 2))
    assert weighted.mse == parts.mse
    assert diffusion_loss(eps, eps).mse == 0.0


def test_training_lowers_the_loss_on_a_tiny_set(data, tmp_path, one_thread):
    cfg = tiny_config(iterations=120, learning_rate=3e-3)
    sched = NoiseSchedule(cfg.schedule)
    batch, eps, _ = data.sample(np.random.default_rng(99), 8, sched, torch.Generator().manual_seed(99))

    def held_out_mse(model) -> float:
        with torch.no_grad():
            return diffusion_loss(model.eval()(batch), eps).mse

    torch.manual_seed(cfg.train.seed)
    before = held_out_mse(build_model(cfg.model))  # train() starts from these same initial weights
    result = train(cfg, data, tmp_path / 'm.pt', progress=False, log=lambda _: None)
    after = held_out_mse(load_checkpoint(tmp_path / 'm.pt').model.network)
    assert result.iterations == 120
    assert result.history[-1]['mse'] < result.history[0]['mse']
    assert after < 0.7 * before and after < 0.8


def test_training_is_deterministic_and_resumes_exactly(data, tmp_path, one_thread):
    cfg = tiny_config(iterations=20)
    a, b = tmp_path / 'a.pt', tmp_path / 'b.pt'
    copied = {}

    def log(line: str) -> None:  # at it 15 the file on disk holds the state of it 10
        if line.startswith('it 15 ') and not copied:
            shutil.copy(a, tmp_path / 'mid.pt')
            copied['done'] = True

    train(cfg, data, a, progress=False, log=log)
    train(cfg, data, b, progress=False, log=lambda _: None)
    wa, wb = load_checkpoint(a).model.network.state_dict(), load_checkpoint(b).model.network.state_dict()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], atol=0, rtol=0)

    mid = tmp_path / 'mid.pt'
    assert load_checkpoint(mid).meta['iteration'] == 10
    resumed = train(cfg, data, mid, resume=True, progress=False, log=lambda _: None)
    assert resumed.iterations == 20
    wr = load_checkpoint(mid).model.network.state_dict()
    for k in wa:
        torch.testing.assert_close(wr[k], wa[k], atol=0, rtol=0)

    other = tiny_config(iterations=20, learning_rate=5e-3)
    with pytest.raises(CheckpointError, match='another config'):
        train(other, data, mid, resume=True, progress=False, log=lambda _: None)
    # sampler settings play no part in training: a run resumes across a change of their defaults
    sampler_only = cfg.replace(sampling=dataclasses.replace(cfg.sampling, steps=25, clip_heights=False))
    assert train(sampler_only, data, mid, resume=True, progress=False, log=lambda _: None).iterations == 20
    schedule = cfg.replace(schedule=dataclasses.replace(cfg.schedule, beta_end=0.03))
    with pytest.raises(CheckpointError, match='another config'):
        train(schedule, data, mid, resume=True, progress=False, log=lambda _: None)


def test_weight_average_follows_its_closed_form():
    net = torch.nn.Linear(2, 1)
    average = WeightAverage(net, decay=0.5)
    start = net.weight.detach().clone()
    with torch.no_grad():
        net.weight.fill_(1.0)
    average.update(net)  # warm-up decay min(0.5, 1/10) = 0.1
    torch.testing.assert_close(average.model.weight, 0.1 * start + 0.9)
    average.update(net)  # min(0.5, 2/11)
    d = 2 / 11
    torch.testing.assert_close(average.model.weight, d * (0.1 * start + 0.9) + (1 - d))
    for _ in range(50):
        average.update(net)
    torch.testing.assert_close(average.model.weight, torch.ones_like(start), atol=1e-6, rtol=0)
    assert not average.model.weight.requires_grad


def test_averaged_run_ships_the_average_resumes_exactly_and_keeps_snapshots(data, tmp_path, one_thread):
    cfg = tiny_config(iterations=20, ema_decay=0.9, snapshot_every=10)
    a, plain = tmp_path / 'a.pt', tmp_path / 'plain.pt'
    train(cfg, data, a, progress=False, log=lambda _: None)
    train(tiny_config(iterations=20), data, plain, progress=False, log=lambda _: None)
    shipped, trained = load_checkpoint(a), load_checkpoint(plain).model.network.state_dict()
    # the trained weights are those of the run without an average; the file's weights differ from them
    for k, v in shipped.train_state['model'].items():
        torch.testing.assert_close(v, trained[k], atol=0, rtol=0)
    weights = shipped.model.network.state_dict()
    assert any(not torch.equal(weights[k], trained[k]) for k in trained)

    mid = snapshot_path(a, 10)
    assert mid.name == 'a.it000010.pt' and snapshot_path(a, 20).is_file()
    assert load_checkpoint(mid).meta['iteration'] == 10
    train(cfg, data, mid, resume=True, progress=False, log=lambda _: None)
    resumed = load_checkpoint(mid)
    for k, v in weights.items():
        torch.testing.assert_close(resumed.model.network.state_dict()[k], v, atol=0, rtol=0)
        torch.testing.assert_close(resumed.train_state['model'][k], trained[k], atol=0, rtol=0)
    # the average is part of the run: a file trained without one does not resume into one
    with pytest.raises(CheckpointError, match='another config'):
        train(tiny_config(iterations=30, ema_decay=0.9), data, plain, resume=True, progress=False,
              log=lambda _: None)


def test_preconditioned_loss_needs_an_edm_network(data, tmp_path):
    from gdm_ros.errors import ConfigError

    with pytest.raises(ConfigError, match='loss_weighting'):  # at load time, before any data is prepared
        tiny_config(loss_weighting='preconditioned')
    assembled = tiny_config().replace(train=dataclasses.replace(tiny_config().train, loss_weighting='preconditioned'))
    with pytest.raises(ConfigError, match='loss_weighting'):  # and by train() for a config built with replace()
        train(assembled, data, tmp_path / 'm.pt', progress=False)
    assert not (tmp_path / 'm.pt').exists()


def test_checkpoint_round_trip(tmp_path):
    cfg = tiny_config()
    model = build_model(cfg.model)
    path = save_checkpoint(tmp_path / 'm.pt', model, cfg, {'recipe': {'blocks': 2}, 'git_commit': 'abc'})
    loaded = load_checkpoint(path)
    assert loaded.config == cfg
    assert loaded.meta['recipe'] == {'blocks': 2} and loaded.meta['git_commit'] == 'abc'
    assert not loaded.model.network.training
    assert loaded.model.schedule == cfg.schedule
    for k, v in model.state_dict().items():
        torch.testing.assert_close(loaded.model.network.state_dict()[k], v, atol=0, rtol=0)


def _one_line_error(path) -> str:
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    msg = str(info.value)
    assert '\n' not in msg and str(path) in msg
    return msg


def test_missing_corrupt_and_mismatched_checkpoints_raise_checkpoint_error(tmp_path):
    assert 'not found' in _one_line_error(tmp_path / 'nope.pt')

    junk = tmp_path / 'junk.pt'
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    assert 'not a readable checkpoint' in _one_line_error(junk)

    cfg = tiny_config()
    good = save_checkpoint(tmp_path / 'good.pt', build_model(cfg.model), cfg, {})
    cut = tmp_path / 'cut.pt'
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    assert 'not a readable checkpoint' in _one_line_error(cut)

    foreign = tmp_path / 'foreign.pt'
    torch.save({'weights': torch.zeros(3)}, foreign)
    assert 'not a gdm_ros checkpoint' in _one_line_error(foreign)

    payload = torch.load(good, weights_only=True)
    old = tmp_path / 'old.pt'
    torch.save({**payload, 'version': FORMAT_VERSION + 1}, old)
    assert 'format version' in _one_line_error(old)

    wrong = dict(payload)
    wrong['config'] = {**payload['config'], 'model': {**payload['config']['model'], 'hidden': 24}}
    mismatch = tmp_path / 'mismatch.pt'
    torch.save(wrong, mismatch)
    assert 'do not match' in _one_line_error(mismatch)

    bad_cfg = tmp_path / 'badcfg.pt'
    torch.save({**payload, 'config': {'model': {'hiden': 3}}}, bad_cfg)
    assert 'invalid config' in _one_line_error(bad_cfg)
    assert payload['format'] == FORMAT


def test_gdm_train_cli_trains_from_block_files(tmp_path, capsys, one_thread):
    from gdm_ros.cli.train import main
    from gdm_ros.datasets.blocks import BlockMap, save_block

    folder = tmp_path / 'blocks'
    folder.mkdir()
    for k in range(2):
        b = synth_block(10 + k)
        origin = b.points.mean(0)
        save_block(folder / f'block_{k:05d}.npz', BlockMap(points=(b.points - origin).astype(np.float32),
                                                           origin=origin, path=b.path,
                                                           frames=np.arange(5, dtype=np.int64),
                                                           ground_offset=b.ground_offset))
    cfg_file = tmp_path / 'train.yaml'
    cfg_file.write_text('model: {hidden: 8, grid_channels: 8, grid_layers: 1}\n'
                        'corridor: {width: 8.0, width_max: 10.0}\n'
                        'train: {iterations: 6, log_every: 3, crop_length: 8, batch_blocks: 2, width_variants: 1}\n')
    out = tmp_path / 'model.pt'
    assert main(['--blocks', str(folder), '--config', str(cfg_file), '--out', str(out), '--quiet']) == 0
    loaded = load_checkpoint(out)
    assert loaded.meta['iteration'] == 6
    assert loaded.meta['recipe']['files'] == ['block_00000.npz', 'block_00001.npz']
    assert loaded.config.model.hidden == 8
    assert 'trained 6 iterations' in capsys.readouterr().out

    assert main(['--blocks', str(tmp_path / 'empty'), '--out', str(out), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.startswith('error: ') and err.count('\n') == 1

    # gdm_distill: the students of that checkpoint, beside it, opened with it
    from gdm_ros.cli.distill import main as distill_main
    (tmp_path / 'distill.yaml').write_text('distill: {teacher_steps: 4, iterations: 2, batch_blocks: 2}\n')
    assert distill_main(['--checkpoint', str(out), '--blocks', str(folder), '--config',
                         str(tmp_path / 'distill.yaml'), '--quiet']) == 0
    assert 'distilled students for 1, 2 steps' in capsys.readouterr().out
    opened = load_checkpoint(out)
    assert sorted(opened.model.students) == [1, 2]
    assert distill_main(['--checkpoint', str(tmp_path / 'missing.pt'), '--blocks', str(folder), '--quiet']) == 2
    assert 'checkpoint not found' in capsys.readouterr().err


def test_gdm_train_takes_the_blocks_of_several_drives(tmp_path, capsys, one_thread):
    from gdm_ros.cli.train import load_training_drives, main
    from gdm_ros.datasets.blocks import BlockMap, save_block

    folders = [tmp_path / 'drive_a', tmp_path / 'drive_b']
    for k, folder in enumerate(folders):
        folder.mkdir()
        b = synth_block(20 + k)
        origin = b.points.mean(0)
        save_block(folder / 'block_00000.npz', BlockMap(points=(b.points - origin).astype(np.float32), origin=origin,
                                                        path=b.path, frames=np.arange(5, dtype=np.int64),
                                                        ground_offset=b.ground_offset))
    blocks, recipe = load_training_drives(folders)
    assert [b.name for b in blocks] == ['drive_a/block_00000.npz', 'drive_b/block_00000.npz']
    assert [r['blocks_dir'] for r in recipe['drives']] == [str(f) for f in folders]
    one_blocks, one_recipe = load_training_drives(folders[:1])
    assert one_blocks[0].name == 'block_00000.npz' and one_recipe['files'] == ['block_00000.npz']
    assert 'manifest' not in one_recipe  # none in the folder
    (folders[0] / 'manifest.json').write_text('{"drive": "a"}')
    (folders[1] / 'manifest.json').write_text('{not json')
    assert [r['manifest'] for r in load_training_drives(folders)[1]['drives']] == [{'drive': 'a'}, 'unreadable']
    for folder in folders:
        (folder / 'manifest.json').unlink()

    cfg_file = tmp_path / 'train.yaml'
    cfg_file.write_text('model: {hidden: 8, grid_channels: 8, grid_layers: 1}\n'
                        'corridor: {width: 8.0, width_max: 10.0}\n'
                        'train: {iterations: 2, log_every: 1, crop_length: 8, batch_blocks: 2, width_variants: 1}\n')
    out = tmp_path / 'model.pt'
    assert main(['--blocks', *map(str, folders), '--config', str(cfg_file), '--out', str(out), '--quiet']) == 0
    assert len(load_checkpoint(out).meta['recipe']['drives']) == 2
    capsys.readouterr()
    assert main(['--blocks', str(folders[0]), str(folders[0]), '--out', str(out), '--quiet']) == 2
    assert 'twice' in capsys.readouterr().err


def test_a_share_of_the_mode3_draws_comes_from_the_blocks_scan_maps():
    """train.scan_draw_fraction: 0 keeps the old random streams whatever the block carries; 1 takes every Mode 3
    draw from the scan map (here a wall 2 m left that narrows the corridor), and a block without one keeps its
    ground truth."""
    plain = synth_block(3)
    wall = np.column_stack([np.linspace(0, 30, 400), np.full(400, 2.0), np.linspace(0.5, 3.0, 400)])
    scanned = dataclasses.replace(plain, scan_points=wall)

    def widths(block, fraction):
        data = TrainingData([block], tiny_config(scan_draw_fraction=fraction))
        return [np.round(v.features, 6) for v in data.mode3[0]]

    base = widths(plain, 0.0)
    for got in (widths(scanned, 0.0), widths(plain, 1.0)):
        assert len(got) == len(base) and all(np.array_equal(a, b) for a, b in zip(got, base))
    moved = widths(scanned, 1.0)
    assert not any(np.array_equal(a, b) for a, b in zip(moved, base))


def test_gdm_train_reads_the_scans_only_for_a_scan_draw_fraction(tmp_path, capsys):
    from gdm_ros.cli.train import main

    cfg_file = tmp_path / 'train.yaml'
    cfg_file.write_text('train: {scan_draw_fraction: 0.5}\n')
    assert main(['--blocks', str(tmp_path), '--config', str(cfg_file), '--out', str(tmp_path / 'm.pt')]) == 2
    assert 'pass --scans ROOT' in capsys.readouterr().err

    # a teacher trained so is distilled on the same draws: gdm_distill asks for the scans too
    from gdm_ros.cli.distill import main as distill_main
    cfg = tiny_config(scan_draw_fraction=0.5)
    teacher = tmp_path / 'teacher.pt'
    save_checkpoint(teacher, build_model(cfg.model, cfg.schedule), cfg, {'iteration': 0})
    assert distill_main(['--checkpoint', str(teacher), '--blocks', str(tmp_path), '--quiet']) == 2
    assert 'pass --scans ROOT' in capsys.readouterr().err
