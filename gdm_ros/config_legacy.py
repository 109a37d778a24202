"""Configs and checkpoints of earlier releases, read by this one.

:func:`upgrade` turns a config dict of an earlier layout into the current one before
:func:`gdm_ros.config.config_from_dict` validates it: the ``diffusion`` section (until session 4) becomes
``schedule`` (the noise process, fixed by a checkpoint) and ``sampling`` (run-time settings); options the project's
measurements rejected are dropped where they hold the value that meant what this release always does (as every
shipped checkpoint stores them), and are an error that says what to do where they held another.
"""
from __future__ import annotations

from typing import Any

from gdm_ros.errors import ConfigError

#: Keys that configs and checkpoints of earlier releases hold and this one does not: (section, key) -> (the values
#: that meant what this release always does, or None for any value; what to do otherwise). Such a key is dropped.
_RETIRED_KEYS: dict[tuple[str, str], tuple[tuple[Any, ...] | None, str]] = {
    ('model', 'pooling'): (('mean_square',), 'mean + max pooling was removed (the network learned the point count '
                                             'from it, benchmarks/model/README.md); retrain with the default '
                                             'mean + mean-square pooling (make train) and delete the key'),
    ('sampling', 'clip_horizontal'): ((0, 0.0), 'horizontal x0 clipping was removed (it biased the maps, '
                                                'benchmarks/model/README.md); delete the key'),
    ('train', 'loss_weight_cap'): ((0, 0.0), 'the loss weight cap was removed (not better, benchmarks/model/'
                                             'README.md); delete the key'),
    ('imagine', 'centroid_stage'): (('paper',), 'the learned centroid stage was removed (benchmarks/learned/'
                                                'README.md; its code is in commit 26c0d9e); delete the key and use '
                                                'the shipped checkpoint'),
    ('imagine', 'centroid_checkpoint'): (None, ''),
    ('imagine', 'centroid_steps'): (None, ''),
    ('imagine', 'centroid_temperature'): (None, ''),
}

#: Values of kept keys that earlier releases accepted: (section, key, value) -> what to do.
_RETIRED_VALUES: dict[tuple[str, str, Any], str] = {
    ('model', 'preconditioning', 'noise_scaled'): 'noise_scaled preconditioning was removed (not better than none, '
                                                  'benchmarks/model/README.md); retrain with edm (make train)',
}


def upgrade(data: dict[str, Any], schedule_keys: set[str]) -> dict[str, Any]:
    """``data`` in the layout of this release: the old ``diffusion`` section split into ``schedule`` and
    ``sampling`` (``schedule_keys`` go to the first), retired keys at their inert values dropped
    (:data:`_RETIRED_KEYS`).

    Raises:
        ConfigError: a retired key or value that changed behaviour, or old and new layout mixed.
    """
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    old = data.pop('diffusion', None)
    if old is not None:
        if 'schedule' in data or 'sampling' in data:
            raise ConfigError('diffusion', 'the old diffusion section is now schedule + sampling; give one layout')
        if not isinstance(old, dict):
            raise ConfigError('diffusion', f'expected a mapping, got {type(old).__name__}')
        data['schedule'] = {k: v for k, v in old.items() if k in schedule_keys}
        data['sampling'] = {k: v for k, v in old.items() if k not in schedule_keys}
    for (section, key), (inert, advice) in _RETIRED_KEYS.items():
        part = data.get(section)
        if not isinstance(part, dict) or key not in part:
            continue
        value = part.pop(key)
        if inert is not None and value not in inert:
            raise ConfigError(f'{section}.{key}', f'{value!r}: {advice}')
    for (section, key, value), advice in _RETIRED_VALUES.items():
        part = data.get(section)
        if isinstance(part, dict) and part.get(key) == value:
            raise ConfigError(f'{section}.{key}', f'{value!r}: {advice}')
    return data
