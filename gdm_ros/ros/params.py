"""ROS parameters of imagine_node, mirroring the typed configuration (gdm_ros.config).

Every parameter is a field of one config section under a flat name (``mode`` is ``corridor.mode``, ``steps`` is
``diffusion.steps``, ``tile_length`` is ``node.tile_length``; see :data:`PARAMETERS`). The values are turned into
sections with :func:`gdm_ros.config.section_from_dict`, so the checks (types, ranges, choices, cross-field rules)
and the error messages are those of the config model, naming the parameter. Parameters are declared with dynamic
typing so that ``-p width:=25`` (an integer) is accepted for a float field, as the config model accepts it.

Only :data:`RUNTIME` parameters may change while the node runs; the others are read-only after start-up.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from gdm_ros.config import (CorridorConfig, DiffusionConfig, GdmConfig, ImagineConfig, NodeConfig,
                            section_from_dict)
from gdm_ros.errors import ConfigError

_SECTIONS: dict[str, type] = {'corridor': CorridorConfig, 'diffusion': DiffusionConfig,
                              'imagine': ImagineConfig, 'node': NodeConfig}
_PICK: dict[str, tuple[str, ...] | None] = {'corridor': None, 'diffusion': ('sampler', 'steps', 'eta'),
         'imagine': ('points_per_meter', 'seed', 'sparse_constraint'), 'node': None}

#: ROS parameter name -> (config section, field). The rest of a section (e.g. the noise schedule) comes from the
#: checkpoint's configuration, because the network was trained with it.
PARAMETERS: dict[str, tuple[str, str]] = {
    f.name: (section, f.name)
    for section, cls in _SECTIONS.items()
    for f in dataclasses.fields(cls)
    if (pick := _PICK[section]) is None or f.name in pick
}

#: Parameters that may be changed at run time (they take effect at the next tile).
RUNTIME = ('mode', 'steps', 'width')


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def defaults(base: GdmConfig | None = None) -> dict[str, Any]:
    """Parameter name -> default value, from ``base`` (or the config model's defaults)."""
    base = base or GdmConfig()
    return {name: _plain(getattr(getattr(base, section), field)) for name, (section, field) in PARAMETERS.items()}


def declare(node: Node, base: GdmConfig | None = None) -> None:
    """Declare every parameter on ``node`` with its default, documentation and read-only flag."""
    docs = {name: dataclasses.fields(_SECTIONS[section])[
        [f.name for f in dataclasses.fields(_SECTIONS[section])].index(field)].metadata.get('doc', '')
        for name, (section, field) in PARAMETERS.items()}
    for name, value in defaults(base).items():
        descriptor = ParameterDescriptor(name=name, description=docs[name], dynamic_typing=True,
                                         read_only=name not in RUNTIME)
        node.declare_parameter(name, value, descriptor)


def values(node: Node) -> dict[str, Any]:
    """Current parameter values by name (ROS gives an empty YAML list as unset or as an empty byte array)."""
    out = {}
    for name, default in defaults().items():
        value = node.get_parameter(name).value
        if isinstance(default, list) and (value is None or isinstance(value, (bytes, bytearray))):
            value = []
        out[name] = list(value) if isinstance(value, (list, tuple)) or type(value).__name__ == 'array' else value
    return out


def check_overrides(node: Node) -> None:
    """Reject parameters given to the node (params file, ``-p``) that it does not have: ROS ignores them silently.

    Raises:
        ConfigError: naming the first unknown parameter.
    """
    given = getattr(node, '_parameter_overrides', {})
    for name in given:
        if not node.has_parameter(name) and not name.startswith('qos_overrides.'):
            raise ConfigError(name, f'unknown parameter of {node.get_name()} (known: {", ".join(PARAMETERS)})')


def changed_config(node: Node, changes: list[Parameter], base: GdmConfig | None) -> GdmConfig:
    """The configuration with ``changes`` (a set_parameters request) applied, validated as at start-up.

    Raises:
        ConfigError: a parameter is read-only at run time, or the new value is invalid (naming the parameter).
    """
    given = values(node)
    for p in changes:
        if p.name not in RUNTIME:
            raise ConfigError(p.name, 'read-only at run time')
        given[p.name] = p.value
    return build_config(given, base)


def build_config(params: dict[str, Any], base: GdmConfig | None = None) -> GdmConfig:
    """A validated GdmConfig: ``base`` (the checkpoint's config, or the defaults) with the parameters applied.

    Raises:
        ConfigError: naming the offending parameter.
    """
    base = base or GdmConfig()
    sections = {}
    for section, cls in _SECTIONS.items():
        data = {k: _plain(v) for k, v in dataclasses.asdict(getattr(base, section)).items()}
        for name, (sec, field) in PARAMETERS.items():
            if sec == section and name in params:
                data[field] = params[name]
        sections[section] = section_from_dict(cls, data, '')
    return base.replace(**sections)
