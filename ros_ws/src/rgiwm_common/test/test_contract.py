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
#: A row of a topic table: name, then a ROS type ``pkg/Type`` (other tables of the doc, such as
#: the rejection reasons, have no type in their second column).
ROW = re.compile(r'^\| `(?P<name>[^`]+)` \| `(?P<type>[a-z][a-z0-9_]*/[A-Z][A-Za-z0-9]*)`')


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


def test_publishers_per_hardware_side():
    from rgiwm_common.contract import (CAN_BRIDGE_DIAGNOSTICS, GROUND_TRUTH, graph_topics,
                                       topic_publishers)
    assert topic_publishers(ENCODERS, 'sim') == ('sim',)
    assert topic_publishers(ENCODERS, 'can_bridge') == ('can_bridge',)
    assert topic_publishers(MOTOR_TORQUE_COMMAND, 'can_bridge') == ('controller',)
    assert topic_publishers(GROUND_TRUTH, 'can_bridge') == ()
    sim = graph_topics('sim')
    car = graph_topics('can_bridge')
    assert CAN_BRIDGE_DIAGNOSTICS not in sim and CAN_BRIDGE_DIAGNOSTICS in car
    assert GROUND_TRUTH in sim and GROUND_TRUTH not in car
    # every topic belongs to a sim or a car run, but the lab's fake car's own diagnostics and
    # the operator's emergency stop (any number of publishers, never expected nor foreign)
    from rgiwm_common.contract import EMERGENCY_STOP, FAKE_CAR_DIAGNOSTICS
    assert set(sim) | set(car) == set(TOPICS) - {FAKE_CAR_DIAGNOSTICS, EMERGENCY_STOP}
    with pytest.raises(ValueError, match='not a hardware side'):
        topic_publishers(ENCODERS, 'controller')


def test_recorded_topics_wheel_by_wheel_then_global():
    from rgiwm_common.contract import RECORDED_BY_DEFAULT, recorded_topics
    names = [name for name, _ in recorded_topics()]
    per_wheel = [t for t in RECORDED_BY_DEFAULT if t.per_wheel]
    assert names[:len(per_wheel)] == [t.name(WHEELS[0]) for t in per_wheel]
    assert names[len(per_wheel):2 * len(per_wheel)] == [t.name(WHEELS[1]) for t in per_wheel]
    assert names[-4:] == ['/vehicle/velocity', '/gear_collisions', '/clock', '/sim/diagnostics']
    assert [n for n, _ in recorded_topics(['rear_right'])][0] == '/rear_right/encoders'
    assert all(topic_by_name(n)[0] is t for n, t in recorded_topics())


def test_name_in_any_namespace_and_duration_ns():
    from types import SimpleNamespace
    assert ENCODERS.name_in('bench_ref') == '/bench_ref/encoders'
    assert ENCODERS.name_in('/rear_left') == ENCODERS.name('rear_left')
    with pytest.raises(ValueError, match='one name part'):
        ENCODERS.name_in('a/b')
    with pytest.raises(ValueError, match='not a per-wheel topic'):
        VEHICLE_VELOCITY.name_in('rear_left')
    assert contract.duration_ns(SimpleNamespace(sec=10, nanosec=5)) == 10_000_000_005
