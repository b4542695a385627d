"""The topic contract in code (rgiwm_common.contract) against its prose (docs/topics.md)."""

import re
from pathlib import Path

import pytest

from rgiwm_common import contract
from rgiwm_common.contract import (EMERGENCY_STOP, ENCODERS, MOTOR_TORQUE_COMMAND, TOPICS,
                                   TORQUE_REFERENCE,
                                   VEHICLE_VELOCITY, WHEELS, encoder_joints, reference_joint,
                                   split_stamp_ns, stamp_ns, topic_by_name, wheel_of_namespace)

DOC = Path(__file__).resolve().parents[4] / 'docs' / 'topics.md'
ROW = re.compile(r'^\| `(?P<name>[^`]+)` \| `(?P<type>[^`]+)`')


def doc_topics():
    """{topic name as written (with <wheel>): ROS type pkg/msg/Type} of the doc's tables."""
    out = {}
    in_topic_table = False
    for line in DOC.read_text(encoding='utf-8').splitlines():
        if line.startswith('|') and not line.startswith('|-') and '`' not in line:
            in_topic_table = line.replace(' ', '').startswith('|topic|type|')
        m = ROW.match(line)
        if m and in_topic_table:
            pkg, _, name = m['type'].partition('/')
            out[m['name']] = f'{pkg}/msg/{name}'
    return out


def test_the_documents_topic_tables_and_the_contract_module_agree():
    assert DOC.is_file(), DOC
    documented = doc_topics()
    coded = {(f'<wheel>/{t.leaf}' if t.per_wheel else t.leaf): t.msgtype for t in TOPICS}
    assert documented == coded


def test_names_are_absolute_and_per_wheel():
    assert ENCODERS.name('rear_left') == '/rear_left/encoders'
    assert ENCODERS.names() == tuple(f'/{w}/encoders' for w in WHEELS)
    assert VEHICLE_VELOCITY.name() == '/vehicle/velocity'
    with pytest.raises(ValueError, match='unknown wheel'):
        MOTOR_TORQUE_COMMAND.name('front_left')
    with pytest.raises(ValueError, match='not a per-wheel topic'):
        VEHICLE_VELOCITY.name('rear_left')
    assert topic_by_name('/rear_right/motor_torque_command') == (MOTOR_TORQUE_COMMAND, 'rear_right')
    assert topic_by_name('/vehicle/velocity') == (VEHICLE_VELOCITY, None)
    with pytest.raises(KeyError, match='not a topic'):
        topic_by_name('/rear_left/bogus')


def test_latched_only_the_emergency_stop_and_the_reference():
    assert [t for t in TOPICS if t.qos.transient_local] == [EMERGENCY_STOP, TORQUE_REFERENCE]
    assert TORQUE_REFERENCE.qos.depth == 1 and ENCODERS.qos.depth == 1000
    assert EMERGENCY_STOP.qos.depth == 1 and EMERGENCY_STOP.msgtype == 'std_msgs/msg/Bool'


def test_joints_and_namespaces():
    assert encoder_joints('rear_left') == ('rear_left_motor', 'rear_left_wheel')
    assert reference_joint('rear_right', 'proposed') == 'rear_right_joint_torque'
    assert reference_joint('rear_right', 'conventional') == 'rear_right_motor_torque'
    with pytest.raises(ValueError, match='unknown method'):
        reference_joint('rear_left', 'bogus')
    assert wheel_of_namespace('/rear_left') == 'rear_left'
    with pytest.raises(ValueError, match='not a wheel'):
        wheel_of_namespace('/front')


@pytest.mark.parametrize('ns', [0, 1, 999_999_999, 1_000_000_000, 12_345_678_901_234, -1])
def test_stamp_conversions_round_trip(ns):
    sec, nanosec = split_stamp_ns(ns)
    assert 0 <= nanosec < contract.NS_PER_S
    assert stamp_ns(sec, nanosec) == ns


def test_arming_expectations():
    assert contract.encoder_subscribers_expected(0) == 1
    assert contract.encoder_subscribers_expected(1) == 2
    with pytest.raises(ValueError):
        contract.encoder_subscribers_expected(-1)
