"""The bridge's raw command path: the bytes of a ``<wheel>/motor_torque_command`` read by the
strict codec or rclpy's deserializer (rgiwm_common.cdr_ros.JointStateReader), turned into what
the watchdog decides on (safety.command_fields), exactly as a message object was before; bytes
that are no JointState at all are MALFORMED -> zero torque. In-process, no node, no DDS
(rclpy's serializer only)."""

import math
import sys
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from rgiwm_can_bridge.safety import CommandWatchdog, FaultReason, SafetyParams, command_fields
from rgiwm_common.cdr import command_codec, encoder_codec
from rgiwm_common.cdr_ros import JointStateReader
from rgiwm_common.contract_ros import to_time_msg

sys.path.insert(0, str(Path(__file__).resolve().parent))   # the helper lives next to us
from can_command_publisher import GARBAGE

MS = 1_000_000
WHEEL = 'rear_left'
JOINT = 'rear_left_motor'
P = SafetyParams(recovery_good_commands_n=3)


def command_bytes(stamp_ns, effort, names=(JOINT,)):
    msg = JointState()
    msg.header.stamp = to_time_msg(stamp_ns)
    msg.name = list(names)
    msg.effort = list(effort)
    return serialize_message(msg)


def reader():
    return JointStateReader(command_codec(WHEEL), 'effort')


def healthy_watchdog():
    """A watchdog past its recovery: samples k = 0..n-1 published at k ms, each answered."""
    wd = CommandWatchdog(P, 0)
    r = reader()
    for k in range(P.recovery_good_commands_n):
        wd.on_sample_published(k * MS, k * MS)
        torque, stamp, malformed = command_fields(r.read(command_bytes(k * MS, [1.0])), JOINT)
        wd.on_command(torque, stamp, k * MS, malformed)
    assert wd.healthy
    return wd, r, P.recovery_good_commands_n


def test_fast_path_reads_what_rclpy_wrote():
    r = reader()
    got = command_fields(r.read(command_bytes(7 * MS + 3, [12.5])), JOINT)
    assert got == (12.5, 7 * MS + 3, False)
    # the codec's own bytes too (what rgiwm_control publishes once it packs)
    assert command_fields(r.read(command_codec(WHEEL).pack(5, -3.25)), JOINT) == (-3.25, 5,
                                                                                  False)
    assert (r.fast, r.general, r.unreadable) == (2, 0, 0)


@pytest.mark.parametrize('names, effort, why', [
    ((JOINT,), [1.0, 2.0], 'two efforts'),
    ((JOINT,), [], 'no effort'),
    (('rear_right_motor',), [1.0], 'the other wheel'),
    ((JOINT, 'extra'), [1.0], 'two names'),
])
def test_other_layouts_go_through_rclpy_and_are_malformed(names, effort, why):
    r = reader()
    torque, stamp, malformed = command_fields(r.read(command_bytes(4 * MS, effort, names)),
                                              JOINT)
    assert malformed, why
    assert stamp == 4 * MS
    assert r.general == 1 and r.fast == 0
    if effort:
        assert torque == effort[0]
    else:
        assert math.isnan(torque)


def test_no_names_is_allowed_like_a_message_object():
    r = reader()
    assert command_fields(r.read(command_bytes(2 * MS, [4.0], names=())), JOINT) == \
        (4.0, 2 * MS, False)
    assert r.general == 1


def test_garbage_bytes_are_malformed_and_give_zero_torque():
    wd, r, k = healthy_watchdog()
    wd.on_sample_published(k * MS, k * MS)
    sample = r.read(GARBAGE)
    assert sample is None and r.unreadable == 1
    torque, stamp, malformed = command_fields(sample, JOINT)
    assert malformed and stamp is None and math.isnan(torque)
    d = wd.on_command(torque, stamp, k * MS, malformed)
    assert (d.torque_nm, d.enable, d.fault) == (0.0, False, FaultReason.MALFORMED)
    assert wd.counts['MALFORMED'] == 1 and not wd.healthy
    # latched: the next fresh valid answers count toward recovery, they do not pass at once
    wd.on_sample_published((k + 1) * MS, (k + 1) * MS)
    t, s, m = command_fields(r.read(command_bytes((k + 1) * MS, [1.0])), JOINT)
    assert not wd.on_command(t, s, (k + 1) * MS, m).enable


@pytest.mark.parametrize('data', [
    b'',
    b'\x00\x01\x00\x00',
    GARBAGE[:20],
    encoder_codec(WHEEL).pack(3 * MS, 1.0, 2.0)[:-9],     # a truncated encoder message
    bytes(range(256)),
])
def test_every_unreadable_message_is_malformed(data):
    r = reader()
    sample = r.read(data)
    torque, stamp, malformed = command_fields(sample, JOINT)
    assert malformed
    if sample is None:
        assert stamp is None and math.isnan(torque)


def test_an_encoder_message_on_the_command_topic_is_malformed():
    """Readable, but a JointState of another layout (two names, two positions, no effort)."""
    r = reader()
    torque, stamp, malformed = command_fields(r.read(encoder_codec(WHEEL).pack(3 * MS, 1.0,
                                                                               2.0)), JOINT)
    assert malformed and stamp == 3 * MS and math.isnan(torque)
