"""Convert ROS 2 Python message objects to plain dicts and back (nested messages included).

No rclpy import: it only uses the generated classes' ``get_fields_and_field_types()``.
Values keep their Python types (float, int, bool, str), so JSON carries float64 exactly
(``json`` writes NaN and infinities as the tokens NaN/Infinity and reads them back).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ['message_class', 'to_dict', 'from_dict']


def message_class(type_name: str) -> type:
    """The class of ``pkg/msg/Name`` (or ``pkg/Name``), e.g.
    ``rgiwm_interfaces/msg/WheelGroundTruth``."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg':
        raise ValueError(f'not a message type name: {type_name!r}')
    return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])


def _is_message(value: Any) -> bool:
    return hasattr(type(value), 'get_fields_and_field_types')


def to_dict(msg: Any) -> dict[str, Any]:
    """All fields of ``msg`` as a dict, nested messages as nested dicts, sequences of messages
    (``samples`` of the ...Array messages) as lists of dicts."""
    out: dict[str, Any] = {}
    for name, kind in type(msg).get_fields_and_field_types().items():
        value = getattr(msg, name)
        if _sequence_of(kind):
            out[name] = [to_dict(v) for v in value]
        else:
            out[name] = to_dict(value) if _is_message(value) else value
    return out


def _sequence_of(kind: str) -> str | None:
    """The element type of a sequence of messages (``sequence<pkg/Type>``), else None."""
    if kind.startswith('sequence<') and kind.endswith('>') and '/' in kind:
        return kind[len('sequence<'):-1]
    return None


def from_dict(cls: type, values: dict[str, Any]) -> Any:
    """A ``cls`` message with the fields in ``values`` set (others keep their defaults).

    Raises KeyError for a name that is not a field of ``cls``.
    """
    msg = cls()
    fields = cls.get_fields_and_field_types()
    for name, value in values.items():
        if name not in fields:
            raise KeyError(f'{cls.__name__} has no field {name!r}')
        current = getattr(msg, name)
        element = _sequence_of(fields[name])
        if element is not None:
            value = [from_dict(message_class(element), v) for v in value]
        elif _is_message(current):
            value = from_dict(type(current), value)
        setattr(msg, name, value)
    return msg
