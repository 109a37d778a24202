"""The typed configuration: defaults, YAML loading, and errors that name the key."""
from __future__ import annotations

import pytest

from gdm_ros.config import (CorridorConfig, GdmConfig, NodeConfig, SamplingConfig, ScheduleConfig, config_from_dict,
                            load_config, section_from_dict)
from gdm_ros.errors import ConfigError


def test_defaults_are_valid_and_round_trip():
    cfg = GdmConfig()
    assert config_from_dict(cfg.to_dict()) == cfg


def test_yaml_overrides_only_given_keys(tmp_path):
    path = tmp_path / 'c.yaml'
    path.write_text('corridor:\n  mode: 3\n  width_range: [10, 30]\nsampling:\n  steps: 25\n')
    cfg = load_config(path)
    assert cfg.corridor.mode == 3
    assert cfg.corridor.width_range == (10.0, 30.0)
    assert cfg.sampling.steps == 25
    assert cfg.corridor.width == CorridorConfig().width


def test_the_old_diffusion_section_is_split_into_schedule_and_sampling():
    old = {'diffusion': {'num_train_timesteps': 500, 'beta_end': 0.03, 'sampler': 'dpmsolver', 'steps': 7,
                         'clip_horizontal': 0.0, 'clip_heights': False}}
    cfg = config_from_dict(old)
    assert cfg.schedule == ScheduleConfig(num_train_timesteps=500, beta_end=0.03)
    assert cfg.sampling == SamplingConfig(sampler='dpmsolver', steps=7, clip_heights=False)
    with pytest.raises(ConfigError, match='one layout'):
        config_from_dict({'diffusion': {'steps': 3}, 'sampling': {'steps': 4}})


def test_the_shipped_checkpoint_config_loads_in_the_old_layout():
    import torch

    from gdm_ros.training.checkpoints import default_checkpoint_path
    stored = torch.load(default_checkpoint_path(), map_location='cpu', weights_only=True)['config']
    cfg = config_from_dict(stored)  # the file of session 3 holds a diffusion section and model.pooling
    assert cfg.schedule == ScheduleConfig() and cfg.sampling.sampler == 'ddim'
    assert cfg.model.preconditioning == 'edm' and cfg.train.reg_weight == 0.0


@pytest.mark.parametrize('section, key, value, advice', [
    ('model', 'pooling', 'mean_max', 'retrain'),
    ('model', 'preconditioning', 'noise_scaled', 'retrain'),
    ('diffusion', 'clip_horizontal', 1.5, 'delete the key'),
    ('train', 'loss_weight_cap', 10.0, 'delete the key'),
    ('imagine', 'centroid_stage', 'learned', '26c0d9e'),
])
def test_removed_options_fail_with_what_to_do(section, key, value, advice):
    with pytest.raises(ConfigError, match=advice) as info:
        config_from_dict({section: {key: value}})
    assert info.value.key.endswith(key)


def test_removed_options_at_their_inert_values_are_dropped():
    old = {'model': {'pooling': 'mean_square'}, 'train': {'loss_weight_cap': 0.0},
           'imagine': {'centroid_stage': 'paper', 'centroid_checkpoint': '', 'centroid_steps': 10,
                       'centroid_temperature': 0.8}}
    assert config_from_dict(old) == GdmConfig()


def test_reg_weight_defaults_to_the_shipped_recipe():
    assert GdmConfig().train.reg_weight == 0.0


@pytest.mark.parametrize('data, key', [
    ({'corridor': {'mdoe': 1}}, 'corridor.mdoe'),
    ({'nonsense': {}}, 'nonsense'),
    ({'corridor': {'mode': 4}}, 'corridor.mode'),
    ({'corridor': {'width': -1.0}}, 'corridor.width'),
    ({'corridor': {'width': 'wide'}}, 'corridor.width'),
    ({'corridor': {'width_range': [30, 10]}}, 'corridor.width_range'),
    ({'corridor': {'width_range': [10]}}, 'corridor.width_range'),
    ({'sampling': {'steps': 2.5}}, 'sampling.steps'),
    ({'sampling': {'sampler': 'euler'}}, 'sampling.sampler'),
    ({'schedule': {'beta_start': 0.1, 'beta_end': 0.01}}, 'schedule.beta_start'),
    ({'schedule': {'steps': 10}}, 'schedule.steps'),
    ({'node': {'save_on_shutdown': 'yes'}}, 'node.save_on_shutdown'),
    ({'corridor': 5}, 'corridor'),
    ({'corridor': {'width': float('nan')}}, 'corridor.width'),
    ({'sampling': {'clip_vertical': [float('nan'), 40.0]}}, 'sampling.clip_vertical[0]'),  # a list without a range
    ({'corridor': {'width_range': [15.0, float('inf')]}}, 'corridor.width_range[1]'),
])
def test_bad_values_name_the_key(data, key):
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    assert info.value.key == key
    assert key in str(info.value)


def test_ints_accepted_for_floats_but_bools_are_not_numbers():
    assert config_from_dict({'corridor': {'width': 25}}).corridor.width == 25.0
    with pytest.raises(ConfigError):
        config_from_dict({'corridor': {'width': True}})


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match='cannot read'):
        load_config(tmp_path / 'absent.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('corridor: [unclosed\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_config(bad)


def test_section_from_dict_uses_the_same_checks():
    node = section_from_dict(NodeConfig, {'tile_length': 50}, 'node')
    assert node.tile_length == 50.0
    with pytest.raises(ConfigError, match='node.tile_length'):
        section_from_dict(NodeConfig, {'tile_length': 0}, 'node')


def test_shipped_yaml_files_load():
    from pathlib import Path

    for path in sorted((Path(__file__).resolve().parents[1] / 'config').glob('*.yaml')):
        if path.name == 'imagine_node.yaml':
            continue  # a ROS parameter file, checked by the node tests
        load_config(path)
