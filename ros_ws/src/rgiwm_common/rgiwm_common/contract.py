"""The topic contract of rgiwm in code (no ROS import); docs/topics.md is its prose.

One place for what every node, the recorder, the probe, the report and the tests must agree
on: the wheel names, the joint names, every topic (absolute name, message type, QoS, who
publishes it), the time stamp conversions and the expectations of the arming handshake. The
rclpy side of it (QoSProfile objects, ``builtin_interfaces/Time``) is in
:mod:`rgiwm_common.contract_ros`, so that the bag tools can use this module without ROS.

Names are absolute (``/rear_left/encoders``): a node in a wheel's namespace builds them from
its wheel, never from a relative name, so a remap of the namespace cannot silently split a
wheel's topics.
"""

from __future__ import annotations

import dataclasses
from typing import Any
from collections.abc import Iterable, Sequence

__all__ = [
    'WHEELS', 'NS_PER_S', 'QosSpec', 'STREAM_QOS', 'LATCHED_QOS', 'EVENT_QOS',
    'DIAGNOSTICS_QOS', 'Topic', 'ENCODERS', 'MOTOR_TORQUE_COMMAND', 'GROUND_TRUTH',
    'CONTROLLER_STATE', 'CONTROLLER_DIAGNOSTICS', 'TORQUE_REFERENCE', 'VEHICLE_VELOCITY',
    'GEAR_COLLISIONS', 'CLOCK',
    'SIM_DIAGNOSTICS', 'CAN_BRIDGE_DIAGNOSTICS', 'FAKE_CAR_DIAGNOSTICS', 'EMERGENCY_STOP',
    'EMERGENCY_STOP_RESET_SERVICE', 'TOPICS', 'WHEEL_TOPICS', 'topic_by_name',
    'motor_joint', 'load_joint', 'encoder_joints', 'reference_joint', 'wheel_of_namespace',
    'stamp_ns', 'split_stamp_ns', 'time_ns', 'header_stamp_ns', 'duration_s', 'duration_ns',
    'seconds_to_ns', 'ns_to_seconds', 'encoder_subscribers_expected', 'HARDWARE_SIDES',
    'topic_publishers', 'graph_topics', 'RECORDED_BY_DEFAULT', 'RECORDER_DEPTH',
    'recorded_topics', 'BATCHED_TOPICS', 'SAMPLE_TYPES', 'samples_of',
]

#: The driven wheels, each a namespace (``/rear_left/...``).
WHEELS: tuple[str, ...] = ('rear_left', 'rear_right')
#: Nanoseconds per second: stamps are integer nanoseconds everywhere but at the plot boundary.
NS_PER_S = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class QosSpec:
    """A QoS profile as data: always reliable and keep-last; ``depth`` the history depth;
    ``transient_local`` True for latched topics (a late subscriber gets the last message)."""

    depth: int
    transient_local: bool = False


#: The 1 kHz topics: a recorder may fall behind for a second without losing a message.
STREAM_QOS = QosSpec(depth=1000)
#: Latched topics (the reference trajectory): the last message for every late joiner.
LATCHED_QOS = QosSpec(depth=1, transient_local=True)
#: Events (collisions) and the simulation clock.
EVENT_QOS = QosSpec(depth=1000)
#: Diagnostics at 1 Hz.
DIAGNOSTICS_QOS = QosSpec(depth=10)


