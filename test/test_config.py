"""The typed configuration: defaults, YAML loading, and errors that name the key."""
from __future__ import annotations

import dataclasses

import pytest

from gdm_ros.config import CorridorConfig, GdmConfig, NodeConfig, config_from_dict, load_config, section_from_dict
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


def test_the_defaults_are_the_shipped_checkpoint_recipe():
    from gdm_ros.training.checkpoints import default_checkpoint_path, load_checkpoint

    shipped = load_checkpoint(default_checkpoint_path()).config
    defaults = GdmConfig()
    for f in dataclasses.fields(GdmConfig):      # section by section, so a failure names the section
        assert getattr(shipped, f.name) == getattr(defaults, f.name), f.name
    assert shipped == defaults


def test_the_stored_config_of_the_shipped_checkpoint_holds_every_recipe_key():
    import torch

    from gdm_ros.training.checkpoints import default_checkpoint_path
    stored = torch.load(default_checkpoint_path(), map_location='cpu', weights_only=True)['config']
    recipe = GdmConfig().to_dict()
    # every key stored, so no default fills in for the recipe; node (ROS parameters, no part of the training run)
    # is left out: the file lacks the parameters added after it was trained, as it lacks the run-time sampler
    # settings added after it (training never samples; generation takes them from today's defaults), and
    # train.scan_draw_fraction, whose default (0: no draw from the scans) is what the shipped run did
    added_after = {'sampling': {'band_pseudocount', 'ground_pseudocount', 'rate_pseudocount', 'ground_margin',
                                'kind_reach', 'ground_spread'}, 'train': {'scan_draw_fraction'}}
    for section in ('corridor', 'schedule', 'sampling', 'model', 'train', 'imagine', 'blocks', 'vehicle'):
        missing = added_after.get(section, set()) - set(stored[section])
        assert stored[section] == {k: v for k, v in recipe[section].items() if k not in missing}, section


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
    ({'diffusion': {'steps': 10}}, 'diffusion'),                  # retired options are unknown keys
    ({'train': {'reg_weight': 0.0}}, 'train.reg_weight'),
    ({'model': {'prior_reach': 0}}, 'model.prior_reach'),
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


def test_the_training_config_file_states_the_defaults():
    from pathlib import Path

    assert load_config(Path(__file__).resolve().parents[1] / 'config' / 'train.yaml') == GdmConfig()
