"""A custom message published by one node process arrives in another, field by field."""

from __future__ import annotations

import json
import math
import random
import subprocess

import pytest
from rgiwm_testproc import HELPERS, last_json_line

from msgdict import message_class

TYPES = ['rgiwm_interfaces/msg/WheelControllerState', 'rgiwm_interfaces/msg/WheelGroundTruth',
         'rgiwm_interfaces/msg/WheelControllerStateArray',
         'rgiwm_interfaces/msg/WheelGroundTruthArray']


def field_values(cls: type, rng: random.Random) -> dict:
    """A value for every field of ``cls``, each distinct and exercising the type's range.

    float64: the first is NaN (the controller state's "not used" value), the second -0.0,
    the third 1e-300, the rest random with full 53-bit mantissas; integers near their top;
    strings non-ASCII; bool True; nested messages recursively.
    """
    values: dict = {}
    doubles = iter([math.nan, -0.0, 1e-300])
    for name, kind in cls.get_fields_and_field_types().items():
        if kind == 'double':
            values[name] = next(doubles, None)
            if values[name] is None:
                values[name] = rng.uniform(-1e4, 1e4)
        elif kind == 'boolean':
            values[name] = True
        elif kind == 'string':
            values[name] = f'{name} μ±{rng.randrange(1000)}'
        elif kind.startswith('uint') or kind.startswith('int'):
            bits = int(''.join(ch for ch in kind if ch.isdigit()))
            top = 2 ** bits - 1 if kind.startswith('uint') else 2 ** (bits - 1) - 1
            values[name] = top - rng.randrange(min(top, 1000))
        elif kind.startswith('sequence<') and '/' in kind:   # the ...Array messages' samples
            element = message_class(kind[len('sequence<'):-1])
            values[name] = [valid_stamp(field_values(element, rng)) for _ in range(3)]
        elif '/' in kind:
            values[name] = field_values(message_class(kind), rng)
        else:
            raise AssertionError(f'{cls.__name__}.{name}: type {kind} not covered by this test')
    return values


def valid_stamp(values: dict) -> dict:
    """header.stamp.nanosec must stay below 1e9 to be a valid time."""
    if 'header' in values:
        values['header']['stamp']['nanosec'] = 999_999_999
    return values


def flatten(values: dict, prefix: str = '') -> dict:
    out = {}
    for name, value in values.items():
        if isinstance(value, list) and value and isinstance(value[0], dict):
            for i, v in enumerate(value):
                out.update(flatten(v, f'{prefix}{name}[{i}].'))
        elif isinstance(value, dict):
            out.update(flatten(value, f'{prefix}{name}.'))
        else:
            out[f'{prefix}{name}'] = value
    return out


@pytest.mark.parametrize('type_name', TYPES)
def test_custom_message_crosses_processes(type_name, processes):
    cls = message_class(type_name)
    sent = valid_stamp(field_values(cls, random.Random(type_name)))
    topic = f'/roundtrip/{cls.__name__}'
    listener = processes.start(['python', str(HELPERS / 'msg_listener.py'), type_name, topic,
                                '--timeout-s', '30'])
    talker = processes.start(['python', str(HELPERS / 'msg_talker.py'), type_name, topic,
                              json.dumps(sent)])
    try:
        out, err = listener.communicate(timeout=45)
    except subprocess.TimeoutExpired:
        pytest.fail('msg_listener did not end within 45 s')
    assert listener.returncode == 0, f'msg_listener failed ({listener.returncode}):\n{err}'
    talker_end = processes.stop(talker)
    assert talker_end.returncode == 0 and not talker_end.killed, (
        f'msg_talker did not end cleanly on SIGINT:\n{talker_end.stderr}')
    assert last_json_line(talker_end.stdout)['published'] >= 1

    got = flatten(last_json_line(out)['received'])
    want = flatten(sent)
    assert sorted(got) == sorted(want)
    for name in want:
        # repr tells -0.0 from 0.0 and NaN from anything, and shows every digit of a float
        assert repr(got[name]) == repr(want[name]), f'{cls.__name__}.{name}'
