"""ROS parameters of imagine_node, mirroring the typed configuration (gdm_ros.config).

Every parameter is a field of one config section under a flat name (``mode`` is ``corridor.mode``, ``steps`` is
``sampling.steps``, ``tile_length`` is ``node.tile_length``; see :data:`PARAMETERS`). The values are turned into
sections with :func:`gdm_ros.config.section_from_dict`, so the checks (types, ranges, choices, cross-field rules)
and the error messages are those of the config model, naming the parameter.

Descriptors are statically typed and say what the config model enforces, so ``ros2 param describe`` tells the
truth: the type of the field, its range (``floating_point_range`` / ``integer_range`` from the field's ``lo`` /
``hi``), its choices and cross-field rules (``additional_constraints``), and ``read_only`` for everything but
:data:`RUNTIME`. An integer given for a double parameter (``-p width:=25``, ``ros2 param set ... width 25``) is
taken as that double; the parameter's type never changes. NaN and infinity are refused with the reason.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, ParameterValue
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from gdm_ros.config import (CorridorConfig, GdmConfig, ImagineConfig, NodeConfig, SamplingConfig, ScheduleConfig,
                            VehicleConfig, section_from_dict)
from gdm_ros.errors import ConfigError

_SECTIONS: dict[str, type] = {'corridor': CorridorConfig, 'sampling': SamplingConfig,
                              'imagine': ImagineConfig, 'node': NodeConfig, 'vehicle': VehicleConfig}
_PICK: dict[str, tuple[str, ...] | None] = {
    'corridor': None, 'sampling': ('sampler', 'steps', 'eta', 'free_driven_volume'),
    'imagine': ('points_per_meter', 'seed', 'sparse_constraint'), 'node': None, 'vehicle': None}
#: Sections whose field names need their section to be clear as flat parameter names (``vehicle_height``).
_PREFIX = {'vehicle': 'vehicle_'}

#: ROS parameter name -> (config section, field). The rest of a section (e.g. the noise schedule) comes from the
#: checkpoint's configuration, because the network was trained with it.
PARAMETERS: dict[str, tuple[str, str]] = {
    _PREFIX.get(section, '') + f.name: (section, f.name)
    for section, cls in _SECTIONS.items()
    for f in dataclasses.fields(cls)
    if (pick := _PICK[section]) is None or f.name in pick
}

#: Parameters that may be changed at run time (they take effect at the next tile).
RUNTIME = ('mode', 'steps', 'width')

#: Rules between fields (gdm_ros.config._check_cross_field), for ``additional_constraints``.
_RULES = {
    'width_range': 'two values [low, high] with 0 < low <= high',
    'width_min': 'at most width_max',
    'width_max': 'at least width_min',
    'sensor_frames': 'unique, non-empty frame names',
    'sensor_mountings': '6 values [x y z roll pitch yaw] (m, rad) per sensor_frames entry, flattened',
    'steps': "at most the checkpoint's num_train_timesteps (the noise schedule it was trained on)",
}

#: The most sampler steps the shipped checkpoint's schedule allows (its num_train_timesteps): the static range of
#: ``steps``, since the parameters are declared before the checkpoint is read (:func:`fit_to_checkpoint` narrows or
#: widens it to the loaded one).
STEPS_LIMIT = ScheduleConfig().num_train_timesteps

_INT64_MAX = 2 ** 63 - 1
_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
_ARRAYS = {str: ParameterType.PARAMETER_STRING_ARRAY, float: ParameterType.PARAMETER_DOUBLE_ARRAY}


def _field(name: str) -> tuple[dataclasses.Field, Any]:
    """The config field behind a parameter and its annotation."""
    section, field = PARAMETERS[name]
    cls = _SECTIONS[section]
    return next(f for f in dataclasses.fields(cls) if f.name == field), typing.get_type_hints(cls)[field]


def parameter_type(name: str) -> int:
    """The ``ParameterType`` of a parameter, from the annotation of its config field."""
    _, annotation = _field(name)
    if typing.get_origin(annotation) is tuple:
        return _ARRAYS[typing.get_args(annotation)[0]]
    return _TYPES[annotation]


def descriptor(name: str) -> ParameterDescriptor:
    """The static descriptor of a parameter: type, documentation, range, constraints, read-only flag."""
    field, _ = _field(name)
    kind = parameter_type(name)
    doc = field.metadata.get('doc', '')
    section, _ = PARAMETERS[name]
    d = ParameterDescriptor(name=name, type=kind, read_only=name not in RUNTIME,
                            description=f'{doc} (config: {section}.{field.name})' if doc else
                            f'config field {section}.{field.name}')
    lo, hi = field.metadata.get('range', (None, None))
    choices = field.metadata.get('choices')
    if choices is not None and kind == ParameterType.PARAMETER_INTEGER:
        lo, hi = min(choices), max(choices)
    if name == 'steps':  # more steps than the schedule has timesteps cannot run (the sampler refuses every tile)
        hi = STEPS_LIMIT if hi is None else min(hi, STEPS_LIMIT)
    if kind == ParameterType.PARAMETER_DOUBLE and (lo, hi) != (None, None):
        d.floating_point_range = [FloatingPointRange(from_value=-math.inf if lo is None else float(lo),
                                                     to_value=math.inf if hi is None else float(hi), step=0.0)]
    elif kind == ParameterType.PARAMETER_INTEGER and (lo, hi) != (None, None):
        d.integer_range = [IntegerRange(from_value=-_INT64_MAX - 1 if lo is None else int(lo),
                                        to_value=_INT64_MAX if hi is None else int(hi), step=0)]
    rules = [f'one of {", ".join(map(str, choices))}'] if choices is not None else []
    d.additional_constraints = '; '.join(rules + ([_RULES[name]] if name in _RULES else []))
    return d


def fit_to_checkpoint(node: Node, base: GdmConfig | None) -> None:
    """Make the declared range of ``steps`` that of the loaded checkpoint's noise schedule (1 to its
    num_train_timesteps), so that ``ros2 param describe`` and ROS's own range check tell what can run; nothing
    changes without a checkpoint (the stage-1 baseline runs no sampler).

    Raises:
        ConfigError: the current ``steps`` is more than that schedule allows.
    """
    if base is None:
        return
    limit = base.schedule.num_train_timesteps
    value = _typed('steps', node.get_parameter('steps').value)
    _check_steps(value, limit)
    d = descriptor('steps')
    d.integer_range = [IntegerRange(from_value=d.integer_range[0].from_value, to_value=limit, step=0)]
    try:
        node.set_descriptor('steps', d, _value_message(parameter_type('steps'), value))
    except ParameterException as exc:
        raise ConfigError('steps', f'{value!r} does not fit the parameter ({exc})') from exc


def _check_steps(steps: Any, limit: int) -> None:
    if isinstance(steps, int) and not isinstance(steps, bool) and steps > limit:
        raise ConfigError('steps', f'{steps} is more than the {limit} timesteps of the checkpoint\'s noise schedule '
                                   f'(num_train_timesteps): a sampler cannot take more steps than that')


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def defaults(base: GdmConfig | None = None) -> dict[str, Any]:
    """Parameter name -> default value, from ``base`` (or the config model's defaults)."""
    base = base or GdmConfig()
    return {name: _plain(getattr(getattr(base, section), field)) for name, (section, field) in PARAMETERS.items()}


def _typed(name: str, value: Any) -> Any:
    """``value`` as the parameter's own type: int -> float for doubles, an empty or unset list -> []."""
    kind = parameter_type(name)
    if value is None or isinstance(value, (bytes, bytearray)) or type(value).__name__ == 'array':
        value = list(value or [])
    if kind == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == ParameterType.PARAMETER_DOUBLE_ARRAY and isinstance(value, (list, tuple)):
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return list(value) if isinstance(value, tuple) else value


def _value_message(kind: int, value: Any) -> ParameterValue:
    slot = {ParameterType.PARAMETER_BOOL: 'bool_value', ParameterType.PARAMETER_INTEGER: 'integer_value',
            ParameterType.PARAMETER_DOUBLE: 'double_value', ParameterType.PARAMETER_STRING: 'string_value',
            ParameterType.PARAMETER_STRING_ARRAY: 'string_array_value',
            ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value'}[kind]
    return ParameterValue(type=kind, **{slot: value})


def declare(node: Node) -> None:
    """Declare every parameter on ``node``, statically typed, with the value given at start-up or its default.

    Each parameter is declared first with dynamic typing, which takes any given value; that value is checked and
    converted to the field's type, and then the static descriptor is applied with the converted value.

    Raises:
        ConfigError: a given value has the wrong type, is not finite, or breaks a rule of the config model
            (naming the parameter), or the name is not a parameter of the node.
    """
    given = {}
    for name, default in defaults().items():
        node.declare_parameter(name, default, ParameterDescriptor(name=name, dynamic_typing=True))
        given[name] = _typed(name, node.get_parameter(name).value)
    check_overrides(node)
    build_config(given)  # the config model's checks and messages, before ROS's own
    for name, value in given.items():
        try:
            node.set_descriptor(name, descriptor(name), _value_message(parameter_type(name), value))
        except ParameterException as exc:
            raise ConfigError(name, f'{value!r} does not fit the parameter ({exc})') from exc
    node.add_pre_set_parameters_callback(_as_declared_types)


def _as_declared_types(changes: list[Parameter]) -> list[Parameter]:
    """Pre-set callback: an integer for a double parameter becomes that double (the type never changes)."""
    out = []
    for p in changes:
        if p.name in PARAMETERS and p.type_ in (Parameter.Type.INTEGER, Parameter.Type.INTEGER_ARRAY):
            kind = parameter_type(p.name)
            if kind in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY):
                p = Parameter(p.name, Parameter.Type(kind), _typed(p.name, p.value))
        out.append(p)
    return out


def values(node: Node) -> dict[str, Any]:
    """Current parameter values by name, as plain Python values."""
    return {name: _typed(name, node.get_parameter(name).value) for name in PARAMETERS}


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
        given[p.name] = _typed(p.name, p.value)
    return build_config(given, base)


def _check_finite(name: str, value: Any) -> None:
    numbers = value if isinstance(value, (list, tuple)) else [value]
    if any(isinstance(v, float) and not math.isfinite(v) for v in numbers):
        raise ConfigError(name, f'must be finite, got {value!r}')


def build_config(params: dict[str, Any], base: GdmConfig | None = None) -> GdmConfig:
    """A validated GdmConfig: ``base`` (the checkpoint's config, or the defaults) with the parameters applied.

    Raises:
        ConfigError: naming the offending parameter.
    """
    base = base or GdmConfig()
    sections = {}
    for name, value in params.items():
        _check_finite(name, value)
    if 'steps' in params:  # before the field's own range, which allows any schedule's length
        _check_steps(params['steps'], base.schedule.num_train_timesteps)
    for section, cls in _SECTIONS.items():
        data = {k: _plain(v) for k, v in dataclasses.asdict(getattr(base, section)).items()}
        for name, (sec, field) in PARAMETERS.items():
            if sec == section and name in params:
                data[field] = params[name]
        sections[section] = section_from_dict(cls, data, '')
    return base.replace(**sections)