@dataclasses.dataclass(frozen=True)
class Topic:
    """One topic of the contract. ``leaf`` is the last name part; per-wheel topics live in the
    wheel's namespace. ``publishers`` names the node kinds that may publish it (the hardware
    side is ``sim`` or ``can_bridge``, never both in one run)."""

    leaf: str
    msgtype: str                 #: ROS type name, ``pkg/msg/Type``
    qos: QosSpec
    per_wheel: bool
    publishers: tuple[str, ...]
    rate: str                    #: as docs/topics.md states it

    def name(self, wheel: str | None = None) -> str:
        """The absolute topic name (``wheel`` required for per-wheel topics)."""
        if self.per_wheel:
            if wheel not in WHEELS:
                raise ValueError(f'{self.leaf}: unknown wheel {wheel!r} '
                                 f'(known: {", ".join(WHEELS)})')
            return f'/{wheel}/{self.leaf}'
        if wheel is not None:
            raise ValueError(f'{self.leaf} is not a per-wheel topic')
        return self.leaf

    def name_in(self, namespace: str) -> str:
        """The absolute name of this per-wheel topic in any namespace (one name part, not
        necessarily a wheel: a stand-in such as the real-time bench's ``bench_ref``)."""
        if not self.per_wheel:
            raise ValueError(f'{self.leaf} is not a per-wheel topic')
        part = namespace.strip('/')
        if not part or '/' in part:
            raise ValueError(f'{self.leaf}: namespace {namespace!r} is not one name part')
        return f'/{part}/{self.leaf}'

    def names(self, wheels: Iterable[str] = WHEELS) -> tuple[str, ...]:
        """Every absolute name of this topic (one per wheel, or the one global name)."""
        return tuple(self.name(w) for w in wheels) if self.per_wheel else (self.leaf,)


ENCODERS = Topic('encoders', 'sensor_msgs/msg/JointState', STREAM_QOS, True,
                 ('sim', 'can_bridge'), '1 kHz')
MOTOR_TORQUE_COMMAND = Topic('motor_torque_command', 'sensor_msgs/msg/JointState', STREAM_QOS,
                             True, ('controller',), '1 kHz, one per encoder message')
# The recorder-only per-step topics carry batches: arrays of consecutive 1 kHz
# samples, recorder_batch_steps per message (docs/topics.md; rgiwm_common.batch).
GROUND_TRUTH = Topic('ground_truth', 'rgiwm_interfaces/msg/WheelGroundTruthArray', STREAM_QOS,
                     True, ('sim', 'fake_car'),
                     '1 kHz samples, recorder_batch_steps (default 10) per message')
CONTROLLER_STATE = Topic('controller_state', 'rgiwm_interfaces/msg/WheelControllerStateArray',
                         STREAM_QOS, True, ('controller',),
                         '1 kHz samples (one per command), recorder_batch_steps (default 10) '
                         'per message')
#: A controller's own figures (its compute time per sample; rgiwm_common.computetime).
CONTROLLER_DIAGNOSTICS = Topic('controller_diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                               DIAGNOSTICS_QOS, True, ('controller',),
                               'every 1000 samples and at the stop')
TORQUE_REFERENCE = Topic('torque_reference', 'trajectory_msgs/msg/JointTrajectory', LATCHED_QOS,
                         True, ('reference',), 'once per scenario')
VEHICLE_VELOCITY = Topic('/vehicle/velocity', 'geometry_msgs/msg/TwistStamped', STREAM_QOS,
                         False, ('sim', 'fake_car'), '1 kHz')
GEAR_COLLISIONS = Topic('/gear_collisions', 'rgiwm_interfaces/msg/GearCollision', EVENT_QOS,
                        False, ('sim', 'fake_car'), 'event')
CLOCK = Topic('/clock', 'rosgraph_msgs/msg/Clock', EVENT_QOS, False, ('sim',),
              'every clock_period_s of simulation time')
