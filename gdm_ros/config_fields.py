"""The validation engine of the configuration: fields with bounds, type checks, and sections built from dicts.

Nothing here knows a section of gdm_ros: :mod:`gdm_ros.config` declares the typed sections with :func:`option`
and passes its constraints between fields as the ``cross_check`` of :func:`validate` and :func:`build`.

Each field may carry ``metadata`` with ``range=(lo, hi)`` (inclusive, either end may be None) and/or
``choices=(...)``; :func:`validate` enforces them, so adding a field with its bounds is a one-line change.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import field
from typing import Any, Callable

from gdm_ros.errors import ConfigError

#: Constraints between the fields of one section: called with the section and its dotted prefix after every field
#: of it passed its own checks; raises :class:`~gdm_ros.errors.ConfigError`.
CrossCheck = Callable[[Any, str], None]


def option(default: Any, *, lo: float | None = None, hi: float | None = None,
           choices: tuple | None = None, doc: str = '') -> Any:
    """A dataclass field with validation metadata."""
    meta: dict[str, Any] = {'doc': doc}
    if lo is not None or hi is not None:
        meta['range'] = (lo, hi)
    if choices is not None:
        meta['choices'] = choices
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def dotted(prefix: str, name: str) -> str:
    """The dotted key of field ``name`` in the section at ``prefix`` ('' at the root)."""
    return f'{prefix}.{name}' if prefix else name


def to_plain(value: Any) -> Any:
    """``dataclasses.asdict`` output as plain YAML data: tuples as lists, recursively."""
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [to_plain(v) for v in value]
    return value


def coerce(key: str, annotation: Any, value: Any) -> Any:
    """Check ``value`` against a field annotation; ints are accepted where floats are expected.

    Raises:
        ConfigError: ``value`` does not fit ``annotation`` (named by ``key``).
    """
    origin = typing.get_origin(annotation)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f'expected true or false, got {value!r}')
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f'expected an integer, got {value!r}')
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f'expected a number, got {value!r}')
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(key, f'expected a string, got {value!r}')
        return value
    if origin is tuple:
        args = typing.get_args(annotation)
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]: any length
            if not isinstance(value, (list, tuple)):
                raise ConfigError(key, f'expected a list, got {value!r}')
            return tuple(coerce(f'{key}[{i}]', args[0], v) for i, v in enumerate(value))
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(key, f'expected a list of {len(args)} values, got {value!r}')
        return tuple(coerce(f'{key}[{i}]', a, v) for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        errors = []
        for arg in typing.get_args(annotation):
            if arg is type(None):
                if value is None:
                    return None
                continue
            try:
                return coerce(key, arg, value)
            except ConfigError as exc:
                errors.append(exc.reason)
        raise ConfigError(key, '; '.join(errors) or f'unexpected value {value!r}')
    raise ConfigError(key, f'unsupported field type {annotation!r}')  # pragma: no cover - programming error


def build(cls: type, data: Any, prefix: str = '', cross_check: CrossCheck | None = None) -> Any:
    """A validated ``cls`` (a config dataclass, sections nested) from a dict; missing keys take the defaults.

    Raises:
        ConfigError: unknown key, wrong type or out-of-range value, naming the dotted key; or what
            ``cross_check`` raises.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(prefix or '<root>', f'expected a mapping, got {type(data).__name__}')
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise ConfigError(dotted(prefix, str(key)), f'unknown key (known: {", ".join(sorted(known))})')
    kwargs = {}
    for name, value in data.items():
        key = dotted(prefix, name)
        annotation = hints[name]
        if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
            kwargs[name] = build(annotation, value, key, cross_check)
        else:
            kwargs[name] = coerce(key, annotation, value)
    return validate(cls(**kwargs), prefix, cross_check)


def validate(section: Any, prefix: str = '', cross_check: CrossCheck | None = None) -> Any:
    """Check every field of a config dataclass against its ``range``/``choices`` metadata, nested sections first,
    then ``cross_check`` on each section.

    Returns:
        The same object, for chaining.

    Raises:
        ConfigError: naming the first offending dotted key.
    """
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        key = dotted(prefix, f.name)
        if dataclasses.is_dataclass(value):
            validate(value, key, cross_check)
            continue
        choices = f.metadata.get('choices')
        if choices is not None and value not in choices:
            raise ConfigError(key, f'{value!r} is not one of {list(choices)}')
        # No setting means anything by NaN or +-inf, and NaN passes every range test (it fails every comparison):
        # refuse them in every number, also those without a range and inside lists (e.g. sampling.clip_vertical).
        for k, item in enumerate(value if isinstance(value, tuple) else (value,)):
            if isinstance(item, float) and not abs(item) < float('inf'):
                where = f'{key}[{k}]' if isinstance(value, tuple) else key
                raise ConfigError(where, f'{item!r} is not a finite number')
        bounds = f.metadata.get('range')
        if bounds is not None:
            lo, hi = bounds
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                raise ConfigError(key, f'{value!r} is outside [{lo}, {hi}]')
    if cross_check is not None:
        cross_check(section, prefix)
    return section
