"""Read parameter files in the ROS 2 convention into validated frozen dataclasses.

A ROS 2 parameter file maps a node name (or the wildcard ``/**``) to ``ros__parameters``; nested
mappings are parameter namespaces (``wheel.motor_inertia_kgm2``). rgiwm's nodes read their file
through this module rather than through ``--params-file`` so that every mistake stops the node
with a message that names the file and the field, instead of a generic rcl parse error:

- unknown keys are errors (a typo must not silently leave a default in force);
- missing keys take the dataclass default, or are errors when the field has none;
- floats must be finite numbers, ints integers, bools booleans, strings strings;
- field metadata ``{'min': x}`` / ``{'gt': x}`` / ``{'max': x}`` / ``{'choices': (...)}`` bound values.

No ROS import: the cores and their tests use this directly.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

import yaml

__all__ = ['ParameterError', 'read_ros_parameters', 'build_dataclass', 'flatten', 'check_bounds']

T = TypeVar('T')


class ParameterError(ValueError):
    """A parameter file or value is wrong; the message names the file and the field."""


def read_ros_parameters(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Return the ``ros__parameters`` mapping of ``path`` for ``node_name``.

    The wildcard section ``/**`` is read first and the node's own section (``node_name`` or
    ``/node_name``) overrides it. Raises ParameterError for a missing file, bad YAML or a file
    that is not in the ROS convention.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as err:
        raise ParameterError(f'{path}: cannot read parameter file: {err.strerror}') from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ParameterError(f'{path}: not valid YAML: {err}') from err
    if not isinstance(doc, dict) or not doc:
        raise ParameterError(
            f'{path}: expected a mapping "<node name or /**>: {{ros__parameters: ...}}"')
    merged: dict[str, Any] = {}
    sections = ['/**']
    if node_name:
        sections += [node_name, '/' + node_name.lstrip('/')]
    found = False
    for key in sections:
        if key in doc:
            section = doc[key]
            if not isinstance(section, dict) or 'ros__parameters' not in section:
                raise ParameterError(f'{path}: section "{key}" has no "ros__parameters" mapping')
            params = section['ros__parameters']
            if params is None:
                params = {}
            if not isinstance(params, dict):
                raise ParameterError(f'{path}: "{key}.ros__parameters" must be a mapping')
            _deep_update(merged, params)
            found = True
    if not found:
        names = ', '.join(repr(k) for k in doc)
        want = ' or '.join(repr(s) for s in sections)
        raise ParameterError(f'{path}: no section {want} (found {names})')
    return merged


def _deep_update(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
    for key, value in src.items():
        if isinstance(value, dict) and isinstance(dst.get(key), dict):
            _deep_update(dst[key], value)
        else:
            dst[key] = value


def flatten(params: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested namespaces to dotted names, as ROS does (``a: {b: 1}`` -> ``a.b``)."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def _convert(value: Any, typ: Any, where: str) -> Any:
    origin = typing.get_origin(typ)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'{where}: expected a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(f'{where}: must be finite, got {value!r}')
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ParameterError(f'{where}: expected true or false, got {value!r}')
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f'{where}: expected an integer, got {value!r}')
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ParameterError(f'{where}: expected a string, got {value!r}')
        return value
    if origin is tuple:
        args = typing.get_args(typ)
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f'{where}: expected a list, got {value!r}')
        elem = args[0]
        return tuple(_convert(v, elem, f'{where}[{i}]') for i, v in enumerate(value))
    raise TypeError(f'{where}: unsupported field type {typ!r}')


def check_bounds(value: Any, meta: Mapping[str, Any], where: str) -> None:
    """Raise ParameterError when ``value`` breaks the bounds given in a field's metadata."""
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if 'gt' in meta and not v > meta['gt']:
            raise ParameterError(f'{where}: must be > {meta["gt"]}, got {v!r}')
        if 'min' in meta and not v >= meta['min']:
            raise ParameterError(f'{where}: must be >= {meta["min"]}, got {v!r}')
        if 'max' in meta and not v <= meta['max']:
            raise ParameterError(f'{where}: must be <= {meta["max"]}, got {v!r}')
        if 'choices' in meta and v not in meta['choices']:
            raise ParameterError(f'{where}: must be one of {list(meta["choices"])}, got {v!r}')


def build_dataclass(cls: type[T], values: Mapping[str, Any], where: str = '',
                    allow_unknown: bool = False) -> T:
    """Build the frozen dataclass ``cls`` from a flat mapping of field names to values.

    ``where`` prefixes every error message (for example ``"plant.yaml: wheel."``).
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(values) - set(fields))
    if unknown and not allow_unknown:
        raise ParameterError(
            f'{where}{unknown[0]}: unknown parameter (known: {", ".join(sorted(fields))})')
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        full = f'{where}{name}'
        if name in values:
            value = _convert(values[name], hints[name], full)
        elif field.default is not dataclasses.MISSING:
            value = field.default
        elif field.default_factory is not dataclasses.MISSING:
            value = field.default_factory()
        else:
            raise ParameterError(f'{full}: missing required parameter')
        check_bounds(value, field.metadata, full)
        kwargs[name] = value
    return cls(**kwargs)
