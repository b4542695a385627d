"""Read parameter files in the ROS 2 convention into validated frozen dataclasses.

A ROS 2 parameter file maps a node name (or the wildcard ``/**``) to ``ros__parameters``; nested
mappings are parameter namespaces (``wheel.motor_inertia_kgm2``). rgiwm's nodes read their file
through this module rather than through ``--params-file`` so that every mistake stops the node
with a message that names the file and the field, instead of a generic rcl parse error:

- unknown keys are errors (a typo must not silently leave a default in force);
- missing keys take the dataclass default, or are errors when the field has none;
- floats must be finite numbers, ints integers, bools booleans, strings strings;
- field metadata ``{'min': x}`` / ``{'gt': x}`` / ``{'max': x}`` / ``{'choices': (...)}`` bound
  values.

Reading a file is bounded (:func:`read_yaml`), so that a hostile or broken file fails fast with
one line instead of eating memory or time:

- at most ``MAX_FILE_BYTES`` (1 MiB; rgiwm's largest parameter file is about 4 kB, a bag's
  run.yaml about 5 kB), read with one bounded ``read``;
- no YAML aliases (``*name``, also used by merge keys ``<<: *name``): an alias re-uses a node,
  and a few nested ones (an 839-byte "billion laughs" file) expand to ~10^9 values when the
  reader walks, flattens or prints the value; anchors without an alias are harmless and
  allowed;
- at most ``MAX_DEPTH`` (32) nested mappings or lists (PyYAML's composer recurses per level);
- at most ``MAX_NODES`` (100 000) YAML nodes;
- integers with more than 4300 digits are refused by Python itself; that too is one line.

Every error is a ParameterError with a one-line message that starts with the file's path and
names the field; values shown in messages are shortened (``reprlib``).

No ROS import: the cores and their tests use this directly.
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import typing
from pathlib import Path
from typing import Any, TypeVar
from collections.abc import Mapping

import yaml

from rgiwm_common.contract import WHEELS

__all__ = ['ParameterError', 'read_ros_parameters', 'read_yaml', 'build_dataclass', 'flatten',
           'check_bounds', 'short_repr', 'MAX_FILE_BYTES', 'MAX_DEPTH', 'MAX_NODES', 'WHEELS']

T = TypeVar('T')

#: Largest YAML file read [bytes]: 1 MiB, 250 times rgiwm's largest parameter file.
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of mappings/lists (rgiwm's files use 5: node, ros__parameters, namespaces).
MAX_DEPTH = 32
#: Most YAML nodes (scalars, mappings, lists) in one file (rgiwm's largest has about 150).
MAX_NODES = 100_000


class ParameterError(ValueError):
    """A parameter file or value is wrong; the message names the file and the field."""


_REPR = reprlib.Repr()
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 6
_REPR.maxlevel = 3


def short_repr(value: Any) -> str:
    """``repr(value)`` cut to about 60 characters (for one-line error messages)."""
    return _REPR.repr(value)


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader without aliases, with bounded nesting depth and node count."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise yaml.YAMLError(f'line {event.start_mark.line + 1}: YAML alias *{event.anchor} '
                                 'is not allowed (write the value out)')
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise yaml.YAMLError(f'line {event.start_mark.line + 1}: more than {MAX_NODES} '
                                 'YAML nodes')
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.YAMLError(f'line {event.start_mark.line + 1}: nested deeper than '
                                     f'{MAX_DEPTH} levels')
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _yaml_error_line(err: yaml.YAMLError) -> str:
    """A PyYAML error on one line: problem, line and column."""
    if isinstance(err, yaml.MarkedYAMLError):
        mark = err.problem_mark or err.context_mark
        where = f'line {mark.line + 1}, column {mark.column + 1}: ' if mark else ''
        what = ' '.join(x for x in (err.context, err.problem) if x)
        return ' '.join(f'{where}{what}'.split())
    return ' '.join(str(err).split())


def read_yaml(path: str | Path, what: str = 'parameter file',
              max_bytes: int = MAX_FILE_BYTES) -> Any:
    """The YAML document in ``path``, read within the module's bounds (size, aliases, depth).

    Raises ParameterError, one line naming ``path``, for a missing, unreadable, too large,
    non-UTF-8 or invalid file.
    """
    path = Path(path)
    try:
        with path.open('rb') as f:
            data = f.read(max_bytes + 1)
    except OSError as err:
        raise ParameterError(f'{path}: cannot read {what}: {err.strerror or err}') from err
    if len(data) > max_bytes:
        raise ParameterError(f'{path}: {what} larger than the limit of {max_bytes} bytes')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as err:
        raise ParameterError(f'{path}: {what} is not UTF-8 text (byte {err.start})') from err
    loader = _BoundedLoader(text)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as err:
        raise ParameterError(f'{path}: not valid YAML: {_yaml_error_line(err)}') from err
    except (ValueError, RecursionError) as err:  # e.g. an integer of more than 4300 digits
        raise ParameterError(f'{path}: not valid YAML: {" ".join(str(err).split())[:200]}') \
            from err
    finally:
        loader.dispose()


def read_ros_parameters(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Return the ``ros__parameters`` mapping of ``path`` for ``node_name``.

    The wildcard section ``/**`` is read first and the node's own section (``node_name`` or
    ``/node_name``) overrides it. Raises ParameterError for a missing file, bad YAML (or YAML
    beyond the bounds of :func:`read_yaml`) or a file that is not in the ROS convention.
    """
    path = Path(path)
    doc = read_yaml(path)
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
        names = ', '.join(short_repr(k) for k in list(doc)[:10])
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
            raise ParameterError(f'{where}: expected a number, got {short_repr(value)}')
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(f'{where}: must be finite, got {short_repr(value)}')
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ParameterError(f'{where}: expected true or false, got {short_repr(value)}')
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f'{where}: expected an integer, got {short_repr(value)}')
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ParameterError(f'{where}: expected a string, got {short_repr(value)}')
        return value
    if origin is tuple:
        args = typing.get_args(typ)
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f'{where}: expected a list, got {short_repr(value)}')
        elem = args[0]
        return tuple(_convert(v, elem, f'{where}[{i}]') for i, v in enumerate(value))
    raise TypeError(f'{where}: unsupported field type {typ!r}')


def check_bounds(value: Any, meta: Mapping[str, Any], where: str) -> None:
    """Raise ParameterError when ``value`` breaks the bounds given in a field's metadata."""
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if 'gt' in meta and not v > meta['gt']:
            raise ParameterError(f'{where}: must be > {meta["gt"]}, got {short_repr(v)}')
        if 'min' in meta and not v >= meta['min']:
            raise ParameterError(f'{where}: must be >= {meta["min"]}, got {short_repr(v)}')
        if 'max' in meta and not v <= meta['max']:
            raise ParameterError(f'{where}: must be <= {meta["max"]}, got {short_repr(v)}')
        if 'choices' in meta and v not in meta['choices']:
            raise ParameterError(f'{where}: must be one of {list(meta["choices"])}, '
                                 f'got {short_repr(v)}')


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
