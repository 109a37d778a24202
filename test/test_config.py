"""The typed configuration: defaults, YAML loading, and errors that name the key."""
from __future__ import annotations

import pytest

from gdm_ros.config import (CorridorConfig, GdmConfig, NodeConfig, config_from_dict, load_config,
                            section_from_dict)
from gdm_ros.errors import ConfigError


def test_defaults_are_valid_and_round_trip():
    cfg = GdmConfig()
    assert config_from_dict(cfg.to_dict()) == cfg


def test_yaml_overrides_only_given_keys(tmp_path):
    path = tmp_path / 'c.yaml'
    path.write_text('corridor:\n  mode: 3\n  width_range: [10, 30]\ndiffusion:\n  steps: 25\n')
    cfg = load_config(path)
    assert cfg.corridor.mode == 3
    assert cfg.corridor.width_range == (10.0, 30.0)
    assert cfg.diffusion.steps == 25
    assert cfg.corridor.width == CorridorConfig().width


@pytest.mark.parametrize('data, key', [
    ({'corridor': {'mdoe': 1}}, 'corridor.mdoe'),
    ({'nonsense': {}}, 'nonsense'),
    ({'corridor': {'mode': 4}}, 'corridor.mode'),
    ({'corridor': {'width': -1.0}}, 'corridor.width'),
    ({'corridor': {'width': 'wide'}}, 'corridor.width'),
    ({'corridor': {'width_range': [30, 10]}}, 'corridor.width_range'),
    ({'corridor': {'width_range': [10]}}, 'corridor.width_range'),
    ({'diffusion': {'steps': 2.5}}, 'diffusion.steps'),
    ({'diffusion': {'sampler': 'euler'}}, 'diffusion.sampler'),
    ({'diffusion': {'beta_start': 0.1, 'beta_end': 0.01}}, 'diffusion.beta_start'),
    ({'node': {'save_on_shutdown': 'yes'}}, 'node.save_on_shutdown'),
    ({'corridor': 5}, 'corridor'),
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