SIM_DIAGNOSTICS = Topic('/sim/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                        DIAGNOSTICS_QOS, False, ('sim',), '1 Hz wall time')
CAN_BRIDGE_DIAGNOSTICS = Topic('/can_bridge/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                               DIAGNOSTICS_QOS, False, ('can_bridge',), '1 Hz')
FAKE_CAR_DIAGNOSTICS = Topic('/fake_car/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                             DIAGNOSTICS_QOS, False, ('fake_car',), '1 Hz wall and at the end')

#: The operator's emergency stop (data=true stops every wheel of the CAN bridge, latched; only
#: EMERGENCY_STOP_RESET_SERVICE ends it; docs/can.md "Emergency stop"). Latched, so that a
#: bridge that starts after the stop was sent still gets it while its publisher lives.
EMERGENCY_STOP = Topic('/emergency_stop', 'std_msgs/msg/Bool', LATCHED_QOS, False,
                       ('operator',), 'event (latched)')
#: std_srvs/srv/Trigger of the CAN bridge that resets the emergency stop.
EMERGENCY_STOP_RESET_SERVICE = '/can_bridge/reset_emergency_stop'

#: The topics whose messages are batches of per-step samples (``samples``, the ROS "...Array"
#: convention), read by the recorder only.
BATCHED_TOPICS: tuple[Topic, ...] = (GROUND_TRUTH, CONTROLLER_STATE)
#: The per-step sample type of each batched topic, by leaf.
SAMPLE_TYPES: dict[str, str] = {
    GROUND_TRUTH.leaf: 'rgiwm_interfaces/msg/WheelGroundTruth',
    CONTROLLER_STATE.leaf: 'rgiwm_interfaces/msg/WheelControllerState'}


def samples_of(msg: Any) -> Sequence[Any]:
    """The per-step samples of a message of a batched topic: its ``samples`` (an array
    message), or the message itself (a bag recorded before the batches: one sample per
    message). Counts of these topics are sample counts, not message counts."""
    samples = getattr(msg, 'samples', None)
    return (msg,) if samples is None else samples


#: Every topic of the contract, in the order of docs/topics.md.
TOPICS: tuple[Topic, ...] = (ENCODERS, MOTOR_TORQUE_COMMAND, GROUND_TRUTH, VEHICLE_VELOCITY,
                             GEAR_COLLISIONS, CLOCK, SIM_DIAGNOSTICS, CAN_BRIDGE_DIAGNOSTICS,
                             FAKE_CAR_DIAGNOSTICS, EMERGENCY_STOP, TORQUE_REFERENCE,
                             CONTROLLER_STATE, CONTROLLER_DIAGNOSTICS)
#: The per-wheel ones.
WHEEL_TOPICS: tuple[Topic, ...] = tuple(t for t in TOPICS if t.per_wheel)


#: The node kinds that can be the hardware side of a run (exactly one of them per run).
HARDWARE_SIDES: tuple[str, ...] = ('sim', 'can_bridge')


def topic_publishers(topic: Topic, hardware: str) -> tuple[str, ...]:
    """The node kinds publishing ``topic`` in a run whose hardware side is ``hardware`` (one
    of HARDWARE_SIDES): ``topic.publishers`` without the other hardware side. Empty: the topic
    does not exist in such a run (ground truth on the car)."""
    if hardware not in HARDWARE_SIDES:
        raise ValueError(f'hardware: {hardware!r} is not a hardware side (known: '
                         f'{", ".join(HARDWARE_SIDES)})')
    # the lab's fake car stands in for the car's ground truth: never part of a sim or car run
    # as the contract's hardware side (the lab's launcher names it itself)
    sides = (*HARDWARE_SIDES, 'fake_car')
    # the operator's emergency stop may have any number of publishers (none in a normal run):
    # it is never an expected publisher of a graph, and never a foreign one
    return tuple(k for k in topic.publishers
                 if k != 'operator' and (k not in sides or k == hardware))


def graph_topics(hardware: str) -> tuple[Topic, ...]:
    """The topics of a run whose hardware side is ``hardware``, in the order of TOPICS."""
    return tuple(t for t in TOPICS if topic_publishers(t, hardware))


#: What the recorder records by default, in its order (per-wheel topics wheel by wheel, then
#: the global ones): every topic of a simulator run. (``/can_bridge/diagnostics`` is recorded
#: only when asked for with the recorder's ``--topics``.)
RECORDED_BY_DEFAULT: tuple[Topic, ...] = (
    ENCODERS, MOTOR_TORQUE_COMMAND, GROUND_TRUTH, CONTROLLER_STATE, CONTROLLER_DIAGNOSTICS,
    TORQUE_REFERENCE, VEHICLE_VELOCITY, GEAR_COLLISIONS, CLOCK, SIM_DIAGNOSTICS)
#: History depth of the recorder's volatile subscriptions (10 s at 1 kHz: it may fall behind
#: that long without losing a message); latched topics are recorded at their own depth 1.
RECORDER_DEPTH = 10_000


def recorded_topics(wheels: Iterable[str] = WHEELS) -> tuple[tuple[str, Topic], ...]:
    """(absolute name, Topic) of everything the recorder records by default for ``wheels``:
    the per-wheel topics of RECORDED_BY_DEFAULT for each wheel in turn, then its global ones."""
    wheels = tuple(wheels)
    out = [(t.name(w), t) for w in wheels for t in RECORDED_BY_DEFAULT if t.per_wheel]
    out += [(t.name(), t) for t in RECORDED_BY_DEFAULT if not t.per_wheel]
    return tuple(out)


def topic_by_name(name: str) -> tuple[Topic, str | None]:
    """The Topic and wheel (None for a global topic) of an absolute name; KeyError if none."""
    for topic in TOPICS:
        if topic.per_wheel:
            for wheel in WHEELS:
                if name == topic.name(wheel):
                    return topic, wheel
        elif name == topic.leaf:
            return topic, None
    raise KeyError(f'{name}: not a topic of the rgiwm contract (docs/topics.md)')


# -- joints ------------------------------------------------------------------------------------
def motor_joint(wheel: str) -> str:
    """Joint name of the motor side (before the gear)."""
    return f'{wheel}_motor'


def load_joint(wheel: str) -> str:
    """Joint name of the load side (after the gear)."""
    return f'{wheel}_wheel'


def encoder_joints(wheel: str) -> tuple[str, str]:
    """``name`` of an encoder message: (motor side, load side), in that order."""
    return motor_joint(wheel), load_joint(wheel)


def reference_joint(wheel: str, method: str) -> str:
    """The joint name of a wheel's torque reference: the quantity it prescribes (joint torque
    Ts* for 'proposed', motor torque Tm* for 'conventional')."""
    quantity = {'proposed': 'joint_torque', 'conventional': 'motor_torque'}.get(method)
    if quantity is None:
        raise ValueError(f'unknown method {method!r} (known: proposed, conventional)')
    return f'{wheel}_{quantity}'


def wheel_of_namespace(namespace: str) -> str:
    """The wheel of a node namespace (``/rear_left`` -> ``rear_left``); ValueError otherwise."""
    wheel = namespace.strip('/')
    if wheel not in WHEELS:
        raise ValueError(f'namespace {namespace!r} is not a wheel (known: '
                         f'{", ".join("/" + w for w in WHEELS)})')
    return wheel


# -- time --------------------------------------------------------------------------------------
def stamp_ns(sec: int, nanosec: int) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time`` (sec, nanosec)."""
    return int(sec) * NS_PER_S + int(nanosec)


def time_ns(stamp: Any) -> int:
    """Integer nanoseconds of any ``builtin_interfaces/Time``-like object (``.sec``,
    ``.nanosec``): an rclpy message or a message decoded by rosbags."""
    return stamp_ns(stamp.sec, stamp.nanosec)


def header_stamp_ns(msg: Any) -> int:
    """Integer nanoseconds of ``msg.header.stamp`` (rclpy or rosbags message)."""
    return stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)


def duration_s(duration: Any) -> float:
    """Seconds of a ``builtin_interfaces/Duration``-like object (``.sec``, ``.nanosec``), e.g. a
    trajectory point's ``time_from_start``."""
    return duration.sec + duration.nanosec * 1e-9


def duration_ns(duration: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Duration``-like object."""
    return stamp_ns(duration.sec, duration.nanosec)


def split_stamp_ns(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of integer nanoseconds, nanosec in [0, 1e9)."""
    ns = int(ns)
    return ns // NS_PER_S, ns % NS_PER_S


def seconds_to_ns(seconds: float) -> int:
    """Seconds -> integer nanoseconds, rounded to the nearest nanosecond."""
    return int(round(seconds * NS_PER_S))


def ns_to_seconds(ns: int) -> float:
    """Integer nanoseconds -> seconds (only at the plot and rerun boundary)."""
    return ns / NS_PER_S


# -- the arming handshake (docs/topics.md, "Start-up order") ------------------------------------
def encoder_subscribers_expected(recorders: int) -> int:
    """Subscribers a wheel's encoder topic must have before the hardware side starts: its
    controller and every expected recorder."""
    if recorders < 0:
        raise ValueError(f'recorders: {recorders} < 0')
    return 1 + recorders
